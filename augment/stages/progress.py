"""Progress of a stage: a tqdm bar on a terminal, one log line every few seconds elsewhere.

Counts *items* (utterances, files, samples), with the stage name, a rate and an ETA. On a
terminal it is a tqdm bar on stderr (tqdm: the progress bar every speech-ML user already has
installed, and the one their trainers print); when stderr is not a terminal (a batch job, a
log file, CI) it logs ``<stage>: 120/822 samples (15 %), 35.2 samples/s, ETA 0:00:19`` at most
every :data:`LOG_INTERVAL_S` seconds and once at the end, through the ``ovaug.progress``
logger, so ``-q`` silences it and ``--log-file`` keeps it.
"""

from __future__ import annotations

import logging
import sys
import time

LOG_INTERVAL_S = 5.0  # s between progress lines when stderr is not a terminal

log = logging.getLogger("ovaug.progress")


def _eta(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


file_log = logging.getLogger("ovaug.progress.file")  # --log-file only: the lines a terminal's bar stands for


class Progress:
    """``update(n)`` as items complete; ``close()`` at the end (also a context manager).

    A stage with nothing to do (``total`` 0) shows nothing. With a bar on a terminal the same
    lines still go to ``--log-file`` (:data:`file_log`), every :data:`LOG_INTERVAL_S` and at the end.
    ``update(0)`` only lets the periodic line come due (a caller's timer thread)."""

    def __init__(self, label: str, total: int, unit: str = "items", bar: bool | None = None):
        self.label, self.total, self.unit = label, int(total), unit
        self.done = 0
        self.start = self._last = time.monotonic()
        enabled = log.isEnabledFor(logging.INFO) and self.total > 0
        if bar is None:
            bar = enabled and sys.stderr.isatty()
        self._bar = None
        self._lines = enabled and not bar
        self._file_lines = bool(enabled and bar and file_log.handlers)
        if bar and enabled:
            try:
                from tqdm import tqdm
            except ImportError:  # pragma: no cover - tqdm is a dependency
                self._lines = True
            else:
                self._bar = tqdm(total=self.total, desc=label, unit=f" {unit}", file=sys.stderr,
                                 dynamic_ncols=True, leave=True)

    def line(self) -> str:
        """The progress line of now, e.g. ``shards: 12/40 samples (30 %), 4.1 samples/s, ETA 0:00:07``."""
        dt = max(time.monotonic() - self.start, 1e-9)
        rate = self.done / dt
        pct = 100.0 * self.done / self.total if self.total else 100.0
        eta = (_eta((self.total - self.done) / rate) if rate > 0 else "?") if self.done < self.total else "0:00:00"
        return (f"{self.label}: {self.done}/{self.total} {self.unit} ({pct:.0f} %), "
                f"{rate:.1f} {self.unit}/s, ETA {eta}")

    def update(self, n: int = 1) -> None:
        self.done += n
        if self._bar is not None and n:
            self._bar.update(n)
        if self._lines or self._file_lines:
            now = time.monotonic()
            if now - self._last >= LOG_INTERVAL_S and self.done < self.total:
                self._last = now
                (log if self._lines else file_log).info("%s", self.line())

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if (self._lines or self._file_lines) and self.total:
            (log if self._lines else file_log).info("%s", self.line())
        self._lines = self._file_lines = False

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def configure_logging(verbosity: int = 0, quiet: bool = False, log_file: str | None = None) -> None:
    """The command line's logging: warnings and errors always; ``-v`` INFO, ``-vv`` DEBUG;
    progress (``ovaug.progress``) unless ``-q``; ``--log-file`` gets everything at DEBUG."""
    root = logging.getLogger("ovaug")
    for h in list(root.handlers):
        root.removeHandler(h)
    root.setLevel(logging.DEBUG)
    root.propagate = False
    console = logging.StreamHandler(sys.stderr)
    console.setLevel(logging.DEBUG if verbosity >= 2 else logging.INFO if verbosity == 1 else logging.WARNING)
    console.setFormatter(logging.Formatter("%(levelname)s %(message)s"))
    root.addHandler(console)
    prog = logging.getLogger("ovaug.progress")
    prog.setLevel(logging.WARNING if quiet else logging.INFO)
    for h in list(prog.handlers):
        prog.removeHandler(h)
    prog.propagate = False
    if not quiet:
        ph = logging.StreamHandler(sys.stderr)
        ph.setFormatter(logging.Formatter("%(message)s"))
        prog.addHandler(ph)
    file_only = logging.getLogger("ovaug.progress.file")
    for h in list(file_only.handlers):
        file_only.removeHandler(h)
    file_only.propagate = False
    if log_file:
        fh = logging.FileHandler(log_file, encoding="utf-8")
        fh.setLevel(logging.DEBUG)
        fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        root.addHandler(fh)
        prog.addHandler(fh)
        prog.setLevel(logging.INFO)
        file_only.addHandler(fh)  # the lines behind a terminal's bar
        file_only.setLevel(logging.INFO)


POLL_S = 0.2  # s between the parent's reads of the jobs' unit counts


def _job_file(folder: str, index: int) -> str:
    import os

    return os.path.join(folder, str(int(index)))


FOLDER_PREFIX = "ovaug-progress-"  # + the parent's pid + "-" + mkdtemp's random part


def _pid_alive(pid: int) -> bool:
    import os

    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # e.g. another user's process: alive
        return True
    return True


def remove_stale_progress_folders(tmp: str) -> list[str]:
    """Remove the unit-count folders (:class:`UnitProgress`) in ``tmp`` whose parent process is
    gone: a run that was SIGKILLed (or lost its machine) cannot remove its own. Only this user's
    folders named ``ovaug-progress-<pid>-*`` whose ``<pid>`` no longer runs are touched (a pid
    reused by another process keeps its folder until that one ends). Returns the removed paths."""
    import os
    import shutil

    removed = []
    try:
        names = os.listdir(tmp)
    except OSError:
        return removed
    uid = os.getuid() if hasattr(os, "getuid") else None
    for name in names:
        if not name.startswith(FOLDER_PREFIX):
            continue
        pid, sep, _ = name[len(FOLDER_PREFIX):].partition("-")
        if not sep or not pid.isdigit() or _pid_alive(int(pid)):
            continue
        path = os.path.join(tmp, name)
        try:
            st = os.lstat(path)
        except OSError:
            continue
        import stat

        if not stat.S_ISDIR(st.st_mode) or (uid is not None and st.st_uid != uid):
            continue
        shutil.rmtree(path, ignore_errors=True)
        removed.append(path)
    return removed


class UnitTicker:
    """What a job (in any process on this machine) calls with the number of its units done so
    far, e.g. ``tick(3)`` after its third sample: it overwrites ``<folder>/<index>``, which the
    parent's :class:`UnitProgress` reads. Picklable; never fails the job (a folder that is gone,
    a remote worker: the job's units are counted when it completes)."""

    def __init__(self, folder: str, index: int):
        self.folder, self.index = folder, int(index)

    def __call__(self, done: int) -> None:
        try:
            with open(_job_file(self.folder, self.index), "w") as f:
                f.write(str(int(done)))
        except OSError:
            pass


class UnitProgress:
    """Progress of jobs of ``weights[i]`` units each, per unit as the jobs report them
    (:class:`UnitTicker`) and per job as they complete: a daemon thread reads the counts every
    :data:`POLL_S` s (and lets the periodic log line come due); :meth:`complete` adds what a
    finished job had not reported. A context manager (removes its folder)."""

    def __init__(self, prog: Progress, weights: list[int]):
        import os
        import tempfile
        import threading

        self.prog, self.weights = prog, list(weights)
        self.reported = [0] * len(self.weights)
        self.finished: set[int] = set()
        remove_stale_progress_folders(tempfile.gettempdir())
        self.folder = tempfile.mkdtemp(prefix=f"{FOLDER_PREFIX}{os.getpid()}-")
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, name="ovaug-progress", daemon=True)
        self._thread.start()

    def ticker(self, index: int) -> UnitTicker:
        return UnitTicker(self.folder, index)

    def _read(self) -> None:
        import os

        try:
            names = os.listdir(self.folder)
        except OSError:
            return
        with self._lock:
            for name in names:
                if not name.isdigit() or int(name) in self.finished or int(name) >= len(self.weights):
                    continue
                i = int(name)
                try:
                    with open(_job_file(self.folder, i)) as f:
                        n = int(f.read() or 0)
                except (OSError, ValueError):  # being written: the next read has it
                    continue
                delta = min(n, self.weights[i]) - self.reported[i]
                if delta > 0:
                    self.reported[i] += delta
                    self.prog.update(delta)
            self.prog.update(0)

    def _poll(self) -> None:
        while not self._stop.wait(POLL_S):
            self._read()

    def complete(self, index: int) -> None:
        import os

        with self._lock:
            self.finished.add(index)
            rest = self.weights[index] - self.reported[index]
            self.reported[index] = self.weights[index]
            self.prog.update(rest)
        try:
            os.unlink(_job_file(self.folder, index))
        except OSError:
            pass

    def __enter__(self) -> "UnitProgress":
        return self

    def __exit__(self, *exc) -> None:
        import shutil

        self._stop.set()
        self._thread.join()
        shutil.rmtree(self.folder, ignore_errors=True)
