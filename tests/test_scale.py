"""Trustworthy at any scale: same bytes on a Dask cluster, and after being killed and resumed."""

import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from click.testing import CliRunner

from augment.cli import main

from conftest import md5s, write_config


def test_dask_local_cluster_gives_identical_shards(rp_shards, toy_root):
    distributed = pytest.importorskip("distributed", reason="distributed (ovaug[dask]) is not installed")
    cfg_path, out = rp_shards
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        other = toy_root / "shards" / "dask"
        r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "random_phoneme",
                                      "--backend", "dask", "--scheduler", cluster.scheduler_address,
                                      "--out-dir", str(other)])
    assert r.exit_code == 0, r.output
    assert md5s(other / "random_phoneme") == md5s(out)


def _shard_cmd(cfg, out_dir):
    return [sys.executable, "-m", "augment.cli", "shards", "build", "--config", str(cfg),
            "--technique", "random_phoneme", "--out-dir", str(out_dir)]


def test_sigkill_at_random_moments_then_resume_gives_identical_shards(toy_models, toy_root):
    """One shard per sample, so a kill usually lands between or inside shard writes. After each
    kill the run is resumed to completion; the result equals an uninterrupted run: same bytes,
    no key lost or doubled, no temporary file left behind."""
    import webdataset as wds

    cfg = write_config(toy_root / "kill.toml", toy_root, "auto", shards={"max_count": 1, "samples_per_utterance": 3})
    ref_dir, kill_dir = toy_root / "shards" / "kill_ref", toy_root / "shards" / "kill"
    subprocess.run(_shard_cmd(cfg, ref_dir), check=True, capture_output=True)
    ref = md5s(ref_dir / "random_phoneme")
    assert len(ref) == 36
    rng = np.random.default_rng(7)
    got = kill_dir / "random_phoneme"
    kills = 0
    for extra in rng.uniform(0.0, 0.05, size=15):
        if kills >= 6:
            break
        # kill at a random moment shortly after the run has made progress (one more shard)
        before = len(list(got.glob("*.tar"))) if got.exists() else 0
        p = subprocess.Popen(_shard_cmd(cfg, kill_dir), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while p.poll() is None and (len(list(got.glob("*.tar"))) if got.exists() else 0) <= before:
            time.sleep(0.005)
        time.sleep(extra)
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
            kills += 1
        p.wait()
    assert kills >= 5
    r = subprocess.run(_shard_cmd(cfg, kill_dir), capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert md5s(got) == ref
    keys = [s["__key__"] for t in sorted(got.glob("*.tar")) for s in wds.WebDataset(str(t), shardshuffle=False)]
    assert len(keys) == len(set(keys)) == 36
    assert not [p for p in got.iterdir() if ".tmp" in p.name]


def test_second_run_on_the_same_output_is_refused(rp_shards):
    """While another process holds the output folder, a build refuses and names the holder."""
    cfg_path, out = rp_shards
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time\nfrom augment.io.lock import OutputLock\n"
         f"with OutputLock({str(out)!r}, 'test holder'):\n    print('held', flush=True)\n    time.sleep(30)\n"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "random_phoneme"])
        assert r.exit_code == 1 and str(holder.pid) in r.output and "test holder" in r.output, r.output
    finally:
        holder.kill()
        holder.wait()
    # the holder died without releasing: the next run takes the stale lock over
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "random_phoneme"])
    assert r.exit_code == 0, r.output


def test_shards_verify_cli_reports_a_truncated_shard(rp_shards, tmp_path):
    import shutil

    _, out = rp_shards
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    r = CliRunner().invoke(main, ["shards", "verify", str(copy), "--decode"])
    assert r.exit_code == 0 and "OK" in r.output, r.output
    tar = copy / "train-000000.tar"
    tar.write_bytes(tar.read_bytes()[: tar.stat().st_size // 2 + 100])
    r = CliRunner().invoke(main, ["shards", "verify", str(copy)])
    assert r.exit_code == 1 and "train-000000.tar" in r.output and "truncated" in r.output, r.output
