"""The lean tar writer (augment/io/tar_writer.py) against webdataset's TarWriter, and a shard build
that never imports webdataset (nor torch)."""

from __future__ import annotations

import io
import json
import subprocess
import sys
import tarfile

import numpy as np
import pytest
import webdataset as wds

from augment.io.shards.write import TAR_MODE, TAR_USER, _encode_fields, make_sample, sanitize_key, write_shard
from augment.io.tar_writer import TarStream

from conftest import REPO


def _samples() -> list[dict]:
    rng = np.random.default_rng(7)
    ids = ["plain_id-1", "p01/utt.1 ä", "Größe ß ñ 日本語", "x" * 90, "a.b", "a b", "ümlaut/" * 12]
    out = []
    for i, rid in enumerate(ids):
        n = int(rng.integers(0, 3000))
        audio = {"outer": 0.5 * np.tanh(rng.standard_normal(n + 1)), "inear": 0.1 * rng.standard_normal(n + 1)}
        s = make_sample(rid, audio, 16000, {"id": rid, "text": "Grüße, \"Hallo\" 日本", "i": i},
                        fmt="flac24" if i % 2 else "npy")
        s["bin.raw"] = rng.integers(0, 256, size=int(rng.integers(0, 1500)), dtype=np.uint8).tobytes()
        s["empty.bin"] = b""
        s["exact.bin"] = bytes(range(256)) * 2  # exactly one 512-byte block
        s["txt"] = "unicode text: äöü ß 日本語"
        out.append(_encode_fields(s))
    return out


def _webdataset_bytes(samples) -> bytes:
    buf = io.BytesIO()
    w = wds.TarWriter(buf, user=TAR_USER, group=TAR_USER, mode=TAR_MODE, mtime=0, encoder=False, compress=False)
    for s in samples:
        w.write(s)
    w.close()
    return buf.getvalue()


def _lean_bytes(samples) -> bytes:
    buf = io.BytesIO()
    t = TarStream(buf, user=TAR_USER, group=TAR_USER, mode=TAR_MODE, mtime=0)
    for s in samples:
        t.write_sample(s)
    t.close()
    assert t.offset == len(buf.getvalue())
    return buf.getvalue()


def test_same_bytes_as_webdataset_tarwriter():
    samples = _samples()
    assert all(s["__key__"] == sanitize_key(s["__key__"]) for s in samples)
    for k in range(len(samples) + 1):  # 0 samples (an empty tar) up to all of them
        assert _lean_bytes(samples[:k]) == _webdataset_bytes(samples[:k]), f"first {k} samples"


def test_write_shard_bytes_equal_webdataset_and_read_back(tmp_path):
    samples = _samples()
    info = write_shard(tmp_path / "train-000000.tar", samples)
    data = (tmp_path / "train-000000.tar").read_bytes()
    assert data == _webdataset_bytes(samples)
    assert info["nbytes"] == len(data) and len(data) % tarfile.RECORDSIZE == 0
    got = list(wds.WebDataset(str(tmp_path / "train-000000.tar"), shardshuffle=False))
    assert [g["__key__"] for g in got] == [s["__key__"] for s in samples]
    for g, s in zip(got, samples):
        assert {k: v for k, v in g.items() if not k.startswith("__")} == {k: v for k, v in s.items() if k != "__key__"}
    with tarfile.open(tmp_path / "train-000000.tar") as tf:
        m = tf.getmembers()[0]
        assert (m.mtime, m.uid, m.gid, m.uname, m.gname, m.mode) == (0, 0, 0, TAR_USER, TAR_USER, TAR_MODE)


def test_underscore_fields_are_not_written():
    buf = io.BytesIO()
    t = TarStream(buf, user=TAR_USER, group=TAR_USER)
    t.write_sample({"__key__": "k", "_private": b"x", "json": b"{}"})
    t.close()
    with tarfile.open(fileobj=io.BytesIO(buf.getvalue())) as tf:
        assert tf.getnames() == ["k.json"]
    with pytest.raises(TypeError):
        TarStream(io.BytesIO(), "u", "g").write_sample({"__key__": "k", "json": {"a": 1}})


BUILD = r"""
import json, sys
from augment.config import load_config
from augment.stages.pipeline import build_shards
cfg = load_config(sys.argv[1], {"pipeline": {"workers": 1}, "shards": {"out_dir": sys.argv[2]}})
rep = build_shards(cfg, technique="random_phoneme", echo=lambda *a: None)
heavy = sorted(m for m in sys.modules if m.split(".")[0] in ("webdataset", "torch", "wids"))
print(json.dumps({"samples": sum(rep.samples.values()), "heavy": heavy}))
"""


def test_shard_build_imports_neither_webdataset_nor_torch(toy_models, tmp_path):
    cfg_path = toy_models["auto"][0]
    r = subprocess.run([sys.executable, "-c", BUILD, str(cfg_path), str(tmp_path / "out")], cwd=REPO,
                       capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["samples"] > 0
    assert got["heavy"] == []
    assert sorted(p.name for p in (tmp_path / "out" / "random_phoneme").glob("*.tar"))
