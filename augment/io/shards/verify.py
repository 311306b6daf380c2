"""Verify a folder of WebDataset shards end to end: index, files, tar structure, samples, audio.

:func:`verify_shards` checks every ``.{split}-shardindex.json`` in a folder (``{split}-shardindex.json``
in folders written before the metadata was hidden) against its shards and
every shard's content, and never raises on broken data: every finding is a line in
:attr:`VerifyReport.problems` that names the file, the sample key or tar member and what is wrong.

Why not just read the shards with webdataset? Its readers are built to go on: ``tarfile`` ends the
iteration silently at a truncated header, at a member boundary or at a corrupt header checksum, and
``webdataset.WebDataset(..., handler=warn_and_continue)`` then yields the last, partial sample (e.g.
its json and half of its audio). Here the tar is walked member by member with :mod:`tarfile` and
every member's extent is checked against the file size, and the bytes after the last member must be
a complete end-of-archive marker (zeros), so a shard that lost any bytes is always reported.

Checks, per index (split):

- the index is a wids-v1 shard index; every listed shard exists, its size and md5 equal the
  index's ``filesize`` and ``md5sum``/``md5``, its sample count equals ``nsamples``;
- a shard listed twice (in one or two indexes) and ``*.tar`` files no index lists are reported;
- the tar is complete (see above) and holds regular files only;
- members are grouped into samples like webdataset does (key = member name up to the first dot of
  the base name, consecutive members with the same key form a sample); every sample has the audio
  fields its json's ``audio_fields`` names (``[shards] fields``; all six of
  :data:`augment.io.shards.AUDIO_FIELDS` where the json has no such list) in one format (``.flac``
  or ``.npy``) plus ``json`` and nothing else, a member name occurs once, and the key is a
  sanitized key; all samples of a shard store the same audio fields;
- the json is UTF-8 JSON of an object; where it has ``key``, ``split`` or ``audio_format`` they
  agree with the sample's key, the index's split and the field extensions;
- keys are unique across all shards of a split, and no key is in two splits;
- with ``decode=True`` every audio field is decoded (soundfile for FLAC, ``np.load`` for npy): mono,
  non-empty, finite, all fields of a sample of equal length, equal to the json's
  ``segment.length`` and (FLAC) ``sampling_rate`` where present, 24-bit PCM for ``flac24`` (16-bit for the
  fields the json's ``audio_bits`` gives 16).

Warnings (not problems; readers do not use these files): ``.<shard>.json`` sidecars that disagree
with the shard, saying whether a rebuild keeps the shard (by default a rebuild trusts equal size
and mtime; ``ovaug shards build --verify`` re-hashes) or replaces it, ``.{split}-stats.json`` counts that
disagree with the index, leftover temporary files of interrupted writes, a held ``.ovaug.lock``
(a build may be writing the folder while it is checked)."""

from __future__ import annotations

import json
import os
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from augment.io.shards.check import ShardCheck, check_shard
from augment.io.shards.index import INDEX_SUFFIX, shard_index_paths, sidecar_path, sidecar_vouches, split_stats_path
from augment.io.shards.write import _INDEX_KIND

@dataclass
class VerifyReport:
    """Outcome of :func:`verify_shards`.

    ``ok`` is True when ``problems`` is empty. ``shards`` counts the indexed shard files that were
    checked, ``samples`` the samples found in them; ``per_split`` maps a split to
    ``{"shards": indexed shards, "samples": samples found, "indexed_samples": sum of nsamples}``.
    """

    directory: Path
    ok: bool = True
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    shards: int = 0
    samples: int = 0
    per_split: dict[str, dict[str, int]] = field(default_factory=dict)
    decoded: bool = False

# ----------------------------------------------------------------------------------------------
# A folder
# ----------------------------------------------------------------------------------------------


def _load_index(path: Path, problems: list[str]) -> list[dict] | None:
    name = path.name
    try:
        index = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        problems.append(f"{name}: unreadable shard index ({type(e).__name__}: {e})")
        return None
    if not isinstance(index, dict) or not isinstance(index.get("shardlist"), list):
        problems.append(f"{name}: not a shard index (no 'shardlist' list)")
        return None
    if index.get("__kind__") != _INDEX_KIND or index.get("wids_version") != 1:
        problems.append(f"{name}: not a {_INDEX_KIND} / wids_version 1 index")
    entries = []
    for i, e in enumerate(index["shardlist"]):
        if not isinstance(e, dict) or not isinstance(e.get("url"), str) or not e["url"]:
            problems.append(f"{name}: shardlist entry {i} has no url")
            continue
        n = e.get("nsamples")
        if not isinstance(n, int) or isinstance(n, bool) or n < 0:
            problems.append(f"{name}: {e['url']}: nsamples {n!r} is not a count")
        if "md5" in e and "md5sum" in e and e["md5"] != e["md5sum"]:
            problems.append(f"{name}: {e['url']}: md5 {e['md5']} and md5sum {e['md5sum']} differ")
        entries.append(e)
    return entries

def _json_object(path: Path, legacy: Path, warnings: list[str], unreadable: str) -> tuple[Path, dict | None]:
    """``(file read, its JSON object)`` of ``path``, or of ``legacy`` (an older folder's name) when
    ``path`` is absent; the object is None when neither exists, when the file is unreadable (a
    warning ``"<name>: <unreadable>"``) or when it holds no JSON object."""
    p = path if path.is_file() else legacy
    if not p.is_file():
        return p, None
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        warnings.append(f"{p.name}: {unreadable}")
        return p, None
    return p, (data if isinstance(data, dict) else None)


def _sidecar_warnings(folder: Path, res: ShardCheck, warnings: list[str]) -> None:
    # the sidecar, or the visible sidecar of an older folder
    side, info = _json_object(sidecar_path(folder, res.name), folder / f"{res.name}.json", warnings,
                              "unreadable sidecar")
    if info is None:
        return
    tar = folder / res.name
    # what a rebuild from the same configuration does, by the rule it applies (sidecar_vouches)
    if sidecar_vouches(tar, info, md5=res.md5):
        hint = ("; a rebuild would keep this shard (its size and mtime are the sidecar's): "
                "`ovaug shards build --verify` re-hashes and replaces it")
    else:
        hint = "; a rebuild would replace this shard (its size, mtime or md5 differ from the sidecar's)"
    if res.md5 is not None and info.get("md5") not in (None, res.md5):
        warnings.append(f"{side.name}: sidecar md5 {info['md5']} != shard md5 {res.md5}{hint}")
    elif isinstance(info.get("keys"), list) and info["keys"] != res.keys:
        if sidecar_vouches(tar, info, rehash=True, md5=res.md5):
            hint = "; a rebuild would keep this shard, also with --verify: delete the sidecar to force a rewrite"
        warnings.append(f"{side.name}: sidecar keys differ from the shard's keys{hint}")

def verify_shards(directory: str | os.PathLike, decode: bool = False, workers: int = 1) -> VerifyReport:
    """Check every ``*-shardindex.json`` in ``directory`` and its shards (see module docstring).

    Never raises for broken data; ``workers > 1`` checks that many shards at a time (threads).
    """
    folder = Path(directory)
    rep = VerifyReport(folder, decoded=decode)
    if not folder.is_dir():
        rep.problems.append(f"{folder}: not a folder")
        rep.ok = False
        return rep
    index_of = shard_index_paths(folder)
    if not index_of:
        sub = sorted(p.parent.name for p in folder.glob(f"*/*{INDEX_SUFFIX}"))
        hint = f" (found in subfolders: {', '.join(dict.fromkeys(sub))}; verify those)" if sub else ""
        rep.problems.append(f"{folder}: no *{INDEX_SUFFIX} here{hint}")
    jobs, listed = _planned_checks(folder, index_of, rep)

    def run(job):
        split, _, spath, label = job
        return check_shard(spath, decode=decode, split=split, name=label) if spath.is_file() else None

    if workers > 1 and len(jobs) > 1:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(run, jobs))
    else:
        results = [run(j) for j in jobs]
    keys_of = _compare_with_index(jobs, results, index_of, rep)
    _keys_in_two_splits(keys_of, rep.problems)
    for tar in sorted(folder.glob("*.tar")):
        if tar.resolve() not in listed:
            rep.problems.append(f"{tar.name}: shard on disk but in no shard index")
    _folder_warnings(folder, rep)
    rep.ok = not rep.problems
    return rep


def _planned_checks(folder: Path, index_of: dict, rep: VerifyReport) -> tuple[list, dict]:
    """``(split, index entry, path, label)`` of every listed shard, and which index lists each path;
    non-local URLs and shards listed twice are problems."""
    listed: dict[Path, str] = {}  # resolved path -> index that lists it
    jobs: list[tuple[str, dict, Path, str]] = []
    for split, ipath in index_of.items():
        counts = rep.per_split[split] = {"shards": 0, "samples": 0, "indexed_samples": 0}
        entries = _load_index(ipath, rep.problems)
        for e in entries or ():
            url = e["url"]
            if "://" in url or url.startswith("pipe:"):
                rep.problems.append(f"{ipath.name}: {url}: not a local file (cannot verify)")
                continue
            spath, label = folder / url, Path(url).as_posix()
            key = spath.resolve()
            if key in listed:
                rep.problems.append(f"{ipath.name}: {label} is listed twice (also in {listed[key]})")
                continue
            listed[key] = ipath.name
            counts["shards"] += 1
            if isinstance(e.get("nsamples"), int):
                counts["indexed_samples"] += e["nsamples"]
            jobs.append((split, e, spath, label))
    return jobs, listed


def _compare_with_index(jobs: list, results: list, index_of: dict, rep: VerifyReport) -> dict:
    """Each shard's check against its index entry (md5, size, count) and keys unique per split;
    returns ``{split: {key: shard}}``."""
    problems = rep.problems
    keys_of: dict[str, dict[str, str]] = defaultdict(dict)
    for (split, e, spath, label), res in zip(jobs, results):
        if res is None:
            problems.append(f"{label}: missing shard (listed in {index_of[split].name})")
            continue
        rep.shards += 1
        rep.samples += res.samples
        rep.per_split[split]["samples"] += res.samples
        want_md5 = e.get("md5sum", e.get("md5"))
        if want_md5 is None:
            problems.append(f"{label}: the index records no md5")
        elif res.md5 is not None and res.md5 != want_md5:
            problems.append(f"{label}: md5 mismatch: file {res.md5}, index {want_md5}")
        if "filesize" in e and res.size != e["filesize"]:
            problems.append(f"{label}: size mismatch: file {res.size} bytes, index {e['filesize']}")
        if isinstance(e.get("nsamples"), int) and res.samples != e["nsamples"]:
            problems.append(f"{label}: sample count mismatch: {res.samples} samples found, index says {e['nsamples']}")
        problems.extend(res.problems)
        seen = keys_of[split]
        for k in res.keys:
            if k in seen:
                problems.append(f"{label}: duplicate key '{k}' in split {split} (also in {seen[k]})")
            else:
                seen[k] = label
        _sidecar_warnings(spath.parent, res, rep.warnings)
    return keys_of


def _keys_in_two_splits(keys_of: dict, problems: list[str]) -> None:
    splits = sorted(keys_of)
    for i, a in enumerate(splits):
        for b in splits[i + 1:]:
            both = sorted(set(keys_of[a]) & set(keys_of[b]))
            if both:
                more = f" and {len(both) - 5} more" if len(both) > 5 else ""
                problems.append(f"keys in both splits {a} and {b}: {', '.join(repr(k) for k in both[:5])}{more}")


def _folder_warnings(folder: Path, rep: VerifyReport) -> None:
    """A held lock, leftover temporary files, split statistics that disagree with the index."""
    from augment.io.lock import LOCK_NAME, read_lock

    warnings = rep.warnings
    if (folder / LOCK_NAME).exists():
        holder = read_lock(folder)
        who = f"pid {holder.get('pid')} on host {holder.get('host')}, {holder.get('purpose')!r}" if holder else "unreadable lock"
        warnings.append(f"{LOCK_NAME}: the folder is locked ({who}); a build may be writing it right now")
    for tmp in sorted(folder.glob(".*.tmp")):
        warnings.append(f"{tmp.name}: leftover temporary file of an interrupted write (safe to delete)")
    for split, counts in rep.per_split.items():
        stats, st = _json_object(split_stats_path(folder, split), folder / f"{split}-stats.json", warnings,
                                 "unreadable")  # (older folders: the second name)
        if st is not None:
            for k, have in (("shards", counts["shards"]), ("samples", counts["indexed_samples"])):
                if k in st and st[k] != have:
                    warnings.append(f"{stats.name}: {k} {st[k]!r} but the index has {have}")


def format_report(report: VerifyReport, max_lines: int = 200) -> str:
    """Human-readable summary: one line per split, then the problems and warnings."""
    lines = []
    status = "OK" if report.ok else f"FAILED ({len(report.problems)} problem{'s' * (len(report.problems) != 1)})"
    what = "structure, samples and decoded audio" if report.decoded else "structure and samples (audio not decoded)"
    lines.append(f"{report.directory}: {status}: {report.shards} shards, {report.samples} samples; checked {what}")
    for split, c in sorted(report.per_split.items()):
        lines.append(f"  {split}: {c['shards']} shards, {c['samples']} samples (index: {c['indexed_samples']})")
    for title, items in (("problems", report.problems), ("warnings", report.warnings)):
        if not items:
            continue
        lines.append(f"{title}:")
        lines.extend(f"  {p}" for p in items[:max_lines])
        if len(items) > max_lines:
            lines.append(f"  ... and {len(items) - max_lines} more")
    return "\n".join(lines)
