"""The user's own data: a config schema checked at load time, explicit inputs, outputs named
after the pipeline that are never clobbered, one error base, and `ovaug check`."""

from __future__ import annotations

import hashlib
import importlib
import inspect
import os
import pkgutil
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

import augment
from augment.cli import main
from augment.config import load_config
from augment.errors import OvaugError

from conftest import write_config


def run(args):
    r = CliRunner().invoke(main, args)
    assert "Traceback" not in r.output, r.output
    return r


def tree(root: Path) -> dict:
    """Every file below ``root`` with its md5 (to show that nothing was written or changed)."""
    return {str(p.relative_to(root)): hashlib.md5(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


# --- the config schema ------------------------------------------------------------------------

BAD = [
    ("pipeline", "workers = 0", "workers = 0", "≥ 1, or -1"),
    ("pipeline", "seed = 1.5", "seed = 1.5", "an integer"),
    ("pipeline", 'name = "a/b"', "name = 'a/b'", "names output folders"),
    ("pipeline", "max_failure_rate = 1.5", "max_failure_rate = 1.5", "≤ 1"),
    ("shards", "val_fraction = 2.0", "val_fraction = 2.0", "< 1"),
    ("shards", "val_fraction = -1.0", "val_fraction = -1.0", "≥ 0"),
    ("shards", "max_count = 0", "max_count = 0", "≥ 1"),
    ("shards", "max_bytes = 1", "max_bytes = 1", "cannot hold one sample"),
    ("shards", 'format = "wav"', "format = 'wav'", "'flac24', 'npy'"),
    ("mix", "segment_seconds = 100", "segment_seconds = 100", "≤ 30"),
    ("mix", "segment_seconds = 0", "segment_seconds = 0", "≥ 0.1"),
    ("mix", "snr_min_db = 30", "snr_min_db = 30", "minimum must be ≤ the maximum"),
    ("mix", 'test_snrs_db = ["a"]', "test_snrs_db = ['a']", "list of numbers"),
    ("simulate", "alpha = 1.0", "alpha = 1.0", "< 1"),
    ("simulate", 'technique = "magic"', "technique = 'magic'", "one of"),
    ("align", 'backend = "whisper"', "backend = 'whisper'", "one of"),
]


@pytest.mark.parametrize("section,line,shown,allowed", BAD, ids=[b[1] for b in BAD])
def test_config_schema_names_file_key_value_and_range(tmp_path, monkeypatch, section, line, shown, allowed):
    monkeypatch.chdir(tmp_path)
    cfg = tmp_path / "mine.toml"
    cfg.write_text(f"[{section}]\n{line}\n")
    before = tree(tmp_path)
    for cmd in (["models", "build"], ["shards", "build", "--set", "test"], ["check"]):
        r = run([*cmd, "--config", str(cfg)])
        assert r.exit_code == 1, r.output
        assert f"{cfg}: [{section}] {shown}" in r.output, r.output
        assert allowed in r.output, r.output
        assert len(r.output.strip().splitlines()) == 1, r.output
    assert tree(tmp_path) == before  # nothing generated, nothing written


@pytest.mark.parametrize("opt,key", [(["--workers", "0"], "--workers 0 ([pipeline] workers)"),
                                     (["--seed", "-2"], "--seed -2 ([pipeline] seed)"),
                                     (["--alpha", "2"], "--alpha 2.0 ([simulate] alpha)")])
def test_bad_command_line_values_are_one_line(tmp_path, monkeypatch, opt, key):
    monkeypatch.chdir(tmp_path)
    r = run(["shards", "build", *opt])
    assert r.exit_code == 1 and f"command line: {key} is not allowed" in r.output, r.output
    assert not any(tmp_path.iterdir())


def test_good_config_values_still_load():
    cfg = load_config(None, {"pipeline": {"workers": -1, "seed": 7}, "mix": {"snr_min_db": 0.0, "snr_max_db": 0.0}})
    assert cfg.pipeline.workers == -1 and cfg.mix.snr_min_db == cfg.mix.snr_max_db


# --- explicit inputs --------------------------------------------------------------------------


def test_a_non_toy_pipeline_must_name_every_source(tmp_path, monkeypatch, toy_root):
    """An unset noise / hrtf / speech used to mean '.', scanning the virtualenv and work/."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "stray.wav").write_bytes(b"")  # would have been picked up as noise from '.'
    cfg = tmp_path / "own.toml"
    cfg.write_text(f'[corpus]\ntoy = false\nrecordings = "{toy_root}/toy/recordings.jsonl"\n'
                   f'speech = "{toy_root}/toy/speech.jsonl"\nhrtf = "{toy_root}/toy/hrtf"\n')
    r = run(["shards", "build", "--config", str(cfg), "--technique", "lowpass"])
    assert r.exit_code == 1, r.output
    assert f"{cfg}: [corpus] noise is not set" in r.output, r.output
    assert not list(tmp_path.glob("shards/**/*.tar"))
    r = run(["check", "--config", str(cfg)])
    assert r.exit_code == 1 and "[corpus] noise is not set" in r.output, r.output
    cfg.write_text("[corpus]\ntoy = false\n")
    r = run(["check", "--config", str(cfg)])
    for key in ("recordings", "speech", "noise", "hrtf"):
        assert f"[corpus] {key} is not set" in r.output, r.output
    assert r.exit_code == 1
    r = run(["models", "build", "--config", str(cfg)])
    assert r.exit_code == 1 and "[corpus] recordings is not set" in r.output, r.output
    assert not (tmp_path / "work").exists() and not (tmp_path / "models").exists()


def test_a_folder_given_as_a_manifest_gets_the_command_that_makes_one(tmp_path, toy_root):
    rec, sp = toy_root / "toy" / "recordings", toy_root / "toy" / "speech"
    cfg = tmp_path / "own.toml"
    cfg.write_text(f'[corpus]\ntoy = false\nrecordings = "{rec}"\nspeech = "{sp}"\n'
                   f'noise = "{toy_root}/toy/noise"\nhrtf = "{toy_root}/toy/hrtf"\n')
    r = run(["check", "--config", str(cfg)])
    assert r.exit_code == 1, r.output
    assert f"{rec}: is a folder, but [corpus] recordings names the JSONL manifest" in r.output, r.output
    assert f"`ovaug manifest paired {rec} {rec}.jsonl`" in r.output and f"`ovaug manifest speech {sp} {sp}.jsonl`" in r.output
    r = run(["models", "build", "--config", str(cfg)])
    assert r.exit_code == 1 and f"{rec}: is a folder" in r.output and "ovaug manifest paired" in r.output, r.output


# --- outputs named after the pipeline, never clobbered -----------------------------------------


def test_outputs_are_named_after_the_pipeline(tmp_path):
    named = tmp_path / "whatever.toml"
    named.write_text('[pipeline]\nname = "dev1"\n')
    stem = tmp_path / "mine.toml"
    stem.write_text("[pipeline]\nseed = 0\n")
    for path, name in ((named, "dev1"), (stem, "mine")):
        c = load_config(path)
        assert (c.pipeline.work_dir, c.estimate.output, c.shards.out_dir) == (
            f"work/{name}", f"models/{name}.h5", f"shards/{name}")
    c = load_config(None, {"pipeline": {"seed": 3}})  # another toy corpus: never data/toy in place
    assert (c.corpus.toy_dir, c.estimate.output) == ("data/toy-seed3", "models/toy-seed3.h5")
    assert load_config(None).corpus.toy_dir == "data/toy"


def test_a_subset_gets_its_own_shard_folder(toy_models, toy_root):
    from augment.stages.pipeline import plan_set

    cfg_path = toy_models["gt"][0]
    full = plan_set(load_config(cfg_path), "lowpass", echo=lambda *a: None)
    sub = plan_set(load_config(cfg_path, {"estimate": {"talkers": 1}}), "lowpass", echo=lambda *a: None)
    assert full.out_dir.name == "lowpass" and sub.out_dir.name == "lowpass-T1-U0"


def test_outputs_made_from_other_recordings_are_refused(toy_models, toy_root, tmp_path):
    """Another pipeline writing to the same model file, work folder or shard folder is refused
    with both origins named; --force overwrites."""
    cfg_a = toy_models["gt"][0]
    a = load_config(cfg_a)
    model = Path(a.estimate.output)
    before = hashlib.md5(model.read_bytes()).hexdigest()
    # the same recordings under another path: other sources as far as the outputs know
    other = tmp_path / "other"
    shutil.copytree(toy_root / "toy", other)
    cfg_b = write_config(tmp_path / "b.toml", tmp_path, "b", corpus={"toy": True, "toy_dir": str(other)},
                         align={"backend": "manifest"}, estimate={"output": str(model)})
    r = run(["models", "build", "--config", str(cfg_b)])
    assert r.exit_code == 1, r.output
    assert f"{model} was made by pipeline 'gt'" in r.output and "pipeline 'b'" in r.output, r.output
    assert str(other / "recordings.jsonl") in r.output and "--force" in r.output
    assert hashlib.md5(model.read_bytes()).hexdigest() == before
    # the same work folder
    cfg_c = write_config(tmp_path / "c.toml", tmp_path, "c", corpus={"toy": True, "toy_dir": str(other)},
                         pipeline={"work_dir": a.pipeline.work_dir})
    r = run(["models", "build", "--config", str(cfg_c)])
    assert r.exit_code == 1 and f"{a.pipeline.work_dir}/ was made by pipeline 'gt'" in r.output, r.output
    assert not (tmp_path / "models").exists()
    # --force overwrites (into a private model path, to leave the session's models alone)
    priv = tmp_path / "m.h5"
    shutil.copy(model, priv)
    cfg_d = write_config(tmp_path / "d.toml", tmp_path, "d", corpus={"toy": True, "toy_dir": str(other)},
                         align={"backend": "manifest"}, estimate={"output": str(priv)})
    assert run(["models", "build", "--config", str(cfg_d)]).exit_code == 1
    r = run(["models", "build", "--config", str(cfg_d), "--force"])
    assert r.exit_code == 0 and f"{priv}: written" in r.output, r.output
    assert r.output.count(f"overwriting (--force): {priv} was made by") == 1, r.output  # warned once, not twice
    assert run(["models", "build", "--config", str(cfg_d)]).exit_code == 0  # now it is d's


def test_shard_folders_record_their_sources(tmp_path):
    from augment.errors import OutputExistsError
    from augment.io.origin import claim_folder

    mine = {"pipeline": "a", "config": "a.toml", "sources": {"speech": "/x/speech.jsonl"}}
    claim_folder(tmp_path, mine)
    claim_folder(tmp_path, dict(mine, config="moved.toml"))  # same sources: a rerun
    theirs = {"pipeline": "b", "config": "b.toml", "sources": {"speech": "/y/speech.jsonl"}}
    with pytest.raises(OutputExistsError, match=r"made by pipeline 'a' \(moved.toml; speech /x/speech.jsonl\)"):
        claim_folder(tmp_path, theirs)
    claim_folder(tmp_path, theirs, force=True)
    with pytest.raises(OutputExistsError):
        claim_folder(tmp_path, mine)


# --- one error base ---------------------------------------------------------------------------


def test_every_error_class_of_the_package_derives_from_the_base():
    found = []
    for mod in pkgutil.walk_packages(augment.__path__, "augment."):
        if mod.name.endswith("_espeak_worker"):
            continue
        m = importlib.import_module(mod.name)
        for name, obj in vars(m).items():
            if inspect.isclass(obj) and issubclass(obj, Exception) and obj.__module__ == m.__name__:
                found.append(obj)
                assert issubclass(obj, OvaugError), f"{m.__name__}.{name} does not derive from OvaugError"
    assert len(found) >= 10


def test_programming_errors_keep_their_traceback(monkeypatch):
    import augment.stages.check as check

    def bug(cfg):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(check, "check_inputs", bug)
    r = CliRunner().invoke(main, ["check"])
    assert isinstance(r.exception, ZeroDivisionError)


def _unprivileged() -> list[str]:
    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        pytest.skip("running as root without setpriv: a read-only folder blocks nothing")
    return ["setpriv", "--bounding-set", "-dac_override,-dac_read_search", "--"]


@pytest.mark.parametrize("key,value", [("estimate", 'output = "ro/m.h5"'), ("pipeline", 'work_dir = "ro/work"'),
                                       ("shards", 'out_dir = "ro/shards"')])
def test_read_only_outputs_are_one_line(toy_root, tmp_path, key, value):
    (tmp_path / "ro").mkdir()
    shutil.copytree(toy_root / "toy", tmp_path / "data" / "toy")
    (tmp_path / "cfg.toml").write_text(f"[{key}]\n{value}\n[align]\nbackend = \"manifest\"\n")
    os.chmod(tmp_path / "ro", 0o555)
    try:
        cmd = [*_unprivileged(), sys.executable, "-m", "augment.cli",
               "shards" if key == "shards" else "models", "build", "--config", "cfg.toml"]
        if key == "shards":
            cmd += ["--technique", "lowpass"]
        p = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    finally:
        os.chmod(tmp_path / "ro", 0o755)
    out = p.stdout + p.stderr
    assert p.returncode == 1, out
    assert "Traceback" not in out and "permission denied" in out and "Error: ro/" in out, out
    assert not any((tmp_path / "ro").iterdir())


# --- ovaug check ------------------------------------------------------------------------------


def test_check_reports_inputs_and_writes_nothing(toy_root, tmp_path):
    cfg = write_config(tmp_path / "chk.toml", tmp_path, "chk", corpus={"toy": True, "toy_dir": str(toy_root / "toy")})
    before, toy_before = tree(tmp_path), tree(toy_root / "toy")
    r = run(["check", "--config", str(cfg)])
    assert r.exit_code == 0, r.output
    for text in ("10 pairs", "train 3 (t01, t02, t03)", "12 utterances", "took 4 files", "8 directions",
                 "measured in-ear receiver", "65 labels", "no problems found", "samples ("):
        assert text in r.output, (text, r.output)
    assert tree(tmp_path) == before and tree(toy_root / "toy") == toy_before
    # a broken input is a problem, with the file named, and exit status 1
    bad = tmp_path / "toy2"
    shutil.copytree(toy_root / "toy", bad)
    (bad / "noise" / "pink.wav").write_bytes(b"not audio at all")
    cfg2 = write_config(tmp_path / "chk2.toml", tmp_path, "chk2", corpus={"toy": True, "toy_dir": str(bad)})
    r = run(["check", "--config", str(cfg2)])
    assert r.exit_code == 1 and f"{bad / 'noise' / 'pink.wav'}: unreadable audio" in r.output, r.output


def test_check_takes_the_seed_as_the_builds_do(tmp_path, monkeypatch):
    """The toy corpus of another seed is its own folder: check --seed looks there (and writes nothing)."""
    monkeypatch.chdir(tmp_path)
    r = run(["check", "--seed", "3"])
    assert "data/toy-seed3: not generated yet" in r.output, r.output
    assert not any(tmp_path.iterdir())


def test_val_talkers_never_empty_the_train_split():
    from types import SimpleNamespace

    from augment.stages.shard_plan import val_talkers

    one = [SimpleNamespace(speaker="solo", id=f"u{i}", split="train") for i in range(5)]
    for seed in range(20):  # whatever the hash says, a single talker stays in train
        assert val_talkers(one, 0.99, seed) == set()
    many = [SimpleNamespace(speaker=f"s{i}", id=f"u{i}", split="train") for i in range(200)]
    val = val_talkers(many, 0.25, 0)
    assert 25 <= len(val) <= 75  # about a quarter, by talker
    assert len(val_talkers(many, 0.999999, 0)) == 199


# --- progress, logging, --set, shards plan (issue 11 items 4, 5, 8) ---------------------------


def test_progress_lines_when_not_on_a_terminal(toy_root, tmp_path):
    """Not on a terminal: one line per stage at the end (and every few seconds on long stages),
    counting items with a rate and an ETA, every stage named apart; -q silences them."""
    cfg_path = write_config(tmp_path / "pr.toml", tmp_path, "pr", corpus={"toy": True, "toy_dir": str(toy_root / "toy")},
                            align={"backend": "manifest"})
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "lowpass"])
    assert r.exit_code == 0, r.output
    for stage in ("downsample recordings:", "align recordings:", "estimate:", "downsample speech:",
                  "downsample noise:", "shards lowpass: "):
        lines = [ln for ln in r.output.splitlines() if ln.startswith(stage)]
        assert lines, (stage, r.output)
        line = lines[-1]  # a slow stage logs every few seconds before its closing line
        assert "(100 %)" in line and "/s, ETA" in line, line
    assert "shards lowpass: 12/12 samples" in r.output  # samples, not shard jobs
    r = CliRunner().invoke(main, ["-q", "shards", "build", "--config", str(cfg_path), "--technique", "lowpass",
                                  "--set", "mix.snr_max_db=20"])  # another SNR range: the shards are made again
    assert r.exit_code == 0 and "/s, ETA" not in r.output and "12 shards written" in r.output, r.output


def test_progress_counts_weights_and_logs_periodically(monkeypatch, caplog):
    import logging

    from augment.stages import progress
    from augment.stages.common import progress_map

    monkeypatch.setattr(progress, "LOG_INTERVAL_S", 0.0)
    logging.getLogger("ovaug.progress").setLevel(logging.INFO)
    with caplog.at_level(logging.INFO, logger="ovaug.progress"):
        out = list(progress_map(lambda x: x * 2, [1, 2, 3], 1, "twice", show=False, unit="samples", weights=[4, 4, 2]))
    assert out == [2, 4, 6]
    lines = [r.getMessage() for r in caplog.records if r.name == "ovaug.progress"]
    assert lines[0].startswith("twice: 4/10 samples (40 %)") and lines[-1].startswith("twice: 10/10 samples (100 %)")


def test_log_file_keeps_everything(toy_root, tmp_path):
    log = tmp_path / "run.log"
    cfg = write_config(tmp_path / "lf.toml", tmp_path, "lf", corpus={"toy": True, "toy_dir": str(toy_root / "toy")},
                       align={"backend": "manifest"})
    r = CliRunner().invoke(main, ["-q", "--log-file", str(log), "models", "build", "--config", str(cfg)])
    assert r.exit_code == 0, r.output
    text = log.read_text()
    assert "downsample recordings: 10/10 files" in text and "/s, ETA" not in r.output


def test_set_overrides_any_key_and_is_validated(tmp_path, monkeypatch):
    from augment.config import parse_assignment

    assert parse_assignment("mix.snr_min_db=-5") == ("mix", "snr_min_db", -5)
    monkeypatch.chdir(tmp_path)
    r = run(["check", "--set", "mix.snr_min_db=50"])
    assert r.exit_code == 1 and "command line: [mix] snr_min_db = 50 is above snr_max_db" in r.output, r.output
    r = run(["check", "--set", "mix.nope=1"])
    assert r.exit_code == 1 and "unknown key [mix] 'nope'" in r.output, r.output
    r = run(["check", "--set", "nonsense"])
    assert r.exit_code == 2 and "SECTION.KEY=VALUE" in r.output, r.output
    assert not any(tmp_path.iterdir())


def test_shards_plan_counts_without_building(toy_root, tmp_path):
    cfg = write_config(tmp_path / "plan.toml", tmp_path, "plan", corpus={"toy": True, "toy_dir": str(toy_root / "toy")})
    before = tree(tmp_path)
    r = run(["shards", "plan", "--config", str(cfg), "--technique", "random_phoneme",
             "--set", "mix.segment_seconds=4", "--set", "shards.max_count=5"])
    assert r.exit_code == 0, r.output
    assert "train: 8 samples, 32.0 s of audio, 8 shards" in r.output and "val: 4 samples" in r.output, r.output
    assert "ms per sample (median of 3 in-memory renders" in r.output, r.output
    r = run(["shards", "plan", "--config", str(cfg), "--test"])
    assert r.exit_code == 0 and "test: 10 samples" in r.output, r.output  # 2 test pairs x 5 test SNRs
    assert tree(tmp_path) == before
    assert not (tmp_path / "models").exists() and not (tmp_path / "work").exists()


def test_dask_progress_moves_as_results_complete():
    pytest.importorskip("distributed", reason="the dask backend needs the optional 'distributed' package")
    from augment.stages.common import Workers, _dask_results

    seen = []
    out = _dask_results(abs, [-3, -1, -2], Workers(1, "dask"), seen.append)
    assert out == [3, 1, 2] and sorted(seen) == [0, 1, 2]  # in input order; each completion reported


def test_align_language_is_the_default_of_records_without_one():
    from types import SimpleNamespace

    from augment.stages.align import align_items

    recs = [SimpleNamespace(id="a", text="hallo", language="", alignment=None),
            SimpleNamespace(id="b", text="hello", language="en", alignment=None)]
    items = align_items(recs, "fr")
    assert [i.language for i in items] == ["fr", "en"]
