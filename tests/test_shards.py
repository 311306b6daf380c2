"""Tests of augment.io.shards.write. Shards are read back with plain webdataset/tarfile/soundfile only."""

from __future__ import annotations

import hashlib
import io
import json
import tarfile

import numpy as np
import pytest
import soundfile as sf
import webdataset as wds

from augment.io.shards.write import (
    AUDIO_FIELDS,
    encode_audio,
    make_sample,
    plan_shards,
    sanitize_key,
    write_shard,
)
from augment.io.shards.index import write_shard_index, write_split_stats

FS = 16000


def _signals(seed: int, n: int = 4000) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {name: 0.5 * np.tanh(rng.standard_normal(n)) for name in AUDIO_FIELDS}


def _samples(n: int = 4, fmt: str = "flac24") -> tuple[list[dict], list[str], list[dict]]:
    ids = [f"p{i:02d}/utt.{i} ä" for i in range(n)]  # '/', '.', space and umlaut need sanitizing
    sigs = [_signals(i) for i in range(n)]
    metas = [
        {"id": rid, "snr_db": float(i) - 2.5, "talker": f"p{i:02d}", "text": 'Er sagte "Hallo"'}
        for i, rid in enumerate(ids)
    ]
    samples = [make_sample(rid, sig, FS, meta, fmt=fmt) for rid, sig, meta in zip(ids, sigs, metas)]
    return samples, ids, [dict(m, sigs=s) for m, s in zip(metas, sigs)]


def _md5(path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def test_sanitize_key():
    assert sanitize_key("p00_u01-x") == "p00_u01-x"  # already safe: unchanged
    keys = ["a.b", "a b", "a/b", "a_b", "ä.b"]
    out = [sanitize_key(k) for k in keys]
    assert len(set(out)) == len(keys)
    assert all(set(k) <= set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-") for k in out)
    assert sanitize_key("a.b") == sanitize_key("a.b")  # stable
    long = sanitize_key("x" * 300)
    assert len(long) <= 64 and long != sanitize_key("x" * 299)
    with pytest.raises(ValueError):
        sanitize_key("")


def test_plan_shards():
    keys = [f"k{i}" for i in range(10)]
    plan = plan_shards(keys, 4)
    assert [len(g) for g in plan] == [4, 4, 2] and sum(plan, []) == keys
    with pytest.raises(ValueError, match="duplicate"):
        plan_shards(["a", "b", "a"], 2)


def test_write_and_read_back_with_plain_webdataset(tmp_path):
    samples, ids, truth = _samples()
    path = tmp_path / "train-000000.tar"
    info = write_shard(path, samples)
    assert info["nsamples"] == len(ids) and info["nbytes"] == path.stat().st_size and info["md5"] == _md5(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["train-000000.tar"]  # no temp file left

    got = list(wds.WebDataset(str(path), shardshuffle=False))
    assert len(got) == len(ids)
    for sample, rid, t in zip(got, ids, truth):
        assert sample["__key__"] == sanitize_key(rid)
        assert {f"{n}.flac" for n in AUDIO_FIELDS} | {"json"} <= set(sample)
        meta = json.loads(sample["json"].decode("utf-8"))
        assert meta["id"] == rid and meta["text"] == t["text"] and meta["sampling_rate"] == FS
        assert list(meta) == sorted(meta)  # sorted keys
        for name in AUDIO_FIELDS:
            data = sample[f"{name}.flac"]
            with sf.SoundFile(io.BytesIO(data)) as f:
                assert f.subtype == "PCM_24" and f.channels == 1 and f.samplerate == FS and f.format == "FLAC"
            x, fs = sf.read(io.BytesIO(data), dtype="float64")
            assert fs == FS and x.shape == t["sigs"][name].shape
            err = np.max(np.abs(x - t["sigs"][name]))
            assert err <= 2.0**-24 + 1e-12, err  # half an LSB of 24-bit quantization
    assert len({s["__key__"] for s in got}) == len(ids)


def test_npy_fields(tmp_path):
    samples, _, truth = _samples(2, fmt="npy")
    path = tmp_path / "val-000000.tar"
    write_shard(path, samples)
    got = list(wds.WebDataset(str(path), shardshuffle=False))
    for sample, t in zip(got, truth):
        x = np.load(io.BytesIO(sample["clean_inear.npy"]), allow_pickle=False)
        assert x.dtype == np.float32 and np.array_equal(x, t["sigs"]["clean_inear"].astype(np.float32))


def test_tar_members_are_deterministic(tmp_path):
    samples, _, _ = _samples()
    a = write_shard(tmp_path / "a" / "train-000000.tar", samples)
    samples2, _, _ = _samples()  # rebuilt from scratch
    b = write_shard(tmp_path / "b" / "train-000000.tar", samples2)
    assert a["md5"] == b["md5"]
    assert (tmp_path / "a" / "train-000000.tar").read_bytes() == (tmp_path / "b" / "train-000000.tar").read_bytes()
    with tarfile.open(tmp_path / "a" / "train-000000.tar") as tf:
        members = tf.getmembers()
    assert members and all(m.mtime == 0 and m.uid == 0 and m.gid == 0 for m in members)
    assert len({(m.uname, m.gname, m.mode) for m in members}) == 1
    other, _, _ = _samples(3)
    assert write_shard(tmp_path / "c.tar", other)["md5"] != a["md5"]


def test_duplicate_sanitized_keys_rejected_and_nothing_published(tmp_path):
    s = make_sample("same", {"outer": np.zeros(10)}, FS)
    path = tmp_path / "train-000000.tar"
    with pytest.raises(ValueError, match="duplicate sample key"):
        write_shard(path, [s, dict(s)])
    assert list(tmp_path.iterdir()) == []


def test_failure_mid_stream_leaves_no_partial_file(tmp_path):
    samples, _, _ = _samples(3)

    def gen():
        yield samples[0]
        yield samples[1]
        raise RuntimeError("job killed")

    with pytest.raises(RuntimeError):
        write_shard(tmp_path / "train-000000.tar", gen())
    assert list(tmp_path.iterdir()) == []


def test_encode_audio_checks():
    with pytest.raises(ValueError, match="full scale"):
        encode_audio(np.array([0.0, 1.5]), FS)
    x, _ = sf.read(io.BytesIO(encode_audio(np.array([0.0, 1.5, -2.0]), FS, clip=True)))
    assert x.max() < 1.0 and x.min() == -1.0
    with pytest.raises(ValueError, match="mono"):
        encode_audio(np.zeros((10, 2)), FS)
    with pytest.raises(ValueError, match="NaN"):
        encode_audio(np.array([np.nan]), FS)


def test_planned_shards_and_index_validate(tmp_path):
    samples, ids, _ = _samples(7)
    groups = plan_shards(range(len(samples)), 3)
    infos = [write_shard(tmp_path / f"train-{i:06d}.tar", [samples[j] for j in g]) for i, g in enumerate(groups)]
    assert [i["nsamples"] for i in infos] == [3, 3, 1]
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"train-{i:06d}.tar" for i in range(3)]

    index_path = write_shard_index(tmp_path, "train", list(reversed(infos)))
    index = json.loads(index_path.read_text())
    assert index["__kind__"] == "wids-shard-index-v1" and index["wids_version"] == 1 and index["name"] == "train"
    urls = [e["url"] for e in index["shardlist"]]
    assert urls == sorted(urls)
    total = 0
    for entry in index["shardlist"]:
        shard = index_path.parent / entry["url"]
        assert entry["md5"] == _md5(shard) and entry["filesize"] == shard.stat().st_size
        n = sum(1 for _ in wds.WebDataset(str(shard), shardshuffle=False))
        assert entry["nsamples"] == n
        total += n
    assert total == len(ids)
    from augment.io.shards.verify import verify_shards

    assert verify_shards(tmp_path).ok
    (tmp_path / urls[0]).write_bytes(b"\0" * 1024)
    rep = verify_shards(tmp_path)
    assert not rep.ok and any(urls[0] in p for p in rep.problems)


def test_split_stats(tmp_path):
    path = write_split_stats(tmp_path, "val", {"n": np.int64(3), "snr_mean": np.float32(1.5), "hist": np.arange(3)})
    assert path.name == ".val-stats.json"  # hidden: loaders that scan the folder see only shards
    assert json.loads(path.read_text()) == {"hist": [0, 1, 2], "n": 3, "snr_mean": 1.5}
    assert sorted(p.name for p in tmp_path.iterdir()) == [".val-stats.json"]


def test_shard_workers_cache_frame_labels_and_read_a_rewritten_label_file_again(tmp_path):
    """The frame labels a worker keeps per utterance (issue 23) are frame_labels' values,
    read-only, re-read when the label file changes, and a missing file still names itself."""
    import os

    from augment.align.inventory import GERMAN_INVENTORY
    from augment.errors import LabelError
    from augment.io.workdir import frame_labels, label_path
    from augment.stages import shards as S

    syms = GERMAN_INVENTORY.symbols
    p = label_path(tmp_path, "utt one")
    p.parent.mkdir(parents=True)
    p.write_text(json.dumps({"phones": [[syms[3], 0.1, 0.2], [syms[5], 0.3, 0.1]], "method": "test"}))
    n5 = 5000
    a = S._frame_labels(str(tmp_path), "utt one", n5, syms)
    assert np.array_equal(a, frame_labels(tmp_path, "utt one", n5, GERMAN_INVENTORY)) and a.max() == 5
    assert not a.flags.writeable and S._frame_labels(str(tmp_path), "utt one", n5, syms) is a
    st = os.stat(p)
    p.write_text(json.dumps({"phones": [[syms[7], 0.1, 0.2]], "method": "test"}))
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # a rewrite within the same tick still counts
    b = S._frame_labels(str(tmp_path), "utt one", n5, syms)
    assert b.max() == 7 and np.array_equal(b, frame_labels(tmp_path, "utt one", n5, GERMAN_INVENTORY))
    with pytest.raises(LabelError, match="no labels for utterance gone"):
        S._frame_labels(str(tmp_path), "gone", n5, syms)


@pytest.mark.parametrize("edit", ["speech", "transcript", "hrtf"])
def test_an_edited_input_rebuilds_the_shards_that_read_it(toy_root, tmp_path, edit):
    """The determinism audit: an edited speech file, transcript or SOFA set left every shard
    'up to date' (their inputs hash held only the keys, the context and the model file)."""
    import json as _json
    import shutil

    import h5py
    import soundfile as sf
    from click.testing import CliRunner

    from augment.cli import main
    from conftest import write_config

    toy = tmp_path / "toy"
    shutil.copytree(toy_root / "toy", toy)
    cfg = write_config(tmp_path / "e.toml", tmp_path, "e", corpus={"toy": True, "toy_dir": str(toy)},
                       align={"backend": "manifest"})
    build = ["shards", "build", "--config", str(cfg), "--technique", "random_phoneme"]
    r = CliRunner().invoke(main, build)
    assert r.exit_code == 0 and "12 shards written" in r.output, r.output
    r = CliRunner().invoke(main, build)
    assert "0 shards written, 12 up to date" in r.output, r.output
    if edit == "speech":
        f = sorted((toy / "speech").rglob("*.flac"))[0]
        x, fs = sf.read(f)
        sf.write(f, 0.9 * x, fs)
    elif edit == "transcript":
        m = toy / "speech.jsonl"
        rows = [_json.loads(line) for line in m.read_text().splitlines()]
        rows[0]["text"] = rows[0]["text"] + " Danke."
        m.write_text("".join(_json.dumps(d, ensure_ascii=False) + "\n" for d in rows))
    else:
        with h5py.File(toy / "hrtf" / "t02.sofa", "r+") as h:
            h["Data.IR"][...] = 0.5 * h["Data.IR"][...]
    r = CliRunner().invoke(main, build)
    assert r.exit_code == 0, r.output
    import re

    got = re.search(r"(\d+) shards? written", r.output)
    assert got and int(got.group(1)) >= 1, r.output
    r = CliRunner().invoke(main, build)
    assert "0 shards written, 12 up to date" in r.output, r.output


def test_a_rerun_with_nothing_to_do_rewrites_nothing(rp_shards):
    """`shards build --help`: re-running with unchanged inputs rewrites nothing. The index and
    stats files were rewritten (the same bytes, a new mtime) by every up-to-date run."""
    from click.testing import CliRunner

    from augment.cli import main

    cfg, folder = rp_shards
    files = [p for p in folder.iterdir() if p.is_file() and p.name != ".ovaug.lock"]
    assert any(p.name.endswith("-shardindex.json") for p in files) and any(p.name.endswith("-stats.json") for p in files)
    before = {p.name: p.stat().st_mtime_ns for p in files}
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg), "--technique", "random_phoneme"])
    assert r.exit_code == 0 and "0 shards written" in r.output, r.output
    after = {p.name: p.stat().st_mtime_ns for p in folder.iterdir() if p.name in before}
    assert after == before, sorted(n for n in before if after.get(n) != before[n])
