"""Shared machinery of the batch stages: audio I/O with clear errors, atomic writes,
input fingerprints, failure handling, and parallel maps with a progress bar.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np
import soundfile as sf

from ..io.atomic import atomic_open

log = logging.getLogger("ovaug")


CLIP_LEVEL = 0.9999  # |x| at or above this counts as a clipped sample (full scale = 1)
CLIP_MAX_FRACTION = 0.001  # more clipped samples than this fraction make an input unusable


class StageError(RuntimeError):
    """A stage cannot go on; the message says which input and why (no traceback for users)."""


class AudioError(ValueError):
    """An audio file that cannot be used; the message names the file and the cause."""


def read_mono(path: str | os.PathLike, expect_fs: int | None = None) -> tuple[np.ndarray, int]:
    """Read a mono audio file as float64 with checks that name the file and the cause.

    Raises:
        AudioError: missing, unreadable or truncated file, more than one channel, empty, NaN/Inf,
            all-zero or clipped audio (> 0.1 % of the samples at full scale), or a sampling rate
            other than ``expect_fs``.
    """
    p = Path(path)
    if not p.is_file():
        raise AudioError(f"{p}: audio file not found")
    try:
        with sf.SoundFile(p) as f:
            declared, fs = f.frames, f.samplerate
            x = f.read(dtype="float64", always_2d=True)
    except Exception as e:  # soundfile raises LibsndfileError / RuntimeError / TypeError
        raise AudioError(f"{p}: unreadable audio ({type(e).__name__}: {e})") from None
    if 0 < declared and len(x) < declared:
        raise AudioError(f"{p}: truncated audio: the header declares {declared} samples, {len(x)} could be read")
    if x.shape[1] != 1:
        raise AudioError(f"{p}: expected mono audio, found {x.shape[1]} channels")
    x = x[:, 0]
    if expect_fs is not None and fs != expect_fs:
        raise AudioError(f"{p}: sampling rate {fs} Hz, expected {expect_fs} Hz")
    if x.size == 0:
        raise AudioError(f"{p}: audio file is empty")
    if not np.all(np.isfinite(x)):
        raise AudioError(f"{p}: audio contains NaN or Inf samples")
    if not np.any(x):
        raise AudioError(f"{p}: audio is all zeros")
    clipped = np.count_nonzero(np.abs(x) >= CLIP_LEVEL)
    if clipped > CLIP_MAX_FRACTION * len(x) and clipped >= 3:
        raise AudioError(
            f"{p}: clipped input: {clipped} samples ({100 * clipped / len(x):.2f} %) at full scale "
            f"(more than {100 * CLIP_MAX_FRACTION:g} % allowed)"
        )
    return x, int(fs)


def write_audio_atomic(path: Path, x: np.ndarray, fs: int, subtype: str = "PCM_24") -> None:
    """Write FLAC/WAV atomically (never a partial file); the format follows the suffix."""
    with atomic_open(path, "wb") as fh:
        sf.write(fh, np.clip(x, -1.0, 1.0), fs, subtype=subtype, format=Path(path).suffix[1:].upper())


def write_json_atomic(path: Path, data) -> None:
    """Write JSON atomically (sorted keys, UTF-8)."""
    with atomic_open(path, "w") as fh:
        json.dump(data, fh, sort_keys=True, ensure_ascii=False)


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


@dataclass
class Failures:
    """Failure policy and log of a stage run.

    Fast fail (the default) stops at the first bad input with its message; fault-tolerant mode
    logs each failure once to ``failures.jsonl`` and goes on while the failure rate stays
    below ``max_rate``.
    """

    stage: str
    log_path: Path | None = None
    fault_tolerant: bool = False
    max_rate: float = 0.05
    items: list[dict] = field(default_factory=list)

    def record(self, item_id: str, path: str, err: Exception) -> None:
        entry = {
            "id": item_id,
            "stage": self.stage,
            "file": str(path),
            "error": type(err).__name__,
            "message": str(err),
        }
        if not self.fault_tolerant:
            raise StageError(f"{self.stage}: {item_id}: {err}") from None
        self.items.append(entry)
        log.info("%s: skipped %s: %s", self.stage, item_id, err)
        if self.log_path is not None and entry not in logged_failures(self.log_path):
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.log_path, "a", encoding="utf-8") as fh:
                fh.write(json.dumps(entry, ensure_ascii=False, sort_keys=True) + "\n")

    def check(self, total: int) -> None:
        if total and len(self.items) / total > self.max_rate:
            raise StageError(
                f"{self.stage}: {len(self.items)} of {total} items failed "
                f"({len(self.items) / total:.1%} > {self.max_rate:.1%}); see {self.log_path}"
            )


def logged_failures(path: Path | None) -> list[dict]:
    """The entries of a ``failures.jsonl`` (each failure is logged once, across reruns too)."""
    if path is None or not Path(path).is_file():
        return []
    out = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out


@dataclass(frozen=True)
class Workers:
    """How a stage runs its jobs: ``n`` joblib workers on the ``loky`` backend (processes on this
    machine), or the ``dask`` backend on the cluster at ``scheduler`` (a Dask scheduler address;
    empty = a local cluster), through joblib's Dask backend (``pip install 'ovaug[dask]'``)."""

    n: int = 1
    backend: str = "loky"
    scheduler: str = ""


def workers_for(cfg: dict) -> Workers:
    p = cfg["pipeline"]
    return Workers(int(p["workers"]), str(p.get("backend", "loky")), str(p.get("scheduler", "")))


def _dask_results(fn: Callable, items: list, w: Workers) -> list:
    try:
        from distributed import Client
    except ImportError:
        raise StageError("the dask backend needs the 'distributed' package: pip install 'ovaug[dask]'") from None
    from joblib import Parallel, delayed, parallel_config

    for name in ("distributed", "tornado", "bokeh"):  # Dask logs every connection at INFO
        logging.getLogger(name).setLevel(logging.WARNING)
    client = Client(w.scheduler) if w.scheduler else Client(processes=False, dashboard_address=None)
    try:
        with parallel_config(backend="dask"):
            return Parallel(n_jobs=-1)(delayed(fn)(i) for i in items)
    finally:
        client.close()


def progress_map(
    fn: Callable, items: list, workers: "int | Workers" = 1, label: str = "", show: bool | None = None
) -> Iterator:
    """``fn(item)`` for every item, in order, with a progress bar on stderr.

    ``workers`` > 1 (or -1) runs the items in joblib's loky processes, a :class:`Workers` with
    ``backend="dask"`` on a Dask cluster; results come in input order, so outputs never depend on
    the number of workers or the backend.
    """
    import click

    w = workers if isinstance(workers, Workers) else Workers(int(workers))
    if show is None:
        show = sys.stderr.isatty()
    if w.backend == "dask" and items:
        results: Iterable = _dask_results(fn, items, w)
    elif w.backend not in ("loky", "dask"):
        raise StageError(f"unknown backend {w.backend!r}: use 'loky' or 'dask'")
    elif w.n == 1 or len(items) <= 1:
        results = map(fn, items)
    else:
        from joblib import Parallel, delayed

        results = Parallel(n_jobs=w.n, return_as="generator")(delayed(fn)(i) for i in items)
    if not show:
        yield from results
        return
    with click.progressbar(results, length=len(items), label=label, file=sys.stderr) as bar:
        yield from bar
