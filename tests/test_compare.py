"""The comparison of issue 19: the world's held-out splits and realism, the evaluation's metrics
(they can fail), the bootstrap intervals and the replicate pipelines of ovaug_train/compare.py."""

from __future__ import annotations

import json

import numpy as np
import pytest
import soundfile as sf

from augment.dsp.fidelity import octave_coherence
from augment.recipes.compare_world import generate_compare_world, sentences


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    out = tmp_path_factory.mktemp("world")
    rec = generate_compare_world(out, seed=3, train_talkers=2, val_talkers=1, test_talkers=1, corpus_talkers=2,
                                 corpus_val_talkers=1, corpus_per_talker=3, min_ratio=1.0, test_per_talker=2, recorded_per_talker=2,
                                 log=lambda s: None)
    return out, rec


def _rows(path):
    return [json.loads(ln) for ln in path.read_text().splitlines()]


def test_test_talkers_and_sentences_are_in_no_training_set(world):
    out, rec = world
    recs, speech, oracle = (_rows(out / f) for f in ("recordings.jsonl", "speech.jsonl", "oracle.jsonl"))
    test = [r for r in recs if r["split"] == "test"]
    assert test, "no test recordings"
    train_texts = {r["text"] for r in recs + speech + oracle if r["split"] in ("train", "val")}
    train_talkers = {r["speaker"] for r in recs + speech + oracle if r["split"] in ("train", "val")}
    leaked = [r["id"] for r in test if r["text"] in train_texts]
    assert not leaked, f"test sentences also in a training set: {leaked}"
    assert not {r["speaker"] for r in test} & train_talkers, "a test talker is in a training set"
    texts = [r["text"] for r in recs + speech]
    assert len(texts) == len(set(texts)), "two utterances share a sentence"


def test_noise_files_are_split_and_the_ratio_is_recorded(world):
    out, rec = world
    tr = {p.name for p in (out / "noise" / "train").iterdir()}
    te = {p.name for p in (out / "noise" / "test").iterdir()}
    assert tr and te and len(tr) == len(rec["noise"]["train"]) and len(te) == len(rec["noise"]["test"])
    a = {sf.read(out / "noise" / "test" / n)[0].tobytes() for n in te}
    b = {sf.read(out / "noise" / "train" / n)[0].tobytes() for n in tr}
    assert not a & b, "a test noise file is a copy of a train one"
    per = {}
    for r in _rows(out / "recordings.jsonl"):
        per[r["speaker"]] = per.get(r["speaker"], 0) + 1
    assert per == {"r00": 2, "r01": 2, "v00": 2, "x00": 2}, per  # recorded_per_talker=2, test_per_talker=2
    s = rec["seconds"]
    assert rec["corpus_to_recorded_ratio"] == pytest.approx(s["corpus_train"] / s["recorded_train"], abs=0.01)


def test_a_corpus_below_the_ratio_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ValueError, match=r"fewer than 20x: raise corpus_per_talker"):
        generate_compare_world(tmp_path, train_talkers=1, val_talkers=1, test_talkers=1, corpus_talkers=1,
                               corpus_val_talkers=1, corpus_per_talker=1, min_ratio=20.0, test_per_talker=1,
                               log=lambda s: None)
    assert not (tmp_path / "world.json").exists() and not (tmp_path / "DONE").exists()
    with pytest.raises(ValueError, match=r"recorded_per_talker must be at least 1"):
        generate_compare_world(tmp_path / "w", recorded_per_talker=0, log=lambda s: None)
    assert not (tmp_path / "w").exists()


def test_the_in_ear_channel_is_partially_coherent_and_has_energy_above_2500_hz(world):
    out, _ = world
    r = [x for x in _rows(out / "recordings.jsonl") if x["split"] == "train"][0]
    o = sf.read(out / r["sources"]["outer"])[0]
    i = sf.read(out / r["sources"]["inear"])[0]
    msc = octave_coherence(o, i, o)
    for c in (250.0, 500.0, 1000.0, 2000.0):
        assert 0.05 < msc[c] < 0.85, f"{r['id']}: MSC {msc[c]:.2f} at {c:g} Hz, not partial"
    assert msc[2000.0] < msc[500.0], f"{r['id']}: coherence does not fall with frequency: {msc}"
    f = np.fft.rfftfreq(len(o), 1 / 16000)
    O, I = np.abs(np.fft.rfft(o)) ** 2, np.abs(np.fft.rfft(i)) ** 2
    hb = 10 * np.log10(I[f > 2500].sum() / O[f > 2500].sum())
    assert -35.0 < hb < -3.0, f"{r['id']}: in-ear level above 2.5 kHz {hb:.1f} dB re outer"


def test_the_seen_channel_test_set_is_the_test_utterances_through_train_channels(world):
    out, rec = world
    recs, seen = _rows(out / "recordings.jsonl"), _rows(out / "test_seen.jsonl")
    test = {r["id"]: r for r in recs if r["split"] == "test"}
    assert [r for r in seen if r["split"] != "test"] == [r for r in recs if r["split"] != "test"]
    seen_test = [r for r in seen if r["split"] == "test"]
    assert sorted(r["id"] for r in seen_test) == sorted(test)
    train_talkers = set(rec["recorded"]["train"])
    for r in seen_test:
        t = test[r["id"]]
        assert (r["speaker"], r["text"]) == (t["speaker"], t["text"])
        assert r["custom"]["channel_talker"] in train_talkers
        # the same outer own voice (another mic-noise draw), another in-ear channel
        o_seen, o_test = sf.read(out / r["sources"]["outer"])[0], sf.read(out / t["sources"]["outer"])[0]
        i_seen, i_test = sf.read(out / r["sources"]["inear"])[0], sf.read(out / t["sources"]["inear"])[0]
        assert np.corrcoef(o_seen, o_test)[0, 1] > 0.99, r["id"]
        assert np.sqrt(np.mean((i_seen - i_test) ** 2)) > 0.1 * np.sqrt(np.mean(i_test ** 2)), r["id"]


def test_the_corpus_talkers_cover_every_voice_variant():
    from augment.recipes.compare_world import VARIANTS, corpus_voices, voice_of

    talkers = [f"c{i:02d}" for i in range(len(VARIANTS))]
    voices = corpus_voices(talkers, seed=0)
    assert {v[0] for v in voices.values()} == {f"de+{v}" for v in VARIANTS}
    assert voices == corpus_voices(talkers, seed=0) and voices != corpus_voices(talkers, seed=1)
    # only the variant is dealt: rate, pitch and range are the talker's own draw
    assert all(voices[t][1:] == voice_of(t, 0)[1:] for t in talkers)


def test_extra_test_talkers_are_new_and_leave_the_world_as_it_was(world):
    import subprocess
    import sys
    from pathlib import Path

    out, rec = world
    before = {f: (out / f).read_bytes() for f in ("recordings.jsonl", "speech.jsonl", "oracle.jsonl", "DONE")}
    repo = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(repo / "bench" / "compare_extra_test_talkers.py"), str(out),
                        "--talkers", "2", "--per-talker", "1"], capture_output=True, text=True, cwd=repo)
    assert r.returncode == 0, r.stderr
    assert {f: (out / f).read_bytes() for f in before} == before
    rows = _rows(out / "test_extra.jsonl")
    test = [x for x in rows if x["split"] == "test"]
    assert [x["speaker"] for x in test] == ["y00", "y01"]
    world_rows = [x for f in ("recordings.jsonl", "speech.jsonl", "oracle.jsonl") for x in _rows(out / f)]
    assert not {x["text"] for x in test} & {x["text"] for x in world_rows}, "an extra test sentence is in the world"
    assert [x for x in rows if x["split"] != "test"] == [x for x in _rows(out / "recordings.jsonl") if x["split"] != "test"]
    for x in test:
        assert sf.read(out / x["sources"]["inear"])[0].size == x["num_samples"]


def test_the_world_is_deterministic(world, tmp_path):
    out, rec = world
    again = generate_compare_world(tmp_path, seed=3, train_talkers=2, val_talkers=1, test_talkers=1, corpus_talkers=2,
                                   corpus_val_talkers=1, corpus_per_talker=3, min_ratio=1.0, test_per_talker=2, recorded_per_talker=2,
                                   log=lambda s: None)
    assert again == rec
    for rel in ("recordings/r00/r00_u00_inear.flac", "oracle.jsonl", "speech.jsonl", "test_seen.jsonl"):
        assert (tmp_path / rel).read_bytes() == (out / rel).read_bytes(), rel
    assert sentences(5, 1) != sentences(5, 2)


# --- the evaluation can fail --------------------------------------------------------------------

def _speech():
    from augment.align.espeak import synthesize
    from augment.dsp.resample import resample

    r = synthesize("Die junge Frau kauft am Morgen einen roten Ball.", voice="de+f2")
    return resample(r.audio, r.fs, 16000).astype(np.float64)


def test_clean_against_clean_scores_the_ceiling_and_swapping_changes_the_score():
    pytest.importorskip("pesq", reason="the trainer's extra (pip install -e '.[train]') is not installed")
    pytest.importorskip("pystoi", reason="the trainer's extra (pip install -e '.[train]') is not installed")
    from ovaug_train.evaluate import scores

    s = _speech()
    top = scores(s, s)
    assert top["pesq"] == pytest.approx(4.64, abs=0.05), top
    assert top["stoi"] == pytest.approx(1.0, abs=1e-3) and top["estoi"] == pytest.approx(1.0, abs=1e-3), top
    rng = np.random.default_rng(0)
    deg = s + 0.05 * rng.standard_normal(len(s))  # added noise: PESQ weighs it unlike missing energy
    fwd, rev = scores(s, deg), scores(deg, s)
    assert fwd["pesq"] < 2.0 and fwd["stoi"] < 0.97, fwd
    assert abs(fwd["pesq"] - rev["pesq"]) > 0.05, f"PESQ symmetric in its arguments: {fwd['pesq']} {rev['pesq']}"
    assert abs(fwd["stoi"] - rev["stoi"]) > 1e-3 and abs(fwd["estoi"] - rev["estoi"]) > 1e-3, f"ESTOI symmetric: {fwd['estoi']} {rev['estoi']}"


def test_an_identity_model_gives_a_delta_of_about_zero():
    pytest.importorskip("pesq", reason="the trainer's extra (pip install -e '.[train]') is not installed")
    torch = pytest.importorskip("torch", reason="the trainer's extra is not installed")
    from ovaug_train.data import example_from_signals
    from ovaug_train.evaluate import enhance, scores

    s = _speech()
    rng = np.random.default_rng(1)
    noisy = s + 0.05 * rng.standard_normal(len(s))
    ex = example_from_signals("x", {"outer": noisy, "inear": 0.3 * s, "clean": s}, {})

    class Identity(torch.nn.Module):  # passes the normalized noisy outer input through
        def forward(self, y):
            return y[:, 0]

    est = enhance(Identity(), ex.x, ex.scale)
    d = scores(s, est)["pesq"] - scores(s, noisy)["pesq"]
    assert abs(d) < 0.02, f"identity model: ΔPESQ {d:+.3f}"


# --- statistics ----------------------------------------------------------------------------------

def test_bootstrap_interval_covers_zero_without_a_difference_and_excludes_it_with_one():
    from ovaug_train.compare import bootstrap_interval, utterance_of

    rng = np.random.default_rng(0)
    groups = [f"u{i // 5}" for i in range(60)]  # 12 utterances x 5 SNRs
    null = rng.normal(0.0, 0.2, (3, 60))
    r0 = bootstrap_interval(null, groups, 500)
    assert r0["lo"] < 0 < r0["hi"] and not r0["excludes_zero"], r0
    r1 = bootstrap_interval(null + 0.3, groups, 500)
    assert r1["lo"] > 0 and r1["excludes_zero"], r1
    assert r1["mean"] == pytest.approx(r0["mean"] + 0.3)
    assert bootstrap_interval(null, groups, 500) == r0  # seeded
    assert (r0["n_replicates"], r0["n_utterances"], r0["n_samples"]) == (3, 12, 60)
    assert utterance_of("x00_u03_snrm5") == "x00_u03" and utterance_of("x00_u03_snrp10") == "x00_u03"


def test_bootstrap_resamples_utterances_not_samples():
    """Five SNR copies of each utterance are not five independent samples: the interval of
    perfectly correlated copies is as wide as that of the utterances alone."""
    from ovaug_train.compare import bootstrap_interval

    rng = np.random.default_rng(2)
    per_utt = rng.normal(0.0, 0.2, (1, 12))
    copies = np.repeat(per_utt, 5, axis=1)
    a = bootstrap_interval(per_utt, [f"u{i}" for i in range(12)], 800)
    b = bootstrap_interval(copies, [f"u{i // 5}" for i in range(60)], 800)
    assert b["hi"] - b["lo"] == pytest.approx(a["hi"] - a["lo"], rel=0.2), (a, b)


def test_replicate_pipeline_sets_the_seed_and_nothing_else(tmp_path):
    from ovaug_train.compare import replicate_pipeline

    src = tmp_path / "p.toml"
    src.write_text('[pipeline]\nname = "compare"\nseed = 0\n\n[shards]\nsamples_per_utterance = 1\n')
    p = replicate_pipeline(src, 2, tmp_path / "out")
    import tomllib

    got, want = tomllib.loads(p.read_text()), tomllib.loads(src.read_text())
    assert got["pipeline"]["seed"] == 2
    got["pipeline"]["seed"] = 0
    assert got == want
    bare = tmp_path / "q.toml"
    bare.write_text('[pipeline]\nname = "x"\n')
    assert tomllib.loads(replicate_pipeline(bare, 1, tmp_path / "o").read_text())["pipeline"]["seed"] == 1


# --- the paper's own data: the recipe, dry run ---------------------------------------------------

def _make_n(*overrides, target="compare"):
    import shutil
    import subprocess
    from pathlib import Path

    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    repo = Path(__file__).resolve().parents[1]
    # OVAUG/install-train point at existing files so that -n prints only the compare recipe
    r = subprocess.run(["make", "-n", "-W", "pyproject.toml", target, *overrides, "BIN=/bin", "OVAUG=/bin/true"],
                       cwd=repo, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_make_compare_seen_scores_the_compare_models_on_the_seen_channel_test_set():
    out = _make_n(target="compare-seen")
    assert ("--set corpus.noise=data/compare_world/noise/test --set corpus.recordings=data/compare_world/test_seen.jsonl"
            " --set pipeline.name=compare_seen --out-dir shards/compare_seen") in " ".join(out.replace("\\", " ").split())
    assert "bench/compare_other_test_set.py runs/compare shards/compare_seen/test runs/compare_seen --jobs 2" in out


def test_make_compare_extra_adds_test_talkers_beside_the_world():
    out = " ".join(_make_n(target="compare-extra").replace("\\", " ").split())
    assert "bench/compare_extra_test_talkers.py data/compare_world --talkers 12 --per-talker 3" in out
    assert "--set corpus.recordings=data/compare_world/test_extra.jsonl --set pipeline.name=compare_extra" in out
    assert "bench/compare_other_test_set.py runs/compare shards/compare_extra/test runs/compare_extra" in out


def test_make_compare_dry_run_builds_the_world_the_oracle_and_held_out_test_noise():
    out = _make_n()
    assert "augment.recipes.compare_world --out data/compare_world" in out
    assert "--config pipelines/compare_oracle.toml --technique recorded --seed $r --out-dir shards/compare/r$r/oracle" in out
    assert "--set test --set corpus.noise=data/compare_world/noise/test --out-dir shards/compare" in out
    assert "compare --config pipelines/compare.toml --shards shards/compare" in out and "--preset medium --mask-bound 4 --epochs 12 --ft-steps 0" in out
    assert "--replicates 0 1 --conditions recorded si_ind sd_ind random_phoneme oracle --jobs 2" in out
    assert "--loss compressed_complex_mse" in out  # COMPARE_LOSS (issue 19); the paper's one variable away
    assert "--loss time_freq_l1" in _make_n("COMPARE_LOSS=time_freq_l1")
    # the input normalization and the in-ear equalizer (issue 19); the paper's network one setting away
    assert "--input-norm joint --inear-eq --replicates" in out
    paper = _make_n("COMPARE_INPUT_NORM=per_mic", "COMPARE_INEAR_EQ=0")
    assert "--input-norm per_mic --replicates" in " ".join(paper.split()) and "--inear-eq" not in paper


def test_the_hearpiece_recipe_dry_run_has_no_world_no_oracle_and_runs_the_paper_preset_on_cuda():
    from augment.config import load_config

    cfg = load_config("pipelines/hearpiece_compare.toml")
    assert (cfg.corpus.toy, cfg.spatial.outer_receiver, cfg.spatial.inear_receiver) == (False, "outer", "inear")
    out = _make_n("COMPARE_CONFIG=pipelines/hearpiece_compare.toml", "COMPARE_WORLD=", "COMPARE_ORACLE=",
                  "COMPARE_TEST_NOISE=/data/dns5/noise_test", "COMPARE_PRESET=paper", "COMPARE_EPOCHS=100",
                  "COMPARE_MASK_BOUND=1", "COMPARE_LOSS=time_freq_l1", "COMPARE_INPUT_NORM=per_mic",
                  "COMPARE_INEAR_EQ=0", "COMPARE_OPTS=--device cuda")
    assert "compare_world" not in out and "compare_oracle" not in out
    assert "--config pipelines/hearpiece_compare.toml --set test --set corpus.noise=/data/dns5/noise_test" in out
    assert "--preset paper --mask-bound 1 --epochs 100" in out and "--device cuda" in out
    assert "--loss time_freq_l1" in out  # the paper's loss
    assert "--input-norm per_mic" in out and "--inear-eq" not in out  # and its network


def test_a_few_hundred_steps_on_a_tiny_set_beat_the_noisy_input():
    """The trainer's network and loss learn something a comparison could measure: 200 steps on
    three utterances (noisy outer at 0 dB, a clean low-passed in-ear channel) raise PESQ on an
    unseen one above the noisy outer's."""
    pytest.importorskip("pesq", reason="the trainer's extra (pip install -e '.[train]') is not installed")
    torch = pytest.importorskip("torch", reason="the trainer's extra is not installed")
    from scipy.signal import butter, sosfilt

    from augment.align.espeak import synthesize
    from augment.dsp.resample import resample
    from ovaug_train.data import example_from_signals
    from ovaug_train.evaluate import enhance, scores
    from ovaug_train.model import FTJNF, ModelConfig, TimeFreqL1

    texts = sentences(4, 7)
    sos = butter(4, 2000, fs=16000, output="sos")
    exs = []
    for j, text in enumerate(texts):
        r = synthesize(text, voice="de+m3")
        s = resample(r.audio, r.fs, 16000).astype(np.float64)
        rng = np.random.default_rng(j)
        noisy = s + np.std(s) * rng.standard_normal(len(s))
        inear = sosfilt(sos, s) + 0.01 * np.std(s) * rng.standard_normal(len(s))
        exs.append(example_from_signals(f"u{j}", {"outer": noisy, "inear": inear, "clean": s}, {}))
    train, test = exs[:3], exs[3]
    torch.manual_seed(0)
    torch.set_num_threads(1)
    model = FTJNF(ModelConfig(16, 16))
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    loss_fn = TimeFreqL1()
    rng = np.random.default_rng(0)
    n = 8000
    for _ in range(200):
        xs, ts = [], []
        for e in (train[int(i)] for i in rng.integers(3, size=4)):
            a = int(rng.integers(e.x.shape[1] - n))
            xs.append(e.x[:, a:a + n])
            ts.append(e.target[a:a + n])
        loss = loss_fn(model(torch.from_numpy(np.stack(xs))), torch.from_numpy(np.stack(ts)))
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    est = enhance(model, test.x, test.scale)
    got, noisy = scores(test.clean, est)["pesq"], scores(test.clean, test.noisy[0])["pesq"]
    assert got > noisy + 0.2, f"after 200 steps PESQ {got:.2f}, the noisy outer {noisy:.2f}"


def test_a_larger_epoch_cap_extends_a_capped_run_and_redoes_anything_else(tmp_path):
    from ovaug_train.compare import _stamp_ok

    def run(status, epochs=4):
        d = tmp_path / f"{status.replace(' ', '_')}{epochs}"
        d.mkdir()
        (d / "job.json").write_text(json.dumps({"train": "x", "epochs": epochs, "seed": 0}))
        (d / "done.json").write_text(json.dumps({"status": status}))
        (d / "last.pt").write_bytes(b"state")
        (d / "eval.json").write_text("{}")
        return d

    d = run("max epochs")
    assert _stamp_ok(d, {"train": "x", "epochs": 10, "seed": 0}) is True
    assert (d / "last.pt").is_file() and not (d / "done.json").exists(), "the capped run was not kept to be extended"
    assert not (d / "eval.json").exists(), "the shorter run's evaluation would count as the extended run's"
    assert json.loads((d / "job.json").read_text())["epochs"] == 10
    for d, stamp in ((run("early stop"), {"train": "x", "epochs": 10, "seed": 0}),  # it ended by itself
                     (run("max epochs", 5), {"train": "x", "epochs": 4, "seed": 0}),  # a smaller cap
                     (run("max epochs", 6), {"train": "y", "epochs": 10, "seed": 0})):  # other shards
        assert _stamp_ok(d, stamp) is False
        assert not (d / "last.pt").exists() and json.loads((d / "job.json").read_text()) == stamp, d
