"""Stable hashes and seeds: blake2b of content, never ``hash()``; one generator per (seed, id)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
from pathlib import Path

import numpy as np


PathLike = str | os.PathLike


def digest_hex(data: bytes | str, digest_size: int = 8) -> str:
    """blake2b of ``data`` (UTF-8 for a string), hex: the one hash primitive of the package.

    >>> digest_hex("t01", 4)
    '01fddd87'
    """
    return hashlib.blake2b(data.encode("utf-8") if isinstance(data, str) else data,
                           digest_size=digest_size).hexdigest()


def file_digest(path: PathLike, chunk_size: int = 1 << 20) -> str:
    """blake2b (64-byte digest, as ``b2sum``) of a file's bytes, hex; streamed in ``chunk_size`` blocks."""
    h = hashlib.blake2b()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk_size), b""):
            h.update(block)
    return h.hexdigest()


def unit_hash(text: str) -> float:
    """Stable map of a string to [0, 1): first 8 bytes of blake2b(text) / 2**64."""
    return int(digest_hex(text, 8), 16) / 2.0**64


def safe_id(s: str, tag: str, sep: str = "_", max_length: int | None = None) -> str:
    """``s`` with every character outside ``[A-Za-z0-9_-]`` replaced by ``_``; when anything was
    replaced (or ``s`` is longer than ``max_length``), cut to fit and ``sep + tag`` appended, so
    ids that differ only in replaced characters stay distinct (``tag``: a hash of the original).
    The one id sanitizer: work-folder file names (:func:`augment.io.workdir.safe_name`) and
    shard sample keys (:func:`augment.io.shards.write.sanitize_key`).

    >>> safe_id("t01_u00", "x"), safe_id("a.b", "1234")
    ('t01_u00', 'a_b_1234')
    """
    cleaned = re.sub(r"[^A-Za-z0-9_-]", "_", s)
    if cleaned == s and (max_length is None or len(s) <= max_length):
        return s
    suffix = sep + tag
    return (cleaned if max_length is None else cleaned[: max_length - len(suffix)]) + suffix


def file_fingerprint(path: str | os.PathLike, base: str | os.PathLike | None = None) -> str:
    """Cheap identity of a file: its path, size and modification time (ns).

    The path is the resolved absolute one, or with ``base`` (a folder that moves with the file:
    the work folder that records the fingerprint) the resolved path relative to the resolved
    ``base``, so that moving or copying a whole project (``cp -a``, ``shutil.copytree``: sizes and
    mtimes kept) keeps every fingerprint. Stamps written before ``base`` existed hold the absolute
    form; the stages that read them accept both."""
    p = Path(path)
    st = p.stat()
    where = p.resolve()
    if base is not None:
        where = Path(os.path.relpath(where, Path(base).resolve())).as_posix()
    return f"{where}:{st.st_size}:{st.st_mtime_ns}"

def stable_hash(*parts: object, digest_size: int = 8) -> str:
    """blake2b over the JSON of ``parts`` (hex); stable across processes and runs."""
    return digest_hex(json.dumps(parts, sort_keys=True, default=_plain, separators=(",", ":")), digest_size)


def _plain(obj: object) -> str:
    """``str`` of a path or the like; a dataclass (a configuration section) must be passed as a
    dict, since its ``str`` would silently make the hash depend on its repr."""
    if dataclasses.is_dataclass(obj):
        raise TypeError(f"stable_hash: pass {type(obj).__name__} as a dict (vars() or asdict())")
    return str(obj)

def stable_seed(*parts: object) -> int:
    """A 64-bit integer seed from ``parts`` (never Python's salted ``hash()``)."""
    return int(stable_hash(*parts), 16)

def rng_for(seed: int, key: str) -> np.random.Generator:
    """The generator of one work item: ``SeedSequence([seed, blake2b(key)])``."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), stable_seed(key)]))
