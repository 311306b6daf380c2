"""Speech dependence of the coherence-matched part (issue #20, deliverable 2): the label-shrinkage
ratios and the envelope-following incoherent part (augment/dsp/coherence.py), and the selection's
signed MSC error per octave (augment/dsp/selection.py)."""

import numpy as np
import pytest
from scipy.signal import butter, sosfilt

from augment.constants import AUDIO_FS, MODEL_FS, SELECT_MSC_BANDS_HZ
from augment.dsp.coherence import (
    band_power,
    envelope_variances,
    incoherent_model,
    incoherent_spectrum,
    leakage_matrix,
    shrunk_label_ratios,
)
from augment.dsp.fidelity import log_spectral_distance, octave_coherence, octave_level_errors
from augment.dsp.high_band import high_band_spectra
from augment.dsp.models import RTFModelSet
from augment.dsp.resample import resample
from augment.dsp.rtf import accumulate_spectra
from augment.dsp.selection import candidate_name, fold_score, mean_score, recorded_pair
from augment.dsp.simulate import model_length, simulate_inear
from augment.dsp.stft import n_frames, wola_analysis

K = 65


def _label_sums(rng, P=4, counts=(0, 3, 40, 4000)):
    residual = rng.uniform(0.5, 2.0, (P, K)) * np.arange(1, P + 1)[:, None]
    energy = np.array([0.0 if n == 0 else 10.0 * n for n in counts])
    residual[np.array(counts) == 0] = 0.0
    return residual, energy, np.array(counts)


def test_label_shrinkage_moves_from_the_pooled_ratio_to_the_labels_own_with_its_frames():
    rng = np.random.default_rng(1)
    residual, energy, frames = _label_sums(rng)
    pooled = residual[frames > 0].sum(0) / energy[frames > 0].sum()
    own = residual / np.where(energy > 0, energy, 1.0)[:, None]
    q = shrunk_label_ratios(residual, energy, frames, n0=8)
    assert np.allclose(q[0], pooled)  # no frames: the prior
    for p in (1, 2, 3):  # between the two, nearer the label's own the more frames it has
        lo, hi = np.minimum(own[p], pooled), np.maximum(own[p], pooled)
        assert np.all(q[p] >= lo - 1e-12) and np.all(q[p] <= hi + 1e-12)
    d = [np.abs(q[p] - own[p]).sum() / np.abs(pooled - own[p]).sum() for p in (1, 2, 3)]
    assert d[0] > d[1] > d[2] and d[2] < 0.01
    # the prior pooled over some labels only: a label without frames takes that subset's ratio
    keep = np.array([False, False, True, True])
    q2 = shrunk_label_ratios(residual, energy, frames, n0=8, prior_labels=keep)
    assert np.allclose(q2[0], residual[2:].sum(0) / energy[2:].sum())
    assert not np.allclose(q2[0], q[0])


def test_incoherent_model_with_label_shrinkage_differs_from_the_hard_threshold_only_below_it():
    rng = np.random.default_rng(2)
    residual, energy, frames = _label_sums(rng)
    si = residual.sum(0) * 1.5
    hard = incoherent_model(residual, energy, frames, si)
    soft = incoherent_model(residual, energy, frames, si, label_model="label-shrinkage")
    assert np.array_equal(hard.v_si, soft.v_si)
    C = leakage_matrix()  # compared as re-analysed power (the NNLS pre-image is not smooth in q)
    assert not np.allclose(C @ hard.v_sd[1], C @ soft.v_sd[1], rtol=0.05)  # 3 frames: pooled vs partly its own
    assert np.allclose(C @ hard.v_sd[3], C @ soft.v_sd[3], rtol=0.02)  # 4000 frames: its own either way
    with pytest.raises(ValueError, match="label_model"):
        incoherent_model(residual, energy, frames, si, label_model="nope")


def test_envelope_following_part_follows_the_outer_envelope_to_the_power_beta():
    rng = np.random.default_rng(3)
    P = 3
    auto = rng.uniform(0.2, 3.0, (P, K))
    energy = auto.sum(1)
    frames = np.array([50, 50, 2])
    base = incoherent_model(rng.uniform(0.1, 1.0, (P, K)) * energy[:, None] / K, energy, frames,
                            rng.uniform(0.1, 1.0, K) * energy.sum() / K)
    z = np.ones((2, K), np.complex64)
    for beta in (0.3, 0.5, 1.0):
        m = envelope_variances(base, auto, energy, frames, beta)
        assert m.envelope == beta and m.v_hb is base.v_hb
        # a frame whose spectrum is label 0's mean spectrum gets the frame-scaled power
        So = np.sqrt(auto[0] / 7.0)[:, None] * np.ones((1, 2))
        v = np.stack([m.v_sd[0]] * 2)
        got = np.abs(incoherent_spectrum(So, v, z, beta)) ** 2
        ref = np.abs(incoherent_spectrum(So, np.stack([base.v_sd[0]] * 2), z)) ** 2
        assert np.allclose(got, ref, rtol=1e-9)
        # 4 times the outer power in bins 10-20 of frame 1: the part there grows by ~4^β re frame 0
        So2 = So.copy()
        So2[10:21, 1] *= 2.0
        g = np.abs(incoherent_spectrum(So2, v, z, beta)) ** 2
        e0, e1 = np.sum(np.abs(So2[:, 0]) ** 2), np.sum(np.abs(So2[:, 1]) ** 2)
        k = 12 + int(np.argmax(v[0, 12:19]))  # a bin with variance whose whole ±2-bin band was raised
        ratio = g[k, 1] / g[k, 0]
        assert ratio == pytest.approx((e1 / e0) ** (1 - beta) * 4.0**beta, rel=1e-9)
        # the label without its own ratio (2 frames) takes the pooled envelope, like v_si
        pooled = band_power(auto[frames > 0].sum(0)) / energy[frames > 0].sum()
        assert np.allclose(m.v_sd[2] * pooled**beta, base.v_sd[2])
        assert np.allclose(m.v_si * pooled**beta, base.v_si)
    with pytest.raises(ValueError, match="envelope exponent"):
        envelope_variances(base, auto, energy, frames, 1.5)
    # β = 0: the frame scaling, the same operations as before
    So = rng.standard_normal((K, 2)) + 1j * rng.standard_normal((K, 2))
    assert np.array_equal(incoherent_spectrum(So, base.v_sd[:2], z, 0.0), incoherent_spectrum(So, base.v_sd[:2], z))


def _coloured_pair(rng, seconds, seg=0.2):
    """Outer: noise whose spectrum switches between a low (< 700 Hz) and a mid band (1–2 kHz)
    every ``seg`` s (two 'phonemes' one label does not tell apart); in-ear: 0.5 × outer plus an
    independent noise with the same colouring at the same times (an incoherent part that follows
    the voice's envelope, as body-conducted own voice does)."""
    lo = butter(4, 700, "lowpass", fs=AUDIO_FS, output="sos")
    mid = butter(4, (1000, 2000), "bandpass", fs=AUDIO_FS, output="sos")
    n_seg = int(seg * AUDIO_FS)
    xs, ys = [], []
    for i in range(int(seconds / seg)):
        sos = lo if i % 2 == 0 else mid
        a, b = rng.standard_normal(n_seg + 2000), rng.standard_normal(n_seg + 2000)
        xa, xb = sosfilt(sos, a)[2000:], sosfilt(sos, b)[2000:]
        xs.append(xa)
        ys.append(0.5 * xa + 0.6 * xb)
    return 0.1 * np.concatenate(xs), 0.1 * np.concatenate(ys)


def _one_label_model(x, y):
    Yo, Yi = wola_analysis(resample(x, AUDIO_FS, MODEL_FS)), wola_analysis(resample(y, AUDIO_FS, MODEL_FS))
    s = accumulate_spectra(Yo, Yi, np.ones(Yo.shape[1], np.int64), 2)
    return RTFModelSet(("sil", "a"), {"t": s}, {"t": ["u"]}, {}, {"t": high_band_spectra(x, y)}).model("t")


def test_envelope_following_part_reproduces_an_incoherent_part_that_follows_the_voice():
    rng = np.random.default_rng(4)
    m = _one_label_model(*_coloured_pair(rng, 12.0))
    x, y = _coloured_pair(rng, 6.0)
    labels = np.ones(n_frames(model_length(len(x))), np.int64)
    sims = {}
    for beta in (0.0, 1.0):
        sims[beta], _ = simulate_inear(x, "speech_dependent_individual", m.si, m.sd, labels, 0.0,
                                       np.random.default_rng(0), incoherent=m.incoherent(beta))
    lsd = {b: log_spectral_distance(y, s, x, band=(100.0, 2300.0)) for b, s in sims.items()}
    assert lsd[1.0] < lsd[0.0] - 1.0, lsd  # frame-scaled: the mean colouring in every frame
    truth = octave_coherence(x, y, x)
    got = octave_coherence(x, sims[1.0], x)
    lev = octave_level_errors(y, sims[1.0], x)
    for c in (250.0, 500.0, 1000.0, 2000.0):
        assert abs(got[c] - truth[c]) < 0.1, (c, got[c], truth[c])  # still incoherent, as recorded
        assert abs(lev[c]) < 1.5, (c, lev)


def test_fold_score_records_the_signed_msc_error_per_octave_and_its_mean_over_folds():
    rng = np.random.default_rng(5)
    x, y = _coloured_pair(rng, 4.0)
    pair = recorded_pair(y, x, AUDIO_FS)
    too_coherent = fold_score(pair, 0.5 * x)  # MSC 1 with the outer signal
    assert len(too_coherent.msc_diff) == len(SELECT_MSC_BANDS_HZ)
    assert all(d > 0 for d in too_coherent.msc_diff if np.isfinite(d))
    noise = fold_score(pair, 0.05 * rng.standard_normal(len(x)))  # MSC ~0: below the recording's
    assert all(d < 0 for d in noise.msc_diff if np.isfinite(d))
    both = mean_score([too_coherent, noise])
    assert np.allclose(both.msc_diff, (np.array(too_coherent.msc_diff) + np.array(noise.msc_diff)) / 2)


def test_a_candidate_with_an_envelope_is_named_so_and_the_grid_names_are_unchanged():
    c = {"estimator": "guarded", "coherence_matched": True, "high_band": True, "alpha": 0.5}
    assert candidate_name(c) == "guarded +coh +hb a0.5"
    assert candidate_name(dict(c, envelope=0.5)) == "guarded +coh env0.5 +hb a0.5"
    assert candidate_name(dict(c, envelope=0.0)) == "guarded +coh +hb a0.5"


def test_the_envelope_key_is_hashed_only_where_it_shapes_a_sample():
    from augment.config import Config
    from augment.stages.shards import shard_config_hash

    base = Config()
    paper = base.replace(simulate={"coherence_matched": False})
    # without the coherence-matched part β changes nothing, so it changes no shard's hash (paper.toml)
    assert shard_config_hash(paper) == shard_config_hash(paper.replace(simulate={"incoherent_envelope": 0.0}))
    assert shard_config_hash(paper) == shard_config_hash(paper.replace(simulate={"incoherent_envelope": 0.9}))
    on0 = base.replace(simulate={"incoherent_envelope": 0.0})
    # with it, β is part of the sample: 0 (issue #8's model) and the default 0.5 hash differently
    d = on0.to_dict(("mix", "spatial", "simulate", "estimate", "align", "corpus"))
    assert "incoherent_envelope" in d["simulate"]
    assert shard_config_hash(on0) != shard_config_hash(base)  # β = 0.5 (the default) is another sample
    assert shard_config_hash(base) != shard_config_hash(base.replace(simulate={"incoherent_envelope": 0.7}))


def test_an_explicit_envelope_is_held_by_the_selection():
    from augment.config import Config
    from augment.stages.selection import fixed_keys

    cfg = Config()
    assert "envelope" not in fixed_keys(frozenset(), cfg.estimate, cfg.simulate)
    assert fixed_keys(frozenset({"simulate.incoherent_envelope"}), cfg.estimate,
                      cfg.replace(simulate={"incoherent_envelope": 0.3}).simulate) == {"envelope": 0.3}


def test_a_model_set_with_an_envelope_gives_its_models_that_incoherent_part_by_default():
    rng = np.random.default_rng(6)
    x, y = _coloured_pair(rng, 3.0)
    Yo, Yi = wola_analysis(resample(x, AUDIO_FS, MODEL_FS)), wola_analysis(resample(y, AUDIO_FS, MODEL_FS))
    s = accumulate_spectra(Yo, Yi, np.ones(Yo.shape[1], np.int64), 2)
    plain = RTFModelSet(("sil", "a"), {"t": s}, {"t": ["u"]}, {}, {})
    env = plain.with_envelope(0.5)
    assert plain.model("t").incoherent().envelope == 0.0
    assert env.model("t").incoherent().envelope == 0.5
    assert env.with_estimator("guarded").model("t").incoherent().envelope == 0.5, "kept across estimators"
    assert np.array_equal(env.model("t").incoherent(0.0).v_sd, plain.model("t").incoherent().v_sd)
