"""The high band above the 5 kHz model band (issue #13, augment/dsp/high_band.py): estimation, guard,
crossover, the simulation with and without it, the model file, and shards."""

import json

import h5py
import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from augment.constants import AUDIO_FS, MODEL_FS
from augment.dsp.high_band import (
    CROSSOVER_HIGH_HZ,
    CROSSOVER_LOW_HZ,
    HB_BINS,
    MAX_GAIN_DB,
    HighBandSums,
    crossover_weights,
    hb_freqs,
    high_band_rtf,
    high_band_spectra,
    join_high_band,
)
from augment.dsp.resample import resample
from augment.dsp.simulate import frame_rtfs, model_length, simulate_inear, simulate_inear_segment
from augment.dsp.stft import n_frames

from conftest import drop_unhashed_corpus_keys, md5s, write_config


def _apply(x, H_of_f, delay_s=0.0):
    """``x`` through a known LTI transfer (long FFT: circular, negligible for a short delay)."""
    X = np.fft.rfft(x)
    f = np.fft.rfftfreq(len(x), 1 / AUDIO_FS)
    return np.fft.irfft(X * H_of_f(f) * np.exp(-2j * np.pi * f * delay_s), len(x))


def _band_power_db(x, lo, hi):
    """Power in [lo, hi) Hz, dB (Welch, Hann, 4096: far less leakage than the 512 grid)."""
    from scipy.signal import welch

    f, p = welch(x, AUDIO_FS, nperseg=4096)
    return 10 * np.log10(np.sum(p[(f >= lo) & (f < hi)]) + 1e-30)


def test_estimator_recovers_a_known_high_band_transfer():
    rng = np.random.default_rng(0)
    x = rng.standard_normal(20 * AUDIO_FS)
    gain = lambda f: 10 ** (-(30 + 10 * np.log2(np.maximum(f, 2500) / 2500)) / 20)  # -30 dB to 2.5 kHz, then -10 dB/oct
    delay = 0.25e-3
    xi = _apply(x, gain, delay) + 1e-3 * rng.standard_normal(len(x))  # in-ear noise, 30 dB below at 2.5 kHz
    H, unreliable = high_band_rtf(high_band_spectra(x, xi))
    f = hb_freqs()
    b = (f >= 2500) & (f <= 7500)
    err_db = 20 * np.log10(np.abs(H[b]) / gain(f[b]))
    phase_err = np.degrees(np.abs(np.angle(H[b] * np.exp(2j * np.pi * f[b] * delay))))
    assert np.abs(err_db).max() < 0.5, err_db
    assert phase_err.max() < 5, phase_err
    assert not unreliable[b].any()
    # the sums add up like the low band's: two halves give the whole
    h = len(x) // 2
    s1, s2 = high_band_spectra(x[:h], xi[:h]), high_band_spectra(x[h:], xi[h:])
    assert (s1 + s2).frames == s1.frames + s2.frames and H.shape == (HB_BINS,)


def test_guard_replaces_empty_and_implausible_bins():
    """The documented rule on sums with known content: bins with (almost) no outer energy and
    bins above the gain bound are unreliable; a talker's take the average's value, the
    average's own are 0 (nothing added) or clipped to the bound with their phase kept."""
    f = hb_freqs()
    auto = np.where(f < 4000, 1.0, 1e-9)  # e.g. a recording made at 8 kHz: nothing above 4 kHz
    cross = 0.03 * auto * np.exp(-1j * f / 1000)
    cross[f >= 4000] = 1e-7  # what noise leaves there: |H| = 100, meaningless
    cross[(f >= 3000) & (f < 3200)] = 10.0 * np.exp(0.5j)  # +20 dB: above the bound
    sums = HighBandSums(cross, auto, auto, 100)
    fallback = np.full(HB_BINS, 0.01 + 0j)
    H, unreliable = high_band_rtf(sums, fallback=fallback)
    bad = (f >= 4000) | ((f >= 3000) & (f < 3200))
    assert np.array_equal(unreliable, bad)
    assert np.all(H[bad] == 0.01) and np.allclose(H[~bad], cross[~bad] / auto[~bad])
    Havg, unreliable_avg = high_band_rtf(sums)
    assert np.array_equal(unreliable_avg, bad) and np.all(Havg[f >= 4000] == 0)
    clipped = Havg[(f >= 3000) & (f < 3200)]
    assert np.allclose(np.abs(clipped), 10 ** (MAX_GAIN_DB / 20)) and np.allclose(np.angle(clipped), 0.5)
    # no outer energy above the crossover at all: nothing to estimate, nothing added
    H0, u0 = high_band_rtf(HighBandSums(cross, np.where(f < 2000, 1.0, 0.0), auto, 100))
    assert np.all(H0[f >= CROSSOVER_LOW_HZ] == 0) and u0[f >= CROSSOVER_LOW_HZ].all()


def test_crossover_is_complementary_leaves_the_low_band_and_keeps_time_alignment():
    f = hb_freqs()
    low, high = crossover_weights()
    assert np.array_equal(low + high, np.ones_like(low))
    assert np.all(low[f <= CROSSOVER_LOW_HZ] == 1) and np.all(high[f <= CROSSOVER_LOW_HZ] == 0)
    assert np.all(low[f >= CROSSOVER_HIGH_HZ] == 0) and np.all(np.diff(low) <= 0)
    rng = np.random.default_rng(2)
    x = rng.standard_normal(5 * AUDIO_FS + 123)
    # equal transfers in both bands: the sum is the input (L + W = 1 and the WOLA identity)
    assert np.max(np.abs(join_high_band(x, x, np.ones(HB_BINS)) - x)) < 1e-12
    # low band unchanged below the crossover: what the join changes lies above it
    y_low = rng.standard_normal(len(x))
    y = join_high_band(y_low, x, 0.1 * np.ones(HB_BINS))
    d = y - y_low
    assert _band_power_db(d, 50, CROSSOVER_LOW_HZ - 200) - _band_power_db(y_low, 50, CROSSOVER_LOW_HZ - 200) < -80
    assert _band_power_db(d, CROSSOVER_HIGH_HZ + 100, 8000) > _band_power_db(y_low, CROSSOVER_HIGH_HZ + 100, 8000) - 1
    # time-aligned: a click through the whole chain (zero-phase RTFs in both bands) stays put
    n = int(1.37 * AUDIO_FS) + 3
    click = np.zeros(n)
    click[n // 2] = 1.0
    si = np.ones(65, complex)
    out, _ = simulate_inear(click, "speech_independent_averaged", si, None, hb_rtf=0.5 * np.ones(HB_BINS))
    assert out.shape == click.shape
    assert abs(int(np.argmax(np.abs(out))) - n // 2) <= 1
    with pytest.raises(ValueError, match="16000 Hz"):
        simulate_inear(click, "speech_independent_averaged", si, None, fs=22050, hb_rtf=np.ones(HB_BINS))
    with pytest.raises(ValueError, match="lowpass"):
        simulate_inear(click, "lowpass", hb_rtf=np.ones(HB_BINS))


@pytest.mark.parametrize("incoherent", [False, True])
def test_join_computes_the_crossover_formula_over_every_bin_bit_for_bit(incoherent):
    """join_high_band skips the terms that are exactly zero (issue 23); the result is the
    module docstring's formula over all bins, L * STFT[y_low] + W * Hhb * So (+ W * incoherent),
    computed here the plain way, to the last bit."""
    from augment.dsp.coherence import incoherent_spectrum
    from augment.dsp.high_band import HB_FRAME, HB_HOP, _default_crossover
    from augment.dsp.stft import wola_analysis, wola_synthesis

    low, high, k1, k2 = _default_crossover()
    assert 0 < k1 < k2 < HB_BINS and np.all(low[:k1] == 1.0) and np.all(low[k2:] == 0.0)
    assert np.all(high[:k1] == 0.0) and np.all(high[k2:] == 1.0) and np.all((low[k1:k2] > 0) & (low[k1:k2] < 1))
    rng = np.random.default_rng(11)
    n = 3 * AUDIO_FS + 517
    y_low, x = rng.standard_normal(n), rng.standard_normal(n)
    hb = rng.standard_normal(HB_BINS) + 1j * rng.standard_normal(HB_BINS)
    Ylow, X = wola_analysis(np.stack([y_low, x]), HB_FRAME, HB_HOP)
    Y = low[:, None] * Ylow + (high * hb)[:, None] * X
    inc = ()
    if incoherent:
        v = rng.uniform(0.0, 0.1, HB_BINS)
        z = rng.standard_normal((X.shape[1], HB_BINS)) + 1j * rng.standard_normal((X.shape[1], HB_BINS))
        Y = Y + high[:, None] * incoherent_spectrum(X, v, z)
        inc = (v, z)
    assert np.array_equal(join_high_band(y_low, x, hb, *inc), wola_synthesis(Y, n, HB_FRAME, HB_HOP))


def test_segment_fast_path_equals_the_whole_utterance_with_the_high_band():
    rng = np.random.default_rng(3)
    f5 = np.fft.rfftfreq(128, 1 / MODEL_FS)
    si = 3.0 / (1 + (f5 / 800) ** 4) * np.exp(-2j * np.pi * f5 * 2e-4)
    sd = np.stack([si * 10 ** (g / 20) for g in rng.uniform(-6, 6, 5)])
    hb = 0.03 * np.exp(-2j * np.pi * hb_freqs() * 2e-4)
    for n in (4 * AUDIO_FS + 37, 50000, 9000):
        x = 0.1 * rng.standard_normal(n)
        H, _ = frame_rtfs("random_phoneme", si, sd, n_frames(model_length(n)), None, 0.5, np.random.default_rng(1))
        full, _ = simulate_inear(x, "random_phoneme", si, sd, None, 0.5, np.random.default_rng(1), hb_rtf=hb)
        for start, length in ((0, 48000), (1, 3000), (5000, 48000), (n - 100, 3000), (12345, 20000), (255, 1000)):
            seg = simulate_inear_segment(x, H, start, length, hb_rtf=hb)
            ref = np.zeros(length)
            part = full[start : start + length]
            ref[: len(part)] = part
            assert np.array_equal(seg, ref), (n, start, length)


def _held_out_toy(toy_root, models):
    from augment.align.inventory import Inventory
    from augment.align.labels import segments_to_frame_labels
    from augment.io.manifest.jsonl import read_manifest

    inv = Inventory(tuple(models.labels))
    for r in read_manifest(toy_root / "toy/recordings.jsonl"):
        if r.speaker in models.talkers:
            continue
        xo, fs = sf.read(toy_root / "toy" / r.sources["outer"])
        xi, _ = sf.read(toy_root / "toy" / r.sources["inear"])
        n5 = len(resample(xo, fs, MODEL_FS))
        yield r, xo, xi, segments_to_frame_labels([tuple(p) for p in r.alignment["phones"]], n5, inv)


def test_toy_inear_4k_octave_level_within_6_db_on_held_out_talkers(toy_models, toy_root):
    """Acceptance of #13 on the toy ground truth, talker split (models from t01-t03, evaluated on
    t04 and t05): the 4 kHz octave level of the simulated in-ear own voice is within ±6 dB of the
    recorded one with the high band, and far too low (the give-away) without it."""
    from augment.dsp.fidelity import octave_level_errors
    from augment.io.model_store import load_models

    models = load_models(toy_models["gt"][2].output)
    assert models.has_high_band
    rows = {}
    for r, xo, xi, labels in _held_out_toy(toy_root, models):
        for technique, talkers in (("speech_dependent_averaged", [None]),
                                   ("speech_independent_averaged", [None]),
                                   ("speech_dependent_individual", models.talkers)):
            for a in talkers:
                m = models.model(a)
                for hb in (True, False):
                    y, _ = simulate_inear(xo, technique, m.si, m.sd, labels, 0.5, hb_rtf=m.hb if hb else None)
                    e = octave_level_errors(xi, y, xo, centres=(4000.0,))[4000.0]
                    rows.setdefault((technique, hb), []).append(e)
    for (technique, hb), errs in rows.items():
        mean = float(np.mean(errs))
        if hb:
            assert abs(mean) <= 6.0, (technique, errs)
        else:
            assert mean < -10.0, (technique, errs)


def _old_schema(path):
    with h5py.File(path, "a") as f:
        f.attrs["schema_version"] = 1
        for g in list(f["talkers"].values()) + [f["average"]]:
            for k in [k for k in g if k.startswith("hb_")]:
                del g[k]


def test_model_file_holds_the_high_band_and_refuses_schema_1(toy_models, tmp_path):
    import shutil

    from augment.io.model_store import SCHEMA_VERSION, ModelFileError, load_models, read_attrs, save_models

    src = toy_models["gt"][2].output
    m = load_models(src)
    with h5py.File(src) as f:
        assert f.attrs["schema_version"] == SCHEMA_VERSION >= 2 and f.attrs["high_band"]
        assert list(f.attrs["hb_crossover_hz"]) == [CROSSOVER_LOW_HZ, CROSSOVER_HIGH_HZ]
        assert f["talkers/t01/hb_cross"].shape == (HB_BINS,) and f["average/hb_rtf"].shape == (HB_BINS,)
        assert np.allclose(f["average/hb_rtf"][()], m.high_band(None)[0])
        assert np.allclose(f["talkers/t02/hb_rtf"][()], m.model("t02").hb)
    pooled = m.hb_sums["t01"] + m.hb_sums["t02"] + m.hb_sums["t03"]
    assert np.allclose(m.high_band(None)[0], high_band_rtf(pooled)[0])  # pooled sums, not a mean
    # a set without a high band (made in code) is stored and read back as such
    bare = type(m)(m.labels, m.sums, m.utterances, {})
    p = save_models(tmp_path / "bare.h5", bare)
    assert not read_attrs(p)["high_band"] and load_models(p).model(None).hb is None
    # a file of schema version 1 (before the high band) is refused, naming the file and the fix
    old = tmp_path / "old.h5"
    shutil.copy(src, old)
    _old_schema(old)
    with pytest.raises(ModelFileError, match=r"old\.h5.*schema version 1.*high-band.*ovaug models build --force"):
        load_models(old)
    # a file claiming a high band without its datasets is corrupt
    broken = tmp_path / "broken.h5"
    shutil.copy(src, broken)
    with h5py.File(broken, "a") as f:
        del f["talkers/t01/hb_auto"]
    with pytest.raises(ModelFileError, match=r"talkers/t01/hb_auto is missing"):
        load_models(broken)


def test_high_band_setting_is_checked(tmp_path):
    from augment.config import ConfigError, load_config

    p = tmp_path / "x.toml"
    p.write_text('[simulate]\nhigh_band = "yes"\n')
    with pytest.raises(ConfigError, match="high_band"):
        load_config(p)
    assert load_config(None).simulate.high_band is True


def _shards(cfg_path, out=None, technique="speech_dependent_averaged"):
    from augment.cli import main

    args = ["shards", "build", "--config", str(cfg_path), "--technique", technique]
    if out:
        args += ["--out-dir", str(out)]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output


def _samples(folder):
    import io

    import webdataset as wds

    out = {}
    for tar in sorted(folder.glob("*.tar")):
        for s in wds.WebDataset(str(tar), shardshuffle=False):
            out[s["__key__"]] = (json.loads(s["json"]), sf.read(io.BytesIO(s["clean_inear.flac"]))[0])
    return out


def test_high_band_off_gives_the_paper_shards_and_on_adds_only_the_high_band(toy_models, toy_root):
    """``high_band = false``: no sample says it has a high band, the stored config hash is the one
    of the configuration without the key (as before #13), and the bytes do not depend on the
    model file's high band at all (the same md5s with a model file that has none). What this does
    not prove: equality with shards made by the code before #13 (checked by hand: README).
    ``high_band = true``: the same draws, the low band below the crossover unchanged, the high
    band present, and the same bytes again for the same seed."""
    from augment.config import load_config
    from augment.io.hashing import digest_hex
    from augment.io.model_store import load_models, read_attrs, save_models

    cfg_off = write_config(toy_root / "hboff.toml", toy_root, "hboff", align={"backend": "manifest"},
                           simulate={"high_band": False})
    _shards(cfg_off)
    out_off = toy_root / "shards" / "hboff" / "speech_dependent_averaged"
    off = _samples(out_off)
    cfg = load_config(cfg_off)
    paper = cfg.to_dict(("mix", "spatial", "simulate", "estimate", "align", "corpus"))
    del paper["simulate"]["high_band"]  # hashed as if the key did not exist
    del paper["estimate"]["hb_noise_floor"]  # without the high band it shapes nothing: not hashed (issue 20)
    paper["simulate"]["technique"] = "speech_dependent_averaged"  # the set's technique (--technique), issue 22
    drop_unhashed_corpus_keys(paper)  # and the [corpus] keys of issue 18 at their defaults
    assert {m["config_hash"] for m, _ in off.values()} == {
        digest_hex(json.dumps(paper, sort_keys=True, separators=(",", ":")), 8)}
    assert not any("high_band" in m for m, _ in off.values())
    # the same configuration with a model file without any high band: the same bytes
    mpath = toy_root / "models" / "hboff.h5"
    m = load_models(mpath)
    attrs = read_attrs(mpath)
    meta = {k: attrs[k] for k in ("manifest_hash", "inputs_hash", "seed", "config", "selection", "label_method",
                                  "estimator", "estimator_params")}
    save_models(mpath, type(m)(m.labels, m.sums, m.utterances, meta))
    assert not read_attrs(mpath)["high_band"] and read_attrs(mpath)["inputs_hash"] == attrs["inputs_hash"]
    _shards(cfg_off, toy_root / "shards" / "hboff_bare")
    assert md5s(toy_root / "shards" / "hboff_bare" / "speech_dependent_averaged") == md5s(out_off)

    cfg_on = write_config(toy_root / "hbon.toml", toy_root, "hbon", align={"backend": "manifest"},
                          simulate={"high_band": True})
    _shards(cfg_on)
    out_on = toy_root / "shards" / "hbon" / "speech_dependent_averaged"
    on = _samples(out_on)
    assert sorted(on) == sorted(off)
    for key, (meta_on, y_on) in on.items():
        meta_off, y_off = off[key]
        assert meta_on["high_band"] == {"applied": True, "crossover_hz": [CROSSOVER_LOW_HZ, CROSSOVER_HIGH_HZ]}
        assert meta_on["segment"] == meta_off["segment"] and meta_on["snr_db"] == meta_off["snr_db"]
        assert len(y_on) == len(y_off) == meta_on["segment"]["length"]
        assert abs(meta_on["measured_snr_db"] - meta_on["snr_db"]) < 1e-6
        # the joint clipping rescale sees the in-ear peaks, which the high band moves a little
        y_on = y_on / meta_on["gains"]["clipping_rescale"]
        y_off = y_off / meta_off["gains"]["clipping_rescale"]
        d = y_on - y_off
        assert _band_power_db(d, 50, CROSSOVER_LOW_HZ - 200) - _band_power_db(y_off, 50, CROSSOVER_LOW_HZ - 200) < -70
        assert _band_power_db(y_on, 2828, 5657) - _band_power_db(y_off, 2828, 5657) > 10
    _shards(cfg_on, toy_root / "shards" / "hbon_again")
    assert md5s(toy_root / "shards" / "hbon_again" / "speech_dependent_averaged") == md5s(out_on)


def _pair_with_floor(seed: int, clicks: int = 0, n: int = 16000 * 6):
    """Outer: white noise with a syllable-rate envelope; in-ear: a low-pass of it (own voice, little
    above 4 kHz) plus a stationary sensor floor, and ``clicks`` in-ear-only bursts (EBEN-like)."""
    from scipy.signal import butter, sosfilt

    rng = np.random.default_rng(seed)
    t = np.arange(n) / 16000
    xo = rng.standard_normal(n) * (0.1 + np.abs(np.sin(2 * np.pi * 2.5 * t)))
    xi = sosfilt(butter(4, 1500, fs=16000, output="sos"), xo) + 1e-3 * rng.standard_normal(n)
    for c in rng.choice(np.arange(20, n // 512 - 20), clicks, replace=False):
        xi[c * 512: c * 512 + 64] += 0.3 * rng.standard_normal(64)  # 4 ms burst, ~30 dB over the floor
    return xo, xi


def test_in_ear_transients_stay_out_of_the_high_band_level():
    """Issue #20: a few in-ear clicks (nothing in the outer signal) in the estimation pair made
    the high band's incoherent part too loud on every other recording (EBEN: +8 dB at 4–8 kHz).
    Left out of the sums, the held-out 4–8 kHz level is within ±3 dB; the frames left out are
    the clicks, not own voice or pauses."""
    from augment.dsp.fidelity import FRAME as FR, HOP as HP, active_frames
    from augment.dsp.high_band import HB_FRAME, HB_HOP, high_band_spectra, in_ear_transients
    from augment.dsp.models import RTFModelSet
    from augment.dsp.rtf import accumulate_spectra
    from augment.dsp.resample import resample
    from augment.dsp.simulate import simulate_inear
    from augment.dsp.stft import wola_analysis

    xo, xi = _pair_with_floor(1, clicks=4)
    Yo, Yi = wola_analysis(xo, HB_FRAME, HB_HOP), wola_analysis(xi, HB_FRAME, HB_HOP)
    tr = in_ear_transients(Yo, Yi)
    assert 4 <= tr.sum() <= 8, f"{tr.sum()} frames taken for 4 clicks"
    clean = _pair_with_floor(2)
    assert not in_ear_transients(*(wola_analysis(v, HB_FRAME, HB_HOP) for v in clean)).any(), \
        "own voice and pauses must not count as transients"
    Y5o, Y5i = wola_analysis(resample(xo, 16000, 5000)), wola_analysis(resample(xi, 16000, 5000))
    s = accumulate_spectra(Y5o, Y5i, np.zeros(Y5o.shape[1], np.int64), 1)
    m = RTFModelSet(("sil",), {"t": s}, hb_sums={"t": high_band_spectra(xo, xi)}).model("t")
    y, _ = simulate_inear(clean[0], "speech_independent_individual", m.si, m.sd, None, 0.5,
                          np.random.default_rng(0), hb_rtf=m.hb, incoherent=m.incoherent())
    R, S = wola_analysis(clean[1], FR, HP), wola_analysis(y, FR, HP)
    act = active_frames(clean[0])
    f = np.fft.rfftfreq(FR, 1 / 16000)
    b = (f >= 4000) & (f < 8000)
    err = 10 * np.log10(np.sum(np.abs(S[b][:, act]) ** 2) / np.sum(np.abs(R[b][:, act]) ** 2))
    assert abs(err) <= 3.0, f"held-out 4–8 kHz level {err:+.1f} dB re the recording (the clicks' residual?)"
