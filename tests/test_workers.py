"""``--workers N`` above the CPU cores or the number of jobs: at most min(N, cores, jobs)
processes are started, with one notice line saying so (issue 18)."""

from __future__ import annotations

import logging
import os

import pytest

from augment.stages import common
from augment.stages.common import progress_map, worker_processes


@pytest.fixture(autouse=True)
def _fresh_notices(monkeypatch):
    monkeypatch.setattr(common, "_worker_notices", set())


def _notices(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if "--workers" in r.getMessage()]


def test_workers_capped_at_cores_and_jobs_with_one_notice(caplog):
    caplog.set_level(logging.INFO, logger="ovaug.progress")
    assert worker_processes(64, 10, "align speech", cores=2) == 2
    assert worker_processes(64, 10, "align speech", cores=2) == 2  # the same cut again: no second line
    notes = _notices(caplog)
    assert notes == ["align speech: --workers 64: starting 2 worker processes (2 CPU cores, 10 jobs)"], notes


def test_workers_capped_at_jobs_only(caplog):
    caplog.set_level(logging.INFO, logger="ovaug.progress")
    assert worker_processes(4, 3, "shards", cores=8) == 3
    assert _notices(caplog) == ["shards: --workers 4: starting 3 worker processes (3 jobs)"]


def test_workers_within_limits_or_all_cores_give_no_notice(caplog):
    caplog.set_level(logging.INFO, logger="ovaug.progress")
    assert worker_processes(2, 10, cores=2) == 2
    assert worker_processes(1, 10, cores=2) == 1
    assert worker_processes(-1, 10, cores=6) == 6  # -1: every core, not a request to cut
    assert worker_processes(-1, 3, cores=6) == 3
    assert worker_processes(8, 0, cores=2) == 1  # nothing to do: nothing started, nothing said
    assert _notices(caplog) == []


def _pid(_):
    import time

    time.sleep(0.2)
    return os.getpid()


def test_progress_map_starts_at_most_cores_processes(caplog):
    caplog.set_level(logging.INFO, logger="ovaug.progress")
    cores = common.cpu_cores()
    items = list(range(cores + 2))
    pids = set(progress_map(_pid, items, 64, "probe", show=False))
    assert 1 <= len(pids) <= min(cores, len(items)), (pids, cores)
    assert os.getpid() not in pids or cores == 1
    assert len(_notices(caplog)) == 1, _notices(caplog)
