"""WebDataset shard files: deterministic, atomically published tar shards plus their index and stats.

Layout of one split in an output folder::

    {split}-000000.tar  {split}-000001.tar ...   # uncompressed tar, webdataset convention
    .{split}-shardindex.json                     # wids-v1 shard index (url, nsamples, md5)
    .{split}-stats.json                          # free-form split statistics
    .{split}-000000.tar.json ...                 # per-shard sidecar of the pipeline (resume)

The metadata files are hidden (leading dot) so that dataset loaders which take every file whose
name starts with a split name (Hugging Face ``load_dataset("webdataset", data_dir=...)``) see only
the shards; :func:`legacy_metadata_paths` finds the visible names of older folders.

A sample is a dict ``{"__key__": key, "<field>": bytes, ...}``; the tar holds one member
``<key>.<field>`` per field (fields of a sample are written consecutively, sorted by name, which is how
``webdataset.WebDataset`` groups them back). Audio fields are ``outer``, ``inear``, ``clean``,
``clean_inear``, ``noise_outer``, ``noise_inear`` with extension ``.flac`` (24-bit PCM FLAC, mono) or
``.npy`` (float32, mono), all six or the subset of ``[shards] fields`` (``outer`` and ``inear``
always), named in the json's ``audio_fields``; metadata is ``json`` (UTF-8, sorted keys).

Reproducibility: members get ``mtime=0``, ``uid=gid=0``, ``uname=gname="ovaug"``, mode 0444, so the
same samples in the same order give byte-identical shards (same md5). Atomicity: each shard is written
to ``.<name>.<random>.tmp`` in the target folder, flushed, fsynced and ``os.replace``'d; a partial
``.tar`` never appears under its final name. Keys are sanitized with :func:`sanitize_key`.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import re
import tarfile
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Union

import numpy as np
import soundfile as sf

from .atomic import _fsync_dir, atomic_open

__all__ = [
    "AUDIO_FIELDS",
    "AUDIO_FORMATS",
    "MAX_KEY_LENGTH",
    "TAR_USER",
    "sanitize_key",
    "shard_name",
    "plan_shards",
    "audio_field",
    "encode_audio",
    "decode_audio",
    "encode_json",
    "make_sample",
    "write_shard",
    "ShardWriter",
    "write_shard_index",
    "write_split_stats",
    "shard_index_path",
    "split_stats_path",
    "sidecar_path",
    "shard_index_paths",
    "legacy_metadata_paths",
]

PathLike = Union[str, os.PathLike]

AUDIO_FIELDS: tuple[str, ...] = ("outer", "inear", "clean", "clean_inear", "noise_outer", "noise_inear")
AUDIO_FORMATS: dict[str, str] = {"flac24": "flac", "npy": "npy"}  # fmt -> file extension
MAX_KEY_LENGTH = 64  # characters; keeps "<key>.<field>" within the 100-byte tar name field
TAR_USER = "ovaug"  # uname and gname of every member (uid = gid = 0)
TAR_MODE = 0o444
_KEY_OK = re.compile(r"^[A-Za-z0-9_-]+$")
_FIELD_OK = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9_.-]*$")
_TAR_BLOCK = 512
_TAR_RECORD = tarfile.RECORDSIZE  # 10240 bytes: a stream-mode tar is padded to a multiple of this
_INDEX_KIND = "wids-shard-index-v1"


# ----------------------------------------------------------------------------------------------
# Keys and shard planning
# ----------------------------------------------------------------------------------------------


def _short_hash(s: str) -> str:
    return hashlib.blake2b(s.encode("utf-8"), digest_size=4).hexdigest()


def sanitize_key(s: str) -> str:
    """A webdataset-safe sample key: only ``[A-Za-z0-9_-]``, at most :data:`MAX_KEY_LENGTH` chars.

    A key that is already safe is returned unchanged. Otherwise every other character (``.``, ``/``,
    space, umlauts, ...) becomes ``_`` and ``_<8 hex>`` (blake2b-32 of the *original* string) is
    appended, so ids that differ only in replaced characters stay distinct (``"a.b"`` and ``"a b"``
    map to different keys). Too-long keys are cut and get the same suffix. Dots must go because
    webdataset splits ``<key>.<field>`` at the first dot. Raises ValueError for an empty key.
    """
    if not isinstance(s, str) or not s:
        raise ValueError(f"sample key must be a non-empty string, got {s!r}")
    if _KEY_OK.match(s) and len(s) <= MAX_KEY_LENGTH:
        return s
    cleaned = re.sub(r"[^A-Za-z0-9_-]", "_", s)
    suffix = "_" + _short_hash(s)
    return cleaned[: MAX_KEY_LENGTH - len(suffix)] + suffix


def shard_name(split: str, index: int) -> str:
    """``f"{split}-{index:06d}.tar"``."""
    if not split or "/" in split:
        raise ValueError(f"invalid split name {split!r}")
    return f"{split}-{index:06d}.tar"


def plan_shards(keys: Iterable[Any], max_count: int) -> list[list[Any]]:
    """Cut ``keys`` (in the given order) into consecutive groups of at most ``max_count``.

    The pipeline fixes this plan up front and writes shard ``i`` with ``write_shard`` from group ``i``,
    so parallel shard jobs give the same files as a serial run. Duplicate keys are an error.
    """
    if max_count < 1:
        raise ValueError(f"max_count must be >= 1, got {max_count}")
    keys = list(keys)
    seen: set[Any] = set()
    for k in keys:
        if k in seen:
            raise ValueError(f"duplicate key {k!r} in shard plan")
        seen.add(k)
    return [keys[i : i + max_count] for i in range(0, len(keys), max_count)]


# ----------------------------------------------------------------------------------------------
# Encoding
# ----------------------------------------------------------------------------------------------


def audio_field(name: str, fmt: str = "flac24") -> str:
    """Field name of an audio signal, e.g. ``audio_field("clean_inear") == "clean_inear.flac"``."""
    if name not in AUDIO_FIELDS:
        raise ValueError(f"unknown audio field {name!r}; expected one of {AUDIO_FIELDS}")
    return f"{name}.{_ext(fmt)}"


def _ext(fmt: str) -> str:
    if fmt not in AUDIO_FORMATS:
        raise ValueError(f"unknown audio format {fmt!r}; expected one of {list(AUDIO_FORMATS)}")
    return AUDIO_FORMATS[fmt]


def _mono(x: Any) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim == 2 and x.shape[1] == 1:
        x = x[:, 0]
    if x.ndim != 1:
        raise ValueError(f"expected a mono signal of shape (num_samples,), got shape {x.shape}")
    if not np.issubdtype(x.dtype, np.floating):
        raise TypeError(f"expected a floating-point signal, got dtype {x.dtype}")
    if not np.all(np.isfinite(x)):
        raise ValueError("signal contains NaN or inf")
    return x


def encode_audio(x: np.ndarray, fs: int, fmt: str = "flac24", clip: bool = False) -> bytes:
    """Encode a mono float signal ``x`` (shape ``(num_samples,)``, full scale 1.0) at ``fs`` Hz.

    ``"flac24"``: 24-bit PCM FLAC. Samples are quantized as ``q = round(x * 2**23)`` in
    ``[-2**23, 2**23 - 1]``, so ``soundfile.read`` returns exactly ``q / 2**23`` (error <= 2**-24).
    A peak above 1.0 raises ValueError unless ``clip=True`` (use ``"npy"`` for unbounded signals, e.g.
    normalized ones). ``"npy"``: ``np.save`` of ``x.astype(float32)`` (``fs`` is not stored; keep it in
    the sample's json). Both encodings are deterministic.
    """
    x = _mono(x)
    if fmt == "npy":
        buf = io.BytesIO()
        np.save(buf, np.ascontiguousarray(x, dtype=np.float32), allow_pickle=False)
        return buf.getvalue()
    _ext(fmt)
    if not (isinstance(fs, (int, np.integer)) and 0 < int(fs) <= 655350):
        raise ValueError(f"fs must be an integer in 1..655350 Hz for FLAC, got {fs!r}")
    peak = max(float(x.max()), -float(x.min())) if x.size else 0.0
    if peak > 1.0 and not clip:
        raise ValueError(f"peak {peak:.4g} exceeds full scale 1.0 for 24-bit FLAC (pass clip=True or use fmt='npy')")
    # q = clip(round(x * 2**23), -2**23, 2**23 - 1), in place on one temporary; the clip can only
    # change something when |x| * 2**23 may round beyond 2**23 - 1, so it is skipped otherwise.
    y = np.multiply(x, 2.0**23, dtype=np.float64)
    np.rint(y, out=y)  # what np.round(., 0) does: round half to even
    if peak * 2.0**23 > 2**23 - 1.5:
        np.clip(y, -(2**23), 2**23 - 1, out=y)
    q = y.astype(np.int32)
    q <<= 8  # int32 input with the 24 bits in the high bytes: libsndfile stores them exactly.
    buf = io.BytesIO()
    sf.write(buf, q, int(fs), format="FLAC", subtype="PCM_24")
    return buf.getvalue()


def decode_audio(data: bytes, fmt: str = "flac24") -> tuple[np.ndarray, int | None]:
    """Inverse of :func:`encode_audio`: ``(x float, fs Hz)``; ``fs`` is None for ``"npy"``."""
    if fmt == "npy":
        return np.load(io.BytesIO(data), allow_pickle=False), None
    _ext(fmt)
    x, fs = sf.read(io.BytesIO(data), dtype="float64")
    return x, int(fs)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return obj.as_posix()
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serializable")


def encode_json(obj: Any) -> bytes:
    """UTF-8 JSON with sorted keys (numpy scalars/arrays converted; NaN/inf rejected)."""
    return json.dumps(obj, sort_keys=True, ensure_ascii=False, allow_nan=False, default=_json_default).encode("utf-8")


def make_sample(
    key: str,
    audio: Mapping[str, np.ndarray],
    fs: int,
    meta: Mapping[str, Any] | None = None,
    fmt: str = "flac24",
    clip: bool = False,
) -> dict[str, Any]:
    """Sample dict for :func:`write_shard`: ``{"__key__", "<name>.flac"|"<name>.npy" ..., "json"}``.

    ``audio`` maps names from :data:`AUDIO_FIELDS` to mono float signals at ``fs`` Hz (all six or
    a subset, ``[shards] fields``); ``meta`` goes into the ``json`` field (``fs``, the format and
    the stored audio fields are added as ``sampling_rate`` / ``audio_format`` / ``audio_fields``,
    the latter in the order of :data:`AUDIO_FIELDS`, unless present). The key is sanitized.
    """
    sample: dict[str, Any] = {"__key__": sanitize_key(key)}
    for name, x in audio.items():
        sample[audio_field(name, fmt)] = encode_audio(x, fs, fmt, clip=clip)
    info = dict(meta or {})
    info.setdefault("sampling_rate", int(fs))
    info.setdefault("audio_format", fmt)
    info.setdefault("audio_fields", [f for f in AUDIO_FIELDS if f in audio])
    sample["json"] = encode_json(info)
    return sample


def _encode_fields(sample: Mapping[str, Any]) -> dict[str, Any]:
    """Validate a sample and turn every field value into bytes; returns a new dict."""
    if "__key__" not in sample:
        raise ValueError("sample has no '__key__'")
    out: dict[str, Any] = {"__key__": sanitize_key(sample["__key__"])}
    for name, value in sample.items():
        if name == "__key__":
            continue
        if name.startswith("_") or not _FIELD_OK.match(name):
            raise ValueError(
                f"sample {out['__key__']!r}: invalid field name {name!r} (use [A-Za-z0-9_.-], no leading '_')"
            )
        if isinstance(value, (bytes, bytearray, memoryview)):
            out[name] = bytes(value)
        elif isinstance(value, str):
            out[name] = value.encode("utf-8")
        elif name.endswith("json") and isinstance(value, (dict, list)):
            out[name] = encode_json(value)
        else:
            raise TypeError(
                f"sample {out['__key__']!r}: field {name!r} must be bytes or str, got {type(value).__name__}"
                " (encode audio with encode_audio / make_sample)"
            )
        if len(out["__key__"]) + 1 + len(name) > 100:
            raise ValueError(f"tar member name '{out['__key__']}.{name}' is longer than 100 characters")
    if len(out) == 1:
        raise ValueError(f"sample {out['__key__']!r} has no fields")
    return out


def _tar_size(encoded: Mapping[str, Any]) -> int:
    """Bytes a sample adds to a tar: one 512-byte header plus the 512-padded data per field."""
    return sum(
        _TAR_BLOCK + _TAR_BLOCK * math.ceil(len(v) / _TAR_BLOCK) for k, v in encoded.items() if k != "__key__"
    )


# ----------------------------------------------------------------------------------------------
# Writing one shard
# ----------------------------------------------------------------------------------------------


class _HashingWriter:
    """Write-through file wrapper that keeps the md5 and byte count of everything written."""

    def __init__(self, raw: Any):
        self.raw = raw
        self.md5 = hashlib.md5(usedforsecurity=False)
        self.nbytes = 0
        self.discard = False  # set on abort: swallow the tar stream's final writes

    def write(self, data: bytes) -> int:
        if self.discard:
            return len(data)
        self.md5.update(data)
        self.nbytes += len(data)
        return self.raw.write(data)

    def flush(self) -> None:
        self.raw.flush()


class _ShardFile:
    """One shard being written to a temporary file; :meth:`commit` publishes it atomically."""

    def __init__(self, path: PathLike):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self.tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".tmp")
        self.raw = os.fdopen(fd, "wb")
        self.sink = _HashingWriter(self.raw)
        import webdataset  # imported here: it imports torch when torch is installed (~1 s once)

        # fields are encoded already (encoder=False); mtime=0 and fixed owner/mode make the bytes
        # depend on the samples only
        self.tar = webdataset.TarWriter(self.sink, user=TAR_USER, group=TAR_USER, mode=TAR_MODE,
                                        mtime=0, encoder=False, compress=False)
        self.keys: set[str] = set()
        self.nsamples = 0
        self.size = 2 * _TAR_BLOCK  # end-of-archive blocks

    def write_encoded(self, encoded: dict[str, Any]) -> None:
        key = encoded["__key__"]
        if key in self.keys:
            raise ValueError(f"{self.path}: duplicate sample key {key!r} (after sanitize_key)")
        self.keys.add(key)
        self.tar.write(encoded)
        self.nsamples += 1
        self.size += _tar_size(encoded)

    def commit(self) -> dict[str, Any]:
        """Close the tar, fsync, rename into place; returns ``{url, nsamples, md5, nbytes}``."""
        self.tar.close()
        self.raw.flush()
        os.fsync(self.raw.fileno())
        self.raw.close()
        os.chmod(self.tmp, 0o644)
        os.replace(self.tmp, self.path)
        _fsync_dir(self.path.parent)
        return {
            "url": self.path.name,
            "nsamples": self.nsamples,
            "md5": self.sink.md5.hexdigest(),
            "nbytes": self.sink.nbytes,
        }

    def abort(self) -> None:
        """Drop the temporary file; the final name is never touched."""
        self.sink.discard = True
        try:
            self.tar.close()  # releases the tar stream (its writes now go nowhere)
            self.raw.close()
        finally:
            try:
                os.unlink(self.tmp)
            except FileNotFoundError:
                pass


def write_shard(path: PathLike, samples: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Write ONE complete shard atomically from ``samples`` (in order); nothing appears on failure.

    Each sample is ``{"__key__": str, field: bytes | str | dict (json fields)}``; keys are passed
    through :func:`sanitize_key` and must be unique within the shard.

    Returns:
        ``{"url": file name, "nsamples": int, "md5": hex md5 of the file, "nbytes": file size}``.
    """
    shard = _ShardFile(path)
    try:
        for sample in samples:
            shard.write_encoded(_encode_fields(sample))
        return shard.commit()
    except BaseException:
        shard.abort()
        raise


class ShardWriter:
    """Write a stream of samples to ``out_dir/{split}-%06d.tar``, rolling over by count and size.

    A new shard starts before a sample that would make the current one exceed ``max_count`` samples
    or ``max_bytes`` bytes (a single larger sample gets a shard of its own). Every shard is published
    atomically when complete. Use as a context manager: on an exception the unfinished shard is
    discarded (already completed shards stay). ``shards`` lists the infos of the written shards.
    """

    def __init__(
        self,
        out_dir: PathLike,
        split: str,
        max_count: int = 1000,
        max_bytes: int = 1 << 30,
        start_shard: int = 0,
    ):
        if max_count < 1 or max_bytes < 1:
            raise ValueError("max_count and max_bytes must be >= 1")
        self.out_dir = Path(out_dir)
        self.split = split
        self.max_count = max_count
        self.max_bytes = max_bytes
        self.next_index = start_shard
        self.shards: list[dict[str, Any]] = []
        self._current: _ShardFile | None = None
        shard_name(split, 0)  # validates the split name

    def write(self, sample: Mapping[str, Any]) -> None:
        """Append one sample (see :func:`write_shard` for its form)."""
        encoded = _encode_fields(sample)
        cur = self._current
        if cur is not None and (
            cur.nsamples >= self.max_count or _padded(cur.size + _tar_size(encoded)) > self.max_bytes
        ):
            self._finish()
        if self._current is None:
            self._current = _ShardFile(self.out_dir / shard_name(self.split, self.next_index))
            self.next_index += 1
        self._current.write_encoded(encoded)

    def _finish(self) -> None:
        if self._current is not None:
            cur, self._current = self._current, None
            self.shards.append(cur.commit())

    def close(self) -> list[dict[str, Any]]:
        """Publish the last shard; returns all shard infos."""
        self._finish()
        return self.shards

    def abort(self) -> None:
        """Discard the unfinished shard."""
        if self._current is not None:
            cur, self._current = self._current, None
            cur.abort()

    def __enter__(self) -> "ShardWriter":
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _padded(size: int) -> int:
    return _TAR_RECORD * math.ceil(size / _TAR_RECORD)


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
    with atomic_open(path, "wb") as f:
        f.write(json.dumps(index, indent=2).encode("utf-8") + b"\n")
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
    with atomic_open(path, "wb") as f:
        f.write(text.encode("utf-8") + b"\n")
    return path



