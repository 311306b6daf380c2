"""In-ear noise-floor correction of the high-band sums (issue #20 item 4; augment/dsp/high_band.py)."""

import numpy as np
import pytest

from augment.dsp.high_band import (HB_FS, HB_HOP, HighBandSums, hb_freqs, high_band_spectra,
                                   noise_floor_corrected, noise_frames, silence_on_high_band_grid)
from augment.dsp.stft import n_frames

BAND = (hb_freqs() >= 4000) & (hb_freqs() < 7000)


def _pair(seed: int, noise_rms: float, seconds: float = 6.0):
    """Outer: noise bursts (0.4 s on, 0.2 s off); in-ear own voice: 0.2 x outer plus an incoherent
    part following the bursts; in-ear noise: stationary white at ``noise_rms``. Returns
    (outer, in-ear with noise, in-ear without noise)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * HB_FS)
    t = np.arange(n) / HB_FS
    env = ((t % 0.6) < 0.4).astype(float)
    outer = rng.standard_normal(n) * (env + 1e-3)
    clean = 0.2 * outer + 0.1 * rng.standard_normal(n) * env
    return outer, clean + noise_rms * rng.standard_normal(n), clean


def _band_db(h: HighBandSums, ref: HighBandSums) -> float:
    return float(10 * np.log10(h.inear_auto[BAND].sum() / ref.inear_auto[BAND].sum()))


@pytest.mark.parametrize("seed", [1, 2])
def test_recording_floor_restores_the_noise_free_in_ear_level(seed):
    outer, noisy, clean = _pair(seed, noise_rms=0.2)
    truth = high_band_spectra(outer, clean)
    raw = high_band_spectra(outer, noisy)
    (fixed,) = noise_floor_corrected([high_band_spectra(outer, noisy, noise_floor=True)], "recording")
    assert abs(_band_db(raw, truth)) > 1.0  # the noise counts as own voice without the correction
    assert abs(_band_db(fixed, truth)) < 1.0
    assert np.all(fixed.noise_subtracted >= 0) and np.all(fixed.inear_auto > 0)
    np.testing.assert_allclose(fixed.inear_auto + fixed.noise_subtracted, raw.inear_auto)
    np.testing.assert_array_equal(fixed.cross, raw.cross)  # the coherent part is untouched


def test_excess_keeps_the_shared_floor_and_removes_a_noisier_recordings_extra():
    o1, n1, _ = _pair(3, noise_rms=0.05)
    o2, n2, c2 = _pair(4, noise_rms=0.4)
    a, b = noise_floor_corrected([high_band_spectra(o1, n1, noise_floor=True),
                                  high_band_spectra(o2, n2, noise_floor=True)], "excess")
    # the quieter recording's floor is the reference: nothing is taken off it
    np.testing.assert_array_equal(a.noise_subtracted, 0.0)
    # the noisier one keeps about the quieter one's floor: within 1 dB of its clean sum plus that floor
    quiet_floor = high_band_spectra(o2, c2 + 0.05 * np.random.default_rng(5).standard_normal(len(c2)))
    assert abs(_band_db(b, quiet_floor)) < 1.0
    assert abs(_band_db(high_band_spectra(o2, n2), quiet_floor)) > 1.0
    # one recording alone: "excess" changes nothing
    (only,) = noise_floor_corrected([high_band_spectra(o2, n2, noise_floor=True)], "excess")
    np.testing.assert_array_equal(only.inear_auto, high_band_spectra(o2, n2).inear_auto)


def test_off_is_the_uncorrected_sums_and_the_floor_never_goes_negative():
    outer, noisy, _ = _pair(6, noise_rms=0.2)
    plain = high_band_spectra(outer, noisy)
    (off,) = noise_floor_corrected([plain], "off")
    assert off is plain and plain.noise_subtracted is None
    # in-ear noise only (no own voice): at least 5 % of the residual stays
    (fixed,) = noise_floor_corrected([high_band_spectra(outer, 0.3 * np.random.default_rng(7).standard_normal(len(outer)),
                                                        noise_floor=True)], "recording")
    assert np.all(fixed.inear_auto >= 0.05 * (fixed.inear_auto + fixed.noise_subtracted) - 1e-9)
    with pytest.raises(ValueError):
        noise_floor_corrected([plain], "recording")  # no floor recorded
    with pytest.raises(ValueError):
        noise_floor_corrected([plain], "bogus")


def test_noise_frames_use_silence_labels_when_there_are_enough():
    Yo = np.ones((3, 10))
    Yo[:, 7] = 0.1
    Yo[:, 3] = 0.2
    sil = np.zeros(10, bool)
    sil[[0, 1, 2, 5]] = True
    assert noise_frames(Yo, sil).tolist() == sil.tolist()
    few = np.zeros(10, bool)
    few[0] = True  # too few labelled frames: the quietest frames by outer energy
    assert noise_frames(Yo, few, fraction=0.1, min_frames=2).tolist() == [i in (3, 7) for i in range(10)]


def test_silence_on_high_band_grid_maps_by_frame_centre():
    n = HB_FS  # 1 s
    labels = np.ones(n_frames(n * 5000 // HB_FS, 64), np.int64)
    labels[: len(labels) // 2] = 0  # first half silence
    s = silence_on_high_band_grid(labels, n)
    assert len(s) == n_frames(n, HB_HOP)
    centres = np.arange(len(s)) * HB_HOP / HB_FS
    assert s[centres < 0.45].all() and not s[centres > 0.55].any()


def test_toy_models_store_the_subtraction_and_off_is_unchanged(toy_models, toy_root):
    """``[estimate] hb_noise_floor``: the model file holds what was taken off (raw = stored + subtracted),
    the low band's sums are untouched, and "off" (the fixtures' default) writes no new dataset."""
    import h5py

    from augment.config import load_config
    from augment.io.model_store import load_models
    from augment.stages.pipeline import build_models
    from conftest import write_config

    _, cfg_off, rep_off = toy_models["auto"]
    path = write_config(toy_root / "nf.toml", toy_root, "nf", align={"backend": "auto"},
                        pipeline={"work_dir": str(cfg_off.pipeline.work_dir)}, estimate={"hb_noise_floor": "recording"})
    rep = build_models(load_config(path), echo=lambda *a: None)
    off, on = load_models(rep_off.output), load_models(rep.output)
    with h5py.File(rep_off.output) as f:
        assert not any("hb_noise_subtracted" in g for g in f["talkers"].values())
        assert "hb_noise_floor_rule" not in f.attrs
    with h5py.File(rep.output) as f:
        assert "hb_noise_floor_rule" in f.attrs
    assert off.talkers == on.talkers
    for t in off.talkers:
        a, b = off.hb_sums[t], on.hb_sums[t]
        assert a.noise_subtracted is None and b.noise_subtracted is not None
        np.testing.assert_array_equal(a.cross, b.cross)
        np.testing.assert_allclose(b.inear_auto + b.noise_subtracted, a.inear_auto, rtol=1e-12)
        assert np.all(b.noise_subtracted >= 0) and b.noise_subtracted.sum() > 0
        np.testing.assert_array_equal(off.sums[t].inear_auto, on.sums[t].inear_auto)  # the 5 kHz band's sums


def test_config_refuses_an_unknown_noise_floor_mode(tmp_path):
    from augment.config import load_config
    from augment.errors import OvaugError
    from conftest import write_config

    with pytest.raises(OvaugError, match="hb_noise_floor"):
        load_config(write_config(tmp_path / "x.toml", tmp_path, "x", estimate={"hb_noise_floor": "always"}))
