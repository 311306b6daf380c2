"""Checks of one shard (tar): structure and truncation, members and fields per sample, the
sample JSON, and with ``decode`` the audio (:func:`check_shard`); the set-level checks against
the index are in :mod:`augment.io.shards.verify`."""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import tarfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from augment.constants import AUDIO_FIELDS
from augment.io.shards.write import AUDIO_FORMATS, sanitize_key

_BLOCK = 512

_EXTS = tuple(sorted(set(AUDIO_FORMATS.values())))  # ("flac", "npy")

_CHUNK = 1 << 20

@dataclass
class ShardCheck:
    """Result of :func:`check_shard` for one shard file."""

    name: str
    size: int = 0
    md5: str | None = None
    samples: int = 0  # samples (member groups) found
    keys: list[str] = field(default_factory=list)  # distinct keys in order of appearance
    problems: list[str] = field(default_factory=list)

# ----------------------------------------------------------------------------------------------
# One shard
# ----------------------------------------------------------------------------------------------


def _split_name(member_name: str) -> tuple[str | None, str | None]:
    """``(key, field)`` as webdataset splits a member name; ``(None, None)`` without a dot."""
    head, sep, base = member_name.rpartition("/")
    if "." not in base:
        return None, None
    stem, ext = base.split(".", 1)
    if not stem:
        return None, None
    return head + sep + stem, ext

def _file_md5(path: Path) -> str:
    h = hashlib.md5(usedforsecurity=False)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(_CHUNK), b""):
            h.update(block)
    return h.hexdigest()

def _after(last: tarfile.TarInfo | None) -> str:
    return f"after member '{last.name}'" if last is not None else "before the first member"

def _check_trailer(fh, offset: int, filesize: int, last, name: str, problems: list[str]) -> None:
    """The bytes after the last member must be >= 2 zero blocks (plus zero padding)."""
    rest = filesize - offset
    if rest <= 0:
        problems.append(
            f"{name}: truncated: tar ends at a member boundary {_after(last)} (offset {offset}); "
            "the end-of-archive marker is missing"
        )
        return
    fh.seek(offset)
    head = fh.read(2 * _BLOCK)
    first = head[:_BLOCK]
    if any(first):
        if len(first) < _BLOCK:
            problems.append(
                f"{name}: truncated: tar ends inside a member header {_after(last)} "
                f"(read {len(first)} of {_BLOCK} header bytes at offset {offset})"
            )
        else:
            try:
                tarfile.TarInfo.frombuf(first, tarfile.ENCODING, "surrogateescape")
                why = "header not readable"
            except tarfile.HeaderError as e:
                why = str(e) or type(e).__name__
            problems.append(
                f"{name}: corrupt tar header at offset {offset} {_after(last)} ({why}); tar readers stop "
                f"there and silently drop the remaining {rest} bytes"
            )
        return
    if len(head) < 2 * _BLOCK:
        if any(head):
            problems.append(f"{name}: unexpected data after a zero block at offset {offset + _BLOCK}")
        else:
            problems.append(
                f"{name}: truncated: incomplete end-of-archive marker {_after(last)} "
                f"({len(head)} of {2 * _BLOCK} bytes at offset {offset})"
            )
        return
    if any(head[_BLOCK:]):
        problems.append(
            f"{name}: unexpected data after a zero block at offset {offset + _BLOCK} (tar readers stop at the "
            "zero block and drop what follows)"
        )
        return
    pos = offset + len(head)
    while True:
        block = fh.read(_CHUNK)
        if not block:
            return
        rest_of_block = block.lstrip(b"\x00")
        if rest_of_block:
            nz = len(block) - len(rest_of_block)
            problems.append(f"{name}: unexpected data after the end-of-archive marker at offset {pos + nz}")
            return
        pos += len(block)

def _parse_json(data: bytes, name: str, key: str, problems: list[str]) -> dict | None:
    try:
        meta = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as e:
        problems.append(f"{name}: sample '{key}': json is not UTF-8 ({e})")
        return None
    except ValueError as e:
        problems.append(f"{name}: sample '{key}': json does not parse ({e})")
        return None
    if not isinstance(meta, dict):
        problems.append(f"{name}: sample '{key}': json is a {type(meta).__name__}, expected an object")
        return None
    return meta

def _decode_field(data: bytes, ext: str) -> tuple[np.ndarray, int | None, str | None]:
    """``(signal, fs or None, subtype or None)``; raises on undecodable data."""
    if ext == "npy":
        x = np.load(io.BytesIO(data), allow_pickle=False)
        return x, None, None
    import soundfile as sf

    with sf.SoundFile(io.BytesIO(data)) as f:
        x = f.read(dtype="float64", always_2d=True)
        fs, subtype = int(f.samplerate), f.subtype
    if x.shape[1] == 1:
        x = x[:, 0]
    return x, fs, subtype

def _check_audio(name: str, key: str, fields: dict[str, bytes | None], ext: str, meta: dict | None,
                 problems: list[str]) -> None:
    lengths: dict[str, int] = {}
    want_fs = meta.get("sampling_rate") if meta else None
    fmt = meta.get("audio_format") if meta else None
    for audio in AUDIO_FIELDS:
        fname = f"{audio}.{ext}"
        data = fields.get(fname)
        if data is None:
            continue
        where = f"{name}: sample '{key}': {fname}"
        try:
            x, fs, subtype = _decode_field(data, ext)
        except Exception as e:  # soundfile / numpy raise many types on garbage
            problems.append(f"{where}: cannot decode ({type(e).__name__}: {e})")
            continue
        if x.ndim != 1:
            problems.append(f"{where}: shape {x.shape}, expected mono (num_samples,)")
            continue
        if not np.issubdtype(x.dtype, np.floating):
            problems.append(f"{where}: dtype {x.dtype}, expected floating point")
            continue
        if x.size == 0:
            problems.append(f"{where}: no audio samples")
        bad = int(x.size - np.count_nonzero(np.isfinite(x)))
        if bad:
            problems.append(f"{where}: {bad} non-finite values (NaN/inf)")
        if fs is not None and isinstance(want_fs, int) and fs != want_fs:
            problems.append(f"{where}: sampling rate {fs} Hz, json says {want_fs} Hz")
        if subtype is not None and fmt == "flac24":
            bits = meta.get("audio_bits") if meta else None  # [shards] flac16_fields: some fields 16-bit
            want = f"PCM_{bits.get(audio, 24)}" if isinstance(bits, dict) else "PCM_24"
            if subtype != want:
                said = f"audio_bits says {bits.get(audio, 24)}" if isinstance(bits, dict) else "audio_format flac24"
                problems.append(f"{where}: FLAC subtype {subtype}, expected {want} ({said})")
        lengths[fname] = int(x.shape[0])
    if len(set(lengths.values())) > 1:
        detail = ", ".join(f"{k}={v}" for k, v in lengths.items())
        problems.append(f"{name}: sample '{key}': audio fields differ in length ({detail})")
    seg = meta.get("segment") if meta else None
    seg_len = seg.get("length") if isinstance(seg, dict) else None
    if isinstance(seg_len, int) and not isinstance(seg_len, bool) and lengths:
        off = {k: v for k, v in lengths.items() if v != seg_len}
        if off:
            detail = ", ".join(f"{k}={v}" for k, v in off.items())
            problems.append(f"{name}: sample '{key}': json segment length {seg_len} but {detail}")

def _stored_fields(meta: dict | None, name: str, key: str, problems: list[str]) -> tuple[str, ...]:
    """The audio fields a sample must have: its json's ``audio_fields`` ([shards] fields), or all
    six (shards written before the setting, or a json without the list)."""
    declared = meta.get("audio_fields") if meta else None
    if declared is None:
        return AUDIO_FIELDS
    if (not isinstance(declared, list) or not all(isinstance(f, str) for f in declared)
            or len(set(declared)) != len(declared) or not set(declared) <= set(AUDIO_FIELDS)
            or not {"outer", "inear"} <= set(declared)):
        problems.append(f"{name}: sample '{key}': json audio_fields {declared!r} is not a list of distinct "
                        f"names from {', '.join(AUDIO_FIELDS)} with outer and inear")
        return AUDIO_FIELDS
    return tuple(f for f in AUDIO_FIELDS if f in declared)

def _check_sample(name: str, key: str, fields: dict[str, bytes | None], split: str | None, decode: bool,
                  problems: list[str]) -> tuple[str, ...]:
    """Fields, json and (decode) audio of one grouped sample; returns the audio fields it stores."""
    meta = None
    if fields.get("json") is not None:
        meta = _parse_json(fields["json"], name, key, problems)
    by_ext = {e: [f for f in fields if f.endswith("." + e) and f.split(".", 1)[0] in AUDIO_FIELDS] for e in _EXTS}
    fmt = meta.get("audio_format") if meta else None
    if isinstance(fmt, str) and fmt in AUDIO_FORMATS:
        ext = AUDIO_FORMATS[fmt]
    else:
        if meta is not None and fmt is not None:
            problems.append(f"{name}: sample '{key}': json audio_format {fmt!r} is not one of {list(AUDIO_FORMATS)}")
        ext = max(_EXTS, key=lambda e: (len(by_ext[e]), e == AUDIO_FORMATS["flac24"]))
    present = [e for e in _EXTS if by_ext[e]]
    if len(present) > 1:
        problems.append(f"{name}: sample '{key}': mixes audio formats ({', '.join('.' + e for e in present)})")
    elif present and present[0] != ext:
        problems.append(f"{name}: sample '{key}': json says audio_format {fmt!r} but the audio fields are .{present[0]}")
    stored = _stored_fields(meta, name, key, problems)
    required = [f"{a}.{ext}" for a in stored] + ["json"]
    missing = [f for f in required if f not in fields]
    if missing:
        problems.append(f"{name}: sample '{key}' lacks {', '.join(missing)}")
    other_format = {f for e in present if e != ext for f in by_ext[e]}  # reported as mixed above
    extra = sorted(set(fields) - set(required) - other_format)
    if extra:
        problems.append(f"{name}: sample '{key}' has unexpected field(s) {', '.join(extra)}")
    if meta is not None:
        if "key" in meta and meta["key"] != key:
            problems.append(f"{name}: sample '{key}': json key is {meta['key']!r}")
        if split is not None and "split" in meta and meta["split"] != split:
            problems.append(f"{name}: sample '{key}': json split is {meta['split']!r} but the shard is in split {split!r}")
    if decode:
        _check_audio(name, key, fields, ext, meta, problems)
    return stored

def check_shard(path: str | os.PathLike, decode: bool = False, split: str | None = None,
                name: str | None = None) -> ShardCheck:
    """Check one shard file (structure, samples; audio with ``decode``); never raises.

    ``split`` enables the json ``split`` check; ``name`` is how problems name the file
    (default: the file name).
    """
    path = Path(path)
    res = ShardCheck(name or path.name)
    try:
        _check_shard(path, decode, split, res)
    except Exception as e:  # last resort: a verifier must report, not crash
        res.problems.append(f"{res.name}: unexpected error while checking ({type(e).__name__}: {e})")
    return res

def _check_shard(path: Path, decode: bool, split: str | None, res: ShardCheck) -> None:
    name, problems = res.name, res.problems
    try:
        res.size = path.stat().st_size
        res.md5 = _file_md5(path)
    except OSError as e:
        problems.append(f"{name}: cannot read ({e.strerror or e})")
        return
    filesize = res.size
    if filesize == 0:
        problems.append(f"{name}: empty file")
        return
    if filesize % _BLOCK:
        problems.append(f"{name}: size {filesize} is not a whole number of {_BLOCK}-byte tar blocks")

    seen: set[str] = set()
    group: dict[str, Any] = {"key": None, "fields": {}}

    def finish() -> None:
        key = group["key"]
        if key is None:
            return
        res.samples += 1
        stored = _check_sample(name, key, group["fields"], split, decode, problems)
        if group.setdefault("stored", stored) != stored:
            problems.append(f"{name}: sample '{key}' stores audio fields {', '.join(stored)} but the shard's "
                            f"first sample {', '.join(group['stored'])}")
        group["key"], group["fields"] = None, {}

    with open(path, "rb") as fh:
        try:
            tf = tarfile.open(fileobj=fh, mode="r:")
        except (tarfile.TarError, EOFError, OSError, ValueError, UnicodeError) as e:
            if filesize < _BLOCK:
                problems.append(f"{name}: truncated: tar ends inside the first header (read {filesize} of {_BLOCK} bytes)")
            else:
                problems.append(f"{name}: not a readable tar archive ({type(e).__name__}: {e})")
            return
        last: tarfile.TarInfo | None = None
        clean_end = False
        try:
            while True:
                m = tf.next()
                if m is None:
                    clean_end = True
                    break
                tf.members = []  # keep memory flat on big shards
                end = m.offset_data + m.size
                if end > filesize:
                    got = max(0, filesize - m.offset_data)
                    problems.append(
                        f"{name}: truncated: tar ends inside member '{m.name}' (read {got} of {m.size} bytes)"
                    )
                    break
                if m.offset_data + _BLOCK * math.ceil(m.size / _BLOCK) > filesize:
                    problems.append(f"{name}: truncated: tar ends in the padding of member '{m.name}'")
                    break
                last = m
                if not m.isreg():
                    problems.append(f"{name}: member '{m.name}' is not a regular file (webdataset skips it)")
                    continue
                key, fld = _split_name(m.name)
                if key is None:
                    problems.append(f"{name}: member '{m.name}' has no '<key>.<field>' name (webdataset skips it)")
                    continue
                if key != group["key"]:
                    finish()
                    if key in seen:
                        problems.append(
                            f"{name}: key '{key}' occurs again at member '{m.name}' after other samples "
                            "(its members are not consecutive; webdataset yields it as two samples)"
                        )
                    else:
                        seen.add(key)
                        res.keys.append(key)
                        if sanitize_key(key) != key:
                            problems.append(f"{name}: key '{key}' is not a sanitized key ([A-Za-z0-9_-], <= 64 chars)")
                    group["key"] = key
                if fld in group["fields"]:
                    problems.append(f"{name}: sample '{key}': member '{m.name}' occurs twice")
                    continue
                want = decode or fld == "json"
                data = None
                if want:
                    f = tf.extractfile(m)
                    data = f.read() if f is not None else b""
                group["fields"][fld] = data
        except (tarfile.TarError, EOFError, OSError, ValueError, UnicodeError) as e:
            problems.append(f"{name}: corrupt tar {_after(last)} ({type(e).__name__}: {e})")
        if clean_end:
            _check_trailer(fh, tf.offset, filesize, last, name, problems)
        finish()  # the last (maybe partial) sample, after the structural finding
