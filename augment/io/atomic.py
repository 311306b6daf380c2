"""Atomic file writes: a temporary file in the same folder, flushed, fsynced, renamed."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from augment.errors import output_error

PathLike = str | os.PathLike


@contextmanager
def atomic_open(path: PathLike, mode: str = "wb", file_mode: int = 0o644) -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path``; on clean exit flush, fsync and ``os.replace`` it.

    The temporary name is ``.<name>.<random>.tmp`` in the same folder (never matches ``*.tar`` or
    ``*.jsonl``). On an exception the temporary file is removed and ``path`` is left untouched.
    ``file_mode`` sets the permissions of the final file (mkstemp would leave 0600).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, file_mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(path.parent)


@contextmanager
def atomic_path(path: PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary path next to ``path`` for writers that open files by name (HDF5, Lhotse);
    on clean exit the file is fsynced and ``os.replace``'d onto ``path``, on an exception removed.

    The temporary name is ``.<name>.<random><suffix>`` (``suffix`` keeps an extension a writer
    looks at, e.g. ``.jsonl.gz``). The same guarantees as :func:`atomic_open`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(path.parent)


def _fsync_dir(folder: Path) -> None:
    """Persist a rename (best effort; not all platforms allow fsync on a directory)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_json_atomic(path: Path, data) -> None:
    """Write JSON atomically (sorted keys, UTF-8); a failing write is an ``OutputError``."""
    try:
        with atomic_open(path, "w") as fh:
            json.dump(data, fh, sort_keys=True, ensure_ascii=False)
    except OSError as e:
        raise output_error(e, path) from None
