"""Device-like noise paths from head-only HRIR sets and pseudo-diffuse copies from the whole noise
file (issue #8, items 3 and 5; augment/dsp/spatial.py, augment/dsp/recipe.py)."""

from pathlib import Path

import numpy as np
import pytest
from scipy.signal import coherence

from augment.constants import AUDIO_FS
from augment.dsp.hrir import DeviceHRIRs, device_from_head_hrirs, device_from_receivers, insertion_loss_db
from augment.dsp.spatial import (
    draw_spatial_mode,
    point_source_noise,
    pseudo_diffuse_noise,
    pseudo_diffuse_noise_from_file,
)
from augment.recipes.toy_hrtf import synthetic_head_hrirs

ARI = Path(__file__).resolve().parents[2] / "shared" / "data" / "hrtf" / "hrtf_c_nh898.sofa"
N3S = 3 * AUDIO_FS


def _band_msc(o, i, lo=100.0, hi=2000.0):
    f, c = coherence(o, i, AUDIO_FS, nperseg=512)
    return float(c[(f >= lo) & (f <= hi)].mean())


def _point_and_diffuse_msc(dev, seconds=6):
    """Point: mean band MSC over the 8 directions; diffuse: 8 independent parts of a white file."""
    n = seconds * AUDIO_FS
    rng = np.random.default_rng(0)
    x = rng.standard_normal(n)
    point = np.mean([_band_msc(*point_source_noise(x, dev, k)) for k in range(dev.n_directions)])
    noise_file = rng.standard_normal(dev.n_directions * n)
    diffuse = _band_msc(*pseudo_diffuse_noise_from_file(noise_file, dev, np.arange(dev.n_directions) * n, n))
    return float(point), diffuse


@pytest.fixture(scope="module")
def head():
    return synthetic_head_hrirs(rng=np.random.default_rng(11), talker="t11")


# ------------------------------------------------------------------ item 3: derived in-ear path


def test_leakage_model_makes_diffuse_noise_less_coherent_than_a_point_source_synthetic_head(head):
    point, diffuse = _point_and_diffuse_msc(device_from_head_hrirs(head, outer_receiver="left"))
    assert point > 0.95 and diffuse < point - 0.1, (point, diffuse)
    # the in-ear path before issue #8 (outer path x one filter) is fully coherent: the test can fail
    p_old, d_old = _point_and_diffuse_msc(device_from_head_hrirs(head, outer_receiver="left", model="insertion_loss"))
    assert d_old > 0.99 and p_old > 0.99, (p_old, d_old)


@pytest.mark.skipif(not ARI.is_file(), reason="needs ../shared/data/hrtf/hrtf_c_nh898.sofa (the ARI set)")
def test_leakage_model_on_the_ari_set_through_the_pipeline_loader():
    from augment.stages.shard_plan import load_device

    dev = load_device(str(ARI), "", "", "leakage")
    assert dev.inear_derived and dev.meta["inear_model"] == "leakage" and dev.meta["contralateral_receiver"] == "right"
    point, diffuse = _point_and_diffuse_msc(dev)
    assert point > 0.95 and diffuse < point - 0.1, (point, diffuse)  # measured: 0.991 vs 0.800
    p_old, d_old = _point_and_diffuse_msc(load_device(str(ARI), "", "", "insertion_loss"))
    assert d_old > 0.99, (p_old, d_old)


def test_leakage_model_diffuse_level_follows_the_insertion_loss_curve(head):
    """Calibration: the in-ear level of diffuse noise (power over the 8 directions) is the
    documented insertion-loss curve; single directions deviate from it (the direction dependence)."""
    dev = device_from_head_hrirs(head, outer_receiver="left")
    nfft = 4096
    f = np.fft.rfftfreq(nfft, 1 / AUDIO_FS)
    Po = np.sum(np.abs(np.fft.rfft(dev.outer, nfft)) ** 2, 0)
    Pi = np.sum(np.abs(np.fft.rfft(dev.inear, nfft)) ** 2, 0)
    mid = (f > 300) & (f < 7500)
    err = 10 * np.log10(Pi[mid] / Po[mid]) - insertion_loss_db(f[mid])
    assert np.abs(err).max() < 1.5, np.abs(err).max()
    per_dir = 20 * np.log10(np.abs(np.fft.rfft(dev.inear, nfft)) / np.abs(np.fft.rfft(dev.outer, nfft)))
    spread = per_dir[:, (f > 1000) & (f < 2000)].max(0) - per_dir[:, (f > 1000) & (f < 2000)].min(0)
    assert np.median(spread) > 3.0  # dB between directions: the relation depends on the direction


def test_leakage_model_needs_a_contralateral_ear_and_is_a_checked_setting(head, tmp_path):
    from augment.config import ConfigError, load_config
    from augment.dsp.hrir import HRIRSet

    one = HRIRSet(ir=head.ir[:, :1], fs=head.fs, azimuth_deg=head.azimuth_deg, elevation_deg=head.elevation_deg,
                  distance_m=head.distance_m, receivers=("mic",), source="one-ear")
    with pytest.raises(ValueError, match="insertion_loss"):
        device_from_head_hrirs(one)
    assert device_from_head_hrirs(one, model="insertion_loss").inear_derived
    with pytest.raises(ValueError, match="model"):
        device_from_head_hrirs(head, model="foam")
    cfg = load_config()
    assert cfg.spatial.derived_inear == "leakage" and cfg.spatial.diffuse_copies == "file_offsets"
    for key, bad in (("derived_inear", "foam"), ("diffuse_copies", "shuffle")):
        with pytest.raises(ConfigError, match=key):
            load_config(overrides={"spatial": {key: bad}})


def test_measured_inear_receiver_is_used_as_it_is(toy_root):
    from augment.io.sofa import read_sofa
    from augment.stages.shard_plan import load_device

    path = toy_root / "toy" / "hrtf" / "t02.sofa"
    for model in ("leakage", "insertion_loss"):  # the setting is for head-only sets only
        dev = load_device(str(path), "outer", "inear", model)
        ref = device_from_receivers(read_sofa(path), outer="outer", inear="inear")
        assert not dev.inear_derived
        np.testing.assert_array_equal(dev.inear, ref.inear)
        np.testing.assert_array_equal(dev.outer, ref.outer)


def test_a_set_naming_its_outer_and_inear_receivers_needs_no_receiver_setting(toy_root, tmp_path):
    """Receivers unset (the default of ``toy = false``) and a SOFA file whose receivers are named
    ``outer`` and ``inear``: its measured in-ear path is used, not one derived from receiver 0;
    a head set's receivers (other names) still get the derived path."""
    from augment.io.sofa import read_sofa, write_sofa
    from augment.stages.shard_plan import load_device

    path = toy_root / "toy" / "hrtf" / "t02.sofa"
    dev = load_device(str(path), "", "", "leakage")
    ref = device_from_receivers(read_sofa(path), outer="outer", inear="inear")
    assert not dev.inear_derived
    np.testing.assert_array_equal(dev.inear, ref.inear)
    np.testing.assert_array_equal(dev.outer, ref.outer)
    head_path = tmp_path / "head.sofa"
    write_sofa(head_path, synthetic_head_hrirs())
    assert load_device(str(head_path), "", "", "leakage").inear_derived


# ------------------------------------------------------------------ item 5: copies from the file


def _delta_device(n_taps=16):
    d = np.zeros((8, n_taps))
    d[:, 0] = 1.0
    return DeviceHRIRs(outer=d, inear=0.5 * d, azimuth_deg=np.arange(8) * 45.0, inear_derived=False)


def _click_train(n, period, first=1000):
    """One click every ``period`` samples, click k with its own amplitude 1 + k / 1000."""
    x = np.zeros(n)
    pos = np.arange(first, n, period)
    x[pos] = 1.0 + np.arange(pos.size) / 1000.0
    return x, pos


def _clicks_in(y, n_copies=8):
    """Click indices (k) found in a delta-device mixture (scaled by 1/sqrt(D))."""
    v = y * np.sqrt(n_copies)
    hits = v[np.abs(v) > 0.5]
    k = np.round((hits - 1.0) * 1000.0)
    assert np.allclose(hits, 1.0 + k / 1000.0, atol=1e-6)  # every hit is one click, not a sum
    return k.astype(int)


def test_click_train_every_click_at_most_once_in_a_diffuse_sample():
    """Clicks every 1.1 s in a 40 s noise file; a 3 s pseudo-diffuse sample holds each click of
    the file at most once (no event repeats), and every copy brings its own clicks. With the
    circular shifts of one crop (before issue #8) each click of the crop appears 8 times."""
    dev = _delta_device()
    noise, _ = _click_train(40 * AUDIO_FS, int(1.1 * AUDIO_FS))
    for seed in range(5):
        rng = np.random.default_rng(seed)
        mode = draw_spatial_mode(rng, p_point=0.0, n_samples=N3S, noise_length=noise.size)
        assert mode["min_spacing_samples"] == N3S  # 40 s >= 8 x 3 s: disjoint parts
        o, i = pseudo_diffuse_noise_from_file(noise, dev, mode["offsets_samples"], N3S)
        k = _clicks_in(o)
        assert k.size >= 8 * 2  # 2-3 clicks per 3 s part, 8 parts
        assert np.unique(k).size == k.size, k  # no click twice
        np.testing.assert_allclose(i, 0.5 * o)
    # the old circular shifts repeat every click of the one crop once per copy
    rng = np.random.default_rng(0)
    crop = noise[:N3S]
    old = draw_spatial_mode(rng, p_point=0.0, n_samples=N3S)
    k_old = _clicks_in(pseudo_diffuse_noise(crop, dev, old["shifts_samples"])[0])
    assert np.unique(k_old).size < k_old.size and np.all(np.bincount(k_old)[np.unique(k_old)] == 8)


def test_copies_are_filtered_without_a_splice_and_match_a_plain_convolution():
    """Copy d is the file from offset d on, through h_d, with the file's preceding samples as the
    filter's input (linear convolution; indices wrap at the file's end)."""
    rng = np.random.default_rng(2)
    ir = rng.standard_normal((2, 8, 40)) * np.exp(-np.arange(40) / 8.0)
    dev = DeviceHRIRs(outer=ir[0], inear=ir[1], azimuth_deg=np.arange(8) * 45.0, inear_derived=False)
    m, n = 20000, 6000
    x = rng.standard_normal(m)
    offsets = np.array([0, 2500, 5000, 7500, 10000, 12500, 15000, 19000])  # the last one wraps
    o, i = pseudo_diffuse_noise_from_file(x, dev, offsets, n)
    ref = np.zeros((2, n))
    for d, off in enumerate(offsets):
        seg = x[(off - 39 + np.arange(n + 39)) % m]
        for mic in range(2):
            ref[mic] += np.convolve(seg, ir[mic, d])[39 : 39 + n]
    for got, want in ((o, ref[0] / np.sqrt(8)), (i, ref[1] / np.sqrt(8))):  # single precision (spatial.py)
        assert got.dtype == np.float64
        assert np.max(np.abs(got - want)) < 1e-6 * np.max(np.abs(want))


@pytest.mark.parametrize("seconds", [1.0, 5.0, 23.9, 24.0])
def test_short_noise_files_wrap_with_the_copies_as_far_apart_as_the_file_allows(seconds):
    m = int(seconds * AUDIO_FS)
    for seed in range(20):
        mode = draw_spatial_mode(np.random.default_rng(seed), p_point=0.0, n_samples=N3S, noise_length=m)
        s = np.sort(np.array(mode["offsets_samples"]))
        gaps = np.diff(np.concatenate([s, [s[0] + m]]))  # circular distances between neighbours
        spacing = min(N3S, m // 8)
        assert mode["min_spacing_samples"] == spacing and gaps.min() >= spacing
        assert np.all((s >= 0) & (s < m)) and mode["shifts_samples"] == (0,) * 8


def _render(noise, key_seed, copies, device, technique="lowpass"):
    from augment.dsp.recipe import render_sample

    rng = np.random.default_rng(key_seed)
    speech = 0.1 * np.random.default_rng(99).standard_normal(4 * AUDIO_FS)
    return render_sample(speech, noise, device, rng, technique=technique, rtfs=None, labels=None, alpha=0.5,
                         seg_len=N3S, diffuse_copies=copies)


def test_recipe_records_the_offsets_and_the_point_source_is_unchanged(head):
    from augment.dsp.spatial import add_white_noise, draw_white_noise_level_db

    dev = device_from_head_hrirs(head, outer_receiver="left")
    noise = np.random.default_rng(5).standard_normal(30 * AUDIO_FS)
    seen = set()
    for seed in range(12):
        new_s, new_r = _render(noise, seed, "file_offsets", dev)
        old_s, old_r = _render(noise, seed, "circular_shifts", dev)
        sp = new_r["spatial"]
        seen.add(sp["mode"])
        assert "offsets_samples" not in old_r["spatial"]  # the earlier recipe, field for field
        if sp["mode"] == "point":  # the same draws, the same sample
            for f in new_s:
                np.testing.assert_array_equal(new_s[f], old_s[f])
            assert sp["offsets_samples"] == [new_r["noise_offset"]] == [old_r["noise_offset"]]
            continue
        # diffuse: the recorded offsets (and the recorded draws after them) give the noise again
        assert len(set(sp["offsets_samples"])) == 8 and new_r["noise_offset"] == sp["offsets_samples"][0]
        o, i = pseudo_diffuse_noise_from_file(noise, dev, sp["offsets_samples"], N3S)
        g = new_r["gains"]["noise"] * new_r["gains"]["clipping_rescale"]
        np.testing.assert_allclose(new_s["noise_outer"], g * o, rtol=1e-9, atol=1e-12)
        rng = np.random.default_rng(seed)  # replay the draws: white noise from the same stream
        mode = None
        from augment.dsp.mix import choose_noise_segment, choose_segment

        choose_segment(0.1 * np.random.default_rng(99).standard_normal(4 * AUDIO_FS), N3S, rng)
        choose_noise_segment(noise, N3S, rng)
        mode = draw_spatial_mode(rng, n_directions=8, n_samples=N3S, noise_length=noise.size)
        assert list(mode["offsets_samples"]) == sp["offsets_samples"]
        level = draw_white_noise_level_db(rng)
        i2, _ = add_white_noise(i, level, rng)
        np.testing.assert_allclose(new_s["noise_inear"], g * i2, rtol=1e-9, atol=1e-12)
    assert seen == {"point", "diffuse"}
