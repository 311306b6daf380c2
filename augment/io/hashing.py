"""Stable hashes and seeds: blake2b of content, never ``hash()``; one generator per (seed, id)."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np


def file_fingerprint(path: str | os.PathLike) -> str:
    """Cheap identity of a file: resolved path, size and modification time (ns)."""
    p = Path(path)
    st = p.stat()
    return f"{p.resolve()}:{st.st_size}:{st.st_mtime_ns}"

def stable_hash(*parts: object, digest_size: int = 8) -> str:
    """blake2b over the JSON of ``parts`` (hex); stable across processes and runs."""
    blob = json.dumps(parts, sort_keys=True, default=str, separators=(",", ":")).encode()
    return hashlib.blake2b(blob, digest_size=digest_size).hexdigest()

def stable_seed(*parts: object) -> int:
    """A 64-bit integer seed from ``parts`` (never Python's salted ``hash()``)."""
    return int(stable_hash(*parts), 16)

def rng_for(seed: int, key: str) -> np.random.Generator:
    """The generator of one work item: ``SeedSequence([seed, blake2b(key)])``."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), stable_seed(key)]))
