"""In-ear simulation techniques (paper Sec. IV) on signals with known content."""

import numpy as np
import pytest
import soundfile as sf

from augment.constants import AUDIO_FS, MODEL_FS, N_BINS
from augment.dsp.resample import resample
from augment.dsp.simulate import TECHNIQUES, rtf_sequence, simulate_inear, simulate_inear_5k, smooth_rtfs
from augment.dsp.stft import n_frames, wola_analysis


def _rtfs(P=6, seed=0):
    rng = np.random.default_rng(seed)
    f = np.fft.rfftfreq(128, 1 / MODEL_FS)
    si = 3.0 / (1 + (f / 800) ** 4) * np.exp(-2j * np.pi * f * 2e-4)
    sd = np.stack([si * 10 ** (rng.uniform(-6, 6) / 20) for _ in range(P)])
    return si, sd


def test_speech_independent_on_stationary_input_applies_H():
    rng = np.random.default_rng(1)
    x5 = rng.standard_normal(20 * MODEL_FS)
    si, _ = _rtfs()
    y5 = simulate_inear_5k(x5, si)
    Xo, Xi = wola_analysis(x5), wola_analysis(y5)
    H = np.sum(Xi * np.conj(Xo), 1) / np.sum(np.abs(Xo) ** 2, 1)
    # WOLA re-analysis of the product is not exactly the product (window/circular effects),
    # but the applied transfer is H(k) within 0.1 dB and a few degrees below Nyquist
    err_db = 20 * np.log10(np.abs(H[:-1]) / np.abs(si[:-1]))
    assert np.abs(err_db).max() < 0.1, err_db
    assert np.degrees(np.abs(np.angle(H[:-1] / si[:-1]))).max() < 3


@pytest.mark.parametrize("technique", [t for t in TECHNIQUES])
def test_output_length_and_alignment_equal_input(technique):
    """Every technique returns a signal of the input's length, aligned to the sample: a
    broadband click stays where it is (peak of the cross-correlation at lag 0)."""
    n = int(1.37 * AUDIO_FS) + 3
    x = np.zeros(n)
    x[n // 2] = 1.0
    x += 1e-3 * np.random.default_rng(0).standard_normal(n)
    si = np.ones(N_BINS, complex)  # zero-phase RTF: the simulated click must not move
    sd = np.ones((4, N_BINS), complex) * np.array([[1.0], [0.5], [2.0], [1.0]])
    n5 = len(resample(x, AUDIO_FS, MODEL_FS))
    labels = np.full(n_frames(n5), 2)
    y, used = simulate_inear(x, technique, si, sd, labels, 0.5, np.random.default_rng(0))
    assert y.shape == x.shape
    lag = np.argmax(np.abs(np.correlate(y, x, "full"))) - (n - 1)
    assert abs(lag) <= 1, lag


def test_alpha_zero_equals_unsmoothed_and_smoothing_follows_eq_11():
    rng = np.random.default_rng(3)
    H = rng.standard_normal((50, N_BINS)) + 1j * rng.standard_normal((50, N_BINS))
    assert np.array_equal(smooth_rtfs(H, 0.0), H)
    a = 0.7
    S = smooth_rtfs(H, a)
    assert np.allclose(S[0], H[0])
    assert np.allclose(S[1:], a * S[:-1] + (1 - a) * H[1:])
    with pytest.raises(ValueError):
        smooth_rtfs(H, 1.0)


def test_speech_dependent_uses_the_label_rtfs_and_random_phoneme_differs():
    rng = np.random.default_rng(4)
    x = rng.standard_normal(3 * AUDIO_FS)
    si, sd = _rtfs()
    n5 = len(resample(x, AUDIO_FS, MODEL_FS))
    labels = np.repeat(np.arange(6), -(-n_frames(n5) // 6))[: n_frames(n5)]
    y_sd, used = simulate_inear(x, "speech_dependent_individual", si, sd, labels, 0.0)
    assert np.array_equal(used, labels)
    seq = rtf_sequence(sd, labels, 0.0)
    assert np.allclose(seq, sd[labels])
    y_rp, used_rp = simulate_inear(x, "random_phoneme", si, sd, labels, 0.0, np.random.default_rng(9))
    assert not np.array_equal(used_rp, labels) and used_rp.max() < 6
    assert np.mean((y_rp - y_sd) ** 2) > 1e-3 * np.mean(y_sd**2)
    y_rp2, _ = simulate_inear(x, "random_phoneme", si, sd, labels, 0.0, np.random.default_rng(9))
    assert np.array_equal(y_rp, y_rp2)
    with pytest.raises(ValueError, match="labels"):
        simulate_inear(x, "speech_dependent_averaged", si, sd, None)


def _lsd(ref, est, fs=AUDIO_FS):
    """Log-spectral distance in dB over 50 Hz-2 kHz, frames within 40 dB of the loudest."""
    from scipy.signal import stft

    f, _, R = stft(ref, fs, nperseg=512)
    _, _, E = stft(est, fs, nperseg=512)
    band = (f >= 50) & (f <= 2000)
    pr, pe = np.abs(R[band]) ** 2 + 1e-12, np.abs(E[band]) ** 2 + 1e-12
    active = 10 * np.log10(pr.sum(0)) > 10 * np.log10(pr.sum(0)).max() - 40
    d = 10 * np.log10(pr[:, active] / pe[:, active])
    return float(np.mean(np.sqrt(np.mean(d**2, axis=0))))


def test_speech_dependent_with_true_labels_reproduces_toy_inear_better_than_si(toy_models, toy_root):
    """On the toy corpus's recorded pairs, the SD-individual simulation (ground-truth labels,
    talker's own model) is close to the recorded in-ear channel and closer than SI."""
    from augment.align.labels import segments_to_frame_labels
    from augment.io.manifest.jsonl import read_manifest
    from augment.io.model_store import load_models
    from augment.align.inventory import Inventory

    models = load_models(toy_models["gt"][2].output)
    inv = Inventory(tuple(models.labels))
    rows = []
    for r in read_manifest(toy_root / "toy/recordings.jsonl"):
        if r.speaker not in models.talkers:
            continue
        xo, fs = sf.read(toy_root / "toy" / r.sources["outer"])
        xi, _ = sf.read(toy_root / "toy" / r.sources["inear"])
        n5 = len(resample(xo, fs, MODEL_FS))
        labels = segments_to_frame_labels([tuple(p) for p in r.alignment["phones"]], n5, inv)
        m = models.model(r.speaker)
        y_sd, _ = simulate_inear(xo, "speech_dependent_individual", m.si, m.sd, labels, 0.0)
        y_si, _ = simulate_inear(xo, "speech_independent_individual", m.si, m.sd, None)
        rows.append((_lsd(xi, y_sd), _lsd(xi, y_si)))
    sd, si = np.mean(rows, axis=0)
    assert sd < si, rows
    assert sd < 3.0, rows


def test_simulate_cli_one_file(toy_models, toy_root, tmp_path):
    """`ovaug simulate` by hand: forced alignment from --text, output as long as the input."""
    import json

    from click.testing import CliRunner

    from augment.cli import main

    rec = json.loads((toy_root / "toy/speech.jsonl").read_text().splitlines()[0])
    src = toy_root / "toy" / rec["source"]
    out = tmp_path / "sim.wav"
    models = toy_models["auto"][2].output
    r = CliRunner().invoke(main, ["simulate", str(src), str(out), "--models", str(models),
                                  "--technique", "speech_dependent_individual", "--talker", "t02",
                                  "--text", rec["text"]])
    assert r.exit_code == 0, r.output
    x, fs = sf.read(src)
    y, fs2 = sf.read(out)
    assert fs2 == fs and len(y) == len(x)
    # in-ear: high frequencies strongly attenuated relative to low ones, compared to the input
    from scipy.signal import welch

    f, px = welch(x, fs, nperseg=1024)
    _, py = welch(y, fs, nperseg=1024)
    hi, lo = (f > 3000) & (f < 5000), (f > 100) & (f < 1000)
    tilt_in = 10 * np.log10(px[hi].sum() / px[lo].sum())
    tilt_out = 10 * np.log10(py[hi].sum() / py[lo].sum())
    assert tilt_out < tilt_in - 20, (tilt_in, tilt_out)
    r = CliRunner().invoke(main, ["simulate", str(src), str(out), "--models", str(models),
                                  "--technique", "speech_dependent_individual", "--talker", "nobody"])
    assert r.exit_code != 0 and "nobody" in r.output


@pytest.mark.parametrize("case", ["plain", "high_band", "high_band+incoherent", "scipy-default"])
def test_segment_equals_whole_utterance_over_many_random_crops(case):
    """``simulate_inear_segment`` is ``simulate_inear`` cut to the crop, bit for bit, for 60 random
    (utterance length, start, length) triples per case, crops running past either end included."""
    from augment.dsp.coherence import IncoherentModel, draw_incoherent
    from augment.dsp.high_band import HB_BINS
    from augment.dsp.simulate import frame_rtfs, model_length, simulate_inear_segment
    from augment.dsp.stft import n_frames

    rng = np.random.default_rng({"plain": 1, "high_band": 2, "high_band+incoherent": 3, "scipy-default": 4}[case])
    f5 = np.fft.rfftfreq(128, 1 / MODEL_FS)
    si = 2.0 / (1 + (f5 / 700) ** 4) * np.exp(-2j * np.pi * f5 * 3e-4)
    sd = np.stack([si * 10 ** (g / 20) for g in rng.uniform(-6, 6, 6)])
    hb = (0.05 * np.exp(-1j * np.linspace(0, 40, HB_BINS))) if case.startswith("high_band") else None
    inc_model = IncoherentModel(np.full(N_BINS, 0.02), rng.uniform(0.01, 0.05, (6, N_BINS)),
                                np.full(HB_BINS, 0.01)) if case.endswith("incoherent") else None
    resampler = "scipy-default" if case == "scipy-default" else "sharp"
    checked = 0
    for _ in range(6):
        n = int(rng.integers(2000, 5 * AUDIO_FS))
        x = 0.1 * rng.standard_normal(n)
        seed = int(rng.integers(1 << 30))
        full, used = simulate_inear(x, "random_phoneme", si, sd, None, 0.5, np.random.default_rng(seed),
                                    hb_rtf=hb, resampler=resampler, incoherent=inc_model)
        r = np.random.default_rng(seed)
        L = n_frames(model_length(n))
        H, used2 = frame_rtfs("random_phoneme", si, sd, L, None, 0.5, r)
        assert np.array_equal(used, used2)
        inc = None if inc_model is None else draw_incoherent(inc_model, used2, L, 0.5, r,
                                                             n_frames(n, 256) if hb is not None else None)
        for _ in range(10):
            start = int(rng.integers(0, n + 200))
            length = int(rng.integers(1, 3 * AUDIO_FS))
            seg = simulate_inear_segment(x, H, start, length, hb_rtf=hb, resampler=resampler, inc=inc)
            ref = np.zeros(length)
            part = full[start:start + length]
            ref[:len(part)] = part
            assert np.array_equal(seg, ref), (case, n, start, length)
            checked += 1
    assert checked == 60


@pytest.mark.parametrize("hb_inc", [False, True])
def test_segment_equals_whole_for_utterances_shorter_than_one_resampling_block(hb_inc):
    """Utterances of 1 sample to ~2 blocks (a block is 1024 samples at 16 kHz): every crop of the
    crop-only path is the whole chain's, with and without the high band and the incoherent part."""
    from augment.dsp.coherence import IncoherentModel, draw_incoherent
    from augment.dsp.high_band import HB_BINS
    from augment.dsp.simulate import frame_rtfs, model_length, simulate_inear_segment
    from augment.dsp.stft import n_frames

    f5 = np.fft.rfftfreq(128, 1 / MODEL_FS)
    si = 2.0 / (1 + (f5 / 700) ** 4)
    sd = np.stack([si * g for g in (0.5, 1.0, 2.0)])
    hb = 0.05 * np.exp(-1j * np.linspace(0, 40, HB_BINS)) if hb_inc else None
    inc_m = IncoherentModel(np.full(N_BINS, 0.02), np.full((3, N_BINS), 0.03), np.full(HB_BINS, 0.01)) if hb_inc else None
    rng = np.random.default_rng(17)
    for n in (1, 3, 100, 511, 1023, 1025, 2100):
        x = rng.standard_normal(n)
        full, _ = simulate_inear(x, "random_phoneme", si, sd, None, 0.5, np.random.default_rng(n), hb_rtf=hb,
                                 incoherent=inc_m)
        r = np.random.default_rng(n)
        L = n_frames(model_length(n))
        H, used = frame_rtfs("random_phoneme", si, sd, L, None, 0.5, r)
        inc = None if inc_m is None else draw_incoherent(inc_m, used, L, 0.5, r, n_frames(n, 256))
        for start in sorted({0, n // 3, n - 1}):
            for length in (1, 9, n):
                seg = simulate_inear_segment(x, H, start, length, hb_rtf=hb, inc=inc)
                ref = np.zeros(length)
                part = full[start:start + length]
                ref[: len(part)] = part
                assert np.array_equal(seg, ref), (n, start, length)
