"""Toy corpus generation under the toy folder's lock: concurrent runs generate it once, the others
wait for it (OutputLock's waiting mode) and find it ready."""

from __future__ import annotations

import hashlib
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from augment.io.lock import LOCK_NAME, LockError, OutputLock

from conftest import REPO

CLI = "import sys; from augment.cli import main; sys.exit(main())"


def tree_md5(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.md5(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_two_concurrent_toy_runs_generate_once(toy_root, tmp_path):
    from augment.recipes.toy import toy_corpus_ready

    out = tmp_path / "toy"
    procs = [subprocess.Popen([sys.executable, "-c", CLI, "toy", "--out", str(out)], cwd=REPO,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for _ in range(2)]
    outputs = [p.communicate(timeout=120)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs
    assert sum("toy corpus written" in o for o in outputs) == 1, outputs  # exactly one generated it
    assert sum("up to date" in o for o in outputs) == 1, outputs  # the other found it ready
    assert toy_corpus_ready(out, 0)
    assert not (out / LOCK_NAME).exists()
    assert tree_md5(out) == tree_md5(toy_root / "toy")  # complete and byte-identical


HOLDER = textwrap.dedent(
    r"""
    import sys, time
    from pathlib import Path
    from augment.io.lock import OutputLock
    folder, hold = sys.argv[1], float(sys.argv[2])
    with OutputLock(folder, "holder"):
        print("HELD", flush=True)
        time.sleep(hold)
    """
)


def hold_lock(folder: Path, seconds: float) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder), str(seconds)], cwd=REPO,
                         stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "HELD"
    return p


def test_waiting_lock_waits_for_the_holder(tmp_path):
    p = hold_lock(tmp_path, 1.0)
    try:
        with pytest.raises(LockError):  # the default refuses at once
            OutputLock(tmp_path, "second").acquire()
        notes = []
        t0 = time.monotonic()
        with OutputLock(tmp_path, "waiter", wait_s=30, poll_s=0.05, on_wait=notes.append) as lock:
            assert lock.held and time.monotonic() - t0 > 0.3
        assert len(notes) == 1 and f"pid {p.pid}" in notes[0] and "holder" in notes[0]
    finally:
        p.wait(timeout=20)
        p.stdout.close()
    assert not (tmp_path / LOCK_NAME).exists()


def test_waiting_lock_times_out_with_a_clear_message(tmp_path):
    p = hold_lock(tmp_path, 20.0)
    try:
        t0 = time.monotonic()
        with pytest.raises(LockError) as ei:
            OutputLock(tmp_path, "waiter", wait_s=0.5, poll_s=0.05).acquire()
        assert 0.4 < time.monotonic() - t0 < 5
        msg = str(ei.value)
        assert "gave up after waiting" in msg and f"pid {p.pid}" in msg and str(tmp_path) in msg
    finally:
        p.kill()
        p.wait(timeout=20)
        p.stdout.close()


def test_ensure_toy_corpus_finds_a_corpus_made_while_waiting(tmp_path, monkeypatch):
    """The waiter re-checks under the lock and does not generate again."""
    import augment.recipes.toy as toy
    from augment.stages.pipeline import generate_toy_locked

    calls = []
    ready = iter([False, True])
    monkeypatch.setattr(toy, "toy_corpus_ready", lambda *a: next(ready))
    monkeypatch.setattr(toy, "generate_toy_corpus", lambda *a, **k: calls.append(a))
    assert generate_toy_locked(tmp_path / "toy", 0, 2, echo=lambda m: None) is False
    assert calls == [] and not (tmp_path / "toy" / LOCK_NAME).exists()


def test_shards_build_on_a_fresh_toy_folder_generates_the_corpus_first(tmp_path):
    """The README's first command on a fresh clone: no data/toy yet (it was refused once, because the
    speech files' headers were checked before the toy corpus existed)."""
    from click.testing import CliRunner

    from augment.cli import main

    (tmp_path / "p.toml").write_text('[pipeline]\nname = "p"\nseed = 0\nworkers = 1\n[corpus]\ntoy = true\n'
                                     'toy_dir = "fresh/toy"\n[estimate]\nselect = "off"\n[shards]\nmin_shards = 1\n')
    import os
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        r = CliRunner().invoke(main, ["-q", "shards", "build", "--config", "p.toml", "--technique", "lowpass"])
    finally:
        os.chdir(cwd)
    assert r.exit_code == 0, r.output
    assert (tmp_path / "fresh" / "toy" / "speech.jsonl").is_file()
    assert sorted(p.name for p in (tmp_path / "shards" / "p" / "lowpass").glob("*.tar"))


def test_another_seed_never_regenerates_a_named_toy_folder_in_place(toy_root, tmp_path):
    """The determinism audit: with toy_dir = "data/toy" set, --seed 2 regenerated the seed-0
    corpus other pipelines read, without a word."""
    import shutil

    from click.testing import CliRunner

    from augment.cli import main

    toy = tmp_path / "data" / "toy"
    shutil.copytree(toy_root / "toy", toy)
    done = (toy / "DONE").read_text()
    cfg = tmp_path / "s0.toml"
    cfg.write_text(f'[pipeline]\nname = "s0"\nwork_dir = "{tmp_path / "work"}"\n[corpus]\ntoy = true\n'
                   f'toy_dir = "{toy}"\n[align]\nbackend = "manifest"\n')
    r = CliRunner().invoke(main, ["models", "build", "--config", str(cfg), "--seed", "2"])
    assert r.exit_code == 1, r.output
    assert f"{toy}: holds the toy corpus of seed 0" in r.output and "asks for seed 2" in r.output, r.output
    assert (toy / "DONE").read_text() == done and not (tmp_path / "work").exists()
    r = CliRunner().invoke(main, ["toy", "--out", str(toy), "--seed", "2"])
    assert r.exit_code == 1 and "--force to regenerate it in place" in r.output, r.output
    assert (toy / "DONE").read_text() == done
