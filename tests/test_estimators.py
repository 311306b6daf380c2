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


@pytest.mark.parametrize("estimator", ["guarded", "shrinkage"])
def test_talker_average_prior_derives_and_saves_without_recursion(estimator, tmp_path):
    """prior = "talker_average" for individual models: deriving a talker's model needs the talker
    average's RTFs, whose residuals need every talker's model; that recursed (issue #20)."""
    sums = {t: _sums(0.5, seed=i) for i, t in enumerate(("a", "b", "c"))}
    sums["b"].frames[2] = 0  # label 2 unseen by talker b: it takes the average's RTF (the prior)
    sums["b"].cross[2] = 0
    sums["b"].auto[2] = 0
    sums["b"].inear_auto[2] = 0
    ms = RTFModelSet(("sil", "a", "b", "c", "d"), sums).with_estimator(estimator, prior="talker_average")
    back = load_models(save_models(tmp_path / "m.h5", ms))  # derives every talker and the average
    avg = ms.model(None)
    assert np.allclose(back.sd("b"), ms.sd("b"))
    if estimator == "guarded":
        assert np.allclose(ms.sd("b")[2], avg.sd[2]), "an unseen label must take the guarded average's RTF"
    else:
        pooled = ms.pooled()
        assert np.allclose(ms.sd("b")[2], speech_dependent_rtf(pooled.cross, pooled.auto, pooled.frames)[0][2])
    si_prior = RTFModelSet(("sil", "a", "b", "c", "d"), sums).with_estimator(estimator, prior="speech_independent")
    assert not np.allclose(si_prior.sd("b")[2], ms.sd("b")[2]), "the prior setting must matter"


def test_models_build_with_talker_average_prior(toy_models, toy_root, tmp_path):
    """`ovaug models build` with [estimate] prior = "talker_average" and the guarded estimator
    (the default) writes a model file instead of a RecursionError."""
    from conftest import write_config

    cfg = write_config(tmp_path / "prior.toml", toy_root, "auto",
                       estimate={"prior": "talker_average", "output": str(tmp_path / "prior.h5")})
    r = CliRunner().invoke(main, ["-q", "models", "build", "--config", str(cfg)])
    assert r.exit_code == 0, r.output
    m = load_models(tmp_path / "prior.h5")
    assert m.estimator == {"name": "guarded", "prior": "talker_average"}
    assert np.all(np.isfinite(m.sd(m.talkers[0])))


def _synthetic_pair(seed: int, n: int = 16000 * 8):
    """A 16 kHz outer signal (white noise with a syllable-rate envelope) and an in-ear signal:
    a fixed low-pass-ish transfer of it plus an independent part with 3 times its power, scaled
    with the same envelope (outer↔in-ear MSC 0.25): what the coherence-matched model assumes."""
    from scipy.signal import lfilter

    rng = np.random.default_rng(seed)
    t = np.arange(n) / 16000
    env = 0.2 + np.abs(np.sin(2 * np.pi * 3.0 * t + rng.uniform(0, np.pi)))
    xo = rng.standard_normal(n) * env
    coherent = lfilter([0.5, 0.3, 0.1], [1.0, -0.6], xo)
    noise = lfilter([0.5, 0.3, 0.1], [1.0, -0.6], rng.standard_normal(n)) * env * np.sqrt(3.0)
    return xo, coherent + noise


def _sums_of_pair(xo, xi):
    from augment.constants import AUDIO_FS, MODEL_FS
    from augment.dsp.high_band import high_band_spectra
    from augment.dsp.resample import resample
    from augment.dsp.stft import wola_analysis

    Yo, Yi = wola_analysis(resample(xo, AUDIO_FS, MODEL_FS)), wola_analysis(resample(xi, AUDIO_FS, MODEL_FS))
    labels = np.arange(Yo.shape[1]) % 2  # two labels, both well seen
    return accumulate_spectra(Yo, Yi, labels, 2), high_band_spectra(xo, xi)


@pytest.mark.parametrize("estimator", ["power-matched", "least-squares"])
def test_power_matched_with_coherence_keeps_the_held_out_level(estimator):
    """power-matched already matches the in-ear power; the coherence-matched part must not add
    the residual on top (issue #20: +1.3 dB broadband, +7 dB at 125 Hz). Model from one synthetic
    pair, simulated on a held-out one: every octave 125 Hz–8 kHz within ±1.5 dB of the recording."""
    from augment.dsp.fidelity import octave_level_errors
    from augment.dsp.simulate import simulate_inear

    s, hb = _sums_of_pair(*_synthetic_pair(1))
    ms = RTFModelSet(("sil", "a"), {"t": s}, hb_sums={"t": hb})
    if estimator != "least-squares":
        ms = ms.with_estimator(estimator)
    m = ms.model("t")
    xo, xi = _synthetic_pair(2)
    from augment.dsp.simulate import model_length
    from augment.dsp.stft import n_frames

    labels = np.arange(n_frames(model_length(len(xo)))) % 2
    for technique in ("speech_independent_individual", "speech_dependent_individual"):
        y, _ = simulate_inear(xo, technique, m.si, m.sd, labels, 0.0,
                              np.random.default_rng(0), hb_rtf=m.hb, incoherent=m.incoherent())
        err = octave_level_errors(xi, y, xo)
        bad = {c: round(e, 2) for c, e in err.items() if c >= 125 and abs(e) > 1.5}
        assert not bad, f"{estimator} + coherence, {technique}: octave level errors beyond ±1.5 dB: {bad}"
