"""One writer per output folder: an exclusive ``flock`` on ``<folder>/.ovaug.lock``.

``with OutputLock(out_dir, "shards build random_phoneme"): ...`` opens the lock file, takes an
exclusive ``fcntl.flock`` on it without blocking, and writes the JSON ``{"pid", "host", "started",
"purpose", "token"}`` into it so that a refused run can name the holder; on exit it removes the
file (while still holding the lock) and closes it. The kernel drops the lock when its process
ends, however it ends (a crash, ``kill -9``), so a lock never outlives its run: there is no
liveness check and no takeover protocol. A file left by a dead run is simply locked again (with a
warning naming the dead pid). Unlinking under the lock is safe: a taker that locked a file that
was unlinked meanwhile sees that the path no longer names its inode and tries again.

A second run on the same folder gets a :class:`LockError` that names the folder, the holder's pid,
host, start time and purpose and says what to do. A file naming another host is refused even when
it is not locked here (``flock`` may not reach across hosts on a network file system), and so is
a non-empty file that is not an ovaug lock; both messages name the file to delete.

Waiting mode: ``OutputLock(folder, purpose, wait_s=600)`` waits (polling every ``poll_s``) while
another run holds the folder instead of refusing at once, and raises a :class:`LockError` that
names the holder and the time waited if it still holds it after ``wait_s`` seconds. Used where the
second run only needs the first one's result (the toy corpus).
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import secrets
import socket
import time
from datetime import datetime
from pathlib import Path

from augment.errors import StageError

__all__ = ["LOCK_NAME", "LockBusyError", "LockError", "OutputLock", "read_lock"]

log = logging.getLogger("ovaug")

LOCK_NAME = ".ovaug.lock"
_READ_WAIT_S = 1.0  # s a refused run waits for the holder to have written its record
_ATTEMPTS = 50


class LockError(StageError):
    """The output folder is locked by another run (or the lock file cannot be used)."""


class LockBusyError(LockError):
    """The folder is held by another run that is (or may be) still active: the case a waiting
    :class:`OutputLock` waits out."""

    def __init__(self, message: str, holder: dict):
        super().__init__(message)
        self.holder = holder


def _hostname() -> str:
    return socket.gethostname()


def _parse(raw: bytes) -> dict | None:
    try:
        info = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return None
    if not isinstance(info, dict):
        return None
    pid = info.get("pid")
    if not isinstance(pid, int) or isinstance(pid, bool) or pid <= 0 or not isinstance(info.get("host"), str):
        return None
    return info


def read_lock(directory: str | os.PathLike) -> dict | None:
    """The parsed record of ``directory``'s lock file (``{pid, host, started, purpose, ...}``),
    None if there is none or it is unreadable."""
    try:
        return _parse((Path(directory) / LOCK_NAME).read_bytes())
    except OSError:
        return None


def _pid_alive(pid: int) -> bool:
    """Whether ``pid`` is a live process on this host (only to word messages: the lock itself
    needs no liveness check)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def _describe(info: dict) -> str:
    purpose = info.get("purpose")
    return (f"pid {info.get('pid')} on host {info.get('host')}, started {info.get('started', '?')}"
            + (f", purpose {purpose!r}" if purpose else ""))


def _read_fd(fd: int) -> bytes:
    os.lseek(fd, 0, os.SEEK_SET)
    chunks = []
    while True:
        b = os.read(fd, 65536)
        if not b:
            return b"".join(chunks)
        chunks.append(b)


class OutputLock:
    """Context manager holding ``<directory>/.ovaug.lock`` (see module docstring).

    Creates ``directory`` if needed. Raises :class:`LockError` on ``__enter__`` / :meth:`acquire` when
    another live run holds the folder; with ``wait_s`` > 0 only once that run still holds it after
    ``wait_s`` seconds (``on_wait(holder_description)`` is called once when the wait begins). Not
    re-entrant: a second lock on the same folder in the same process is refused too.
    """

    def __init__(self, directory: str | os.PathLike, purpose: str, wait_s: float = 0.0,
                 poll_s: float = 0.2, on_wait=None):
        self.directory = Path(directory)
        self.path = self.directory / LOCK_NAME
        self.purpose = str(purpose)
        self.wait_s, self.poll_s, self.on_wait = float(wait_s), float(poll_s), on_wait
        self.info: dict | None = None  # our lock record while held
        self._fd: int | None = None
        self._owner_pid: int | None = None

    @property
    def held(self) -> bool:
        return self.info is not None and self._owner_pid == os.getpid()

    # -- acquiring ---------------------------------------------------------------------------

    def acquire(self) -> "OutputLock":
        if self.held:
            raise LockError(f"{self.path}: this OutputLock is already held")
        t0 = time.monotonic()
        announced = False
        while True:
            try:
                return self._acquire()
            except LockBusyError as e:
                waited = time.monotonic() - t0
                if self.wait_s <= 0:
                    raise
                if waited >= self.wait_s:
                    raise LockError(f"gave up after waiting {waited:.0f} s for the lock: {e}") from None
                if not announced and self.on_wait is not None:
                    self.on_wait(_describe(e.holder))
                announced = True
                time.sleep(min(self.poll_s, max(0.0, self.wait_s - waited)))

    def _acquire(self) -> "OutputLock":
        self.directory.mkdir(parents=True, exist_ok=True)
        for _ in range(_ATTEMPTS):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise LockError(f"{self.directory}: cannot open the lock file {self.path} ({e.strerror or e})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                self._refuse_busy()
            except OSError as e:
                os.close(fd)
                raise LockError(f"{self.directory}: cannot lock {self.path} ({e.strerror or e})") from None
            try:
                st, fst = os.stat(self.path), os.fstat(fd)
            except FileNotFoundError:
                st = None
            if st is None or (st.st_dev, st.st_ino) != (fst.st_dev, fst.st_ino):
                os.close(fd)  # unlinked by its releaser between our open and flock: try the new file
                continue
            try:
                self._take(fd)
            except BaseException:
                os.close(fd)
                raise
            return self
        raise LockError(f"{self.directory}: could not take {self.path}: it kept changing ({_ATTEMPTS} attempts)")

    def _take(self, fd: int) -> None:
        """Under our flock: judge what a previous run left in the file, then write our record."""
        raw = _read_fd(fd)
        old = _parse(raw) if raw.strip() else None
        if raw.strip() and old is None:
            raise LockError(
                f"{self.directory}: the lock file {self.path} is unreadable (not an ovaug lock). If no ovaug "
                f"run is using this folder, delete {self.path} and run again.")
        here = _hostname()
        if old is not None and old["host"] != here:
            raise LockBusyError(
                f"{self.directory} is locked by a run on another host: {_describe(old)}. Whether it is "
                f"still running cannot be checked from {here}; the lock may be stale. If that run is no "
                f"longer active, delete {self.path} and run again.", old)
        if old is not None:
            log.warning("%s: taking over a stale lock (%s): that process no longer holds it", self.path, _describe(old))
        info = {"pid": os.getpid(), "host": here, "purpose": self.purpose, "token": secrets.token_hex(16),
                "started": datetime.now().astimezone().isoformat(timespec="seconds")}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info, sort_keys=True).encode("utf-8") + b"\n", 0)
        os.fsync(fd)
        self.info, self._fd, self._owner_pid = info, fd, os.getpid()

    def _refuse_busy(self) -> None:
        """Another open file holds the flock: name its holder (once it has written its record)."""
        deadline = time.monotonic() + _READ_WAIT_S
        holder = None
        while True:
            holder = read_lock(self.directory)
            if (holder is not None and (holder["pid"] == os.getpid() or _pid_alive(holder["pid"]))) \
                    or time.monotonic() > deadline:
                break
            time.sleep(0.02)  # the holder is between its flock and writing its record
        if holder is None:
            holder = {"pid": "?", "host": "?", "started": "?"}
        if holder.get("pid") == os.getpid():
            raise LockError(f"{self.directory} is already locked by this process ({_describe(holder)}); "
                            "OutputLock is not re-entrant")
        raise LockBusyError(
            f"{self.directory} is in use by another ovaug run: {_describe(holder)} (lock file {self.path}). "
            f"Wait for it to finish or stop it (kill {holder.get('pid')}); the lock ends with that process.",
            holder)

    # -- releasing ---------------------------------------------------------------------------

    def release(self) -> None:
        """Remove the lock file if it still holds our record, then drop the lock; a no-op if not
        held (or in a forked child)."""
        if not self.held:
            return
        info, fd = self.info, self._fd
        self.info, self._fd = None, None
        try:
            current = _parse(_read_fd(fd))
            if current is None or current.get("token") != info["token"]:
                log.warning("%s: the lock now belongs to %s; left in place", self.path,
                            _describe(current) if current else "an unreadable lock")
                return
            try:
                os.unlink(self.path)  # under the flock: a taker of this inode sees it gone and retries
            except FileNotFoundError:
                log.warning("%s: the lock file disappeared while this run held it", self.path)
        except OSError as e:
            log.warning("%s: cannot read the lock file to release it (%s)", self.path, e)
        finally:
            os.close(fd)  # drops the flock

    def __enter__(self) -> "OutputLock":
        return self.acquire()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.release()

    def __repr__(self) -> str:
        return f"OutputLock({str(self.directory)!r}, {self.purpose!r}, held={self.held})"
