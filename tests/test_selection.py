"""Selection of the model-time settings on the user's own pairs (issue #20, augment/dsp/selection.py,
augment/stages/selection.py)."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from augment.constants import SELECT_FALLBACK, SELECT_MIN_FOLDS
from augment.dsp import fidelity
from augment.dsp.selection import (
    PAPER_CANDIDATE,
    FoldScore,
    candidate_grid,
    candidate_name,
    candidate_table,
    choose,
    fold_score,
    recorded_pair,
)

from conftest import write_config

FS = 16000


def _pair(seed=0, n=FS * 3, noise=0.3):
    """An outer signal, a coherent in-ear part (a fixed low-pass) and the in-ear signal with noise."""
    from scipy.signal import butter, sosfilt

    rng = np.random.default_rng(seed)
    env = np.repeat(rng.uniform(0.2, 1.0, n // 800 + 1), 800)[:n]
    xo = rng.standard_normal(n) * env
    coh = sosfilt(butter(4, 1500, fs=FS, output="sos"), xo)
    inc = sosfilt(butter(4, 1500, fs=FS, output="sos"), rng.standard_normal(n) * env)
    return xo, coh, coh + noise * inc, lambda g, s: coh + g * sosfilt(butter(4, 1500, fs=FS, output="sos"),
                                                                        np.random.default_rng(s).standard_normal(n) * env)


def test_candidate_grid_holds_the_papers_chain_first_and_fixed_keys_fixed():
    grid = candidate_grid()
    assert grid[0] == PAPER_CANDIDATE, grid[0]
    # 3 estimators x coherence x high band x 2 alphas, and the 8 coherence-matched least-squares /
    # guarded ones with the envelope-following incoherent part (issue #20)
    assert len(grid) == len({candidate_name(c) for c in grid}) == 24 + 8, "candidates must be distinct"
    assert all(c["coherence_matched"] and c["estimator"] != "power-matched" for c in grid if c.get("envelope"))
    fixed = candidate_grid({"alpha": 0.25, "estimator": "guarded"})
    assert {c["alpha"] for c in fixed} == {0.25} and {c["estimator"] for c in fixed} == {"guarded"}, fixed
    assert len(fixed) == 4 + 2, "coherence_matched x high_band (x envelope with coherence) remain free"
    one = candidate_grid({"envelope": 0.5})
    assert len(one) == 24 and all(c.get("envelope") == 0.5 for c in one
                                   if c["coherence_matched"] and c["estimator"] != "power-matched")
    assert len(candidate_grid({"envelope": 0.0})) == 24 and not any(c.get("envelope") for c in candidate_grid({"envelope": 0.0}))


def test_fold_score_equals_the_fidelity_measures():
    xo, _, xi, make = _pair()
    y = make(0.1, 5)
    pair = recorded_pair(xi, xo, FS)
    s = fold_score(pair, y)
    assert s.lsd_db == pytest.approx(fidelity.log_spectral_distance(xi, y, xo, FS), rel=1e-9)
    lev = fidelity.octave_level_errors(xi, y, xo, FS)
    sim, rec = fidelity.octave_coherence(xo, y, xo, FS), fidelity.octave_coherence(xo, xi, xo, FS)
    bands = (125.0, 250.0, 500.0, 1000.0, 2000.0)
    assert s.msc_dev == pytest.approx(np.mean([abs(sim[c] - rec[c]) for c in bands]), rel=1e-9)
    assert s.level_db == pytest.approx(np.mean([min(abs(lev[c]), 20.0) for c in bands + (4000.0,)]), rel=1e-9)


@pytest.mark.parametrize("noise", [0.6, 1.0])
def test_criterion_prefers_the_right_incoherent_part_over_none_and_over_too_much(noise):
    """A simulation with the recording's amount of incoherent energy (another draw) beats a
    too-coherent one (the coherent part alone) and a noise-filled one (3x the amplitude), where
    LSD alone prefers the too-coherent one (an independent draw doubles the error in the dips).
    Recorded outer<->in-ear MSC here 0.7 (0.6) and 0.5 (1.0); at 0.3 (MSC 0.92) right and none tie
    within 0.02 dB: the criterion does not decide where the recording is nearly coherent."""
    xo, coh, xi, make = _pair(noise=noise)
    pair = recorded_pair(xi, xo, FS)
    right, none, filled = fold_score(pair, make(noise, 7)), fold_score(pair, coh), fold_score(pair, make(3 * noise, 7))
    assert none.lsd_db < right.lsd_db, "the case the MSC term is for: LSD alone picks the too-coherent one"
    assert right.criterion_db < none.criterion_db, (right, none)
    assert right.criterion_db < filled.criterion_db, (right, filled)
    assert none.msc_dev > right.msc_dev and filled.msc_dev > right.msc_dev, (right, none, filled)


def test_choose_falls_back_with_too_few_folds_and_says_so():
    table = candidate_table({"u1": {candidate_name(PAPER_CANDIDATE): FoldScore(5.0, 0.1, 1.0, 0.2)}},
                            [PAPER_CANDIDATE])
    setting, reason, decided = choose(table, SELECT_MIN_FOLDS - 1, {"alpha": 0.25})
    assert not decided
    assert setting == dict(SELECT_FALLBACK, alpha=0.25), "fallback: the documented setting, fixed keys kept"
    assert "too little data" in reason and f"{SELECT_MIN_FOLDS - 1} held-out fold" in reason, reason


def test_choose_takes_the_lowest_mean_criterion_and_reports_the_spread():
    a = dict(PAPER_CANDIDATE)
    b = dict(PAPER_CANDIDATE, coherence_matched=True)
    folds = {f"u{i}": {candidate_name(a): FoldScore(5.0 + i, 0.2, 1.0, 0.3),
                       candidate_name(b): FoldScore(6.0 + i, 0.05, 1.0, 0.1)} for i in range(3)}
    table = candidate_table(folds, [a, b])
    assert table[0]["lsd_se_db"] == pytest.approx(np.std([5, 6, 7], ddof=1) / np.sqrt(3))
    setting, reason, decided = choose(table, 3)
    # J(a) = 6 + 2 + 0.5 = 8.5, J(b) = 7 + 0.5 + 0.5 = 8.0: b wins though its LSD is 1 dB higher
    assert decided and setting == b, (setting, reason)
    assert "the paper's chain: 8.50 dB" in reason, reason


def test_config_records_explicit_keys_and_rejects_a_bad_select(tmp_path):
    from augment.config import ConfigError, load_config
    from augment.stages.selection import fixed_keys

    p = tmp_path / "c.toml"
    p.write_text("[simulate]\nalpha = 0.25\n[estimate]\nselect = \"auto\"\n")
    cfg = load_config(p, {"estimate": {"estimator": "power-matched"}})
    assert fixed_keys(cfg.explicit, cfg.estimate, cfg.simulate) == {"alpha": 0.25, "estimator": "power-matched"}
    p.write_text("[estimate]\nselect = \"sometimes\"\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert str(p) in str(e.value) and "select" in str(e.value) and "auto" in str(e.value), str(e.value)


def test_shard_hash_ignores_select_but_not_what_it_chose():
    from augment.config import Config
    from augment.stages.shards import shard_config_hash

    base = Config()
    off = base.replace(estimate={"select": "off"})
    assert shard_config_hash(base) == shard_config_hash(off), "select itself must not change the shards"
    assert shard_config_hash(base) != shard_config_hash(base.replace(simulate={"coherence_matched": False}))


@pytest.fixture(scope="module")
def selected(toy_root, tmp_path_factory):
    from augment.cli import main

    root = tmp_path_factory.mktemp("sel")
    cfg = write_config(root / "sel.toml", toy_root, "sel", estimate={"select": "auto"}, simulate={"alpha": 0.5})
    cfg.write_text(cfg.read_text().replace(str(toy_root / "work" / "sel"), str(root / "work")).replace(
        str(toy_root / "models" / "sel.h5"), str(root / "sel.h5")))
    r = CliRunner().invoke(main, ["models", "build", "--config", str(cfg)])
    return cfg, root / "sel.h5", r


def test_models_build_selects_prints_and_stores_the_table(selected):
    from augment.io.model_store import load_models

    cfg, h5, r = selected
    assert r.exit_code == 0, r.output
    meta = load_models(h5).meta
    from augment.dsp.selection import selection_of

    sel = selection_of(meta)
    assert sel is not None, f"{h5}: no device_selection stored"
    assert sel["decided"] and sel["fixed"] == {"alpha": 0.5}, sel["reason"]
    assert len(sel["table"]) == 12 + 4 and all(row["setting"]["alpha"] == 0.5 for row in sel["table"]), \
        "the pipeline's alpha is explicit: every candidate keeps it"
    # toy: 3 train talkers x 2 utterances: 6 leave-one-utterance-out and 3 leave-one-talker-out folds
    assert len(sel["folds"]) == 9, sel["folds"]
    best = min(sel["table"], key=lambda row: row["criterion_db"])
    assert sel["chosen"] == best["setting"]
    ch = sel["chosen"]
    assert meta["estimator"] == ch["estimator"], "the file's RTFs are the chosen estimator's"
    assert {k: meta["simulate"][k] for k in ("coherence_matched", "high_band", "alpha")} == \
        {k: ch[k] for k in ("coherence_matched", "high_band", "alpha")}
    assert f"selection: {candidate_name(ch)}" in r.output and "reason: lowest mean criterion" in r.output, r.output
    ins = CliRunner().invoke(__import__("augment.cli", fromlist=["main"]).main, ["models", "inspect", str(h5)])
    assert ins.exit_code == 0 and f"selection: {candidate_name(ch)}" in ins.output, ins.output
    assert ins.output.count(" ± ") >= 2 * len(sel["table"]), "every candidate with its spread"
    # a rerun with nothing to do states the choice in two lines, not the whole table again
    again = CliRunner().invoke(__import__("augment.cli", fromlist=["main"]).main, ["models", "build", "--config", str(cfg)])
    assert again.exit_code == 0 and "up to date, nothing to do" in again.output, again.output
    assert f"selection: {candidate_name(ch)}" in again.output and "  candidate" not in again.output, again.output
    assert f"ovaug models inspect {h5}" in again.output, again.output


def test_shards_use_the_selected_settings(selected):
    from augment.config import load_config
    from augment.io.model_store import load_models
    from augment.stages.selection import effective_config

    cfg_path, h5, _ = selected
    cfg = load_config(cfg_path)
    from augment.dsp.selection import selection_of

    ch = selection_of(load_models(h5).meta)["chosen"]
    eff = effective_config(cfg, load_models(h5))
    assert (eff.estimate.estimator, eff.simulate.coherence_matched, eff.simulate.high_band, eff.simulate.alpha) == \
        (ch["estimator"], ch["coherence_matched"], ch["high_band"], ch["alpha"])
    assert eff.simulate.incoherent_envelope == ch.get("envelope", 0.0), "β as chosen (absent: 0)"
    off = cfg.replace(estimate={"select": "off"})
    assert effective_config(off, load_models(h5)) is off, "select = off: the configuration as written"


def test_select_off_stores_no_selection_and_the_configured_settings(toy_models):
    from augment.io.model_store import load_models

    meta = load_models(toy_models["auto"][2].output).meta
    from augment.dsp.selection import selection_of

    assert selection_of(meta) is None
    assert meta["estimator"] == "guarded" and meta["simulate"]["coherence_matched"] is True
