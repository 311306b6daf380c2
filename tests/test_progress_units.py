"""Progress per unit (issue 22 item 5): a job of many samples moves the count sample by sample
under loky and Dask, lines every LOG_INTERVAL_S off a terminal, --log-file keeps the lines behind
a terminal's bar, idle stages show nothing."""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import pytest

from augment.stages import progress
from augment.stages.common import Workers, progress_map


def _slow_job(n: int, tick) -> int:
    for i in range(n):
        time.sleep(0.15)
        tick(i + 1)
    return n


def _counts_logged(monkeypatch, caplog, workers) -> tuple[list, list[str]]:
    monkeypatch.setattr(progress, "LOG_INTERVAL_S", 0.0)
    logging.getLogger("ovaug.progress").setLevel(logging.INFO)
    with caplog.at_level(logging.INFO, logger="ovaug.progress"):
        out = list(progress_map(_slow_job, [6, 6], workers, "render", show=False, unit="samples",
                                weights=[6, 6], ticks=True))
    lines = [r.getMessage() for r in caplog.records if r.name == "ovaug.progress"]
    return out, lines


def _done(line: str) -> int:
    return int(line.split(": ", 1)[1].split("/", 1)[0])


@pytest.mark.parametrize("workers", [Workers(1), Workers(2)], ids=["in process", "loky 2"])
def test_jobs_report_each_sample(monkeypatch, caplog, workers):
    out, lines = _counts_logged(monkeypatch, caplog, workers)
    assert out == [6, 6]
    counts = [_done(x) for x in lines]
    assert counts == sorted(counts) and counts[-1] == 12, lines
    assert any(c % 6 for c in counts), f"only whole jobs were counted: {lines}"
    assert lines[-1].startswith("render: 12/12 samples (100 %)"), lines


def test_dask_jobs_report_each_sample(monkeypatch, caplog):
    pytest.importorskip("distributed", reason="the dask backend needs distributed ('ovaug[dask]')")
    out, lines = _counts_logged(monkeypatch, caplog, Workers(2, "dask"))
    assert out == [6, 6]
    assert any(_done(x) % 6 for x in lines), f"only whole jobs were counted: {lines}"


def test_lines_come_every_interval_while_a_job_runs(monkeypatch, caplog):
    """Off a terminal a line comes every LOG_INTERVAL_S even while no job has finished."""
    monkeypatch.setattr(progress, "LOG_INTERVAL_S", 0.3)
    logging.getLogger("ovaug.progress").setLevel(logging.INFO)
    with caplog.at_level(logging.INFO, logger="ovaug.progress"):
        list(progress_map(lambda n, tick: time.sleep(1.2) or n, [1], 1, "wait", show=False, weights=[1], ticks=True))
    lines = [r.getMessage() for r in caplog.records if r.name == "ovaug.progress"]
    assert len(lines) >= 3 and lines[0].startswith("wait: 0/1 items (0 %)") and "ETA ?" in lines[0], lines


def test_idle_stage_shows_nothing(caplog):
    logging.getLogger("ovaug.progress").setLevel(logging.INFO)
    with caplog.at_level(logging.INFO, logger="ovaug.progress"):
        assert list(progress_map(abs, [], 1, "downsample recordings", show=None)) == []
        with progress.Progress("downsample noise", 0, "files", bar=True) as p:
            assert p._bar is None
    assert not [r for r in caplog.records if r.name.startswith("ovaug.progress")], caplog.records


def test_log_file_gets_the_lines_behind_a_terminal_bar(tmp_path, monkeypatch):
    log = tmp_path / "run.log"
    monkeypatch.setattr(progress, "LOG_INTERVAL_S", 0.0)
    progress.configure_logging(log_file=str(log))
    try:
        with progress.Progress("shards x", 3, "samples", bar=True) as p:
            assert p._bar is not None
            for _ in range(3):
                p.update(1)
    finally:
        progress.configure_logging()
    text = log.read_text()
    assert "shards x: 1/3 samples" in text and "shards x: 2/3 samples" in text, text
    assert "shards x: 3/3 samples (100 %)" in text, text


def test_a_killed_runs_unit_folder_is_removed_by_the_next_run(tmp_path, monkeypatch):
    """A SIGKILLed run cannot remove its ``ovaug-progress-<pid>-*`` folder; the next run's
    progress removes it, and keeps the folders of live processes and anything else."""
    import signal
    import subprocess
    import sys
    import tempfile

    env = {**os.environ, "TMPDIR": str(tmp_path)}
    child = subprocess.Popen(
        [sys.executable, "-c", "import time\nfrom augment.stages.progress import Progress, UnitProgress\n"
         "u = UnitProgress(Progress('x', 1, 'items', bar=False), [1])\nprint(u.folder, flush=True)\ntime.sleep(60)"],
        env=env, stdout=subprocess.PIPE, text=True)
    killed = Path(child.stdout.readline().strip())
    assert killed.is_dir() and killed.parent == tmp_path and f"-{child.pid}-" in killed.name
    child.send_signal(signal.SIGKILL)
    child.wait()
    live = tmp_path / f"{progress.FOLDER_PREFIX}{os.getpid()}-keep"
    other = tmp_path / f"{progress.FOLDER_PREFIX}notapid"
    live.mkdir()
    other.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    assert list(progress_map(abs, [-1, 2], 1, "after a kill", show=False)) == [1, 2]
    assert not killed.exists(), "the killed run's folder was left behind"
    assert live.is_dir() and other.is_dir()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, other.name]), \
        "the run's own folder was not removed at its end"
