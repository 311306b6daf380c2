"""The second half end to end on the toy corpus: make shards."""

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from augment.cli import main
from augment.constants import TEST_SNRS_DB

from conftest import REPO, md5s, read_back_with, write_config

FIELDS = ("outer", "inear", "clean", "clean_inear", "noise_outer", "noise_inear")

# Runs in a fresh interpreter that imports webdataset, numpy and soundfile only: what a trainer has.
READER = r"""
import io, json, sys
import numpy as np, soundfile as sf, webdataset as wds
out = []
for url in sys.argv[1:]:
    for s in wds.WebDataset(url, shardshuffle=False):
        rec = {"key": s["__key__"], "fields": sorted(k for k in s if not k.startswith("__"))}
        meta = json.loads(s["json"])
        sig = {}
        for k in s:
            if k.endswith(".flac"):
                x, fs = sf.read(io.BytesIO(s[k]), dtype="float64")
                sig[k[:-5]] = x
                rec.setdefault("fs", fs)
                rec.setdefault("lengths", {})[k] = len(x)
                rec.setdefault("subtypes", {})[k] = sf.info(io.BytesIO(s[k])).subtype
        p = lambda v: float(np.mean(v ** 2))
        rec["snr_from_audio"] = 10 * np.log10(p(sig["clean"]) / p(sig["noise_outer"]))
        rec["mix_residual"] = float(np.max(np.abs(sig["outer"] - sig["clean"] - sig["noise_outer"])))
        rec["mix_residual_inear"] = float(np.max(np.abs(sig["inear"] - sig["clean_inear"] - sig["noise_inear"])))
        rec["meta"] = meta
        out.append(rec)
print(json.dumps(out))
print("imported ovaug:", any(m.startswith("augment") for m in sys.modules), file=sys.stderr)
"""


def read_back(paths):
    return read_back_with(READER, paths)


def test_shards_read_back_with_plain_webdataset(rp_shards):
    _, out = rp_shards
    tars = sorted(out.glob("*.tar"))
    assert [t.name for t in tars] == [f"train-{i:06d}.tar" for i in range(8)] + [f"val-{i:06d}.tar" for i in range(4)]
    samples = read_back(tars)
    assert len(samples) == 12
    keys = [s["key"] for s in samples]
    assert len(set(keys)) == len(keys) and all(k.replace("_", "").replace("-", "").isalnum() for k in keys)
    for s in samples:
        assert s["fields"] == sorted([f"{f}.flac" for f in FIELDS] + ["json"])
        assert s["fs"] == 16000 and set(s["lengths"].values()) == {48000}
        assert set(s["subtypes"].values()) == {"PCM_24"}
        m = s["meta"]
        for k in ("source_id", "text", "talker", "technique", "alpha", "frame_labels", "snr_db", "measured_snr_db",
                  "noise_file", "noise_offset", "spatial", "white_noise_db", "gains", "normalization", "seed",
                  "config_hash", "package_version"):
            assert k in m, k
        assert m["technique"] == "random_phoneme" and m["talker"] in {"t01", "t02", "t03"}
        assert -10 <= m["snr_db"] <= 25 and abs(m["measured_snr_db"] - m["snr_db"]) < 0.01
        assert abs(s["snr_from_audio"] - m["snr_db"]) < 0.01  # also on the decoded 24-bit audio
        # noisy = clean + noise to one 24-bit step (each field rounded on its own; docs/shards.md)
        assert s["mix_residual"] <= 2.0 ** -23 and s["mix_residual_inear"] <= 2.0 ** -23, s
        assert m["spatial"]["mode"] in ("point", "diffuse")
        assert m["inear_noise_path_derived"] is False  # the toy sets have an in-ear receiver
        assert m["white_noise_db"] <= -60  # -999.0 stands for -inf (no white noise)


def test_index_and_stats(rp_shards):
    _, out = rp_shards
    for split, n in (("train", 8), ("val", 4)):
        idx = json.loads((out / f".{split}-shardindex.json").read_text())
        assert idx["__kind__"] == "wids-shard-index-v1"
        assert sum(e["nsamples"] for e in idx["shardlist"]) == n
        for e in idx["shardlist"]:
            assert hashlib.md5((out / e["url"]).read_bytes()).hexdigest() == e["md5"]
        stats = json.loads((out / f".{split}-stats.json").read_text())
        assert stats["samples"] == n and sum(stats["snr_histogram"]["counts"]) == n
        assert abs(stats["hours"] - n * 3 / 3600) < 1e-9


def test_rerun_is_a_no_op_and_workers_do_not_change_bytes(rp_shards, toy_root):
    cfg_path, out = rp_shards
    before = md5s(out)
    mtimes = {p.name: p.stat().st_mtime_ns for p in out.glob("*.tar")}
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "random_phoneme"])
    assert "0 shards written" in r.output, r.output
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.tar")} == mtimes
    # a second output folder, two worker processes, fresh: the same bytes
    other = toy_root / "shards" / "two_workers"
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "random_phoneme",
                                  "--workers", "2", "--out-dir", str(other)])
    assert r.exit_code == 0, r.output
    assert md5s(other / "random_phoneme") == before


def test_one_key_and_the_config_regenerate_the_sample(rp_shards):
    from augment.config import load_config
    from augment.stages.pipeline import regenerate_sample

    cfg_path, out = rp_shards
    stored = {s["key"]: s for s in read_back(sorted(out.glob("val-*.tar")))}
    key = sorted(stored)[1]
    tar = next(t for t in sorted(out.glob("val-*.tar")) if any(s["key"] == key for s in read_back([t])))
    signals, meta = regenerate_sample(load_config(cfg_path), key, "random_phoneme")
    added_by_writer = ("sampling_rate", "audio_format")
    assert json.loads(json.dumps(meta)) == {k: v for k, v in stored[key]["meta"].items() if k not in added_by_writer}
    import io

    import soundfile as sf
    import webdataset as wds

    raw = next(s for s in wds.WebDataset(str(tar), shardshuffle=False) if s["__key__"] == key)
    for name, x in signals.items():
        y, _ = sf.read(io.BytesIO(raw[f"{name}.flac"]))
        assert np.max(np.abs(y - x)) <= 2.0**-23, name  # equal up to the 24-bit quantization


@pytest.mark.parametrize("technique", ["speech_dependent_individual", "speech_independent_averaged", "recorded"])
def test_other_techniques(toy_models, toy_root, technique):
    cfg_path = toy_models["auto"][0]
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", technique])
    assert r.exit_code == 0, r.output
    samples = read_back(sorted((toy_root / "shards" / "auto" / technique).glob("*.tar")))
    assert {s["meta"]["technique"] for s in samples} == {technique}
    if technique == "recorded":
        assert {s["meta"]["split"] for s in samples} == {"train", "val"} and len(samples) == 8
        # recorded pairs are mixed with noise spatialized for their own talker's HRTFs
        assert all(s["meta"]["hrtf_file"] == f"{s['meta']['talker']}.sofa" for s in samples)
    if technique == "speech_independent_averaged":
        assert all(s["meta"]["frame_labels"] == [] for s in samples)  # no labels: [] (never null)


def test_test_set_at_fixed_snrs(toy_models, toy_root):
    cfg_path = toy_models["auto"][0]
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--set", "test"])
    assert r.exit_code == 0, r.output
    samples = read_back(sorted((toy_root / "shards" / "auto" / "test").glob("*.tar")))
    assert len(samples) == 2 * len(TEST_SNRS_DB)  # 2 utterances of the test talker t05
    assert sorted({s["meta"]["snr_db"] for s in samples}) == sorted(TEST_SNRS_DB)
    assert {s["meta"]["talker"] for s in samples} == {"t05"}


def test_torch_dataloader_reads_the_shards(rp_shards):
    torch = pytest.importorskip("torch", reason="torch is not installed (optional)")
    import io

    import soundfile as sf
    import webdataset as wds

    _, out = rp_shards

    def decode(s):
        return torch.tensor(sf.read(io.BytesIO(s["outer.flac"]))[0], dtype=torch.float32)

    ds = wds.WebDataset([str(t) for t in sorted(out.glob("train-*.tar"))], shardshuffle=False).map(decode)
    batches = list(torch.utils.data.DataLoader(ds, batch_size=4))
    assert [b.shape for b in batches] == [torch.Size([4, 48000])] * 2


def test_make_shards_random_phoneme(toy_root):
    """The README's command, through make, on the toy corpus."""
    cfg = write_config(toy_root / "make.toml", toy_root, "make")
    venv = Path(sys.executable).parent.parent
    r = subprocess.run(["make", "-C", str(REPO), "shards", "TECHNIQUE=random_phoneme", f"CONFIG={cfg}",
                        f"VENV={venv}"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "8 train, 4 val samples" in r.stdout
    assert (toy_root / "shards" / "make" / "random_phoneme" / "train-000000.tar").is_file()
