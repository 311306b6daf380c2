"""The files beside the shards: the wids shard index, split statistics and per-shard sidecars."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from augment.io.atomic import write_bytes_if_changed
from augment.io.shards.write import _INDEX_KIND, PathLike, _json_default

# ----------------------------------------------------------------------------------------------
# Index and stats
# ----------------------------------------------------------------------------------------------


INDEX_SUFFIX = "-shardindex.json"

STATS_SUFFIX = "-stats.json"

def shard_index_path(out_dir: PathLike, split: str) -> Path:
    """``out_dir/.{split}-shardindex.json`` (hidden: see the module docstring)."""
    return Path(out_dir) / f".{split}{INDEX_SUFFIX}"

def split_stats_path(out_dir: PathLike, split: str) -> Path:
    """``out_dir/.{split}-stats.json``."""
    return Path(out_dir) / f".{split}{STATS_SUFFIX}"

def sidecar_path(out_dir: PathLike, shard: str) -> Path:
    """``out_dir/.{shard}.json``: the pipeline's record of one shard (count, md5, inputs hash)."""
    return Path(out_dir) / f".{shard}.json"

def sidecar_vouches(tar: PathLike, info: Mapping[str, Any], rehash: bool = False, md5: str | None = None) -> bool:
    """Whether a rebuild keeps ``tar`` as its sidecar ``info`` describes it (the inputs hash aside):
    the one rule of :func:`augment.stages.shards.write_set` and of the messages of
    :func:`augment.io.shards.verify.verify_shards`.

    The size must equal ``nbytes``. By default (cheap) equal size and mtime (``mtime_ns``) are
    enough; a shard whose mtime differs (copied without keeping times) is re-hashed and kept when
    its md5 equals the sidecar's, so a changed byte under a restored mtime passes. With
    ``rehash`` (``ovaug shards build --verify``) every shard is re-hashed, and only the md5
    decides. ``md5``: the shard's md5 when the caller has it already."""
    p = Path(tar)
    try:
        st = p.stat()
    except OSError:
        return False
    if st.st_size != info.get("nbytes"):
        return False
    if not rehash and st.st_mtime_ns == info.get("mtime_ns"):
        return True
    if md5 is None:
        from augment.io.shards.check import _file_md5

        try:
            md5 = _file_md5(p)
        except OSError:
            return False
    return md5 == info.get("md5")

def shard_index_paths(out_dir: PathLike) -> dict[str, Path]:
    """``{split: index path}`` of every shard index in ``out_dir``; a folder written before the
    index was hidden has ``{split}-shardindex.json`` instead (the hidden one wins if both exist)."""
    out: dict[str, Path] = {}
    found = sorted(Path(out_dir).glob(f"*{INDEX_SUFFIX}"), key=lambda p: (p.name.startswith("."), p.name))
    for p in found:  # pathlib's "*" matches hidden names too; the visible (legacy) ones first
        out[p.name[: -len(INDEX_SUFFIX)].removeprefix(".")] = p
    return dict(sorted(out.items()))

def legacy_metadata_paths(out_dir: PathLike) -> list[Path]:
    """Visible index, stats and sidecar files of the older layout (``train-shardindex.json``,
    ``train-stats.json``, ``train-000000.tar.json``) in ``out_dir``: what a loader would take for
    data. The pipeline removes them when it rewrites the folder."""
    d = Path(out_dir)
    found = [*d.glob(f"*{INDEX_SUFFIX}"), *d.glob(f"*{STATS_SUFFIX}"), *d.glob("*-*.tar.json")]
    return sorted(p for p in found if not p.name.startswith(".") and p.is_file())

def write_shard_index(out_dir: PathLike, split: str, shard_infos: Iterable[Mapping[str, Any]]) -> Path:
    """Write the wids-v1 index ``.{split}-shardindex.json`` atomically; returns its path.

    Format (readable by ``wids.ShardListDataset``; urls are relative to the index's folder)::

        {"__kind__": "wids-shard-index-v1", "wids_version": 1, "name": split,
         "shardlist": [{"url": "train-000000.tar", "nsamples": 100, "filesize": 123456,
                        "md5sum": "...", "md5": "..."}, ...]}

    ``md5sum`` and ``filesize`` are the names ``widsindex create`` writes; ``md5`` repeats the md5
    under the project's name. Entries are sorted by url, so the index does not depend on the order in
    which parallel shard jobs finished. ``shard_infos`` are :func:`write_shard` results (``url`` may
    also be a path; ``nbytes`` is read from disk when missing).
    """
    out_dir = Path(out_dir)
    entries = [_index_entry(out_dir, info) for info in shard_infos]
    entries.sort(key=lambda e: e["url"])
    urls = [e["url"] for e in entries]
    if len(set(urls)) != len(urls):
        raise ValueError(f"duplicate shard urls in index for split {split!r}")
    index = {"__kind__": _INDEX_KIND, "wids_version": 1, "name": split, "shardlist": entries}
    path = shard_index_path(out_dir, split)
    write_bytes_if_changed(path, json.dumps(index, indent=2).encode("utf-8") + b"\n")
    return path


def _index_entry(out_dir: Path, info: Mapping[str, Any]) -> dict[str, Any]:
    url = Path(str(info.get("url") or info["path"]))
    if url.is_absolute():
        url = Path(os.path.relpath(url, out_dir.absolute()))
    nbytes = info.get("nbytes")
    if nbytes is None:
        nbytes = (out_dir / url).stat().st_size
    md5 = str(info["md5"])
    return {
        "url": url.as_posix(),
        "nsamples": int(info["nsamples"]),
        "filesize": int(nbytes),
        "md5sum": md5,
        "md5": md5,
    }

def write_split_stats(out_dir: PathLike, split: str, stats: Mapping[str, Any]) -> Path:
    """Write ``.{split}-stats.json`` (sorted keys, indent 2, numpy values converted) atomically."""
    path = split_stats_path(out_dir, split)
    text = json.dumps(dict(stats), sort_keys=True, indent=2, ensure_ascii=False, allow_nan=False, default=_json_default)
    write_bytes_if_changed(path, text.encode("utf-8") + b"\n")
    return path
