"""One writer per output folder: an advisory lock file ``<folder>/.ovaug.lock``.

``with OutputLock(out_dir, "shards build random_phoneme"): ...`` creates the lock file atomically
(``O_CREAT | O_EXCL``) with the JSON ``{"pid", "host", "started", "purpose", "token"}`` and removes it
on exit if it is still ours (same ``token``). A second run on the same folder gets a
:class:`LockError` that names the folder, the holder's pid, host, start time and purpose and says
what to do:

- holder alive on this host (``os.kill(pid, 0)`` succeeds and it is not a zombie): refuse;
- holder dead on this host: the lock is stale; log a warning and take it over;
- holder on another host: its liveness cannot be checked from here, so refuse and name the file to
  delete if that run is gone.

Stale takeover is safe against concurrent takers: a taker opens the stale file, takes an exclusive
``flock`` on *that file* (serializing all takers of it; the kernel drops it if a taker dies), checks
that the path still names the same inode with the same content, and only then unlinks it; then it
competes for the lock with ``O_EXCL`` like everybody else. So of any number of processes that find
the same stale lock, exactly one ends up holding the folder and the others get a LockError naming
the winner.

Waiting mode: ``OutputLock(folder, purpose, wait_s=600)`` waits (polling every ``poll_s``) while
another run holds the folder instead of refusing at once, and raises a :class:`LockError` that
names the holder and the time waited if it still holds it after ``wait_s`` seconds. Used where the
second run only needs the first one's result (the toy corpus).
"""

from __future__ import annotations

import errno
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
_READ_WAIT_S = 1.0  # how long an unparsable lock may be "being written" by its creator
_FLOCK_WAIT_S = 10.0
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
    """The parsed lock of ``directory`` (``{pid, host, started, purpose, ...}``), None if unlocked
    or unreadable."""
    try:
        return _parse((Path(directory) / LOCK_NAME).read_bytes())
    except OSError:
        return None


def _pid_alive(pid: int) -> bool:
    """Whether ``pid`` is a live (non-zombie) process on this host."""
    if os.name == "nt":  # os.kill(pid, 0) would terminate the process on Windows
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by another user
    except OSError as e:
        return e.errno != errno.ESRCH
    try:  # a zombie (exited, not yet reaped) holds nothing
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
        return stat[stat.rindex(b")") + 2 : stat.rindex(b")") + 3] != b"Z"
    except (OSError, ValueError):
        return True


def _describe(info: dict) -> str:
    purpose = info.get("purpose")
    return (f"pid {info.get('pid')} on host {info.get('host')}, started {info.get('started', '?')}"
            + (f", purpose {purpose!r}" if purpose else ""))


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
        self.info: dict | None = None  # our lock content while held
        self._owner_pid: int | None = None

    @property
    def held(self) -> bool:
        return self.info is not None and self._owner_pid == os.getpid()

    # -- acquiring ---------------------------------------------------------------------------

    def acquire(self) -> "OutputLock":
        if self.held:
            raise LockError(f"{self.path}: this OutputLock is already held")
        if self.wait_s <= 0:
            return self._acquire()
        t0 = time.monotonic()
        announced = False
        while True:
            try:
                return self._acquire()
            except LockBusyError as e:
                waited = time.monotonic() - t0
                if waited >= self.wait_s:
                    raise LockError(f"gave up after waiting {waited:.0f} s for the lock: {e}") from None
                if not announced and self.on_wait is not None:
                    self.on_wait(_describe(e.holder))
                announced = True
                time.sleep(min(self.poll_s, max(0.0, self.wait_s - waited)))

    def _acquire(self) -> "OutputLock":
        self.directory.mkdir(parents=True, exist_ok=True)
        info = {
            "pid": os.getpid(),
            "host": _hostname(),
            "started": datetime.now().astimezone().isoformat(timespec="seconds"),
            "purpose": self.purpose,
            "token": secrets.token_hex(16),
        }
        payload = json.dumps(info, sort_keys=True).encode("utf-8") + b"\n"
        for _ in range(_ATTEMPTS):
            if self._create(payload):
                self.info, self._owner_pid = info, os.getpid()
                return self
            raw, holder = self._read_existing()
            if raw is None:
                continue  # vanished meanwhile: try again
            if holder is None:
                raise LockError(
                    f"{self.directory}: the lock file {self.path} is unreadable (not an ovaug lock or "
                    f"half-written). If no ovaug run is using this folder, delete {self.path} and run again."
                )
            self._judge(raw, holder)  # raises unless the holder is gone and the lock was removed
        raise LockError(f"{self.directory}: could not take {self.path}: it kept changing ({_ATTEMPTS} attempts)")

    def _create(self, payload: bytes) -> bool:
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            return False
        try:
            os.write(fd, payload)  # one small write: readers practically never see a partial file
            os.fsync(fd)
        except BaseException:
            os.close(fd)
            try:
                os.unlink(self.path)
            except OSError:
                pass
            raise
        os.close(fd)
        return True

    def _read_existing(self) -> tuple[bytes | None, dict | None]:
        """``(raw, parsed)``; ``(None, None)`` if the file is gone; ``(raw, None)`` if it stays unparsable."""
        deadline = time.monotonic() + _READ_WAIT_S
        while True:
            try:
                raw = self.path.read_bytes()
            except FileNotFoundError:
                return None, None
            except OSError as e:
                raise LockError(f"{self.directory}: cannot read the lock file {self.path} ({e})") from None
            info = _parse(raw)
            if info is not None or time.monotonic() > deadline:
                return raw, info
            time.sleep(0.05)  # its creator may be between O_EXCL and write

    def _judge(self, raw: bytes, holder: dict) -> None:
        here = _hostname()
        if holder["host"] != here:
            raise LockBusyError(
                f"{self.directory} is locked by a run on another host: {_describe(holder)}. Whether it is "
                f"still running cannot be checked from {here}; the lock may be stale. If that run is no "
                f"longer active, delete {self.path} and run again.", holder
            )
        pid = holder["pid"]
        if pid == os.getpid():
            raise LockError(
                f"{self.directory} is already locked by this process ({_describe(holder)}); "
                "OutputLock is not re-entrant"
            )
        if _pid_alive(pid):
            raise LockBusyError(
                f"{self.directory} is in use by another ovaug run: {_describe(holder)} (lock file "
                f"{self.path}). Wait for it to finish or stop it (kill {pid}); if you are sure no run is "
                f"using this folder, delete {self.path}.", holder
            )
        log.warning("%s: taking over a stale lock (%s): that process no longer exists", self.path, _describe(holder))
        self._remove_if_unchanged(raw, stale=True)

    def _remove_if_unchanged(self, raw: bytes, stale: bool) -> bool:
        """Unlink the lock file if it still is the file with content ``raw`` (serialized by flock)."""
        try:
            import fcntl
        except ImportError:  # no flock (Windows): no safe takeover
            if stale:
                raise LockError(f"{self.directory}: stale lock {self.path} ({raw!r}); delete it and run again") from None
            fcntl = None
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except FileNotFoundError:
            return False
        try:
            if fcntl is not None:
                deadline = time.monotonic() + _FLOCK_WAIT_S
                while True:
                    try:
                        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                        break
                    except BlockingIOError:
                        if time.monotonic() > deadline:
                            raise LockError(f"{self.directory}: {self.path} stays busy (another process is taking it over)") from None
                        time.sleep(0.01)
            try:
                st = os.stat(self.path)
            except FileNotFoundError:
                return False
            fst = os.fstat(fd)
            if (st.st_dev, st.st_ino) != (fst.st_dev, fst.st_ino):
                return False  # replaced by a new lock meanwhile
            chunks = []
            while True:
                b = os.read(fd, 65536)
                if not b:
                    break
                chunks.append(b)
            if b"".join(chunks) != raw:
                return False
            os.unlink(self.path)  # still under flock: no other taker can act on this file now
            return True
        finally:
            os.close(fd)  # drops the flock

    # -- releasing ---------------------------------------------------------------------------

    def release(self) -> None:
        """Remove the lock file if it is still ours; a no-op if not held (or in a forked child)."""
        if not self.held:
            return
        info, self.info = self.info, None
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            log.warning("%s: the lock file disappeared while this run held it", self.path)
            return
        except OSError as e:
            log.warning("%s: cannot read the lock file to release it (%s)", self.path, e)
            return
        current = _parse(raw)
        if current is None or current.get("token") != info["token"]:
            log.warning("%s: the lock now belongs to %s; left in place", self.path,
                        _describe(current) if current else "an unreadable lock")
            return
        self._remove_if_unchanged(raw, stale=False)

    def __enter__(self) -> "OutputLock":
        return self.acquire()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.release()

    def __repr__(self) -> str:
        return f"OutputLock({str(self.directory)!r}, {self.purpose!r}, held={self.held})"
