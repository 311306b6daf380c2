"""The reference trainer (ovaug_train/, docs/training.md) on toy shards.

Skipped, with the reason, where torch (or pesq / pystoi for the evaluation tests) cannot be
imported: CI installs the on-disk CPU build of torch when it can (.ci/run) and the rest from
``pip install -e '.[train]'``.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

torch = pytest.importorskip("torch", reason="torch is not installed (optional: pip install -e '.[train]')")

from conftest import REPO  # noqa: E402

from ovaug_train.data import ShardSet, batches, make_example  # noqa: E402
from ovaug_train.model import FTJNF, STFT, ModelConfig, count_parameters  # noqa: E402
from ovaug_train.presets import PRESETS  # noqa: E402
from ovaug_train.train import TrainConfig, load_checkpoint, train  # noqa: E402

TINY = dict(preset="small", f_hidden=12, t_hidden=12, batch_size=4, crop_seconds=0.5, lr=3e-3)


def _cfg(shards, out, **kw) -> TrainConfig:
    args = {**TINY, **kw}
    return TrainConfig(train=str(shards), out=str(out), **args)


def _quiet(*_):
    pass


@pytest.fixture(scope="module")
def test_shards(rp_shards, toy_root):
    from augment.cli import main

    cfg_path, _ = rp_shards
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--set", "test"])
    assert r.exit_code == 0, r.output
    return toy_root / "shards" / "auto" / "test"


@pytest.fixture(scope="module")
def npy_shards(rp_shards, tmp_path_factory):
    from augment.cli import main

    cfg_path, _ = rp_shards
    out = tmp_path_factory.mktemp("npy")
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "random_phoneme",
                                  "--format", "npy", "--out-dir", str(out)])
    assert r.exit_code == 0, r.output
    return out / "random_phoneme"


def test_paper_preset_has_the_papers_size():
    m = FTJNF(ModelConfig(512, 128))
    assert count_parameters(m) == 1_390_084  # "approximately 1.4 M parameters"
    y = torch.randn(1, 2, 1024)
    assert m(y).shape == (1, 1024)


def test_mask_bound_scales_the_tanh_masks_and_passthrough_gains_above_one_need_it():
    torch.manual_seed(0)
    y = torch.randn(1, 2, 4096)
    for bound in (1.0, 4.0):
        m = FTJNF(ModelConfig(8, 8, mask_bound=bound))
        with torch.no_grad():
            m.dense.bias.fill_(20.0)  # tanh saturates: every real and imaginary part at the bound
            M = torch.view_as_real(m.masks(m.stft(y)))
        assert torch.allclose(M, torch.full_like(M, bound), atol=1e-4), bound
    # the paper's tanh (bound 1) cannot give M_i = 2 (an in-ear bin 6 dB too weak); bound 4 can
    m = FTJNF(ModelConfig(8, 8, mask_bound=4.0))
    with torch.no_grad():
        m.dense.weight.zero_()
        m.dense.bias.copy_(torch.tensor([0.0, 0.0, float(torch.atanh(torch.tensor(0.5))), 0.0]))
        out = m(y)
    assert torch.allclose(out, 2.0 * y[0, 1], atol=1e-4)


def test_mask_bound_from_the_preset_the_flag_and_the_init_checkpoint(rp_shards, tmp_path):
    _, shards = rp_shards
    assert TrainConfig(train=str(shards), out="x").resolved().mask_bound == PRESETS["small"].get("mask_bound", 1.0)
    assert TrainConfig(train=str(shards), out="x", mask_bound=2.5).resolved().mask_bound == 2.5
    train(_cfg(shards, tmp_path / "a", epochs=1, mask_bound=3.0), device="cpu", threads=1, progress=False, log=_quiet)
    ck = load_checkpoint(tmp_path / "a" / "best.pt")
    assert ck["model_config"]["mask_bound"] == 3.0
    ft = TrainConfig(train=str(shards), out="y", init=str(tmp_path / "a" / "best.pt")).resolved()
    assert ft.mask_bound == 3.0


def test_stft_reconstructs_perfectly():
    st = STFT()
    x = torch.randn(2, 16000)
    assert torch.allclose(st.inverse(st(x), 16000), x, atol=1e-5)


def test_a_few_steps_lower_the_training_loss(rp_shards, tmp_path):
    _, shards = rp_shards
    r = train(_cfg(shards, tmp_path / "run", epochs=5), device="cpu", threads=1, progress=False, log=_quiet)
    hist = [json.loads(line) for line in (tmp_path / "run" / "history.jsonl").read_text().splitlines()]
    assert r["status"] == "max epochs" and r["steps"] == 10 and len(hist) == 5
    assert hist[-1]["train_loss"] < 0.9 * hist[0]["train_loss"], hist
    assert hist[-1]["val_loss"] < hist[0]["val_loss"], hist
    assert (tmp_path / "run" / "best.pt").is_file()
    best = load_checkpoint(tmp_path / "run" / "best.pt")
    assert best["state"]["best_val"] == min(h["val_loss"] for h in hist)


def test_resume_reproduces_an_uninterrupted_run(rp_shards, tmp_path):
    _, shards = rp_shards
    kw = dict(epochs=3, seed=3)
    train(_cfg(shards, tmp_path / "a", **kw), device="cpu", threads=1, progress=False, log=_quiet)
    # interrupted mid-epoch (step 3 of 6 = batch 1 of epoch 2), then at the end of epoch 2 before
    # its validation, then run to the end
    b = tmp_path / "b"
    assert train(_cfg(shards, b, **kw), device="cpu", threads=1, progress=False, stop_after=3, log=_quiet)["status"] == "interrupted"
    assert train(_cfg(shards, b, **kw), resume=True, device="cpu", threads=1, progress=False, stop_after=1, log=_quiet)["status"] == "interrupted"
    assert load_checkpoint(b / "last.pt")["state"]["batch"] == 2
    train(_cfg(shards, b, **kw), resume=True, device="cpu", threads=1, progress=False, log=_quiet)
    A, B = load_checkpoint(tmp_path / "a" / "last.pt"), load_checkpoint(b / "last.pt")
    assert A["state"]["step"] == B["state"]["step"] == 6
    for k, v in A["model"].items():
        assert torch.equal(v, B["model"][k]), k
    for sa, sb in zip(A["optimizer"]["state"].values(), B["optimizer"]["state"].values()):
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
    ha = [(h["train_loss"], h["val_loss"]) for h in A["state"]["history"]]
    hb = [(h["train_loss"], h["val_loss"]) for h in B["state"]["history"]]
    assert ha == hb
    # and another seed really gives another run
    train(_cfg(shards, tmp_path / "c", epochs=1, seed=4), device="cpu", threads=1, progress=False, log=_quiet)
    train(_cfg(shards, tmp_path / "d", epochs=1, seed=3), device="cpu", threads=1, progress=False, log=_quiet)
    C, D = load_checkpoint(tmp_path / "c" / "last.pt"), load_checkpoint(tmp_path / "d" / "last.pt")
    assert not torch.equal(C["model"]["dense.weight"], D["model"]["dense.weight"])


def test_fine_tuning_the_dense_layer_only(rp_shards, tmp_path):
    _, shards = rp_shards
    train(_cfg(shards, tmp_path / "base", epochs=1), device="cpu", threads=1, progress=False, log=_quiet)
    base = load_checkpoint(tmp_path / "base" / "best.pt")
    cfg = TrainConfig(train=str(shards), out=str(tmp_path / "ft"), preset="small", batch_size=4, crop_seconds=0.5,
                      epochs=1, init=str(tmp_path / "base" / "best.pt"), finetune="dense")
    r = train(cfg, device="cpu", threads=1, progress=False, log=_quiet)
    ft = load_checkpoint(tmp_path / "ft" / "best.pt")
    assert r["trainable"] == 12 * 4 + 4 and ft["train_config"]["lr"] == 1e-4  # the preset's fine-tuning lr
    assert ft["model_config"]["f_hidden"] == 12  # sizes come from the initial checkpoint
    for k, v in base["model"].items():
        same = torch.equal(v, ft["model"][k])
        assert same == (not k.startswith("dense.")), k


def test_reads_npy_shards_like_flac_shards(rp_shards, npy_shards, tmp_path):
    _, flac = rp_shards
    a = {e.key: e for e in ShardSet(flac, "train").ordered()}
    b = {e.key: e for e in ShardSet(npy_shards, "train").ordered()}
    assert sorted(a) == sorted(b) and len(a) == 8
    for k in a:
        # the same samples: 24-bit FLAC vs float32 differ by the quantization only
        assert np.max(np.abs(a[k].clean - b[k].clean)) < 1e-6
        assert np.max(np.abs(a[k].noisy - b[k].noisy)) < 1e-6
        assert a[k].meta["normalization"] == b[k].meta["normalization"]
        assert b[k].meta["audio_format"] == "npy"
    r = train(_cfg(npy_shards, tmp_path / "npy", epochs=2), device="cpu", threads=1, progress=False, log=_quiet)
    assert r["steps"] == 4


def test_normalization_follows_the_recipe(rp_shards):
    _, shards = rp_shards
    import tarfile

    tar = sorted(Path(shards).glob("train-*.tar"))[0]
    with tarfile.open(tar) as t:
        members = {m.name: t.extractfile(m).read() for m in t.getmembers()}
    key = sorted(n.split(".")[0] for n in members)[0]
    meta = json.loads(members[f"{key}.json"])
    outer = sf.read(io.BytesIO(members[f"{key}.outer.flac"]), dtype="float32")[0]
    clean = sf.read(io.BytesIO(members[f"{key}.clean.flac"]), dtype="float32")[0]
    sample = {"__key__": key, **{n.split(".", 1)[1]: v for n, v in members.items() if n.startswith(key + ".")}}
    ex = make_example(sample)
    n = meta["normalization"]
    np.testing.assert_allclose(ex.x[0], (outer - n["outer"]["mean"]) / n["outer"]["std"], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ex.target, clean * n["target_scale"], rtol=1e-5, atol=1e-6)
    assert abs(np.std(ex.x[0]) - 1) < 1e-3 and abs(np.mean(ex.x[0])) < 1e-3


def _write_shards(root: Path, n_shards: int = 3, per: int = 4) -> list[str]:
    import webdataset as wds

    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    entries, keys = [], []
    for s in range(n_shards):
        url = f"train-{s:06d}.tar"
        with wds.TarWriter(str(root / url)) as w:
            for i in range(per):
                key = f"s{s}_{i}"
                keys.append(key)
                rec = {"__key__": key, "json": json.dumps({"snr_db": 0.0}).encode()}
                for f in ("outer", "inear", "clean"):
                    buf = io.BytesIO()
                    sf.write(buf, (0.1 * rng.standard_normal(1600)).astype(np.float32), 16000, format="FLAC", subtype="PCM_24")
                    rec[f"{f}.flac"] = buf.getvalue()
                w.write(rec)
        entries.append({"url": url, "nsamples": per})
    (root / "train-shardindex.json").write_text(json.dumps({"__kind__": "wids-shard-index-v1", "wids_version": 1,
                                                            "name": "train", "shardlist": entries}))
    return keys


def test_epochs_shuffle_across_shards_deterministically(tmp_path):
    keys = _write_shards(tmp_path / "s")
    ds = ShardSet(tmp_path / "s", "train")
    assert len(ds) == 12
    e0 = [e.key for e in ds.epoch(seed=1, epoch=0, buffer=6)]
    assert sorted(e0) == sorted(keys) and e0 == [e.key for e in ds.epoch(seed=1, epoch=0, buffer=6)]
    e1 = [e.key for e in ds.epoch(seed=1, epoch=1, buffer=6)]
    assert e1 != e0 and sorted(e1) == sorted(keys)
    assert [e.key for e in ds.epoch(seed=2, epoch=0, buffer=6)] != e0
    first = e0[:4]
    assert len({k.split("_")[0] for k in first}) > 1, first  # a batch mixes shards
    assert [e.key for e in ds.epoch(seed=1, epoch=0, buffer=6, skip=5)] == e0[5:]
    # no normalization in the recipe: computed from the signals
    x, t, exs = next(batches(ds.ordered(), 4))
    assert x.shape == (4, 2, 1600) and t.shape == (4, 1600)
    assert abs(float(np.std(x[0, 0])) - 1) < 1e-4


def test_evaluation_of_a_known_pair_matches_pesq_and_pystoi(test_shards):
    pesq = pytest.importorskip("pesq", reason="pesq is not installed (optional: pip install -e '.[train]')")
    pystoi = pytest.importorskip("pystoi", reason="pystoi is not installed (optional: pip install -e '.[train]')")
    from ovaug_train.evaluate import scores

    ex = next(iter(ShardSet(test_shards, "test").ordered()))
    ref, deg = ex.clean.astype(np.float64), ex.noisy[0].astype(np.float64)
    got = scores(ref, deg)
    # equal up to the last bits (pystoi's ESTOI differs in the 1e-16s between two identical calls)
    assert got["pesq"] == pytest.approx(pesq.pesq(16000, ref, deg, "wb"), rel=1e-12)
    assert got["stoi"] == pytest.approx(pystoi.stoi(ref, deg, 16000, extended=False), rel=1e-12)
    assert got["estoi"] == pytest.approx(pystoi.stoi(ref, deg, 16000, extended=True), rel=1e-12)
    assert got["estoi"] < got["stoi"] and 1.0 <= got["pesq"] <= 4.65


def test_evaluate_command_writes_json_markdown_png(rp_shards, test_shards, tmp_path):
    pytest.importorskip("pesq", reason="pesq is not installed (optional: pip install -e '.[train]')")
    pytest.importorskip("pystoi", reason="pystoi is not installed (optional: pip install -e '.[train]')")
    pytest.importorskip("matplotlib", reason="matplotlib is not installed")
    import pesq as pesq_pkg

    _, shards = rp_shards
    train(_cfg(shards, tmp_path / "run", epochs=1), device="cpu", threads=1, progress=False, log=_quiet)
    from ovaug_train.cli import main

    rc = main(["evaluate", str(tmp_path / "run" / "best.pt"), str(test_shards), "--out", str(tmp_path / "ev"),
               "--device", "cpu", "--max-samples", "5", "--threads", "1"])
    assert rc == 0
    res = json.loads((tmp_path / "ev" / "eval.json").read_text())
    assert (tmp_path / "ev" / "eval.png").stat().st_size > 10_000
    assert "| **all** |" in (tmp_path / "ev" / "eval.md").read_text()
    s = res["summary"]
    # the first 5 samples in index order (shards are in a shuffled order: any of the test SNRs)
    assert s["n"] == 5 and set(s["per_snr"]) <= {"-10", "-5", "0", "5", "10"} and s["per_snr"]
    assert set(s["overall"]) == {"enhanced", "outer", "inear", "delta"}
    # the unprocessed outer score of a sample is pesq on the stored signals, called directly
    ex = next(iter(ShardSet(test_shards, "test").ordered()))
    row = res["rows"][0]
    assert row["key"] == ex.key
    direct = pesq_pkg.pesq(16000, ex.clean.astype(np.float64), ex.noisy[0].astype(np.float64), "wb")
    assert row["outer"]["pesq"] == pytest.approx(direct, rel=1e-12)
    d = s["overall"]["delta"]["pesq"]["mean"]
    assert abs(d - (s["overall"]["enhanced"]["pesq"]["mean"] - s["overall"]["outer"]["pesq"]["mean"])) < 1e-9


def test_train_command_line_and_errors(rp_shards, tmp_path, capsys):
    from ovaug_train.cli import main

    _, shards = rp_shards
    rc = main(["train", str(shards), "--out", str(tmp_path / "cli"), "--f-hidden", "8", "--t-hidden", "8",
               "--crop-seconds", "0.25", "--epochs", "1", "--device", "cpu", "--threads", "1"])
    err = capsys.readouterr().err
    assert rc == 0 and "epoch 1/1: train" in err and (tmp_path / "cli" / "done.json").is_file()
    assert main(["train", str(tmp_path), "--out", str(tmp_path / "x"), "--device", "cpu"]) == 2
    assert "no shard index for split 'train'" in capsys.readouterr().err
    # a finished run is not overwritten by accident; --resume says it is done
    assert main(["train", str(shards), "--out", str(tmp_path / "cli"), "--device", "cpu"]) == 2
    assert "--resume continues it" in capsys.readouterr().err
    assert main(["train", str(shards), "--out", str(tmp_path / "cli"), "--device", "cpu", "--resume"]) == 0
    assert "already finished" in capsys.readouterr().err
    # the console script is installed with the package
    r = subprocess.run([sys.executable, "-m", "ovaug_train", "--help"], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0 and "evaluate" in r.stdout and "compare" in r.stdout


def test_broken_shards_and_a_file_that_is_no_checkpoint_are_one_line(rp_shards, tmp_path, capsys):
    """The reader audit: a tar cut inside a member, or another split's tar copied over one, gave a
    traceback or trained silently; evaluate on a JSON file gave an UnpicklingError traceback."""
    import shutil

    from ovaug_train.cli import main

    _, shards = rp_shards
    args = ["--out", str(tmp_path / "run"), "--f-hidden", "8", "--t-hidden", "8", "--crop-seconds", "0.25",
            "--max-steps", "2", "--device", "cpu", "--threads", "1", "--no-progress"]
    cut = tmp_path / "cut"
    shutil.copytree(shards, cut)
    index = json.loads((cut / ".train-shardindex.json").read_text())
    tar = cut / index["shardlist"][0]["url"]
    with open(tar, "r+b") as fh:
        fh.truncate(tar.stat().st_size // 2)
    assert main(["train", str(cut), *args]) == 2
    err = capsys.readouterr().err
    assert f"{tar}: " in err and "Traceback" not in err and "ovaug shards verify" in err, err
    index["shardlist"][0]["filesize"] = tar.stat().st_size  # past the size check: the tar itself
    (cut / ".train-shardindex.json").write_text(json.dumps(index))
    assert main(["train", str(cut), *args]) == 2
    err = capsys.readouterr().err
    assert f"{tar}: unreadable shard (ReadError" in err and "Traceback" not in err, err
    mixed = tmp_path / "mixed"
    shutil.copytree(shards, mixed)
    val = json.loads((mixed / ".val-shardindex.json").read_text())["shardlist"][0]["url"]
    shutil.copy(mixed / val, mixed / index["shardlist"][1]["url"])
    assert main(["train", str(mixed), *args]) == 2
    assert "bytes, but .train-shardindex.json says" in capsys.readouterr().err
    assert len(ShardSet(shards, "validation")) == len(ShardSet(shards, "val")) == 4  # the split's other name
    note = tmp_path / "config.json"
    note.write_text("{}")
    assert main(["evaluate", str(note), str(shards), "--split", "val", "--device", "cpu"]) == 2
    err = capsys.readouterr().err
    assert f"{note}: not an ovaug trainer checkpoint" in err and "Traceback" not in err, err


def test_compare_table_from_finished_runs(tmp_path, capsys):
    """--table-only: table, JSON and PNGs from the runs' eval.json rows (synthetic scores): Δ and
    contrasts are paired per test sample with bootstrap intervals; no 'beyond seed spread'."""
    from ovaug_train.cli import main
    from ovaug_train.compare import CONDITIONS, OTF_TECHNIQUE

    root = tmp_path / "shards"
    folders = {f"r{r}/{c[2]}" for c in CONDITIONS if c[2] for r in (0, 1)} | {f"r{r}/{OTF_TECHNIQUE}" for r in (0, 1)}
    for folder in folders | {"test"}:
        (root / folder).mkdir(parents=True, exist_ok=True)
        for split in (("test",) if folder == "test" else ("train", "val")):
            (root / folder / f".{split}-shardindex.json").write_text('{"shardlist": []}')
    out = tmp_path / "runs"
    rng = np.random.default_rng(0)
    keys = [f"x{t:02d}_u{u:02d}_snr{s}" for t in range(2) for u in range(4) for s in ("m5", "p0", "p5")]
    # talker x01's in-ear signal scores 0.2 higher than x00's
    base = [{"key": k, "snr_db": 0.0, "talker": k[:3], "outer": {m: 1.0 + 0.01 * i for m in ("pesq", "stoi", "estoi")},
             "inear": {m: 1.5 + 0.2 * (k[:3] == "x01") for m in ("pesq", "stoi", "estoi")}} for i, k in enumerate(keys)]
    out.mkdir()
    (out / "unprocessed.json").write_text(json.dumps({"index_hash": "missing", "max_samples": 0, "rows": base}))
    gain = {c[0]: 0.1 * i for i, c in enumerate(CONDITIONS)}
    gain["oracle"] = 1.0
    for name, *_rest in CONDITIONS:
        for rep in (0, 1):
            d = out / name / f"r{rep}"
            d.mkdir(parents=True)
            rows = [{**b, "enhanced": {m: b["outer"][m] + gain[name] + rng.normal(0, 0.02)
                                       for m in ("pesq", "stoi", "estoi")}} for b in base]
            (d / "eval.json").write_text(json.dumps({"rows": rows}))
            (d / "history.jsonl").write_text("".join(json.dumps({"epoch": e, "val_loss": 1.0 / e, "train_loss": 1.1 / e})
                                                     + "\n" for e in (1, 2, 3)))
    rc = main(["compare", "--shards", str(root), "--out", str(out), "--table-only", "--replicates", "0", "1",
               "--bootstrap", "300"])
    assert rc == 0, capsys.readouterr()
    md = (out / "compare.md").read_text()
    t = json.loads((out / "compare.json").read_text())
    assert "beyond seed spread" not in md and "95 % bootstrap interval" in md
    sd = t["conditions"]["sd_ind"]["delta"]["pesq"]
    assert sd["mean"] == pytest.approx(gain["sd_ind"], abs=0.01) and sd["lo"] < sd["mean"] < sd["hi"]
    assert (sd["n_replicates"], sd["n_utterances"], sd["n_samples"]) == (2, 8, 24)
    con = {(c["a"], c["b"]): c for c in t["contrasts"]}
    pc = con[("oracle", "recorded")]["pesq"]
    assert pc["lo"] > 0 and pc["mean"] == pytest.approx(1.0, abs=0.02), pc
    assert con[("sd_ind", "inear")]["pesq"]["mean"] == pytest.approx(gain["sd_ind"] - 0.6 + 0.115, abs=0.02)
    line = next(ln for ln in md.splitlines() if ln.startswith("| positive control > recorded only (must hold) |"))
    assert line.endswith("| yes, a > b |"), line
    # per test talker: the floors and each condition minus passthrough
    pt = t["per_talker"]
    assert sorted(pt) == ["x00", "x01"] and pt["x00"]["n"] == pt["x01"]["n"] == 12
    assert pt["x01"]["inear"] - pt["x00"]["inear"] == pytest.approx(0.2)
    assert pt["x00"]["outer"] == pytest.approx(1.0 + 0.01 * np.mean(range(12)))
    want = pt["x01"]["outer"] + gain["oracle"] - pt["x01"]["inear"]
    row = next(ln for ln in md.splitlines() if ln.startswith("| x01 | 12 |"))
    assert pt["x01"]["conditions"]["oracle"] - pt["x01"]["inear"] == pytest.approx(want, abs=0.01)
    assert f"{want:+.2f}"[:4] in row, row
    assert t["conditions"]["sd_ind"]["runs"]["0"]["best_epoch"] == 3
    pytest.importorskip("matplotlib", reason="matplotlib is not installed")
    assert (out / "compare.png").stat().st_size > 10_000 and (out / "curves.png").stat().st_size > 10_000
    # shards missing: a one-line refusal naming them, nothing trained
    rc = main(["compare", "--shards", str(tmp_path / "none"), "--out", str(tmp_path / "o2"), "--replicates", "0"])
    assert rc == 2 and "shards missing" in capsys.readouterr().out and not any((tmp_path / "o2").iterdir())


# -- on the fly (--on-the-fly PIPELINE) -----------------------------------------------------------

def test_on_the_fly_epoch_zero_is_the_shard_set_and_later_epochs_differ(rp_shards):
    from ovaug_train.online import OnTheFlySet

    cfg_path, shards = rp_shards
    otf, stored = OnTheFlySet(str(cfg_path), "random_phoneme", "train"), ShardSet(shards, "train")
    assert len(otf) == len(stored)
    a, b = list(otf.ordered()), list(stored.ordered())
    assert [e.key for e in a] == [e.key for e in b]
    for x, y in zip(a, b):  # the same normalized inputs up to the 24-bit encoding of the shards
        assert np.max(np.abs(x.noisy - y.noisy)) <= 2.0 ** -24 * 1.001
        assert np.allclose(x.x, y.x, atol=1e-4) and x.meta["snr_db"] == y.meta["snr_db"]
    e1 = {e.key: e for e in otf.epoch(seed=0, epoch=1)}
    assert sorted(e1) == sorted(e.key for e in a), "every utterance once per epoch"
    assert sum(e1[x.key].meta["snr_db"] != x.meta["snr_db"] for x in a) == len(a), "epoch 1 draws anew"
    resumed = [e.key for e in otf.epoch(seed=0, epoch=1, skip=3)]
    assert resumed == [e.key for e in otf.epoch(seed=0, epoch=1)][3:]


def test_train_on_the_fly_from_the_cli(rp_shards, tmp_path):
    from ovaug_train.cli import main as train_main

    cfg_path, _ = rp_shards
    out = tmp_path / "otf"
    rc = train_main(["train", "--on-the-fly", str(cfg_path), "--technique", "random_phoneme", "--out", str(out),
                     "--f-hidden", "8", "--t-hidden", "8", "--batch-size", "4", "--crop-seconds", "0.5",
                     "--epochs", "2", "--threads", "1", "--no-progress"])
    assert rc == 0
    hist = [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines()]
    assert len(hist) == 2 and all(np.isfinite(h["train_loss"]) and np.isfinite(h["val_loss"]) for h in hist)
    assert json.loads((out / "config.json").read_text())["on_the_fly"] == str(cfg_path)
    assert train_main(["train", "--out", str(tmp_path / "none")]) == 2  # neither shards nor --on-the-fly


# -- the training losses (--loss; issue 19: a loss that agrees with PESQ) -------------------------

def _phase_rotated(x: torch.Tensor, phi: float) -> torch.Tensor:
    """x with every STFT bin's phase turned by phi (a constant per bin: about an all-pass)."""
    st = STFT()
    X = st(x)
    return st.inverse(X * torch.exp(torch.tensor(1j * phi)), x.shape[-1])


def test_each_loss_is_zero_for_the_reference_and_positive_otherwise():
    from ovaug_train.model import LOSSES, make_loss
    from ovaug_train.presets import LOSS_NAMES

    # the CLI's choices are the trainer's losses, each also per sample
    assert LOSS_NAMES == (*LOSSES, *(n + "_per_sample" for n in LOSSES))
    torch.manual_seed(0)
    ref = torch.randn(2, 8000)
    for name in LOSS_NAMES:
        f = make_loss(name)
        assert float(f(ref, ref)) == 0.0, name
        for est in (0.5 * ref, ref + 0.05 * torch.randn_like(ref), torch.zeros_like(ref), _phase_rotated(ref, 1.0)):
            assert float(f(est, ref)) > 1e-4, name
    with pytest.raises(ValueError, match="unknown loss"):
        make_loss("l2")


def test_a_per_sample_loss_weighs_every_sample_the_same_whatever_its_level():
    """<loss>_per_sample: each sample's loss over that of a silent estimate. Scaling one sample's
    target and estimate (a lower SNR in the trainer's units) leaves it unchanged; the plain loss,
    a mean over the batch, moves with the louder sample. per_sample() of the plain losses averages
    to their value."""
    from ovaug_train.model import LOSSES, PerSampleNormalized, make_loss

    torch.manual_seed(4)
    ref = torch.randn(2, 8000)
    est = ref + 0.3 * torch.randn_like(ref)
    quiet = torch.tensor([[1.0], [0.1]])  # the second sample 20 dB lower
    for name in LOSSES:
        base, norm = make_loss(name), make_loss(name + "_per_sample")
        assert isinstance(norm, PerSampleNormalized) and type(norm.base) is type(base)
        assert float(base.per_sample(est, ref).mean()) == pytest.approx(float(base(est, ref)), rel=1e-5), name
        a, b = float(norm(est, ref)), float(norm(quiet * est, quiet * ref))
        # exact for the L1 losses; the compressed loss's floor (eps inside |X|) moves it a few %
        assert b == pytest.approx(a, rel=0.1 if name == "compressed_complex_mse" else 1e-3), (name, a, b)
        # the plain loss: the quiet sample's share drops
        pa = base.per_sample(est, ref)
        pb = base.per_sample(quiet * est, quiet * ref)
        assert float(pb[1] / pb.sum()) < 0.5 * float(pa[1] / pa.sum()), name
        # it is the mean of each sample's loss relative to silence
        silent = base.per_sample(torch.zeros_like(ref), ref)
        assert a == pytest.approx(float((base.per_sample(est, ref) / silent).mean()), rel=1e-4), name
    with pytest.raises(ValueError, match="compressed_complex_mse_per_sample"):
        make_loss("l2_per_sample")


def test_time_freq_l1_is_the_papers_loss_unchanged():
    from ovaug_train.model import TimeFreqL1, make_loss

    torch.manual_seed(1)
    ref, est = torch.randn(2, 8000), torch.randn(2, 8000)
    st = STFT()
    want = (est - ref).abs().mean() + (st(est, normalized=True).abs() - st(ref, normalized=True).abs()).abs().mean()
    assert isinstance(make_loss(), TimeFreqL1) and float(make_loss("time_freq_l1")(est, ref)) == pytest.approx(float(want), rel=1e-6)


def test_compressed_complex_mse_follows_its_formula():
    """For est = g ref both terms are (g^0.3 - 1)^2 |S|^0.6: L = (g^0.3 - 1)^2 mean |S|^0.6."""
    from ovaug_train.model import make_loss

    torch.manual_seed(2)
    ref = torch.randn(2, 8000)
    S = STFT()(ref, normalized=True).abs()
    f = make_loss("compressed_complex_mse")
    for g in (0.25, 0.5, 2.0):
        want = (g ** 0.3 - 1) ** 2 * float((S ** 0.6).mean())
        assert float(f(g * ref, ref)) == pytest.approx(want, rel=2e-3), g
    # a sign flip (phase pi in every bin): only the complex term, weight 0.3, sees it: 0.3 * 4 mean |S|^0.6
    assert float(f(-ref, ref)) == pytest.approx(0.3 * 4 * float((S ** 0.6).mean()), rel=2e-3)


def test_the_new_losses_punish_a_phase_rotation_less_than_the_papers():
    """Relative to the cost of a silent estimate, a phase rotation costs time_freq_l1 most (its time
    term), compressed_complex_mse less (only its 0.3-weighted complex term), mr_stft_mag_l1 least
    (only its 0.1 time term: the magnitudes at every resolution hardly change)."""
    from ovaug_train.model import MultiResSTFTMagL1, make_loss

    torch.manual_seed(3)
    ref = torch.randn(2, 16000)
    rot, zero = _phase_rotated(ref, np.pi / 2), torch.zeros_like(ref)
    rel = {n: float(make_loss(n)(rot, ref)) / float(make_loss(n)(zero, ref))
           for n in ("time_freq_l1", "compressed_complex_mse", "mr_stft_mag_l1")}
    assert rel["time_freq_l1"] > 0.7, rel
    assert rel["compressed_complex_mse"] < rel["time_freq_l1"] - 0.1, rel
    assert rel["mr_stft_mag_l1"] < 0.25, rel
    # its spectral part alone is (nearly) invariant to the rotation
    mag_only = MultiResSTFTMagL1(time_weight=0.0)
    assert float(mag_only(rot, ref)) < 0.05 * float(mag_only(zero, ref))


def test_the_loss_option_reaches_the_training(rp_shards, tmp_path, capsys):
    from ovaug_train.cli import main
    from ovaug_train.data import ShardSet
    from ovaug_train.model import make_loss
    from ovaug_train.train import load_model, validation_loss

    _, shards = rp_shards
    common = [str(shards), "--f-hidden", "8", "--t-hidden", "8", "--crop-seconds", "0.25", "--epochs", "1",
              "--device", "cpu", "--threads", "1", "--no-progress"]
    assert main(["train", *common, "--out", str(tmp_path / "mr"), "--loss", "mr_stft_mag_l1"]) == 0
    assert "loss mr_stft_mag_l1" in capsys.readouterr().err
    assert main(["train", *common, "--out", str(tmp_path / "tf")]) == 0
    assert json.loads((tmp_path / "mr" / "config.json").read_text())["loss"] == "mr_stft_mag_l1"
    assert json.loads((tmp_path / "tf" / "config.json").read_text())["loss"] == "time_freq_l1"
    assert load_checkpoint(tmp_path / "mr" / "best.pt")["train_config"]["loss"] == "mr_stft_mag_l1"
    # the recorded val loss is that loss's, of the trained model; and the weights differ from the
    # same seed's run with the paper's loss
    model, _ = load_model(tmp_path / "mr" / "best.pt")
    val = ShardSet(str(shards), "val")
    hist = json.loads((tmp_path / "mr" / "history.jsonl").read_text().splitlines()[0])
    assert hist["val_loss"] == pytest.approx(validation_loss(model, val, make_loss("mr_stft_mag_l1"), 4, "cpu"), rel=1e-5)
    assert hist["val_loss"] != pytest.approx(validation_loss(model, val, make_loss("time_freq_l1"), 4, "cpu"), rel=1e-2)
    a, b = (load_checkpoint(tmp_path / d / "best.pt")["model"] for d in ("mr", "tf"))
    assert not torch.equal(a["dense.weight"], b["dense.weight"])
    with pytest.raises(SystemExit):
        main(["train", *common, "--out", str(tmp_path / "x"), "--loss", "l2"])
    with pytest.raises(ValueError, match="unknown loss"):
        TrainConfig(train=str(shards), out="x", loss="l2").resolved()


def _compare_dry_run(tmp_path, monkeypatch, out: str, *args):
    """``ovaug-train compare`` on an empty recorded-only shard root with the scheduler stubbed:
    the train command of recorded r0, the settings in compare.json, compare.md, the run's stamp."""
    import ovaug_train.compare as cmp
    from ovaug_train.cli import main

    root = tmp_path / "shards"
    if not root.exists():
        for folder, splits in (("r0/recorded", ("train", "val")), ("test", ("test",))):
            (root / folder).mkdir(parents=True)
            for split in splits:
                (root / folder / f".{split}-shardindex.json").write_text('{"shardlist": []}')
    got = []
    monkeypatch.setattr(cmp, "_schedule", lambda jobs, parallel, log: got.extend(jobs))
    main(["compare", "--shards", str(root), "--out", str(tmp_path / out), "--replicates", "0", "--conditions",
          "recorded", *args])
    o = tmp_path / out
    return (next(j.cmd for j in got if j.name == "train recorded r0"),
            json.loads((o / "compare.json").read_text())["settings"], (o / "compare.md").read_text(),
            json.loads((o / "recorded" / "r0" / "job.json").read_text()))


@pytest.mark.parametrize("flag, key, values, papers, md", [
    ("--loss", "loss", ("compressed_complex_mse", "time_freq_l1"), "time_freq_l1", "loss `{}`"),
    ("--input-norm", "input_norm", ("joint", "per_mic"), "per_mic", "input normalization `{}`")])
def test_compare_passes_a_training_option_to_every_run_and_records_it(tmp_path, monkeypatch, flag, key, values,
                                                                      papers, md):
    for v in values:
        train_cmd, settings, text, stamp = _compare_dry_run(tmp_path, monkeypatch, v, flag, v)
        assert train_cmd[train_cmd.index(flag) + 1] == v
        assert settings[key] == v
        assert md.format(v) in text
        # the paper's value is left out of the stamp: runs made before the option stay valid
        assert stamp.get(key) == (None if v == papers else v)
        assert "--inear-eq" not in train_cmd and "inear_eq" not in stamp


def test_joint_input_normalization_keeps_the_in_ear_level_relative_to_the_outer(rp_shards):
    from ovaug_train.data import example_from_signals

    rng = np.random.default_rng(3)
    outer = rng.standard_normal(4000) * 0.5 + 0.1
    inear = rng.standard_normal(4000) * 0.05 - 0.02
    ex = example_from_signals("k", {"outer": outer, "inear": inear, "clean": outer * 0.3}, {})
    # per_mic (the paper): each signal at unit variance, whatever its level
    assert ex.model_input("per_mic") is ex.x
    assert np.std(ex.x[1]) == pytest.approx(1, abs=1e-4)
    # joint: both divided by the noisy outer signal's std, each its own mean removed
    j = ex.model_input("joint")
    np.testing.assert_allclose(j[0], (outer - outer.mean()) / outer.std(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(j[1], (inear - inear.mean()) / outer.std(), rtol=1e-4, atol=1e-5)
    assert ex.inear_ratio == pytest.approx(inear.std() / outer.std())
    # the target's scale is the same in both
    np.testing.assert_allclose(ex.target, outer * 0.3 / outer.std(), rtol=1e-5)
    with pytest.raises(ValueError, match="unknown input normalization"):
        ex.model_input("global")
    # batches carry the chosen normalization
    _, shards = rp_shards
    exs = list(ShardSet(str(shards), "val").ordered())[:2]
    xp, tp, _ = next(batches(exs, 2))
    xj, tj, _ = next(batches(exs, 2, input_norm="joint"))
    np.testing.assert_array_equal(xp[:, 0], xj[:, 0])
    np.testing.assert_array_equal(tp, tj)
    for b, e in enumerate(exs):
        np.testing.assert_allclose(xj[b, 1], xp[b, 1] * e.inear_ratio, rtol=1e-6)
    assert not np.allclose(xj[:, 1], xp[:, 1])


def test_the_input_normalization_reaches_training_checkpoint_evaluation_and_fine_tuning(rp_shards, test_shards,
                                                                                       tmp_path, capsys):
    from ovaug_train.cli import main
    from ovaug_train.evaluate import enhance, evaluate, scores
    from ovaug_train.train import load_model

    _, shards = rp_shards
    assert TrainConfig(train=str(shards), out="x").resolved().input_norm == "per_mic"  # the paper's
    with pytest.raises(ValueError, match="unknown input normalization"):
        TrainConfig(train=str(shards), out="x", input_norm="global").resolved()
    common = [str(shards), "--f-hidden", "8", "--t-hidden", "8", "--crop-seconds", "0.25", "--epochs", "1",
              "--device", "cpu", "--threads", "1", "--no-progress"]
    assert main(["train", *common, "--out", str(tmp_path / "j"), "--input-norm", "joint"]) == 0
    assert "input normalization joint" in capsys.readouterr().err
    assert main(["train", *common, "--out", str(tmp_path / "p")]) == 0
    ck = load_checkpoint(tmp_path / "j" / "best.pt")
    assert ck["model_config"]["input_norm"] == "joint"
    assert load_checkpoint(tmp_path / "p" / "best.pt")["model_config"]["input_norm"] == "per_mic"
    # the same seed's weights differ: the network saw other inputs
    assert not torch.equal(ck["model"]["dense.weight"], load_checkpoint(tmp_path / "p" / "best.pt")["model"]["dense.weight"])
    # evaluation feeds the checkpoint's normalization (not the paper's) to the network
    model, _ = load_model(tmp_path / "j" / "best.pt")
    ex = next(iter(ShardSet(test_shards, "test").ordered()))
    r = evaluate(tmp_path / "j" / "best.pt", test_shards, max_samples=1, plot=False, log=_quiet)
    want = scores(ex.clean, enhance(model, ex.model_input("joint"), ex.scale))
    wrong = scores(ex.clean, enhance(model, ex.x, ex.scale))
    assert r["rows"][0]["enhanced"]["pesq"] == pytest.approx(want["pesq"])
    assert want["pesq"] != pytest.approx(wrong["pesq"], abs=1e-6)
    # fine-tuning keeps the checkpoint's normalization; another one is refused
    assert TrainConfig(train=str(shards), out="y", init=str(tmp_path / "j" / "best.pt")).resolved().input_norm == "joint"
    with pytest.raises(ValueError, match="trained with input normalization 'joint'"):
        TrainConfig(train=str(shards), out="y", init=str(tmp_path / "j" / "best.pt"), input_norm="per_mic").resolved()


def test_compare_passes_the_in_ear_equalizer_to_every_run_and_records_it(tmp_path, monkeypatch):
    train_cmd, settings, md, stamp = _compare_dry_run(tmp_path, monkeypatch, "c", "--input-norm", "joint", "--inear-eq")
    assert "--inear-eq" in train_cmd and stamp["inear_eq"] is True and settings["inear_eq"] is True
    assert "learned in-ear equalizer" in md


def test_the_in_ear_equalizer_adds_a_per_bin_gain_to_the_in_ear_mask_only():
    torch.manual_seed(0)
    a = FTJNF(ModelConfig(8, 8))
    torch.manual_seed(0)
    b = FTJNF(ModelConfig(8, 8, inear_eq=True))
    assert count_parameters(b) == count_parameters(a) + 257 * 2
    x = torch.randn(2, 2, 4000)
    with torch.no_grad():
        # at g = 0 it is the paper's network (the other layers drawn as before)
        assert torch.equal(a(x), b(x))
        g = torch.randn(257, 2)
        b.inear_gain.copy_(g)
        Y = b.stft(x)
        dM = b.masks(Y) - a.masks(Y)
    np.testing.assert_allclose(dM[:, 0].abs().numpy(), 0, atol=1e-6)
    np.testing.assert_allclose(dM[:, 1].numpy(), np.broadcast_to(torch.view_as_complex(g).numpy()[None, :, None],
                                                                   dM[:, 1].shape), atol=1e-5)


def test_the_in_ear_equalizer_starts_at_the_least_squares_gain(rp_shards, tmp_path):
    from ovaug_train.data import example_from_signals
    from ovaug_train.model import STFT
    from ovaug_train.train import inear_equalizer

    rng = np.random.default_rng(1)
    exs = []
    for i in range(3):
        inear = rng.standard_normal(8000)
        # the target (clean outer) a known gain of the in-ear signal, plus an unrelated part
        clean = -0.4 * inear + 0.02 * rng.standard_normal(8000)
        exs.append(example_from_signals(f"k{i}", {"outer": rng.standard_normal(8000), "inear": inear,
                                                   "clean": clean}, {}))
    g = torch.view_as_complex(inear_equalizer(exs, "joint", STFT()))
    np.testing.assert_allclose(g.numpy(), -0.4, atol=0.01)  # the least-squares gain, every bin
    # training starts from it and stores it; fine-tuning keeps the network's form
    _, shards = rp_shards
    r = train(_cfg(shards, tmp_path / "eq", epochs=1, max_steps=1, lr=1e-12, input_norm="joint", inear_eq=True),
              device="cpu", threads=1, progress=False, log=_quiet)
    assert r["steps"] == 1
    ck = load_checkpoint(tmp_path / "eq" / "best.pt")
    assert ck["model_config"]["inear_eq"] is True
    start = inear_equalizer(ShardSet(str(shards), "train").ordered(), "joint", STFT())
    np.testing.assert_allclose(ck["model"]["inear_gain"].numpy(), start.numpy(), rtol=1e-4, atol=1e-6)
    assert TrainConfig(train=str(shards), out="y", init=str(tmp_path / "eq" / "best.pt")).resolved().inear_eq is True
    assert load_checkpoint(tmp_path / "eq" / "best.pt")["train_config"]["inear_eq"] is True
