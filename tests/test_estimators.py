"""Estimators for little data (shrinkage, power-matched) beside the paper's least squares."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from augment.cli import main
from augment.dsp.estimators import power_matched_rtf, shrinkage_rtf
from augment.io.model_store import load_models, save_models
from augment.dsp.models import RTFModelSet
from augment.dsp.rtf import accumulate_spectra, speech_dependent_rtf


def _sums(noise=0.0, seed=0, P=5, L=400):
    rng = np.random.default_rng(seed)
    Yo = rng.standard_normal((65, L)) + 1j * rng.standard_normal((65, L))
    labels = rng.integers(0, P - 1, L)  # the last label is never seen
    gains = np.array([1.0, 2.0, 0.5, 1.5, 1.0])[labels]
    Yi = Yo * gains + noise * (rng.standard_normal((65, L)) + 1j * rng.standard_normal((65, L)))
    return accumulate_spectra(Yo, Yi, labels, P)


def test_shrinkage_with_zero_weight_is_the_paper_estimate():
    s = _sums()
    H0 = shrinkage_rtf(s.cross, s.auto, s.frames, np.ones(65), 0.0)
    assert np.array_equal(H0, speech_dependent_rtf(s.cross, s.auto, s.frames)[0])


def test_shrinkage_weights_by_energy_and_unseen_labels_get_the_prior():
    s = _sums()
    prior = np.full(65, 3.0 + 0j)
    n = 10.0
    H = shrinkage_rtf(s.cross, s.auto, s.frames, prior, n)
    tau = n * s.auto.sum(0) / s.frames.sum()
    w = s.auto / (s.auto + tau)
    H_ls = s.cross / np.where(s.auto > 0, s.auto, 1)
    seen = s.frames > 0
    assert np.allclose(H[seen], (w * H_ls + (1 - w) * prior)[seen])
    assert np.allclose(H[~seen], prior)
    # fewer frames -> closer to the prior
    d = np.abs(H[seen] - prior).mean(1) / np.abs(H_ls[seen] - prior).mean(1)
    order = np.argsort(s.frames[seen])
    assert d[order[0]] < d[order[-1]]


def test_power_matched_keeps_level_where_least_squares_shrinks_it():
    clean, noisy = _sums(0.0), _sums(1.0)
    H_pm_clean = power_matched_rtf(clean.cross, clean.auto, clean.inear_auto, clean.frames)
    H_ls_clean = speech_dependent_rtf(clean.cross, clean.auto, clean.frames)[0]
    assert np.allclose(H_pm_clean[1:4], H_ls_clean[1:4])  # noise-free: identical
    H_pm = power_matched_rtf(noisy.cross, noisy.auto, noisy.inear_auto, noisy.frames)
    H_ls = speech_dependent_rtf(noisy.cross, noisy.auto, noisy.frames)[0]
    assert np.allclose(np.abs(H_pm[1:4]), np.sqrt(noisy.inear_auto[1:4] / noisy.auto[1:4]))
    assert np.all(np.abs(H_pm[1:4]) > np.abs(H_ls[1:4]))
    assert np.allclose(np.angle(H_pm[1:4]), np.angle(noisy.cross[1:4]))


def test_estimator_is_stored_and_used_after_loading(tmp_path):
    ms = RTFModelSet(("sil", "a", "b", "c", "d"), {"t": _sums(0.5)}).with_estimator(
        "shrinkage", n_prior_frames=5.0, prior="speech_independent")
    back = load_models(save_models(tmp_path / "m.h5", ms))
    assert back.estimator == {"name": "shrinkage", "n_prior_frames": 5.0, "prior": "speech_independent"}
    assert np.allclose(back.sd("t"), ms.sd("t"))
    assert not np.allclose(back.sd("t"), back.model_ls("t").sd)
    with pytest.raises(ValueError, match="unknown estimator"):
        ms.with_estimator("magic")


def test_evaluate_compares_estimators_and_sweeps_effort(toy_models, tmp_path):
    cfg = toy_models["auto"][0]
    out = tmp_path / "ev"
    r = CliRunner().invoke(main, ["evaluate", "--config", str(cfg), "--out", str(out),
                                  "--estimators", "least-squares,shrinkage,power-matched"])
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "fidelity.json").read_text())["summary"]
    for row in ("speech_dependent_averaged [shrinkage]", "speech_dependent_individual [power-matched]",
                "speech_dependent_averaged", "unprocessed", "lowpass"):
        assert row in summary and summary[row]["lsd_db"] > 0
    sw = tmp_path / "sweep"
    r = CliRunner().invoke(main, ["evaluate", "--config", str(cfg), "--out", str(sw),
                                  "--sweep-talkers", "1,3", "--sweep-utterances", "1"])
    assert r.exit_code == 0, r.output
    eff = json.loads((sw / "effort.json").read_text())
    assert [(p["axis"], p["value"]) for p in eff["points"]] == [("talkers", 1), ("talkers", 3), ("utterances", 1)]
    assert (sw / "effort.png").is_file()
    r = CliRunner().invoke(main, ["evaluate", "--config", str(cfg), "--estimators", "magic"])
    assert r.exit_code == 1 and "unknown estimator" in r.output
