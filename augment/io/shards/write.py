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
``clean_inear``, ``noise_outer``, ``noise_inear`` with extension ``.flac`` (24-bit PCM FLAC, mono;
16-bit for the fields of ``[shards] flac16_fields``, listed in the json's ``audio_bits``) or
``.npy`` (float32, mono), all six or the subset of ``[shards] fields`` (``outer`` and ``inear``
always), named in the json's ``audio_fields``; metadata is ``json`` (UTF-8, sorted keys).

Reproducibility: members get ``mtime=0``, ``uid=gid=0``, ``uname=gname="ovaug"``, mode 0444, so the
same samples in the same order give byte-identical shards (same md5). The tar is written by
:class:`augment.io.tar_writer.TarStream` (the bytes ``webdataset.TarWriter`` writes with these settings,
without importing webdataset and with it torch: webdataset is only the reading side). Atomicity: each
shard is written to ``.<name>.<random>.tmp`` in the target folder (:class:`augment.io.atomic.AtomicFile`),
flushed, fsynced and ``os.replace``'d; a partial ``.tar`` never appears under its final name. Keys are
sanitized with :func:`sanitize_key`.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Union

import numpy as np
import soundfile as sf

from augment.constants import AUDIO_FIELDS
from augment.io.atomic import AtomicFile
from augment.io.hashing import digest_hex, safe_id
from augment.io.interrupts import sigint_deferred
from augment.io.tar_writer import TarStream

PathLike = Union[str, os.PathLike]

AUDIO_FORMATS: dict[str, str] = {"flac24": "flac", "npy": "npy"}  # fmt -> file extension
MAX_KEY_LENGTH = 64  # characters; keeps "<key>.<field>" within the 100-byte tar name field
TAR_USER = "ovaug"  # uname and gname of every member (uid = gid = 0)
TAR_MODE = 0o444
FLAC_BITS = (16, 24)  # bits per sample a FLAC field can have ([shards] flac16_fields picks 16)
DEFAULT_FLAC_LEVEL = 5  # FLAC compression level (0-8) of libFLAC and libsndfile ([shards] flac_level)
_KEY_OK = re.compile(r"^[A-Za-z0-9_-]+$")
_FIELD_OK = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9_.-]*$")
_INDEX_KIND = "wids-shard-index-v1"


# ----------------------------------------------------------------------------------------------
# Keys and shard planning
# ----------------------------------------------------------------------------------------------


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
    return safe_id(s, digest_hex(s, 4), "_", MAX_KEY_LENGTH)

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

def balanced_shards(keys: Iterable[Any], max_count: int, min_shards: int = 1) -> list[list[Any]]:
    """Cut ``keys`` (in the given order) into ``n = max(ceil(N / max_count), min(min_shards, N))``
    consecutive groups whose sizes differ by at most one (the first ``N mod n`` one larger), so no
    group exceeds ``max_count``, a set has at least ``min_shards`` shards where it has that many
    samples, and the loader's workers get equal shares. Duplicate keys are an error.

    >>> [len(g) for g in balanced_shards(range(10), 4)], [len(g) for g in balanced_shards(range(10), 500, 8)]
    ([4, 3, 3], [2, 2, 1, 1, 1, 1, 1, 1])
    """
    if max_count < 1 or min_shards < 1:
        raise ValueError(f"max_count and min_shards must be >= 1, got {max_count}, {min_shards}")
    keys = [k for g in plan_shards(keys, max_count) for k in g]  # the duplicate check
    n_keys = len(keys)
    if not n_keys:
        return []
    n = max(-(-n_keys // max_count), min(min_shards, n_keys))
    base, extra = divmod(n_keys, n)
    out, start = [], 0
    for i in range(n):
        size = base + (1 if i < extra else 0)
        out.append(keys[start:start + size])
        start += size
    return out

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

def _mono(x: Any) -> tuple[np.ndarray, float]:
    """``(x as a mono array, its peak |x|)``; the peak's two passes (max, min) double as the
    finiteness check (a NaN or inf anywhere makes max or min non-finite)."""
    x = np.asarray(x)
    if x.ndim == 2 and x.shape[1] == 1:
        x = x[:, 0]
    if x.ndim != 1:
        raise ValueError(f"expected a mono signal of shape (num_samples,), got shape {x.shape}")
    if not np.issubdtype(x.dtype, np.floating):
        raise TypeError(f"expected a floating-point signal, got dtype {x.dtype}")
    if not x.size:
        return x, 0.0
    hi, lo = float(x.max()), float(x.min())
    if not (np.isfinite(hi) and np.isfinite(lo)):
        raise ValueError("signal contains NaN or inf")
    return x, max(hi, -lo)

def encode_audio(x: np.ndarray, fs: int, fmt: str = "flac24", clip: bool = False, *, bits: int = 24,
                 flac_level: int = DEFAULT_FLAC_LEVEL) -> bytes:
    """Encode a mono float signal ``x`` (shape ``(num_samples,)``, full scale 1.0) at ``fs`` Hz.

    ``"flac24"``: PCM FLAC of ``bits`` = 24 (default) or 16 bits per sample (``[shards]
    flac16_fields``). Samples are quantized as ``q = round(x * 2**(bits - 1))`` in
    ``[-2**(bits - 1), 2**(bits - 1) - 1]``, so ``soundfile.read`` returns exactly
    ``q / 2**(bits - 1)`` (error <= 2**-bits of full scale: 2**-24 at 24 bits, 2**-16 at 16).
    ``flac_level``: FLAC compression level 0-8 (``[shards] flac_level``; 5 = libFLAC's and
    libsndfile's default, whose bytes are those of every shard before the key existed); it changes
    the size and the encoding time, never the decoded values. A peak above 1.0 raises ValueError
    unless ``clip=True`` (use ``"npy"`` for unbounded signals, e.g. normalized ones). ``"npy"``:
    ``np.save`` of ``x.astype(float32)`` (``fs`` is not stored; keep it in the sample's json; ``bits``
    and ``flac_level`` do not apply). All encodings are deterministic.
    """
    x, peak = _mono(x)
    if fmt == "npy":
        buf = io.BytesIO()
        np.save(buf, np.ascontiguousarray(x, dtype=np.float32), allow_pickle=False)
        return buf.getvalue()
    _ext(fmt)
    if bits not in FLAC_BITS:
        raise ValueError(f"bits must be one of {FLAC_BITS} for FLAC, got {bits!r}")
    if not (isinstance(flac_level, (int, np.integer)) and 0 <= int(flac_level) <= 8):
        raise ValueError(f"flac_level must be an integer in 0..8, got {flac_level!r}")
    if not (isinstance(fs, (int, np.integer)) and 0 < int(fs) <= 655350):
        raise ValueError(f"fs must be an integer in 1..655350 Hz for FLAC, got {fs!r}")
    if peak > 1.0 and not clip:
        raise ValueError(f"peak {peak:.4g} exceeds full scale 1.0 for {bits}-bit FLAC (pass clip=True or use fmt='npy')")
    full = float(2 ** (bits - 1))
    # q = clip(round(x * 2**(bits-1)), -2**(bits-1), 2**(bits-1) - 1), in place on one temporary; the
    # clip can only change something when |x| * 2**(bits-1) may round beyond 2**(bits-1) - 1.
    y = np.multiply(x, full, dtype=np.float64)
    np.rint(y, out=y)  # what np.round(., 0) does: round half to even
    if peak * full > full - 1.5:
        np.clip(y, -full, full - 1, out=y)
    if bits == 24:
        q = y.astype(np.int32)
        q <<= 8  # int32 input with the 24 bits in the high bytes: libsndfile stores them exactly.
        subtype = "PCM_24"
    else:
        q = y.astype(np.int16)
        subtype = "PCM_16"
    buf = io.BytesIO()
    level = None if int(flac_level) == DEFAULT_FLAC_LEVEL else int(flac_level) / 8.0  # libsndfile: 0..1 -> 0..8
    with sigint_deferred():  # soundfile's in-memory I/O calls back into Python (augment.io.interrupts)
        sf.write(buf, q, int(fs), format="FLAC", subtype=subtype, compression_level=level)
    return buf.getvalue()

def decode_audio(data: bytes, fmt: str = "flac24") -> tuple[np.ndarray, int | None]:
    """Inverse of :func:`encode_audio`: ``(x float, fs Hz)``; ``fs`` is None for ``"npy"``."""
    if fmt == "npy":
        return np.load(io.BytesIO(data), allow_pickle=False), None
    _ext(fmt)
    with sigint_deferred():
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
    *,
    bits: Mapping[str, int] | None = None,
    flac_level: int = DEFAULT_FLAC_LEVEL,
) -> dict[str, Any]:
    """Sample dict for :func:`write_shard`: ``{"__key__", "<name>.flac"|"<name>.npy" ..., "json"}``.

    ``audio`` maps names from :data:`AUDIO_FIELDS` to mono float signals at ``fs`` Hz (all six or
    a subset, ``[shards] fields``); ``meta`` goes into the ``json`` field (``fs``, the format and
    the stored audio fields are added as ``sampling_rate`` / ``audio_format`` / ``audio_fields``,
    the latter in the order of :data:`AUDIO_FIELDS`, unless present). The key is sanitized.
    ``bits`` (FLAC only): bits per sample of some fields (16 or 24; the others 24, ``[shards]
    flac16_fields``); when a field has other than 24 the json gets ``audio_bits``, every stored
    field's bits. ``flac_level``: :func:`encode_audio`.
    """
    sample: dict[str, Any] = {"__key__": sanitize_key(key)}
    bits = dict(bits or {})
    if fmt == "npy" and bits:
        raise ValueError("bits per sample apply to FLAC fields only, not to fmt='npy'")
    for name, x in audio.items():
        sample[audio_field(name, fmt)] = encode_audio(x, fs, fmt, clip=clip, bits=bits.get(name, 24),
                                                      flac_level=flac_level)
    info = sample_json(meta, fs, fmt, audio)
    if any(b != 24 for n, b in bits.items() if n in audio):
        info.setdefault("audio_bits", {f: int(bits.get(f, 24)) for f in info["audio_fields"]})
    sample["json"] = encode_json(info)
    return sample


def sample_json(meta: Mapping[str, Any] | None, fs: int, fmt: str, audio_names) -> dict[str, Any]:
    """The ``json`` a sample stores: ``meta`` with ``sampling_rate``, ``audio_format`` and
    ``audio_fields`` (in the order of :data:`AUDIO_FIELDS`) added unless present."""
    info = dict(meta or {})
    info.setdefault("sampling_rate", int(fs))
    info.setdefault("audio_format", fmt)
    info.setdefault("audio_fields", [f for f in AUDIO_FIELDS if f in audio_names])
    return info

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


# ----------------------------------------------------------------------------------------------
# Writing one shard
# ----------------------------------------------------------------------------------------------


class _HashingWriter:
    """Write-through file wrapper that keeps the md5 and byte count of everything written."""

    def __init__(self, raw: Any):
        self.raw = raw
        self.md5 = hashlib.md5(usedforsecurity=False)
        self.nbytes = 0

    def write(self, data: bytes) -> int:
        self.md5.update(data)
        self.nbytes += len(data)
        return self.raw.write(data)


class _ShardFile:
    """One shard being written to a temporary file (:class:`~augment.io.atomic.AtomicFile`);
    :meth:`commit` publishes it atomically."""

    def __init__(self, path: PathLike):
        self.path = Path(path)
        self.file = AtomicFile(self.path)
        self.sink = _HashingWriter(self.file.file)
        # fields are encoded already; mtime=0 and fixed owner/mode make the bytes depend on the
        # samples only (the bytes of webdataset.TarWriter with these settings: io/tar_writer.py)
        self.tar = TarStream(self.sink, user=TAR_USER, group=TAR_USER, mode=TAR_MODE, mtime=0)
        self.keys: set[str] = set()
        self.nsamples = 0

    def write_encoded(self, encoded: dict[str, Any]) -> None:
        key = encoded["__key__"]
        if key in self.keys:
            raise ValueError(f"{self.path}: duplicate sample key {key!r} (after sanitize_key)")
        self.keys.add(key)
        self.tar.write_sample(encoded)
        self.nsamples += 1

    def commit(self) -> dict[str, Any]:
        """Close the tar, fsync, rename into place; returns ``{url, nsamples, md5, nbytes}``."""
        self.tar.close()
        self.file.commit()
        return {
            "url": self.path.name,
            "nsamples": self.nsamples,
            "md5": self.sink.md5.hexdigest(),
            "nbytes": self.sink.nbytes,
        }

    def abort(self) -> None:
        """Drop the temporary file; the final name is never touched."""
        self.file.abort()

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

