"""WOLA grid and least-squares RTF estimation (paper eqs. (5)-(8))."""

import numpy as np
import pytest
from scipy.signal import firwin2, lfilter

from augment.constants import FRAME_LENGTH, HOP, MODEL_FS, N_BINS
from augment.dsp.models import RTFModelSet
from augment.dsp.rtf import (
    SILENCE_INDEX,
    SpectraSums,
    accumulate_spectra,
    fallback_rtf,
    least_squares_rtf,
    speech_dependent_rtf,
    speech_independent_rtf,
)
from augment.dsp.stft import frame_centres, n_frames, wola_analysis, wola_synthesis


@pytest.mark.parametrize("n", [1, 63, 64, 65, 128, 1000, 5001])
def test_wola_perfect_reconstruction_and_frame_count(n):
    x = np.random.default_rng(n).standard_normal(n)
    X = wola_analysis(x)
    assert X.shape == (N_BINS, n_frames(n))
    assert np.allclose(wola_synthesis(X, n), x)
    assert len(frame_centres(n, MODEL_FS)) == X.shape[1]


def test_frame_centre_convention():
    # an impulse at sample l*HOP lands in the centre of frame l: that frame has the most energy
    x = np.zeros(2000)
    x[10 * HOP] = 1.0
    energy = np.sum(np.abs(wola_analysis(x)) ** 2, axis=0)
    assert int(np.argmax(energy)) == 10


def _per_label_system(seed=0, seconds=40.0, n_labels=5):
    """Outer white noise; in-ear = label-specific FIR filter, switched every 0.3-0.6 s."""
    rng = np.random.default_rng(seed)
    n = int(seconds * MODEL_FS)
    x = rng.standard_normal(n)
    firs = []
    for p in range(n_labels):
        gains = 10 ** (rng.uniform(-12, 12, 6) / 20)
        firs.append(firwin2(15, np.linspace(0, 1, 6), gains))
    lab_samples = np.zeros(n, int)
    pos = 0
    while pos < n:
        d = int(rng.uniform(0.3, 0.6) * MODEL_FS)
        lab_samples[pos : pos + d] = rng.integers(1, n_labels)
        pos += d
    filtered = np.stack([lfilter(h, 1.0, x) for h in firs])
    y = filtered[lab_samples, np.arange(n)]
    centres = np.minimum(np.arange(n_frames(n)) * HOP, n - 1)
    frame_labels = lab_samples[centres]
    H_true = np.stack([np.fft.rfft(h, FRAME_LENGTH) for h in firs])
    return x, y, frame_labels, H_true


def test_estimation_recovers_known_per_label_system():
    x, y, labels, H_true = _per_label_system()
    acc = accumulate_spectra(wola_analysis(x), wola_analysis(y), labels, len(H_true))
    H, fb = speech_dependent_rtf(acc.cross, acc.auto, acc.frames)
    seen = acc.frames > 0
    assert seen[1:].all() and not seen[SILENCE_INDEX]
    err_db = np.abs(20 * np.log10(np.abs(H[seen]) / np.abs(H_true[seen])))
    assert err_db.max() < 0.5, err_db.max()
    # the phase is recovered too (the FIR's linear phase), within a few degrees
    dphi = np.angle(H[seen] / H_true[seen])
    assert np.degrees(np.abs(dphi)).max() < 5


def test_accumulation_matches_explicit_loop():
    rng = np.random.default_rng(1)
    Yo = rng.standard_normal((N_BINS, 40)) + 1j * rng.standard_normal((N_BINS, 40))
    Yi = rng.standard_normal((N_BINS, 40)) + 1j * rng.standard_normal((N_BINS, 40))
    labels = rng.integers(0, 6, 40)
    acc = accumulate_spectra(Yo, Yi, labels, 6)
    for p in range(6):
        sel = labels == p
        assert np.allclose(acc.cross[p], np.sum(Yi[:, sel] * np.conj(Yo[:, sel]), axis=1))
        assert np.allclose(acc.auto[p], np.sum(np.abs(Yo[:, sel]) ** 2, axis=1))
        assert acc.frames[p] == sel.sum()


def test_speech_independent_is_pooled_over_all_frames():
    rng = np.random.default_rng(2)
    Yo = rng.standard_normal((N_BINS, 60)) + 1j * rng.standard_normal((N_BINS, 60))
    Yi = Yo * (1 + rng.standard_normal((N_BINS, 60)))
    labels = rng.integers(0, 4, 60)
    acc = accumulate_spectra(Yo, Yi, labels, 4)
    H = speech_independent_rtf(acc.cross, acc.auto)
    expected = np.sum(Yi * np.conj(Yo), 1) / np.sum(np.abs(Yo) ** 2, 1)  # eq. (5)
    assert np.allclose(H, expected)


def _random_sums(rng, n_labels=4, frames=50):
    Yo = rng.standard_normal((N_BINS, frames)) + 1j * rng.standard_normal((N_BINS, frames))
    Yi = Yo * rng.uniform(0.1, 3.0) + 0.1 * rng.standard_normal((N_BINS, frames))
    return accumulate_spectra(Yo, Yi, rng.integers(0, n_labels, frames), n_labels), Yo, Yi


def test_talker_average_is_the_pooled_formula_not_a_mean_of_rtfs():
    rng = np.random.default_rng(3)
    (sa, _, _), (sb, _, _) = _random_sums(rng), _random_sums(rng)
    sb = SpectraSums(sb.cross * 10, sb.auto * 10, sb.inear_auto * 10, sb.frames)  # louder talker b
    ms = RTFModelSet(("sil", "a", "b", "c"), {"A": sa, "B": sb})
    pooled = (sa.cross.sum(0) + sb.cross.sum(0)) / (sa.auto.sum(0) + sb.auto.sum(0))  # eq. (6)
    assert np.allclose(ms.si(None), pooled)
    mean_of_rtfs = (ms.si("A") + ms.si("B")) / 2
    assert not np.allclose(ms.si(None), mean_of_rtfs)
    sd_pooled = least_squares_rtf(sa.cross + sb.cross, sa.auto + sb.auto)  # eq. (8)
    assert np.allclose(ms.sd(None), sd_pooled)


def test_fallback_is_unweighted_mean_of_other_phoneme_rtfs():
    P = 6
    cross = np.zeros((P, N_BINS), complex)
    auto = np.zeros((P, N_BINS))
    frames = np.zeros(P, int)
    values = {0: 9.0, 1: 1.0, 2: 2.0 + 1j, 4: 6.0}  # label 0 = silence; 3 and 5 unseen
    for p, v in values.items():
        auto[p] = 10.0 * (p + 1)  # different amounts of energy: the mean must not weight by it
        cross[p] = v * auto[p]
        frames[p] = 3 * (p + 1)
    H, fb = speech_dependent_rtf(cross, auto, frames)
    assert fb.tolist() == [False, False, False, True, False, True]
    expected = (1.0 + (2.0 + 1j) + 6.0) / 3  # silence excluded
    assert np.allclose(H[3], expected) and np.allclose(H[5], expected)
    assert np.allclose(H[0], 9.0)


def test_fallback_errors_without_any_frames():
    with pytest.raises(ValueError, match="no label"):
        fallback_rtf(np.zeros((3, N_BINS)), np.zeros(3, bool))


def test_accumulate_rejects_bad_labels():
    Y = np.ones((N_BINS, 5), complex)
    with pytest.raises(ValueError, match="labels"):
        accumulate_spectra(Y, Y, np.array([0, 1, 2, 3, 9]), 4)
    with pytest.raises(ValueError, match="frame labels"):
        accumulate_spectra(Y, Y, np.zeros(4, int), 4)


@pytest.mark.parametrize("shape,frame,hop", [((1000,), FRAME_LENGTH, HOP), ((2, 4801), 512, 256)])
def test_frame_major_layout_gives_the_wola_values_bit_for_bit(shape, frame, hop):
    """frame_spectra / synthesis_from_frames (issue 23: no transposed copies) are the same
    computation as wola_analysis / wola_synthesis, and the framing buffer the high-band join
    writes into frames exactly as wola_analysis pads."""
    from augment.dsp.stft import (frame_spectra, frames_of_buffer, padded_frames_buffer, spectra_of_frames,
                                  synthesis_from_frames)

    x = np.random.default_rng(3).standard_normal(shape)
    S = frame_spectra(x, frame, hop)
    assert S.flags.c_contiguous and S.shape == x.shape[:-1] + (n_frames(x.shape[-1], hop), frame // 2 + 1)
    assert np.array_equal(np.swapaxes(S, -1, -2), wola_analysis(x, frame, hop))
    Y = S * (1.0 + 0.5j)  # any per-frame product
    assert np.array_equal(synthesis_from_frames(Y, x.shape[-1], frame, hop),
                          wola_synthesis(np.swapaxes(Y, -1, -2), x.shape[-1], frame, hop))
    buf, where = padded_frames_buffer(x.shape[:-1], x.shape[-1], frame, hop)
    buf[..., where] = x
    assert np.array_equal(spectra_of_frames(frames_of_buffer(buf, frame, hop), frame), S)
    # the overlap-add writes into the output, never into the spectra's frames: Y is unchanged
    before = Y.copy()
    synthesis_from_frames(Y, x.shape[-1], frame, hop)
    assert np.array_equal(Y, before)
