"""The 5 kHz path's resampler (issue #8, item 7; augment/dsp/resample.py): pass band, folding and
imaging, time alignment, the old filter one setting away, and the high-band crossover's sum."""

import numpy as np
import pytest
from scipy.signal import resample_poly

from augment.constants import AUDIO_FS, MODEL_FS, N_BINS
from augment.dsp.high_band import HB_BINS
from augment.dsp.resample import (
    PASS_HZ,
    RESAMPLERS,
    STOP_HZ,
    rational_ratio,
    resample,
    resampling_fir,
)
from augment.dsp.simulate import frame_rtfs, model_length, simulate_inear, simulate_inear_segment
from augment.dsp.stft import n_frames

INPUT_RATES = (8000, 11025, 16000, 22050, 32000, 44100, 48000)


def _tone_db(y, f, fs, edge):
    """Level in dB (re amplitude 1) of the component of ``y`` at ``f``, in its steady middle."""
    t = np.arange(len(y)) / fs
    s = slice(edge, len(y) - edge)
    return 20 * np.log10(2 * np.abs(np.mean(y[s] * np.exp(-2j * np.pi * f * t[s]))))


def _tone(f, fs=AUDIO_FS, seconds=1.0):
    return np.cos(2 * np.pi * f * np.arange(int(seconds * fs)) / fs)


def _round_trip_db(f, method):
    x = _tone(f)
    y = resample(resample(x, AUDIO_FS, MODEL_FS, method=method), MODEL_FS, AUDIO_FS, n_out=len(x), method=method)
    return _tone_db(y, f, AUDIO_FS, 4000)


def _fold_db(f, method, fs=AUDIO_FS):
    """Level of the alias of a tone at ``f`` after downsampling ``fs`` -> 5 kHz."""
    alias = abs(f - MODEL_FS * round(f / MODEL_FS))
    return _tone_db(resample(_tone(f, fs), fs, MODEL_FS, method=method), alias, MODEL_FS, 1500)


PASS_TONES = (100.0, 500.0, 1000.0, 1500.0, 2000.0, 2100.0, 2200.0, 2250.0, 2300.0)
# tones whose alias at 5 kHz lands in [0, 2.4 kHz]: from 2.6 kHz up to the 16 kHz Nyquist rate
FOLD_TONES = (2600.0, 2650.0, 2700.0, 2900.0, 3500.0, 4400.0, 5300.0, 6800.0, 7600.0, 7950.0)


def test_sharp_is_flat_to_2_3_khz_and_rejects_what_folds_below_2_4_khz():
    rt = np.array([_round_trip_db(f, "sharp") for f in PASS_TONES])
    assert np.abs(rt).max() < 0.05, dict(zip(PASS_TONES, rt))
    fold = np.array([_fold_db(f, "sharp") for f in FOLD_TONES])
    assert fold.max() < -55.0, dict(zip(FOLD_TONES, fold))  # issue #8 asks for >= 40 dB
    # the filter before issue #8 fails both: -2.4 dB at 2.3 kHz, 2.6 kHz folds at -10.7 dB
    assert _round_trip_db(2300.0, "scipy-default") < -2.0
    assert _fold_db(2600.0, "scipy-default") > -12.0


def test_sharp_upsampling_keeps_images_out_of_the_band_below_2_4_khz():
    """5 -> 16 kHz: a tone at f < 2.4 kHz leaves its image at 5 kHz - f (and 5 kHz + f, ...)
    60 dB down."""
    for f in (500.0, 1800.0, 2300.0, 2390.0):
        y = resample(_tone(f, MODEL_FS, 2.0), MODEL_FS, AUDIO_FS, method="sharp")
        for image in (MODEL_FS - f, MODEL_FS + f, 2 * MODEL_FS - f):
            assert _tone_db(y, image, AUDIO_FS, 4000) < -55.0, (f, image)
    y = resample(_tone(2390.0, MODEL_FS, 2.0), MODEL_FS, AUDIO_FS, method="scipy-default")
    assert _tone_db(y, MODEL_FS - 2390.0, AUDIO_FS, 4000) > -20.0  # the old filter's image


@pytest.mark.parametrize("fs", INPUT_RATES)
def test_every_input_rate_to_5_khz_is_flat_and_rejects_folding(fs):
    from scipy.signal import freqz

    up, _ = rational_ratio(fs, MODEL_FS)
    h = resampling_fir(fs, MODEL_FS)
    _, hp = freqz(h, worN=np.linspace(0, PASS_HZ, 461), fs=fs * up)
    _, hs = freqz(h, worN=np.linspace(STOP_HZ, fs * up / 2, 20001), fs=fs * up)
    assert np.abs(20 * np.log10(np.abs(hp))).max() < 0.02
    assert 20 * np.log10(np.abs(hs)).max() < -59.0
    assert _fold_db(2700.0, "sharp", fs) < -55.0


@pytest.mark.parametrize("method", RESAMPLERS)
@pytest.mark.parametrize("fs", INPUT_RATES)
def test_time_aligned_and_exact_lengths(method, fs):
    """A band-limited click stays where it is (to the output sample) down to 5 kHz and, from
    16 kHz, on the way back: linear phase and the group delay compensated as resample_poly's."""
    n = int(1.3 * fs) + 7
    t0 = 0.6123  # s
    t = (np.arange(n) / fs - t0) * 2000.0
    x = np.sinc(t) * np.hanning(n)  # a click band-limited to 1 kHz, centred at t0
    y5 = resample(x, fs, MODEL_FS, method=method)
    assert len(y5) == -(-n * MODEL_FS // fs)
    assert abs(int(np.argmax(y5)) - t0 * MODEL_FS) <= 0.5 + 1e-9
    if fs == AUDIO_FS:
        y = resample(y5, MODEL_FS, AUDIO_FS, n_out=n, method=method)
        assert int(np.argmax(y)) == int(np.argmax(x))
        assert np.max(np.abs(y - x)) < (1e-3 if method == "sharp" else 1e-2)


def test_scipy_default_is_resample_poly_and_filters_are_cached_linear_phase():
    """``scipy-default`` is resample_poly's own filter: bit for bit where resample_poly runs (44.1
    kHz has too many phases for the block evaluation), and to FFT rounding (<= 1e-14 of the peak)
    where the block evaluation of :mod:`augment.dsp.polyphase` computes the same sums."""
    x = np.random.default_rng(0).standard_normal(12345)
    for fs_in, fs_out in ((22050, 16000), (44100, 5000)):
        up, down = rational_ratio(fs_in, fs_out)
        assert np.array_equal(resample(x, fs_in, fs_out, method="scipy-default"), resample_poly(x, up, down))
    for fs_in, fs_out in ((16000, 5000), (5000, 16000), (8000, 5000), (48000, 5000)):
        up, down = rational_ratio(fs_in, fs_out)
        for method in RESAMPLERS:
            ref = resample_poly(x, up, down, window=resampling_fir(fs_in, fs_out, method))
            got = resample(x, fs_in, fs_out, method=method)
            assert got.shape == ref.shape
            assert 0 < np.max(np.abs(got - ref)) <= 1e-14 * np.max(np.abs(ref))  # the same sums, other rounding
    # other ratios than the 5 kHz path keep resample_poly's design with either setting
    assert np.array_equal(resample(x, 22050, 16000), resample_poly(x, 320, 441))
    for method in RESAMPLERS:
        h = resampling_fir(16000, 5000, method)
        assert h is resampling_fir(16000, 5000, method) and not h.flags.writeable
        assert len(h) % 2 == 1 and np.array_equal(h, h[::-1]) and abs(h.sum() - 1) < 1e-12
    assert len(resampling_fir(16000, 5000)) > 2 * len(resampling_fir(16000, 5000, "scipy-default"))
    with pytest.raises(ValueError, match="resampler"):
        resample(x, 16000, 5000, method="best")


@pytest.mark.parametrize("method", RESAMPLERS)
def test_segment_fast_path_equals_the_whole_utterance(method):
    """The crop-only simulation (shards) is bit for bit the whole utterance's, with the longer
    FIR's reach in its margin."""
    rng = np.random.default_rng(5)
    f5 = np.fft.rfftfreq(128, 1 / MODEL_FS)
    si = 3.0 / (1 + (f5 / 800) ** 4) * np.exp(-2j * np.pi * f5 * 2e-4)
    sd = np.stack([si * 10 ** (g / 20) for g in rng.uniform(-6, 6, 5)])
    for n in (4 * AUDIO_FS + 37, 9000):
        x = 0.1 * rng.standard_normal(n)
        H, _ = frame_rtfs("random_phoneme", si, sd, n_frames(model_length(n)), None, 0.5, np.random.default_rng(1))
        full, _ = simulate_inear(x, "random_phoneme", si, sd, None, 0.5, np.random.default_rng(1), resampler=method)
        for start, length in ((0, 48000), (1, 3000), (5000, 48000), (n - 100, 3000), (12345, 20000)):
            seg = simulate_inear_segment(x, H, start, length, resampler=method)
            ref = np.zeros(length)
            part = full[start : start + length]
            ref[: len(part)] = part
            assert np.array_equal(seg, ref), (n, start, length)


def test_high_band_crossover_sums_flat_with_the_sharp_resampler():
    """Unity RTFs and a unity high-band transfer: the chain's output is its input within
    0.1 dB through the crossover (2.1-2.4 kHz; -0.06 dB at 2.35 kHz); the old filter dips 0.5 dB at 2.2-2.3 kHz."""
    def chain_db(f, method):
        x = _tone(f, seconds=2.0)
        y, _ = simulate_inear(x, "speech_independent_averaged", np.ones(N_BINS, complex), None,
                              hb_rtf=np.ones(HB_BINS, complex), resampler=method)
        return _tone_db(y, f, AUDIO_FS, 4000)

    tones = (1900.0, 2000.0, 2100.0, 2200.0, 2250.0, 2300.0, 2350.0, 2400.0, 2500.0)
    sharp = np.array([chain_db(f, "sharp") for f in tones])
    assert np.abs(sharp).max() < 0.1, dict(zip(tones, sharp))
    assert min(chain_db(f, "scipy-default") for f in (2200.0, 2300.0)) < -0.4


def test_resampler_setting_is_checked_and_selects_the_work_files(tmp_path):
    import soundfile as sf

    from augment.config import ConfigError, load_config
    from augment.stages.downsample import AudioItem, is_current, resample_item
    from augment.io.workdir import audio_paths

    assert load_config().simulate.resampler == "sharp"
    with pytest.raises(ConfigError, match="resampler"):
        load_config(overrides={"simulate": {"resampler": "best"}})
    x = 0.1 * np.random.default_rng(1).standard_normal(AUDIO_FS)
    sf.write(tmp_path / "o.wav", x, AUDIO_FS, subtype="FLOAT")
    sf.write(tmp_path / "i.wav", 0.5 * x, AUDIO_FS, subtype="FLOAT")
    ch = (("outer", str(tmp_path / "o.wav")), ("inear", str(tmp_path / "i.wav")))
    work = tmp_path / "work"
    old, new = AudioItem("u1", ch, resampler="scipy-default"), AudioItem("u1", ch, resampler="sharp")
    resample_item(old, work)
    y_old, _ = sf.read(audio_paths(work, "u1", "outer", "5k"))
    assert is_current(work, old) and not is_current(work, new)  # another filter: made again
    resample_item(new, work)
    y_new, _ = sf.read(audio_paths(work, "u1", "outer", "5k"))
    assert np.max(np.abs(y_new - y_old)) > 1e-3 and is_current(work, new)
    # items without a 5 kHz copy (speech, noise) do not depend on the setting
    a, b = (AudioItem("s1", ch[:1], ("16k",), resampler=r) for r in RESAMPLERS)
    resample_item(a, work)
    assert is_current(work, b)


@pytest.mark.parametrize("method", RESAMPLERS)
@pytest.mark.parametrize("rates", [(AUDIO_FS, MODEL_FS), (MODEL_FS, AUDIO_FS)])
def test_block_evaluation_of_any_output_range_is_the_whole_signals_bit_for_bit(method, rates):
    """Any output range computed from a window of the input (augment/dsp/polyphase.py) equals the
    whole conversion's samples exactly: blocks on an absolute grid read the same inputs."""
    from augment.dsp.polyphase import input_range, resample_range
    from augment.dsp.resample import conversion_plan

    fs_in, fs_out = rates
    plan = conversion_plan(fs_in, fs_out, method)
    rng = np.random.default_rng(11)
    for _ in range(8):
        n = int(rng.integers(50, 4 * fs_in))
        x = rng.standard_normal(n)
        whole = resample(x, fs_in, fs_out, method=method)
        for _ in range(12):
            m0 = int(rng.integers(0, len(whole)))
            m1 = int(rng.integers(m0 + 1, len(whole) + 300))
            a, b = input_range(plan, m0, m1)
            lo, hi = max(a, 0), min(b, n)
            got = resample_range(plan, x[lo:hi], lo, n, m0, m1)  # only the window it reads
            ref = np.zeros(m1 - m0)
            part = whole[m0:m1]
            ref[: len(part)] = part
            if m1 > len(whole):  # beyond the output length: the filter's tail over zeros, not cut
                got = got[: len(part)]
                ref = ref[: len(part)]
            assert np.array_equal(got, ref), (n, m0, m1)
    with pytest.raises(ValueError, match="does not cover"):
        resample_range(plan, np.zeros(10), 100, 10_000, 1000, 1200)


def test_long_ranges_are_computed_in_batches_of_blocks_with_the_same_values(monkeypatch):
    """resample_range splits long ranges into batches of MAX_BLOCKS blocks (bounded memory for
    long recordings); the batches are the same blocks, so every value is the one-batch value."""
    from augment.dsp import polyphase
    from augment.dsp.resample import conversion_plan

    x = np.random.default_rng(12).standard_normal(40_000)
    for fs_in, fs_out in ((AUDIO_FS, MODEL_FS), (MODEL_FS, AUDIO_FS)):
        plan = conversion_plan(fs_in, fs_out)
        m1 = -(-len(x) * plan.up // plan.down)
        one = polyphase.resample_range(plan, x, 0, len(x), 0, m1)
        monkeypatch.setattr(polyphase, "MAX_BLOCKS", 3)
        for m0, m_end in ((0, m1), (777, m1 - 5), (5000, 9000)):
            assert np.array_equal(polyphase.resample_range(plan, x, 0, len(x), m0, m_end), one[m0:m_end])
        monkeypatch.undo()
