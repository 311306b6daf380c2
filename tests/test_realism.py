"""Realistic data from real recordings (issue #8, items 1, 2, 4, 6): the guarded estimate, the
residual powers in the model file, the coherence-matched simulation, the random_phoneme draw, the
evaluation band, the schema refusal and determinism."""

import json

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from augment.cli import main
from augment.dsp.coherence import (
    complex_normals,
    draw_incoherent,
    incoherent_spectrum,
    leakage_matrix,
    precompensate,
)
from augment.constants import AUDIO_FS, MODEL_FS
from augment.dsp.fidelity import BAND_HZ, log_spectral_distance, octave_coherence
from augment.dsp.guard import MAX_GAIN_DB, MIN_FRAMES, GuardParams, guarded_rtf, max_gain_db, residual_power
from augment.dsp.high_band import high_band_spectra
from augment.io.model_store import ModelFileError, load_models, save_models
from augment.dsp.models import RTFModelSet
from augment.dsp.resample import resample
from augment.dsp.rtf import accumulate_spectra, speech_dependent_rtf, speech_independent_rtf
from augment.dsp.simulate import (
    frame_rtfs,
    model_length,
    random_label_pool,
    simulate_inear,
    simulate_inear_segment,
)
from augment.dsp.stft import n_frames, wola_analysis

from conftest import SHARED_DATA

K = 65


def _noise(rng, L, K=K):
    return rng.standard_normal((K, L)) + 1j * rng.standard_normal((K, L))


# --- item 1: guarded estimation ---------------------------------------------------------------

def _talker_sums(seed=0, few=2, n=400, spike_db=40.0):
    """One talker: label 1 many frames with H = 1, label 2 only ``few`` frames whose in-ear
    signal has a ``spike_db`` peak in bin 30 (what a few unlucky frames do on real pairs)."""
    rng = np.random.default_rng(seed)
    L = n + few
    Yo = _noise(rng, L)
    labels = np.array([1] * n + [2] * few)
    Yi = Yo + 0.3 * _noise(rng, L)
    Yi[30, n:] *= 10 ** (spike_db / 20)
    return accumulate_spectra(Yo, Yi, labels, 4)


def test_guard_gives_a_few_frame_label_the_prior_and_bounds_every_bin():
    s = _talker_sums()
    si = speech_independent_rtf(s.cross, s.auto)
    H_ls, _ = speech_dependent_rtf(s.cross, s.auto, s.frames)
    assert max_gain_db(H_ls, si)[2] > 30  # the paper's estimate: a +30 dB single-bin gain
    g = guarded_rtf(s.cross, s.auto, s.inear_auto, s.frames, si)
    assert s.frames[2] < MIN_FRAMES and g.prior_bins[2].all()  # too few frames: the prior everywhere
    assert np.allclose(g.H[2], si)
    assert not g.prior_bins[1].any() and np.allclose(g.H[1], H_ls[1])  # enough evidence: the paper's ratio
    assert np.all(max_gain_db(g.H, si)[s.frames > 0] <= MAX_GAIN_DB + 1e-9)
    # a label with enough frames but a spike in one bin of one recording: clipped to the bound
    s2 = _talker_sums(few=40)
    si2 = speech_independent_rtf(s2.cross, s2.auto)
    g2 = guarded_rtf(s2.cross, s2.auto, s2.inear_auto, s2.frames, si2)
    assert not g2.prior_bins[2, 30] and g2.clipped_bins[2, 30]
    assert max_gain_db(g2.H, si2)[2] == pytest.approx(MAX_GAIN_DB, abs=1e-6)
    # the same gain recurring in a second recording of the talker is supported by the data
    s3 = _talker_sums(few=40) + _talker_sums(seed=1, few=40)
    si3 = speech_independent_rtf(s3.cross, s3.auto)
    g3 = guarded_rtf(s3.cross, s3.auto, s3.inear_auto, s3.frames, si3, utterances=s3.utterance_counts)
    assert s3.utterance_counts[2] == 2 and g3.supported_bins[2, 30]
    assert max_gain_db(g3.H, si3)[2] > MAX_GAIN_DB + 3
    # without thresholds the guard is the paper's estimate
    off = GuardParams(min_frames=1, min_energy_frames=0.0, max_gain_db=np.inf)
    assert np.allclose(guarded_rtf(s.cross, s.auto, s.inear_auto, s.frames, si, params=off).H[1:3], H_ls[1:3])


def test_guard_takes_the_prior_in_bins_without_outer_energy():
    rng = np.random.default_rng(2)
    L = 300
    Yo = _noise(rng, L)
    labels = np.array([1] * 200 + [2] * 100)
    Yo[10, 200:] *= 1e-3  # label 2 has (almost) no outer energy in bin 10
    Yi = 2 * Yo + 0.1 * _noise(rng, L)
    s = accumulate_spectra(Yo, Yi, labels, 3)
    si = speech_independent_rtf(s.cross, s.auto)
    g = guarded_rtf(s.cross, s.auto, s.inear_auto, s.frames, si, prior=np.full(K, 5.0 + 0j))
    assert g.prior_bins[2, 10] and g.H[2, 10] == 5.0
    assert g.prior_bins[2].sum() == 1 and not g.prior_bins[1].any()


def test_guarded_estimator_and_the_papers_in_a_model_file(tmp_path):
    sums = {"a": _talker_sums(0), "b": _talker_sums(1)}
    ms = RTFModelSet(("sil", "x", "y", "z"), sums, {"a": ["a1"], "b": ["b1"]})
    save_models(tmp_path / "ls.h5", ms)
    save_models(tmp_path / "g.h5", ms.with_estimator("guarded"))
    ls, g = load_models(tmp_path / "ls.h5"), load_models(tmp_path / "g.h5")
    assert ls.estimator["name"] == "least-squares" and g.estimator["name"] == "guarded"
    for t in ("a", "b", None):
        assert max_gain_db(ls.model(t).sd, ls.model(t).si)[2] > 30
        assert np.all(max_gain_db(g.model(t).sd, g.model(t).si)[g.model(t).frames > 0] <= MAX_GAIN_DB + 1e-9)
    with h5py.File(tmp_path / "g.h5") as f:
        assert f["talkers/a/guard_prior_bins"][2] == K and f.attrs["guard_max_gain_db"] == MAX_GAIN_DB
    r = CliRunner().invoke(main, ["models", "inspect", str(tmp_path / "g.h5")])
    assert r.exit_code == 0, r.output
    assert "max |H_p/H_SI|" in r.output and "guard" in r.output
    rows = [x.split() for x in r.output.splitlines()]
    y_rows = [x for x in rows if x and x[0] == "y"]  # label y (2 frames per talker): 2 talkers + average
    assert len(y_rows) == 3 and all("prior" in x for x in y_rows), r.output


# --- item 2: residual powers and the coherence-matched model -----------------------------------

def test_residual_power_from_the_sums_equals_the_sum_over_frames(tmp_path):
    rng = np.random.default_rng(4)
    L = 500
    Yo = _noise(rng, L)
    labels = rng.integers(0, 4, L)
    Yi = Yo * (1 + labels)[None, :] * 0.5 + 0.4 * _noise(rng, L)
    s = accumulate_spectra(Yo, Yi, labels, 5)
    H = rng.standard_normal((5, K)) + 1j * rng.standard_normal((5, K))
    direct = np.stack([np.sum(np.abs(Yi[:, labels == p] - H[p][:, None] * Yo[:, labels == p]) ** 2, axis=1)
                       for p in range(5)])
    assert np.allclose(residual_power(s.cross, s.auto, s.inear_auto, H), direct)
    # stored in the model file with the stored RTFs, and the frame counts beside them
    ms = RTFModelSet(("sil", "a", "b", "c", "d"), {"t": s}, {"t": ["u"]})
    save_models(tmp_path / "m.h5", ms.with_estimator("guarded"))
    with h5py.File(tmp_path / "m.h5") as f:
        g = f["talkers/t"]
        sd, res = g["sd_rtf"][()], g["residual"][()]
        want = np.stack([np.sum(np.abs(Yi[:, labels == p] - sd[p][:, None] * Yo[:, labels == p]) ** 2, axis=1)
                         for p in range(5)])
        assert np.allclose(res, want) and res[4].sum() == 0  # label 4: no frames
        assert np.array_equal(g["residual_frames"][()], np.bincount(labels, minlength=5))
        si = g["si_rtf"][()]
        assert np.allclose(g["si_residual"][()], np.sum(np.abs(Yi - si[:, None] * Yo) ** 2, axis=1))
        assert np.allclose(g["outer_energy"][()], [np.sum(np.abs(Yo[:, labels == p]) ** 2) for p in range(5)])


def test_leakage_precompensation_gives_the_requested_power_after_synthesis():
    from augment.dsp.stft import wola_synthesis

    q = np.ones(K)
    q[18:23] = [2, 4, 8, 4, 2]  # a resonance and a notch 10 dB deep (a coherent band of the pair)
    q[38:43] = [0.5, 0.2, 0.1, 0.2, 0.5]
    v = precompensate(q, leakage_matrix())
    rng = np.random.default_rng(5)
    z = complex_normals(rng, 3000, K)
    y = wola_synthesis((np.sqrt(v)[None, :] * z).T, 2999 * 64)
    P = np.mean(np.abs(wola_analysis(y)[:, 5:-5]) ** 2, axis=1)
    err = 10 * np.log10(P / q)
    assert np.abs(err[1:-1]).max() < 0.4, err
    # without it (twice the power, no leakage model) the notch is filled in and the peak flattened
    naive = np.mean(np.abs(wola_analysis(wola_synthesis((np.sqrt(2 * q)[None, :] * z).T, 2999 * 64))[:, 5:-5]) ** 2, 1)
    assert 10 * np.log10(naive[40] / q[40]) > 1.2 and 10 * np.log10(naive[20] / q[20]) < -0.6


def _pair(rng, seconds, coh_gain, resid):
    """A recorded pair with a known coherence: the in-ear signal is the outer one through a fixed
    filter plus an independent noise with the same envelope (scaled with the outer energy)."""
    n = int(seconds * AUDIO_FS)
    t = np.arange(n) / AUDIO_FS
    env = 1 + 0.9 * np.sin(2 * np.pi * 2.5 * t) * np.sin(2 * np.pi * 0.31 * t)
    from scipy.signal import lfilter

    x = lfilter([1.0], [1.0, -0.95], rng.standard_normal(n)) * env
    f = np.fft.rfftfreq(n, 1 / AUDIO_FS)
    Hf = coh_gain / np.sqrt(1 + (f / 1200) ** 6) * np.exp(-2j * np.pi * f * 2e-4)
    y = np.fft.irfft(np.fft.rfft(x) * Hf, n)
    w = lfilter([1.0], [1.0, -0.95], rng.standard_normal(n)) * env * resid
    w = np.fft.irfft(np.fft.rfft(w) / np.sqrt(1 + (f / 1200) ** 6), n)  # the coherent part's shape
    return x, y + w


def _model_of(x, y):
    x5, y5 = resample(x, AUDIO_FS, MODEL_FS), resample(y, AUDIO_FS, MODEL_FS)
    Yo, Yi = wola_analysis(x5), wola_analysis(y5)
    labels = np.ones(Yo.shape[1], np.int64)
    s = accumulate_spectra(Yo, Yi, labels, 2)
    return RTFModelSet(("sil", "a"), {"t": s}, {"t": ["u"]}, {}, {"t": high_band_spectra(x, y)})


def test_coherence_matched_simulation_has_the_coherence_and_level_of_the_pair():
    rng = np.random.default_rng(6)
    train = _pair(rng, 20, 1.0, 0.8)
    m = _model_of(*train).model("t")
    x, y = _pair(rng, 12, 1.0, 0.8)  # the same "talker", another recording
    truth = octave_coherence(x, y, x)
    labels = np.ones(n_frames(model_length(len(x))), np.int64)
    sim, _ = simulate_inear(x, "speech_dependent_individual", m.si, m.sd, labels, 0.5, np.random.default_rng(0),
                            hb_rtf=m.hb, incoherent=m.incoherent())
    plain, _ = simulate_inear(x, "speech_dependent_individual", m.si, m.sd, labels, 0.5, None, hb_rtf=m.hb)
    got, ls_only = octave_coherence(x, sim, x), octave_coherence(x, plain, x)
    for c in (250.0, 500.0, 1000.0, 2000.0, 4000.0):
        assert 0.15 < truth[c] < 0.85, truth  # a pair of middling coherence
        assert abs(got[c] - truth[c]) < 0.05, (c, got[c], truth[c])
        assert ls_only[c] > truth[c] + 0.1  # least squares alone: too coherent
    from augment.dsp.fidelity import octave_level_errors

    lev = octave_level_errors(y, sim, x)
    assert all(abs(lev[c]) < 1.0 for c in (250.0, 500.0, 1000.0, 2000.0, 4000.0)), lev
    assert octave_level_errors(y, plain, x)[1000.0] < -1.0  # least squares alone: too quiet


def test_coherence_matched_is_deterministic_and_the_crop_path_is_bit_identical():
    rng = np.random.default_rng(7)
    m = _model_of(*_pair(rng, 10, 1.0, 0.8)).model("t")
    inc_model = m.incoherent()
    sd = np.stack([m.sd[1] * 10 ** (g / 20) for g in (0, -3, 2, 4, 1)])
    inc_model = type(inc_model)(inc_model.v_si, np.stack([inc_model.v_sd[1]] * 5), inc_model.v_hb)
    for n, hb in ((4 * AUDIO_FS + 37, m.hb), (50000, None), (9000, m.hb)):
        x = 0.1 * rng.standard_normal(n)
        r1, r2 = np.random.default_rng(11), np.random.default_rng(11)
        full, used = simulate_inear(x, "random_phoneme", m.si, sd, None, 0.5, r1, hb_rtf=hb, incoherent=inc_model)
        again, _ = simulate_inear(x, "random_phoneme", m.si, sd, None, 0.5, r2, hb_rtf=hb, incoherent=inc_model)
        assert np.array_equal(full, again)
        r3 = np.random.default_rng(11)
        H, used3 = frame_rtfs("random_phoneme", m.si, sd, n_frames(model_length(n)), None, 0.5, r3)
        inc = draw_incoherent(inc_model, used3, n_frames(model_length(n)), 0.5, r3,
                              n_frames(n, 256) if hb is not None else None)
        for start, length in ((0, 48000), (1, 3000), (5000, 48000), (n - 100, 3000), (12345, 20000), (255, 1000)):
            seg = simulate_inear_segment(x, H, start, length, hb_rtf=hb, inc=inc)
            ref = np.zeros(length)
            part = full[start : start + length]
            ref[: len(part)] = part
            assert np.array_equal(seg, ref), (n, start, length)
        # without the incoherent part: the chain as before, bit for bit
        plain, _ = simulate_inear(x, "random_phoneme", m.si, sd, None, 0.5, np.random.default_rng(11), hb_rtf=hb)
        H0, _ = frame_rtfs("random_phoneme", m.si, sd, n_frames(model_length(n)), None, 0.5, np.random.default_rng(11))
        assert np.array_equal(simulate_inear_segment(x, H0, 100, 3000, hb_rtf=hb), plain[100:3100])
        assert not np.array_equal(plain, full)


def test_incoherent_spectrum_scales_with_the_outer_frame_energy():
    rng = np.random.default_rng(8)
    So = _noise(rng, 6)
    So[:, 3] *= 10.0
    z = complex_normals(rng, 6, K)
    v = np.full(K, 0.5)
    N = incoherent_spectrum(So, v, z)
    e = np.sum(np.abs(So) ** 2, axis=0)
    assert np.allclose(np.abs(N), np.sqrt(0.5 * e)[None, :] * np.abs(z.T))


# --- item 4: the random_phoneme draw --------------------------------------------------------------

def test_random_phoneme_draws_only_labels_with_frames_of_talker_a():
    frames = np.array([50, 0, 7, 0, 3, 0, 0, 20])
    fallback = frames == 0
    pool = random_label_pool(frames, fallback)
    assert pool.tolist() == [2, 4, 7]  # no silence, no label without frames
    sd = np.ones((8, K), complex)
    rng = np.random.default_rng(0)
    _, used = frame_rtfs("random_phoneme", sd[0], sd, 5000, None, 0.5, rng, pool)
    assert set(np.unique(used).tolist()) == {2, 4, 7}
    counts = np.bincount(used, minlength=8)[[2, 4, 7]]
    assert counts.min() > 0.9 * 5000 / 3  # uniform over the pool
    _, paper = frame_rtfs("random_phoneme", sd[0], sd, 5000, None, 0.5, np.random.default_rng(0))
    assert set(np.unique(paper).tolist()) == set(range(8))  # the paper's draw: all P labels


# --- item 6: the evaluation band ----------------------------------------------------------------

def test_a_perfect_model_scores_below_0_3_db_in_the_model_band():
    rng = np.random.default_rng(9)
    n = 6 * AUDIO_FS
    from scipy.signal import lfilter

    x = lfilter([1.0], [1.0, -0.9], rng.standard_normal(n)) * (1 + 0.8 * np.sin(2 * np.pi * 3 * np.arange(n) / AUDIO_FS))
    f = np.fft.rfftfreq(n, 1 / AUDIO_FS)
    y = np.fft.irfft(np.fft.rfft(x) * (1 + 3 / (1 + (f / 300) ** 2)) / np.sqrt(1 + (f / 1500) ** 8)
                     * np.exp(-2j * np.pi * f * 2e-4), n)
    m = _model_of(x, y).model("t")
    for hb in (None, m.hb):
        sim, _ = simulate_inear(x, "speech_independent_averaged", m.si, m.sd, None, hb_rtf=hb)
        assert log_spectral_distance(y, sim, x) <= 0.3
    assert BAND_HZ[1] <= 2300.0
    # up to 2.5 kHz the chain's roll-off alone costs far more (the old band)
    sim, _ = simulate_inear(x, "speech_independent_averaged", m.si, m.sd, None)
    assert log_spectral_distance(y, sim, x, band=(50.0, 2500.0)) > 1.0


# --- schema -------------------------------------------------------------------------------------

def test_schema_2_and_incomplete_schema_3_files_are_refused(tmp_path):
    ms = RTFModelSet(("sil", "x", "y", "z"), {"a": _talker_sums(0)}, {"a": ["a1"]})
    p = save_models(tmp_path / "m.h5", ms)
    with h5py.File(p, "r+") as f:
        f.attrs["schema_version"] = 2
    with pytest.raises(ModelFileError, match=r"schema version 2 \(made before the residual powers.*--force"):
        load_models(p)
    p = save_models(tmp_path / "m3.h5", ms)
    with h5py.File(p, "r+") as f:
        del f["talkers/a/residual"]
    with pytest.raises(ModelFileError, match="talkers/a/residual is missing"):
        load_models(p)


# --- real pairs (TAPS), when present -------------------------------------------------------------

TAPS = SHARED_DATA / "paired_body" / "taps"


@pytest.mark.skipif(not TAPS.is_dir(), reason=f"{TAPS} not present (shared data is optional)")
def test_models_from_one_utterance_per_talker_of_real_pairs_stay_within_the_bound(tmp_path):
    manifest = tmp_path / "taps.jsonl"
    r = CliRunner().invoke(main, ["manifest", "paired", str(TAPS), str(manifest), "--taps", "--language", "ko"])
    assert r.exit_code == 0, r.output
    cfg = tmp_path / "taps.toml"
    cfg.write_text(f'[pipeline]\nwork_dir = "{tmp_path / "work"}"\n[corpus]\ntoy = false\nrecordings = "{manifest}"\n'
                   f'[estimate]\noutput = "{tmp_path / "m.h5"}"\nselect = "off"\n')  # the guarded default itself
    r = CliRunner().invoke(main, ["models", "build", "--config", str(cfg), "--utterances", "1"])
    assert r.exit_code == 0, r.output
    m = load_models(tmp_path / "m-T0-U1.h5")
    assert m.estimator["name"] == "guarded"
    ls = m.with_estimator("least-squares")
    assert max(max_gain_db(ls.model(t).sd, ls.model(t).si)[ls.model(t).frames > 0].max()
               for t in m.talkers) > MAX_GAIN_DB + 10  # the paper's estimate on these pairs
    for t in m.talkers + [None]:
        mod = m.model(t)
        assert np.all(max_gain_db(mod.sd, mod.si)[mod.frames > 0] <= MAX_GAIN_DB + 1e-9), t


# --- shards: off is the chain before, on changes only the in-ear signal and regenerates -------

def _shard_samples(folder):
    import io
    import json

    import soundfile as sf
    import webdataset as wds

    out = {}
    for tar in sorted(folder.glob("*.tar")):
        for s in wds.WebDataset(str(tar), shardshuffle=False):
            out[s["__key__"]] = (json.loads(s["json"]), {f: sf.read(io.BytesIO(s[f"{f}.flac"]))[0]
                                                          for f in ("clean", "clean_inear", "noise_outer")})
    return out


def test_coherence_matched_shards_off_on_and_regenerated(toy_models, toy_root):
    from augment.config import load_config
    from augment.io.hashing import digest_hex
    from augment.stages.pipeline import regenerate_sample

    from conftest import drop_unhashed_corpus_keys, write_config

    sets = {}
    for name, on in (("cohoff", False), ("cohon", True)):
        cfg_path = write_config(toy_root / f"{name}.toml", toy_root, name, align={"backend": "manifest"},
                                simulate={"coherence_matched": on})
        r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "random_phoneme"])
        assert r.exit_code == 0, r.output
        sets[name] = (cfg_path, _shard_samples(toy_root / "shards" / name / "random_phoneme"))
    off, on = sets["cohoff"][1], sets["cohon"][1]
    cfg = load_config(sets["cohoff"][0])
    before = cfg.to_dict(("mix", "spatial", "simulate", "estimate", "align", "corpus"))
    del before["simulate"]["coherence_matched"]  # hashed as if the key did not exist
    del before["simulate"]["incoherent_envelope"]  # hashed only with the coherence-matched part (issue #20)
    del before["estimate"]["hb_noise_floor"]  # "off" is hashed as absent (issue #20)
    before["simulate"]["technique"] = "random_phoneme"  # the set's technique (--technique), issue 22
    drop_unhashed_corpus_keys(before)
    assert {m["config_hash"] for m, _ in off.values()} == {
        digest_hex(json.dumps(before, sort_keys=True, separators=(",", ":")), 8)}
    assert not any("coherence_matched" in m for m, _ in off.values())
    assert sorted(on) == sorted(off)
    for key, (m_on, s_on) in on.items():
        m_off, s_off = off[key]
        assert m_on["coherence_matched"] == {"applied": True, "envelope": 0.5}  # the default β (issue #20)
        for k in ("segment", "snr_db", "noise_offset", "spatial", "frame_labels"):
            assert m_on[k] == m_off[k], k  # the same draws: only the in-ear own voice differs
        g_on, g_off = m_on["gains"]["clipping_rescale"], m_off["gains"]["clipping_rescale"]
        assert np.allclose(s_on["clean"] / g_on, s_off["clean"] / g_off, atol=2e-6)
        assert not np.allclose(s_on["clean_inear"] / g_on, s_off["clean_inear"] / g_off, atol=1e-4)
    key = sorted(on)[0]
    signals, meta = regenerate_sample(load_config(sets["cohon"][0]), key, "random_phoneme")
    assert np.allclose(signals["clean_inear"], on[key][1]["clean_inear"], atol=2 ** -22)
    assert meta["frame_labels"] == on[key][0]["frame_labels"]


def test_shuffled_label_control_keeps_segments_and_talker_stats_give_the_spread():
    from augment.stages.evaluate import shuffled_segments, talker_stats

    labels = np.array([3, 3, 3, 5, 5, 1, 1, 1, 1, 5, 2])
    a = shuffled_segments(labels, np.random.default_rng(1))
    b = shuffled_segments(labels, np.random.default_rng(1))
    assert np.array_equal(a, b) and len(a) == len(labels)
    seg = lambda x: sorted((int(s[0]), len(s)) for s in np.split(x, np.flatnonzero(np.diff(x)) + 1))  # noqa: E731
    assert seg(a) == seg(labels) or len(seg(a)) < len(seg(labels))  # neighbours of one label may merge
    assert sorted(a.tolist()) == sorted(labels.tolist())
    oct_ = lambda v: {c: v for c in (63.0, 125.0, 250.0, 500.0, 1000.0, 2000.0, 4000.0)}  # noqa: E731
    per_utt = {u: {"recorded": {"lsd_db": 0.0, "msc_outer_octave": oct_(r)},
                   "x": {"lsd_db": 1.0, "msc_outer_octave": oct_(s)}}
               for u, r, s in (("u1", 0.5, 0.6), ("u2", 0.3, 0.5), ("u3", 0.4, 0.4))}
    st = talker_stats(per_utt, {"u1": "a", "u2": "b", "u3": "b"})
    assert sorted(st["talkers"]) == ["a", "b"]
    d = st["msc_outer_dev"]["x"]  # talker a: +0.1; talker b: mean of +0.2 and 0.0 = +0.1
    assert d["mean"][250.0] == pytest.approx(0.1) and d["se"][250.0] == pytest.approx(0.0, abs=1e-12)
    assert 4000.0 not in d["mean"]


def test_incoherent_coefficients_are_complex_gaussian_and_any_frame_range_is_the_whole_draw():
    """Box–Muller coefficients: E|z|² = 1, uniform phase, real N(0, 1) at DC and Nyquist; a range
    of frames (the crop path) is the whole utterance's draw there, on both grids."""
    from augment.dsp.coherence import IncoherentModel
    from augment.dsp.high_band import HB_BINS

    rng = np.random.default_rng(21)
    z = complex_normals(rng, 4000, K)
    inner = z[:, 1:-1]
    assert z.dtype == np.complex64
    assert abs(np.mean(np.abs(inner) ** 2) - 1) < 0.01
    assert abs(np.mean(inner.real ** 2) - 0.5) < 0.01 and abs(np.mean(inner.real * inner.imag)) < 0.01
    assert abs(np.mean(np.abs(inner) ** 4) - 2) < 0.05  # exponential |z|^2: E|z|^4 = 2
    assert np.all(z[:, [0, -1]].imag == 0) and abs(np.mean(z[:, [0, -1]].real ** 2) - 1) < 0.05
    hist, _ = np.histogram(np.angle(inner), bins=8, range=(-np.pi, np.pi))
    assert hist.min() > 0.97 * hist.mean() and hist.max() < 1.03 * hist.mean()
    model = IncoherentModel(np.full(K, 0.1), np.full((3, K), 0.1), np.full(HB_BINS, 0.1))
    draw = draw_incoherent(model, np.array([0, 1, 2] * 100), 300, 0.5, np.random.default_rng(3), 220)
    whole, whole_hb = draw.z(), draw.z_hb()
    for a, b in ((0, 1), (7, 41), (150, 300), (299, 400), (33, 34)):
        assert np.array_equal(draw.z(a, b), whole[a:b])
        assert np.array_equal(draw.z_hb(a, b), whole_hb[a:b])
    assert np.all(whole_hb[:, :60] == 0) and np.all(whole_hb[:, -1].imag == 0)
