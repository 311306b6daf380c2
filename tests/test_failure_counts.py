"""The closing "N inputs skipped" line counts the skips of this run, not every entry ever logged."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from click.testing import CliRunner

from augment.cli import main
from augment.stages.common import Failures, run_failures

from conftest import write_config


@pytest.fixture
def corpus(toy_root, tmp_path):
    shutil.copytree(toy_root / "toy", tmp_path / "toy")
    cfg = write_config(tmp_path / "ft.toml", tmp_path, "ft", pipeline={"fault_tolerant": True, "max_failure_rate": 0.2})
    return tmp_path, cfg


def build(cfg):
    r = CliRunner().invoke(main, ["models", "build", "--config", str(cfg)])
    assert r.exit_code == 0, r.output
    assert "Traceback" not in r.output
    return r.output


def test_clean_rerun_reports_no_stale_skips(corpus, toy_root):
    root, cfg = corpus
    bad = root / "toy" / "recordings" / "t01" / "t01_u00_outer.flac"
    bad.write_bytes(np.random.default_rng(0).bytes(5000))
    out = build(cfg)
    assert "1 inputs skipped (1 downsample)" in out, out
    out = build(cfg)  # the bad file is still there: skipped again in this run, logged once
    assert "1 inputs skipped (1 downsample)" in out, out
    log = root / "work" / "ft" / "failures.jsonl"
    entries = [json.loads(line) for line in log.read_text().splitlines()]
    assert len(entries) == 1 and entries[0]["id"] == "t01_u00" and entries[0]["stage"] == "downsample"
    assert set(entries[0]) >= {"id", "stage", "file", "error", "message"}

    shutil.copy(toy_root / "toy" / "recordings" / "t01" / "t01_u00_outer.flac", bad)  # fixed
    out = build(cfg)
    assert "skipped" not in out, out
    assert len(log.read_text().splitlines()) == 1  # the log keeps the earlier run's entry


def test_failures_register_once_per_run(tmp_path):
    log = tmp_path / "failures.jsonl"
    a = Failures("downsample", log, fault_tolerant=True, run="run-a")
    b = Failures("downsample", log, fault_tolerant=True, run="run-b")
    err = ValueError("bad")
    a.record("x", "x.flac", err)
    a.record("x", "x.flac", err)
    Failures("align", log, fault_tolerant=True, run="run-a").record("y", "y.flac", err)
    b.record("x", "x.flac", err)
    assert [(e["id"], e["stage"]) for e in run_failures("run-a")] == [("x", "downsample"), ("y", "align")]
    assert [e["id"] for e in run_failures("run-b")] == ["x"]
    assert run_failures("run-c") == [] and run_failures("") == []
    assert len(log.read_text().splitlines()) == 2  # x (once across runs) and y


def test_card_and_stats_count_the_inputs_skipped_in_the_run(corpus):
    """A speech file that cannot be read, with --fault-tolerant: the set is built without it and
    its dataset card and split stats say 1 skipped, as failures.jsonl does (issue #18: "failed 0")."""
    root, cfg = corpus
    (root / "toy" / "speech" / "c01_s00.flac").write_bytes(np.random.default_rng(1).bytes(5000))
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg), "--technique", "lowpass",
                                  "--set", "align.backend=manifest"])
    assert r.exit_code == 0, r.output
    assert "1 inputs skipped (1 downsample)" in r.output, r.output
    log = [json.loads(line) for line in (root / "work" / "ft" / "failures.jsonl").read_text().splitlines()]
    assert [(e["id"], e["stage"]) for e in log] == [("c01_s00", "downsample")], log
    out = root / "shards" / "ft" / "lowpass"
    card = (out / "README.md").read_text()
    assert "Skipped inputs (`--fault-tolerant`): 1 in the run that wrote this card (1 downsample)" in card, card
    assert f"listed in `{(root / 'work' / 'ft' / 'failures.jsonl').as_posix()}`" in card
    for split in ("train", "val"):
        st = json.loads((out / f".{split}-stats.json").read_text())
        assert st["skipped_inputs"] == {"total": 1, "by_stage": {"downsample": 1}}, st
    samples = sum(json.loads((out / f".{s}-stats.json").read_text())["samples"] for s in ("train", "val"))
    assert samples == 11  # 12 toy speech utterances, one skipped

    shutil.copy(root / "toy" / "speech" / "c01_s01.flac", root / "toy" / "speech" / "c01_s00.flac")  # "fixed"
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg), "--technique", "lowpass",
                                  "--set", "align.backend=manifest"])
    assert r.exit_code == 0, r.output
    card = (out / "README.md").read_text()
    assert "Skipped inputs (`--fault-tolerant`): 0 in the run that wrote this card" in card, card
    assert json.loads((out / ".train-stats.json").read_text())["skipped_inputs"]["total"] == 0


def test_the_failure_log_names_the_file_at_fault(corpus):
    """The audit: NaNs in the in-ear file were logged with the outer file as "file"."""
    import soundfile as sf

    root, cfg = corpus
    bad = root / "toy" / "recordings" / "t01" / "t01_u00_inear.flac"
    x, fs = sf.read(bad)
    x[100:200] = 0.5
    sf.write(bad.with_suffix(".wav"), np.where(np.arange(len(x)) == 150, np.nan, x), fs, subtype="FLOAT")
    bad.unlink()
    manifest = root / "toy" / "recordings.jsonl"
    manifest.write_text(manifest.read_text().replace("t01_u00_inear.flac", "t01_u00_inear.wav"))
    out = build(cfg)
    assert "1 inputs skipped (1 downsample)" in out, out
    [entry] = [json.loads(line) for line in (root / "work" / "ft" / "failures.jsonl").read_text().splitlines()]
    assert entry["file"] == str(bad.with_suffix(".wav")) and "NaN" in entry["message"], entry
