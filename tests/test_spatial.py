"""Tests for SOFA I/O, noise spatialization, white in-ear noise and mixing (paper Sec. V-A-4, V-B)."""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np
import pytest
from scipy import signal, stats

from augment.constants import AUDIO_FS, DIRECTION_STEP_DEG, N_DIRECTIONS, WHITE_NOISE_MAX_DB
from augment.dsp.hrir import HRIRSet, resample_hrirs, select_directions
from augment.errors import SofaError
from augment.io.sofa import read_sofa, write_sofa
from augment.dsp.mix import (
    active_fraction_per_start,
    choose_noise_segment,
    choose_segment,
    cut_segment,
    joint_clipping_rescale,
    mix_sample,
    normalization_stats,
    snr_gain,
    target_scale,
)
from augment.dsp.spatial import (
    add_white_noise,
    draw_spatial_mode,
    draw_white_noise_level_db,
    point_source_noise,
    pseudo_diffuse_noise,
    spatialize,
)
from augment.dsp.hrir import device_from_head_hrirs, device_from_receivers, insertion_loss_db
from augment.recipes.toy_hrtf import synthetic_head_hrirs

# real SOFA files beside the checkout (../shared/data/hrtf); OVAUG_HRTF_DIR overrides the place
HRTF_DIR = Path(os.environ.get("OVAUG_HRTF_DIR", Path(__file__).resolve().parents[2] / "shared" / "data" / "hrtf"))
REAL_SOFA = sorted(HRTF_DIR.glob("*.sofa")) if HRTF_DIR.is_dir() else []
needs_real = pytest.mark.skipif(not REAL_SOFA, reason=f"real SOFA files not found in {HRTF_DIR}")
N3S = 3 * AUDIO_FS


def _power_db(x):
    return 10 * np.log10(np.mean(np.asarray(x) ** 2))


def _circ_diff_deg(a, b):
    return np.abs((np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0)


@pytest.fixture(scope="module")
def toy_set():
    return synthetic_head_hrirs(rng=np.random.default_rng(7), talker="t07")


@pytest.fixture(scope="module")
def toy_device(toy_set):
    return device_from_head_hrirs(toy_set, outer_receiver="left")


@pytest.fixture(scope="module")
def toy_binaural(toy_set):
    return device_from_receivers(toy_set, outer="left", inear="right")


# ------------------------------------------------------------------------------ SOFA I/O


def test_sofa_roundtrip(tmp_path, toy_set):
    path = tmp_path / "toy.sofa"
    write_sofa(path, toy_set)
    back = read_sofa(path)
    np.testing.assert_array_equal(back.ir, toy_set.ir)
    assert back.fs == toy_set.fs
    np.testing.assert_allclose(back.azimuth_deg, toy_set.azimuth_deg)
    np.testing.assert_allclose(back.elevation_deg, toy_set.elevation_deg)
    np.testing.assert_allclose(back.distance_m, toy_set.distance_m)
    assert back.receivers == ("left", "right")
    assert back.meta["SOFAConventions"] == "SimpleFreeFieldHRIR"
    with h5py.File(path, "r") as h5:  # netCDF-style dimension scales are attached
        assert h5["Data.IR"].dims[0][0].name == "/M"


@needs_real
@pytest.mark.parametrize("path", REAL_SOFA, ids=[p.name for p in REAL_SOFA])
def test_read_real_sofa_and_select(path):
    h = read_sofa(path)
    m, r, n = h.ir.shape
    assert r == 2 and m > 100 and n >= 64
    assert h.fs in (44100, 48000)
    assert set(h.receivers) == {"left", "right"}
    assert np.all((h.azimuth_deg >= 0) & (h.azimuth_deg < 360))
    idx = select_directions(h)
    targets = np.arange(N_DIRECTIONS) * DIRECTION_STEP_DEG
    assert np.all(_circ_diff_deg(h.azimuth_deg[idx], targets) < 3.0)
    assert np.all(np.abs(h.elevation_deg[idx]) < 3.0)
    # the left ear is louder for a source at 90 deg (left) than the right ear: conventions agree
    left, right = h.receivers.index("left"), h.receivers.index("right")
    k90 = idx[2]
    assert np.sum(h.ir[k90, left] ** 2) > 2 * np.sum(h.ir[k90, right] ** 2)


def _write_raw(path, ir, fs=48000.0, positions=None):
    with h5py.File(path, "w") as h5:
        h5.attrs["Conventions"] = np.bytes_("SOFA")
        h5.attrs["SOFAConventions"] = np.bytes_("SimpleFreeFieldHRIR")
        h5.create_dataset("Data.IR", data=ir)
        h5.create_dataset("Data.SamplingRate", data=np.array([fs]))
        if positions is None:
            positions = np.stack([np.linspace(0, 350, ir.shape[0]), np.zeros(ir.shape[0]), np.ones(ir.shape[0])], 1)
        sp = h5.create_dataset("SourcePosition", data=positions)
        sp.attrs["Type"] = np.bytes_("spherical")
        sp.attrs["Units"] = np.bytes_("degree, degree, metre")


def test_sofa_error_no_receivers(tmp_path):
    path = tmp_path / "norec.sofa"
    _write_raw(path, np.zeros((5, 0, 16)))
    with pytest.raises(SofaError, match="zero receivers") as exc:
        read_sofa(path)
    assert str(path) in str(exc.value)


def test_sofa_error_not_hdf5(tmp_path):
    path = tmp_path / "text.sofa"
    path.write_text("this is not an HDF5 file\n")
    with pytest.raises(SofaError, match="not an HDF5") as exc:
        read_sofa(path)
    assert str(path) in str(exc.value)


def test_sofa_error_nan_and_missing_ir(tmp_path):
    ir = np.zeros((4, 2, 16))
    ir[1, 0, 3] = np.nan
    _write_raw(tmp_path / "nan.sofa", ir)
    with pytest.raises(SofaError, match="NaN"):
        read_sofa(tmp_path / "nan.sofa")
    with h5py.File(tmp_path / "noir.sofa", "w") as h5:
        h5.create_dataset("Data.SamplingRate", data=np.array([48000.0]))
    with pytest.raises(SofaError, match="missing variable Data.IR"):
        read_sofa(tmp_path / "noir.sofa")


def test_sofa_error_no_horizontal_directions(tmp_path):
    high = synthetic_head_hrirs(azimuths=range(0, 360, 30), elevations=(60.0, 75.0))
    path = tmp_path / "high.sofa"
    write_sofa(path, high)
    h = read_sofa(path)
    with pytest.raises(SofaError, match="horizontal plane") as exc:
        select_directions(h)
    assert str(path) in str(exc.value)


def test_cartesian_and_signed_azimuths(tmp_path):
    az = np.array([-135.0, -90.0, -45.0, 0.0, 45.0, 90.0, 135.0, 180.0])
    el = np.array([0.0, 0.0, 10.0, 0.0, -10.0, 0.0, 0.0, 0.0])
    d = np.full(8, 1.5)
    xyz = np.stack(
        [d * np.cos(np.radians(el)) * np.cos(np.radians(az)), d * np.cos(np.radians(el)) * np.sin(np.radians(az)),
         d * np.sin(np.radians(el))], 1)
    rng = np.random.default_rng(0)
    ir = rng.standard_normal((8, 2, 32))
    _write_raw(tmp_path / "cart.sofa", ir, positions=xyz)
    with h5py.File(tmp_path / "cart.sofa", "a") as h5:
        h5.attrs["SOFAConventions"] = np.bytes_("GeneralFIR")
        h5["SourcePosition"].attrs["Type"] = np.bytes_("cartesian")
        h5["SourcePosition"].attrs["Units"] = np.bytes_("metre")
    h = read_sofa(tmp_path / "cart.sofa")
    hc = read_sofa(tmp_path / "cart.sofa", clockwise_azimuth=True)
    np.testing.assert_allclose(_circ_diff_deg(hc.azimuth_deg, np.mod(-az, 360)), 0, atol=1e-9)
    np.testing.assert_allclose(_circ_diff_deg(h.azimuth_deg, np.mod(az, 360)), 0, atol=1e-9)
    np.testing.assert_allclose(h.elevation_deg, el, atol=1e-9)
    np.testing.assert_allclose(h.distance_m, d)
    idx = select_directions(h)
    np.testing.assert_array_equal(h.azimuth_deg[idx].round(6), np.arange(8) * 45.0)


@pytest.mark.parametrize("which", ["toy", "real"])
def test_resample_keeps_band_limited_energy(which, toy_set):
    if which == "real":
        if not REAL_SOFA:
            pytest.skip(f"real SOFA files not found in {HRTF_DIR}")
        h = read_sofa([p for p in REAL_SOFA if p.name.startswith("hrtf_c")][0]).subset(np.arange(0, 1550, 97))
    else:
        h = toy_set
    h16 = resample_hrirs(h, 16000)
    assert h16.fs == 16000 and h16.ir.shape[2] == -(-h.ir.shape[2] * 16000 // h.fs)
    nfft = 4096

    def band_energy(ir, fs):
        f = np.fft.rfftfreq(nfft, 1 / fs)
        H = np.fft.rfft(ir, n=nfft, axis=-1)
        band = (f >= 100) & (f <= 7000)
        return np.mean(np.abs(H[..., band]) ** 2, axis=-1)

    e48, e16 = band_energy(h.ir, h.fs), band_energy(h16.ir, 16000)
    np.testing.assert_allclose(10 * np.log10(e16 / e48), 0.0, atol=0.5)
    # a unit impulse (flat 0 dB filter) stays a 0 dB filter
    imp = HRIRSet(ir=np.eye(1, 96)[None], fs=48000, azimuth_deg=[0], elevation_deg=[0], distance_m=[1],
                  receivers=("x",))
    assert abs(10 * np.log10(band_energy(resample_hrirs(imp, 16000).ir, 16000)[0, 0])) < 0.1


# ------------------------------------------------------------------------------ spatialization


def _circular_reference(x, h):
    full = signal.fftconvolve(x, h)
    n = x.size
    out = full[:n].copy()
    tail = full[n:]
    out[: tail.size] += tail
    return out


def _assert_single_precision_close(got, ref):
    """The overlap-save spatialization runs in float32 (augment/dsp/spatial.py): its error is at
    most 1e-6 of the reference's peak (float32 rounding of input, spectra and FFTs), and it is
    not the double-precision result (so the test notices a change of precision)."""
    assert got.dtype == np.float64 and got.shape == ref.shape
    err = np.max(np.abs(got - ref)) / np.max(np.abs(ref))
    assert 1e-12 < err < 1e-6, err


def test_point_source_equals_convolution(toy_device):
    rng = np.random.default_rng(1)
    x = rng.standard_normal(N3S)
    for k in (0, 3, 7):
        outer, inear = point_source_noise(x, toy_device, k)
        assert outer.shape == inear.shape == x.shape
        _assert_single_precision_close(outer, _circular_reference(x, toy_device.outer[k]))
        _assert_single_precision_close(inear, _circular_reference(x, toy_device.inear[k]))
        # away from the wrapped tail it is the plain linear convolution
        L = toy_device.n_taps
        _assert_single_precision_close(outer[L:], signal.fftconvolve(x, toy_device.outer[k])[L:N3S])


def test_pseudo_diffuse_equals_sum_of_shifted_convolutions(toy_binaural):
    rng = np.random.default_rng(2)
    x = rng.standard_normal(N3S)
    mode = draw_spatial_mode(np.random.default_rng(3), p_point=0.0)
    s = np.array(mode["shifts_samples"])
    outer, inear = pseudo_diffuse_noise(x, toy_binaural, s)
    D = toy_binaural.n_directions
    ref_o = sum(_circular_reference(np.roll(x, s[d]), toy_binaural.outer[d]) for d in range(D)) / np.sqrt(D)
    ref_i = sum(_circular_reference(np.roll(x, s[d]), toy_binaural.inear[d]) for d in range(D)) / np.sqrt(D)
    np.testing.assert_allclose(outer, ref_o, atol=1e-10)
    np.testing.assert_allclose(inear, ref_i, atol=1e-10)
    np.testing.assert_allclose(spatialize(x, toy_binaural, mode)[0], outer)
    # 1/sqrt(D): diffuse power ~ mean point-source power (copies uncorrelated)
    p_point = np.mean([np.mean(point_source_noise(x, toy_binaural, k)[0] ** 2) for k in range(D)])
    assert abs(_power_db(outer) - 10 * np.log10(p_point)) < 1.0


def _msc_band(a, b, lo=200.0, hi=4000.0):
    f, c = signal.coherence(a, b, fs=AUDIO_FS, nperseg=512)
    band = (f >= lo) & (f <= hi)
    return float(np.mean(c[band]))


def _binaural_devices(toy_binaural):
    devs = [("toy", toy_binaural)]
    if REAL_SOFA:
        real = read_sofa([p for p in REAL_SOFA if p.name.startswith("hrtf_c")][0])
        devs.append(("ari", device_from_receivers(real, outer="left", inear="right")))
    return devs


def test_diffuse_lowers_inter_microphone_coherence(toy_binaural):
    """Between two receivers with direction-dependent transfer functions (the two ears, standing in
    for two microphones of a device), a point source is one LTI relation (MSC ~ 1), whereas the
    pseudo-diffuse sum of uncorrelated copies from 8 directions is much less coherent."""
    rng = np.random.default_rng(4)
    x = rng.standard_normal(N3S)
    for name, dev in _binaural_devices(toy_binaural):
        msc_point = min(_msc_band(*point_source_noise(x, dev, k)) for k in range(dev.n_directions))
        shifts = draw_spatial_mode(np.random.default_rng(5), p_point=0.0)["shifts_samples"]
        msc_diff = _msc_band(*pseudo_diffuse_noise(x, dev, shifts))
        assert msc_point > 0.9, name
        assert msc_diff < msc_point - 0.3, (name, msc_point, msc_diff)


def test_derived_inear_attenuation(toy_set):
    # the in-ear path of the "insertion_loss" model (before issue #8): the outer path times one filter
    toy_device = device_from_head_hrirs(toy_set, outer_receiver="left", model="insertion_loss")
    assert toy_device.inear_derived
    assert toy_device.outer.shape == toy_device.inear.shape == (N_DIRECTIONS, toy_device.n_taps)
    nfft = 4096
    f = np.fft.rfftfreq(nfft, 1 / AUDIO_FS)
    Ho = np.fft.rfft(toy_device.outer, n=nfft, axis=-1)
    Hi = np.fft.rfft(toy_device.inear, n=nfft, axis=-1)
    il = 20 * np.log10(np.abs(Hi) / np.abs(Ho))
    hf = (f >= 2000) & (f <= 7500)
    assert np.all(il[:, hf] <= -20.0)
    lf = (f >= 50) & (f <= 200)
    assert np.all(il[:, lf] > -10.0)  # little attenuation at low frequencies
    mid = (f > 300) & (f < 7500)
    np.testing.assert_allclose(il[:, mid], np.broadcast_to(insertion_loss_db(f[mid]), il[:, mid].shape), atol=1.5)
    # the selected directions are the paper's eight
    np.testing.assert_allclose(_circ_diff_deg(toy_device.azimuth_deg, np.arange(8) * 45.0), 0, atol=1e-9)


def test_spatial_mode_distribution():
    rng = np.random.default_rng(6)
    modes = [draw_spatial_mode(rng) for _ in range(2000)]
    n_point = sum(m["mode"] == "point" for m in modes)
    assert abs(n_point / 2000 - 0.5) < 0.05
    dirs = np.array([m["direction_index"] for m in modes if m["mode"] == "point"])
    assert set(dirs.tolist()) == set(range(N_DIRECTIONS))
    for m in modes:
        if m["mode"] == "diffuse":
            s = np.sort(np.array(m["shifts_samples"]))
            assert s.size == N_DIRECTIONS and s[0] >= 0 and s[-1] < N3S
            gaps = np.diff(np.concatenate([s, [s[0] + N3S]]))
            assert gaps.min() >= int(0.1 * AUDIO_FS)


# ------------------------------------------------------------------------------ white noise


def test_white_noise_level_distribution_and_power():
    rng = np.random.default_rng(8)
    levels = np.array([draw_white_noise_level_db(rng) for _ in range(4000)])
    assert np.all(levels <= WHITE_NOISE_MAX_DB)
    u = 10 ** (levels / 20)
    ks = stats.kstest(u, "uniform", args=(0.0, 10 ** (WHITE_NOISE_MAX_DB / 20)))
    assert ks.pvalue > 0.01
    # a level-uniform sampler on e.g. [-100, -60] dB would be rejected by the same test
    alt = 10 ** (rng.uniform(-100, -60, 4000) / 20)
    assert stats.kstest(alt, "uniform", args=(0.0, 1e-3)).pvalue < 1e-6
    x = np.random.default_rng(9).standard_normal(N3S) * np.linspace(0.1, 2.0, N3S)
    for level in levels[:20]:
        noisy, white = add_white_noise(x, level, rng)
        np.testing.assert_allclose(noisy, x + white)
        assert abs(_power_db(white) - _power_db(x) - level) < 0.01
    noisy, white = add_white_noise(x, float("-inf"), rng)
    assert np.all(white == 0) and np.array_equal(noisy, x)


# ------------------------------------------------------------------------------ mixing


def _sample(seed=10, loud=1.0):
    rng = np.random.default_rng(seed)
    so = rng.standard_normal(N3S) * np.abs(np.sin(np.linspace(0, 20, N3S))) * 0.1 * loud
    si = signal.lfilter([0.5], [1, -0.9], so)
    vo = rng.standard_normal(N3S) * 0.3 * loud
    vi = signal.lfilter([0.1], [1, -0.5], vo)
    return so, si, vo, vi


@pytest.mark.parametrize("snr", [-10.0, -3.7, 0.0, 5.0, 12.5, 25.0])
def test_snr_exact(snr):
    so, si, vo, vi = _sample()
    out = mix_sample(so, si, vo, vi, snr)
    g = out["noise_gain"]
    assert g == pytest.approx(snr_gain(so, vo, snr))
    measured = 10 * np.log10(np.sum(so**2) / np.sum((out["noisy_outer"] - so) ** 2))
    assert abs(measured - snr) < 0.01 and abs(out["measured_snr_db"] - snr) < 0.01
    np.testing.assert_allclose(out["noisy_inear"], si + g * vi)  # same gain on the in-ear noise
    # the SNR difference between the microphones is independent of the drawn SNR
    delta = (10 * np.log10(np.mean(si**2) / np.mean(vi**2))) - (10 * np.log10(np.mean(so**2) / np.mean(vo**2)))
    assert abs(out["inear_snr_db"] - snr - delta) < 0.01


def test_joint_clipping_rescale():
    so, si, vo, vi = _sample(loud=8.0)
    out = mix_sample(so, si, vo, vi, -10.0)
    peaks = [np.max(np.abs(v)) for v in out.values() if isinstance(v, np.ndarray)]
    assert max(peaks) > 0.99
    scaled, factor = joint_clipping_rescale(out, limit=0.99)
    assert 0 < factor < 1
    for k, v in scaled.items():
        if isinstance(v, np.ndarray):
            assert np.max(np.abs(v)) <= 0.99 + 1e-12
            np.testing.assert_allclose(v, out[k] * factor)
    snr_after = 10 * np.log10(np.mean(scaled["clean_outer"] ** 2) / np.mean(scaled["noise_outer"] ** 2))
    assert abs(snr_after - (-10.0)) < 0.01
    assert scaled["noise_gain"] == out["noise_gain"]
    quiet, f1 = joint_clipping_rescale(mix_sample(*_sample(loud=0.1), 10.0))
    assert f1 == 1.0


def test_normalization_stats_and_target():
    so, si, vo, vi = _sample()
    out = mix_sample(so, si, vo, vi, 3.0)
    mo, so_std = normalization_stats(out["noisy_outer"] + 0.2)
    assert mo == pytest.approx(np.mean(out["noisy_outer"]) + 0.2)
    assert so_std == pytest.approx(np.std(out["noisy_outer"]))
    # target scaled like the own-voice component of the normalized noisy signal
    noisy_n = (out["noisy_outer"] - np.mean(out["noisy_outer"])) / so_std
    target = out["clean_outer"] * target_scale(so_std)
    np.testing.assert_allclose(noisy_n - out["noise_outer"] / so_std + np.mean(out["noisy_outer"]) / so_std, target,
                               atol=1e-12)
    with pytest.raises(ValueError):
        normalization_stats(np.ones(100))


def test_choose_segment_avoids_silence():
    fs = AUDIO_FS
    rng = np.random.default_rng(11)
    x = np.zeros(20 * fs)
    truth = np.zeros(x.size, bool)
    for a, b in [(5.0, 8.5), (14.0, 15.0)]:
        sl = slice(int(a * fs), int(b * fs))
        x[sl] = rng.standard_normal(sl.stop - sl.start) * 0.3
        truth[sl] = True
    x += 1e-6 * rng.standard_normal(x.size)  # background far below -40 dB
    seg = 3 * fs
    uniform_silent = np.mean([truth[s : s + seg].mean() < 0.5 for s in rng.integers(0, x.size - seg, 500)])
    assert uniform_silent > 0.5  # the test signal is mostly silence for naive crops
    for _ in range(200):
        s = choose_segment(x, seg, rng)
        assert 0 <= s <= x.size - seg
        assert truth[s : s + seg].mean() >= 0.45
        assert 10 * np.log10(np.mean(cut_segment(x, s, seg) ** 2)) > -20
    short = x[int(5 * fs) : int(6 * fs)]
    assert choose_segment(short, seg, rng) == 0
    crop = cut_segment(short, 0, seg)
    assert crop.size == seg and np.all(crop[short.size :] == 0)
    frac = active_fraction_per_start(x, seg)
    assert frac.shape == (x.size - seg + 1,)


def test_noise_segment():
    rng = np.random.default_rng(12)
    noise = np.arange(10 * AUDIO_FS, dtype=float)
    s = choose_noise_segment(noise, N3S, rng)
    assert 0 <= s <= noise.size - N3S
    np.testing.assert_array_equal(cut_segment(noise, s, N3S), noise[s : s + N3S])
    short = np.arange(1000, dtype=float)
    assert choose_noise_segment(short, N3S, rng) == 0
    wrapped = cut_segment(short, 0, N3S, pad="wrap")
    assert wrapped.size == N3S and wrapped[1000] == 0 and wrapped[1999] == 999


# ------------------------------------------------------------------------------ toy HRTFs / determinism


def test_toy_head_is_plausible():
    h = synthetic_head_hrirs(azimuths=(0, 90, 270), elevations=(0,))
    left, right = 0, 1
    onset = np.argmax(np.abs(h.ir), axis=-1)  # (3, 2)
    assert onset[1, left] < onset[1, right] and onset[2, right] < onset[2, left]  # ITD sign
    assert onset[0, left] == onset[0, right]  # frontal source: no ITD
    itd = (onset[1, right] - onset[1, left]) / h.fs
    assert 0.5e-3 < itd < 0.8e-3  # Woodworth: (a/c)(pi/2 + 1) ~ 0.66 ms for a = 8.75 cm
    E = np.abs(np.fft.rfft(h.ir, axis=-1)) ** 2
    f = np.fft.rfftfreq(h.n_taps, 1 / h.fs)
    hf = (f > 4000) & (f < 12000)
    ild = 10 * np.log10(E[1, left, hf].mean() / E[1, right, hf].mean())
    assert ild > 10  # head shadow


def test_same_seed_same_outputs(toy_set):
    def run(seed):
        rng = np.random.default_rng(seed)
        head = synthetic_head_hrirs(rng=rng, azimuths=range(0, 360, 45), elevations=(0,))
        dev = device_from_head_hrirs(head)
        x = rng.standard_normal(N3S)
        mode = draw_spatial_mode(rng, p_point=0.0)
        o, i = spatialize(x, dev, mode)
        level = draw_white_noise_level_db(rng)
        i2, w = add_white_noise(i, level, rng)
        speech = rng.standard_normal(5 * AUDIO_FS)
        start = choose_segment(speech, N3S, rng)
        return head.ir, o, i2, level, mode["shifts_samples"], start

    a, b, c = run(123), run(123), run(124)
    for u, v in zip(a, b):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    assert not np.array_equal(a[0], c[0]) and not np.array_equal(a[1], c[1])
    assert a[4] != c[4]


def test_white_noise_is_a_window_of_the_fixed_table_at_one_drawn_offset():
    from augment.dsp.spatial import WHITE_TABLE_LENGTH, white_noise_table

    x = np.random.default_rng(3).standard_normal(N3S)
    table = white_noise_table(N3S)
    assert table.size == WHITE_TABLE_LENGTH and not table.flags.writeable
    assert white_noise_table(N3S) is table  # made once per process
    # the same table in any process: a constant seed, not global state
    np.testing.assert_array_equal(table[:5], np.random.default_rng(0x0FA05EED).standard_normal(5))
    rng, ref = np.random.default_rng(11), np.random.default_rng(11)
    noisy, white = add_white_noise(x, -63.0, rng)
    o = int(ref.integers(table.size - N3S + 1))  # the only draw
    assert rng.random() == ref.random()
    scale = white[0] / table[o]
    np.testing.assert_allclose(white, table[o : o + N3S] * scale, rtol=1e-12)
    assert abs(_power_db(white) - _power_db(x) + 63.0) < 1e-9
    np.testing.assert_array_equal(noisy, x + white)
    # longer segments get a longer table that starts with the same values
    long = white_noise_table(WHITE_TABLE_LENGTH)
    assert long.size == 4 * WHITE_TABLE_LENGTH and np.array_equal(long[: table.size], table)


def test_point_source_from_cached_spectra_equals_the_composite_filter(toy_device):
    from augment.dsp.spatial import _circular_filter, _composite_filters

    x = np.random.default_rng(4).standard_normal(N3S)
    for k in (0, 5):
        g = _composite_filters(toy_device.stacked[:, k : k + 1, :], np.zeros(1, dtype=np.int64), N3S, 1.0)
        ref = _circular_filter(x, g)
        o, i = point_source_noise(x, toy_device, k)
        _assert_single_precision_close(o, ref[0])
        _assert_single_precision_close(i, ref[1])
