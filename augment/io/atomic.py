"""Atomic file writes: a temporary file in the same folder, flushed, fsynced, renamed.

:class:`AtomicFile` is the one primitive (the shard writer uses it directly, to keep a file open
across calls); :func:`atomic_open` is the context-manager form for everything else.
"""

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

__all__ = ["AtomicFile", "atomic_open", "atomic_path", "fsync_dir", "write_json_atomic"]


class AtomicFile:
    """``path`` written under a temporary name ``.<name>.<random>.tmp`` in the same folder.

    ``file`` is the open temporary file. :meth:`commit` flushes, fsyncs and closes it, sets
    ``file_mode`` (mkstemp would leave 0600), ``os.replace``'s it onto ``path`` and fsyncs the
    folder; :meth:`abort` closes and removes it, leaving ``path`` untouched. The temporary name
    never matches ``*.tar`` or ``*.jsonl``.
    """

    def __init__(self, path: PathLike, mode: str = "wb", file_mode: int = 0o644):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.file_mode = file_mode
        fd, self.tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".tmp")
        try:
            self.file: IO[Any] = os.fdopen(fd, mode)
        except BaseException:
            os.close(fd)
            os.unlink(self.tmp)
            raise
        self.done = False

    def commit(self) -> Path:
        """Publish the file under ``path`` (durably); returns ``path``."""
        if self.done:
            raise ValueError(f"{self.path}: already committed or aborted")
        try:
            self.file.flush()
            os.fsync(self.file.fileno())
            self.file.close()
            os.chmod(self.tmp, self.file_mode)
            os.replace(self.tmp, self.path)
        except BaseException:
            self.abort()
            raise
        self.done = True
        fsync_dir(self.path.parent)
        return self.path

    def abort(self) -> None:
        """Drop the temporary file (idempotent)."""
        self.done = True
        try:
            self.file.close()
        finally:
            try:
                os.unlink(self.tmp)
            except FileNotFoundError:
                pass


@contextmanager
def atomic_open(path: PathLike, mode: str = "wb", file_mode: int = 0o644) -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path``; on clean exit flush, fsync and ``os.replace`` it
    (:class:`AtomicFile`). On an exception the temporary file is removed and ``path`` is left
    untouched. ``file_mode`` sets the permissions of the final file."""
    f = AtomicFile(path, mode, file_mode)
    try:
        yield f.file
    except BaseException:
        f.abort()
        raise
    f.commit()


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
    fsync_dir(path.parent)


def fsync_dir(folder: PathLike) -> None:
    """Persist a rename in ``folder`` (best effort; not all platforms allow fsync on a directory)."""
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


def write_bytes_if_changed(path: PathLike, data: bytes) -> bool:
    """Write ``data`` to ``path`` atomically unless it holds exactly these bytes already (a rerun
    with nothing to do rewrites nothing, not even an mtime); returns whether it wrote. A failing
    write is an ``OutputError``."""
    path = Path(path)
    try:
        if path.stat().st_size == len(data) and path.read_bytes() == data:
            return False
    except OSError:
        pass
    try:
        with atomic_open(path, "wb") as f:
            f.write(data)
    except OSError as e:
        raise output_error(e, path) from None
    return True
