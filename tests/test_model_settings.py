"""The settings a model file was built with, and "the paper's chain" (issue #20).

`ovaug simulate` and `ovaug evaluate` take every model-time setting (resampler, high band,
coherence-matched part, label draw, alpha, estimator) from the model file unless overridden, and
"the paper's chain" means pipelines/paper.toml's whole [simulate]/[estimate] chain wherever it is said.
"""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from augment.cli import main
from augment.constants import MODEL_TIME_KEYS, PAPER_CHAIN
from conftest import REPO, write_config


def _paper_keys() -> dict:
    return {f"{sec}.{k}": v for sec, keys in PAPER_CHAIN.items() for k, v in keys.items()}


def test_paper_toml_and_makefile_paper_sets_are_the_whole_chain():
    """pipelines/paper.toml sets every key of PAPER_CHAIN to its value, and the Makefile's
    PAPER_SETS (the TAPS paper run) sets all of them: the high band, resampler and label draw
    alone were not the paper's chain (the coherence-matched part and the guarded estimator stayed)."""
    paper = tomllib.loads((REPO / "pipelines" / "paper.toml").read_text())
    for key, value in _paper_keys().items():
        sec, k = key.split(".")
        assert paper.get(sec, {}).get(k) == value, f"pipelines/paper.toml: [{sec}] {k} must be {value!r}"
    text = (REPO / "Makefile").read_text().replace("\\\n", " ")
    line = next(ln for ln in text.splitlines() if ln.startswith("PAPER_SETS"))
    sets = dict(re.findall(r"--set (\S+?)=(\S+)", line))
    want = {k: (str(v).lower() if isinstance(v, bool) else str(v)) for k, v in _paper_keys().items()}
    assert sets == want, f"Makefile PAPER_SETS: {sets} is not the paper's chain {want}"


def _build(toy_root, tmp_path, name, **simulate):
    from augment.config import load_config
    from augment.stages.pipeline import build_models

    # own work folder (another resampler re-makes the 5 kHz copies), ground-truth labels (fast)
    cfg_path = write_config(tmp_path / f"{name}.toml", toy_root, name, simulate=simulate, align={"backend": "manifest"},
                            pipeline={"work_dir": str(tmp_path / "work" / name)},
                            estimate={"output": str(tmp_path / f"{name}.h5")})
    rep = build_models(load_config(cfg_path), echo=lambda *a: None)
    return cfg_path, Path(rep.output), rep.rebuilt


def test_model_file_records_its_settings_and_a_change_rebuilds_it(toy_models, toy_root, tmp_path):
    from augment.io.model_store import load_models

    _, path, _ = _build(toy_root, tmp_path, "m", coherence_matched=False, random_labels="all", alpha=0.25)
    rec = load_models(path).meta["simulate"]
    assert set(rec) == set(MODEL_TIME_KEYS), rec
    assert rec == {"resampler": "sharp", "high_band": True, "coherence_matched": False,
                   "random_labels": "all", "alpha": 0.25, "incoherent_envelope": 0.5}
    _, _, rebuilt = _build(toy_root, tmp_path, "m", coherence_matched=False, random_labels="all", alpha=0.25)
    assert not rebuilt, "unchanged settings must not rebuild the model file"
    _, path, rebuilt = _build(toy_root, tmp_path, "m", coherence_matched=True, random_labels="all", alpha=0.25)
    assert rebuilt and load_models(path).meta["simulate"]["coherence_matched"] is True, \
        "a model file must not keep recording settings it was not built with"


def _spy_simulate(monkeypatch, toy_root, tmp_path, pick):
    """``(seen, run)``: ``ovaug simulate`` of the toy's first speech file with ``simulate_inear``
    spied on (``pick(kwargs)`` of every call goes to ``seen``); ``run(models, *options)`` invokes it."""
    import augment.stages.simulate_file as sf_mod

    seen = []
    real = sf_mod.simulate_inear

    def spy(*a, **kw):
        seen.append(pick(kw))
        return real(*a, **kw)

    monkeypatch.setattr(sf_mod, "simulate_inear", spy)
    rec = json.loads((toy_root / "toy" / "speech.jsonl").read_text().splitlines()[0])
    src = toy_root / "toy" / rec["source"]

    def run(models, *options, out="o.wav"):
        return CliRunner().invoke(main, ["simulate", str(src), str(tmp_path / out), "--models", str(models), *options])

    return seen, run


def test_simulate_takes_the_model_files_settings_unless_overridden(toy_models, toy_root, tmp_path, monkeypatch):
    """A model file built with resampler scipy-default: `ovaug simulate` used `sharp` whatever
    the file said (issue #20); now the file's, or the option's when given, and it says which."""
    _, path, _ = _build(toy_root, tmp_path, "scipy", resampler="scipy-default", high_band=False,
                        coherence_matched=False)
    seen, run = _spy_simulate(monkeypatch, toy_root, tmp_path, lambda kw: {
        "resampler": kw["resampler"], "hb": kw["hb_rtf"] is not None, "inc": kw["incoherent"] is not None})
    r = run(path, "--technique", "speech_independent_averaged")
    assert r.exit_code == 0, r.output
    assert seen[-1] == {"resampler": "scipy-default", "hb": False, "inc": False}, seen
    assert 'resampler "scipy-default" (model file)' in r.output and "high_band false (model file)" in r.output
    r = run(path, "--resampler", "sharp", "--high-band", "--technique", "speech_independent_averaged")
    assert r.exit_code == 0, r.output
    assert seen[-1] == {"resampler": "sharp", "hb": True, "inc": False}, seen
    assert 'resampler "sharp" (option)' in r.output
    help_text = " ".join(CliRunner().invoke(main, ["simulate", "--help"]).output.split())
    assert help_text.count("[default: the model file's]") >= 5, help_text
    assert "--no-high-band: the paper's chain" not in help_text


def test_incoherent_envelope_is_a_model_time_setting(toy_models, toy_root, tmp_path, monkeypatch):
    """β ([simulate] incoherent_envelope) is recorded in the model file; `ovaug simulate` takes it
    from there (not the [simulate] default), --incoherent-envelope overrides it, a β outside 0..1 is
    refused before anything is written, and `ovaug evaluate`'s +coherence rows use the file's β."""
    import augment.stages.evaluate as ev
    from augment.io.model_store import load_models

    _, path, _ = _build(toy_root, tmp_path, "beta", coherence_matched=True, incoherent_envelope=0.2)
    assert load_models(path).meta["simulate"]["incoherent_envelope"] == 0.2
    seen, run = _spy_simulate(monkeypatch, toy_root, tmp_path, lambda kw: kw["incoherent"])
    r = run(path, "--technique", "speech_independent_averaged")
    assert r.exit_code == 0, r.output
    assert "incoherent_envelope 0.2 (model file)" in r.output, r.output
    mod = load_models(path).model(None)
    assert seen[-1].envelope == 0.2
    np.testing.assert_array_equal(seen[-1].v_sd, mod.incoherent(0.2).v_sd)
    r = run(path, "--incoherent-envelope", "0.9", "--technique", "speech_independent_averaged")
    assert r.exit_code == 0 and "incoherent_envelope 0.9 (option)" in r.output, r.output
    assert seen[-1].envelope == 0.9
    np.testing.assert_array_equal(seen[-1].v_sd, mod.incoherent(0.9).v_sd)
    bad = tmp_path / "bad.wav"
    r = run(path, "--incoherent-envelope", "1.5", out="bad.wav")
    assert r.exit_code != 0 and "--incoherent-envelope: 1.5 is outside 0..1" in r.output and not bad.exists(), r.output
    from augment.config import load_config

    variants = ev.estimator_variants(load_models(path), ("guarded+coherence",), load_config(
        write_config(tmp_path / "cfg.toml", toy_root, "beta", simulate={"incoherent_envelope": 0.7})))
    assert variants[0][1].envelope == 0.2, "the file's β, not the configuration's"


def test_evaluate_simulates_with_the_model_files_settings(toy_models, toy_root, tmp_path, monkeypatch):
    """evaluate_models takes resampler, high band and label draw from the model file, not from a
    configuration that says otherwise; the report's chain says whether that is the paper's."""
    import augment.stages.evaluate as ev
    from augment.config import load_config
    from augment.io.model_store import load_models
    from augment.stages.common import inventory_for, load_recordings

    _, path, _ = _build(toy_root, tmp_path, "ev", resampler="scipy-default", high_band=False, random_labels="all")
    models = load_models(path)
    cfg = load_config(write_config(tmp_path / "other.toml", toy_root, "ev", align={"backend": "manifest"},
                                   pipeline={"work_dir": str(tmp_path / "work" / "ev")}))  # sharp, high band, seen
    seen = []
    real = ev.simulate_inear

    def spy(*a, **kw):
        seen.append((kw["resampler"], kw["hb_rtf"] is not None, kw["label_pool"] is not None))
        return real(*a, **kw)

    monkeypatch.setattr(ev, "simulate_inear", spy)
    records, _, _ = load_recordings(cfg)
    test = [r for r in records if r.split != "train"][:1]
    ev.evaluate_models(cfg, Path(cfg.pipeline.work_dir), models, test, inventory_for(cfg), "talker", (),
                       shuffled=False)
    assert seen and set(seen) == {("scipy-default", False, False)}, set(seen)
    chain = ev.chain_settings(models)
    assert chain["paper_chain"] and "the paper's whole chain" in ev.chain_note(chain)
    sharp = ev.chain_settings(load_models(toy_models["auto"][2].output))
    assert not sharp["paper_chain"] and "not the paper's chain" in ev.chain_note(sharp)


@pytest.mark.parametrize("paper", [False, True])
def test_evaluate_report_calls_rows_the_paper_chain_only_when_they_are(paper, toy_models, toy_root, tmp_path):
    sets = [] if not paper else [a for k, v in _paper_keys().items()
                                 for a in ("--set", f"{k}={str(v).lower() if isinstance(v, bool) else v}")]
    cfg = toy_models["gt"][0] if not paper else write_config(
        tmp_path / "p.toml", toy_root, "paperchain", align={"backend": "manifest"},
        estimate={"output": str(tmp_path / "p.h5")}, pipeline={"work_dir": str(tmp_path / "work")})
    out = tmp_path / "ev"
    r = CliRunner().invoke(main, ["-q", "evaluate", "--config", str(cfg), "--out", str(out), *sets])
    assert r.exit_code == 0, r.output
    rep = json.loads((out / "fidelity.json").read_text())
    md = (out / "fidelity.md").read_text()
    assert rep["chain"]["paper_chain"] is paper, rep["chain"]
    assert "paper's least squares" not in md
    if paper:
        assert "the paper's whole chain" in md and rep["resampler"] == "scipy-default" and not rep["high_band"]
        assert np.isfinite(rep["summary"]["speech_dependent_averaged"]["lsd_db"])
    else:
        assert "not the paper's chain" in md and rep["chain"]["source"]["resampler"] == "model file"
