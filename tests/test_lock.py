"""`augment.io.lock.OutputLock`: one run per output folder, across processes."""

from __future__ import annotations

import json
import logging
import os
import socket
import subprocess
import sys
import textwrap
import time
from datetime import datetime
from pathlib import Path

import pytest

from augment.errors import StageError
from augment.io.lock import LOCK_NAME, LockError, OutputLock, read_lock

from conftest import REPO

# A child that takes the lock when `start` appears, prints OK <pid> or REFUSED <message>, and (if it
# got the lock) holds it until `done` appears. Imports only the lock module's dependencies.
CHILD = textwrap.dedent(
    r"""
    import os, sys, time
    from pathlib import Path
    from augment.io.lock import LockError, OutputLock
    folder, start, done = sys.argv[1:4]
    if len(sys.argv) > 4:  # widen the window between judging a lock and acting on it
        import augment.io.lock as lk
        alive = lk._pid_alive
        lk._pid_alive = lambda pid: (time.sleep(float(sys.argv[4])), alive(pid))[1]
    while not Path(start).exists():
        time.sleep(0.005)
    lock = OutputLock(folder, "child")
    try:
        lock.acquire()
    except LockError as e:
        print("REFUSED", str(e).replace("\n", " "), flush=True)
        sys.exit(3)
    print("OK", os.getpid(), flush=True)
    while not Path(done).exists():
        time.sleep(0.005)
    lock.release()
    """
)


def spawn_children(folder: Path, tmp: Path, n: int, delay: float | None = None):
    start, done = tmp / "start", tmp / "done"
    extra = [str(delay)] if delay is not None else []
    procs = [
        subprocess.Popen([sys.executable, "-c", CHILD, str(folder), str(start), str(done), *extra], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=REPO)
        for _ in range(n)
    ]
    time.sleep(0.05)
    start.touch()
    lines = [p.stdout.readline().strip() for p in procs]
    return lines, procs, done


def finish(procs, done: Path) -> None:
    done.touch()
    for p in procs:
        p.wait(timeout=20)
        p.stdout.close()
        p.stderr.close()


def write_lock(folder: Path, **info) -> bytes:
    folder.mkdir(parents=True, exist_ok=True)
    raw = json.dumps(info).encode()
    (folder / LOCK_NAME).write_bytes(raw)
    return raw


def dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    try:
        os.kill(p.pid, 0)
    except ProcessLookupError:
        return p.pid
    pytest.skip("the pid of an exited child was reused at once")


# ----------------------------------------------------------------------------------------------


def test_lock_content_and_release(tmp_path):
    out = tmp_path / "out" / "random_phoneme"  # created by the lock
    with OutputLock(out, "shards build random_phoneme") as lock:
        p = out / LOCK_NAME
        assert lock.held and p.is_file()
        info = json.loads(p.read_text())
        assert info["pid"] == os.getpid() and info["host"] == socket.gethostname()
        assert info["purpose"] == "shards build random_phoneme"
        started = datetime.fromisoformat(info["started"])
        assert abs((datetime.now().astimezone() - started).total_seconds()) < 60
        assert read_lock(out)["token"] == info["token"]
    assert not p.exists() and not lock.held
    assert read_lock(out) is None
    with OutputLock(out, "again"):  # reusable after release
        assert p.exists()
    assert not p.exists()


def test_lock_released_on_exception(tmp_path):
    with pytest.raises(ValueError):
        with OutputLock(tmp_path, "x"):
            raise ValueError("boom")
    assert not (tmp_path / LOCK_NAME).exists()


def test_second_process_is_refused_naming_pid_and_host(tmp_path):
    folder = tmp_path / "out"
    with OutputLock(folder, "parent run"):
        before = (folder / LOCK_NAME).read_bytes()
        lines, procs, done = spawn_children(folder, tmp_path, 1)
        finish(procs, done)
        assert procs[0].returncode == 3, lines
        msg = lines[0]
        assert msg.startswith("REFUSED")
        assert f"pid {os.getpid()}" in msg and socket.gethostname() in msg and str(folder) in msg
        # what to do: wait or stop it; not "delete the file" (with flock that would let a second run in)
        assert "parent run" in msg and "started" in msg and f"kill {os.getpid()}" in msg and "delete" not in msg
        assert (folder / LOCK_NAME).read_bytes() == before  # untouched by the refused child
    assert not (folder / LOCK_NAME).exists()


def test_lock_held_by_a_live_child_refuses_this_process(tmp_path):
    folder = tmp_path / "out"
    lines, procs, done = spawn_children(folder, tmp_path, 1)
    try:
        assert lines[0].startswith("OK"), lines
        child = int(lines[0].split()[1])
        with pytest.raises(LockError) as ei:
            OutputLock(folder, "me").acquire()
        assert f"pid {child}" in str(ei.value) and "in use" in str(ei.value)
        assert isinstance(ei.value, StageError)
    finally:
        finish(procs, done)
    assert procs[0].returncode == 0
    assert not (folder / LOCK_NAME).exists()  # the child released it


def test_same_process_is_not_reentrant(tmp_path):
    with OutputLock(tmp_path, "outer"):
        with pytest.raises(LockError, match="this process"):
            OutputLock(tmp_path, "inner").acquire()
        assert (tmp_path / LOCK_NAME).exists()
    assert not (tmp_path / LOCK_NAME).exists()


def test_stale_lock_of_dead_pid_is_taken_over(tmp_path, caplog):
    pid = dead_pid()
    write_lock(tmp_path, pid=pid, host=socket.gethostname(), started="2000-01-01T00:00:00+00:00", purpose="crashed")
    with caplog.at_level(logging.WARNING, logger="ovaug"):
        with OutputLock(tmp_path, "new run") as lock:
            info = json.loads((tmp_path / LOCK_NAME).read_text())
            assert info["pid"] == os.getpid() and info["token"] == lock.info["token"]
    assert any("stale" in r.getMessage() and str(pid) in r.getMessage() for r in caplog.records)
    assert not (tmp_path / LOCK_NAME).exists()


def test_concurrent_takers_of_one_stale_lock_only_one_wins(tmp_path):
    folder = tmp_path / "out"
    write_lock(folder, pid=dead_pid(), host=socket.gethostname(), started="2000-01-01T00:00:00+00:00", purpose="old")
    # every child sleeps 0.2 s between reading the stale lock and taking it over, so they all act on
    # the same stale lock at the same time: a plain unlink-and-create takeover lets several win
    lines, procs, done = spawn_children(folder, tmp_path, 6, delay=0.2)
    try:
        ok = [line for line in lines if line.startswith("OK")]
        refused = [line for line in lines if line.startswith("REFUSED")]
        assert len(ok) == 1 and len(refused) == 5, lines
        winner = ok[0].split()[1]
        assert all(f"pid {winner}" in r for r in refused)
        assert json.loads((folder / LOCK_NAME).read_text())["pid"] == int(winner)
    finally:
        finish(procs, done)
    assert not (folder / LOCK_NAME).exists()


def test_foreign_host_lock_refuses(tmp_path):
    raw = write_lock(tmp_path, pid=os.getpid(), host="other-host.invalid", started="2020-01-01T00:00:00+00:00",
                     purpose="elsewhere")
    with pytest.raises(LockError) as ei:
        OutputLock(tmp_path, "me").acquire()
    msg = str(ei.value)
    assert "other-host.invalid" in msg and f"pid {os.getpid()}" in msg and "stale" in msg
    assert str(tmp_path / LOCK_NAME) in msg and "2020-01-01" in msg
    assert (tmp_path / LOCK_NAME).read_bytes() == raw


def test_unreadable_lock_refuses(tmp_path, monkeypatch):
    import augment.io.lock as lk

    monkeypatch.setattr(lk, "_READ_WAIT_S", 0.05)
    (tmp_path / LOCK_NAME).write_text("garbage")
    with pytest.raises(LockError, match="unreadable"):
        OutputLock(tmp_path, "me").acquire()
    assert (tmp_path / LOCK_NAME).read_text() == "garbage"


def test_release_leaves_a_lock_that_is_no_longer_ours(tmp_path, caplog):
    lock = OutputLock(tmp_path, "mine").acquire()
    other = write_lock(tmp_path, pid=os.getpid(), host=socket.gethostname(), started="x", purpose="other",
                       token="someone-else")
    with caplog.at_level(logging.WARNING, logger="ovaug"):
        lock.release()
    assert (tmp_path / LOCK_NAME).read_bytes() == other
    assert any("left in place" in r.getMessage() for r in caplog.records)
    assert not lock.held


def test_the_lock_dies_with_its_process(tmp_path, caplog):
    """flock (issue 22 item 10): a holder killed with SIGKILL leaves its file, not its lock."""
    import signal

    folder = tmp_path / "out"
    lines, procs, done = spawn_children(folder, tmp_path, 1)
    assert lines[0].startswith("OK"), lines
    child = int(lines[0].split()[1])
    with pytest.raises(LockError, match=f"pid {child}"):
        OutputLock(folder, "me").acquire()
    procs[0].send_signal(signal.SIGKILL)
    procs[0].wait(timeout=20)
    assert read_lock(folder)["pid"] == child  # the record is left behind …
    with caplog.at_level(logging.WARNING, logger="ovaug"):
        with OutputLock(folder, "after the crash") as lock:  # … the lock is not
            assert read_lock(folder)["token"] == lock.info["token"]
    assert any("stale" in r.getMessage() and str(child) in r.getMessage() for r in caplog.records)
    assert not (folder / LOCK_NAME).exists()
    finish(procs, done)
