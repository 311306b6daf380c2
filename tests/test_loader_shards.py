"""Shards a loader likes (issue 22 item 3): a seeded shuffled order across utterances, at least
``[shards] min_shards`` shards per split (balanced), recipes and keys unchanged, index and resume
exact; ``wds.WebDataset`` with 2 DataLoader workers reads the toy set."""

from __future__ import annotations

import json
import tarfile

import pytest
from click.testing import CliRunner

from augment.cli import main
from augment.config import ConfigError, load_config
from augment.io.shards.write import balanced_shards
from augment.stages.shard_plan import shard_order

from conftest import md5s, write_config


def test_balanced_shards_sizes_bounds_and_duplicates():
    keys = [f"k{i}" for i in range(10)]
    for max_count, min_shards, sizes in ((4, 1, [4, 3, 3]), (500, 8, [2, 2, 1, 1, 1, 1, 1, 1]),
                                         (500, 20, [1] * 10), (3, 2, [3, 3, 2, 2]), (500, 1, [10])):
        groups = balanced_shards(keys, max_count, min_shards)
        assert [len(g) for g in groups] == sizes, (max_count, min_shards, groups)
        assert sum(groups, []) == keys  # order kept, nothing lost or repeated
    assert balanced_shards([], 4, 8) == []
    with pytest.raises(ValueError, match="duplicate"):
        balanced_shards(["a", "b", "a"], 2, 2)
    with pytest.raises(ValueError, match="min_shards"):
        balanced_shards(keys, 4, 0)


def test_shard_order_is_a_seeded_permutation():
    items = [f"u{i // 5}_{i % 5}" for i in range(40)]
    a = shard_order(items, 0, "train")
    assert sorted(a) == sorted(items) and a != items
    assert shard_order(items, 0, "train") == a  # reproducible
    assert shard_order(items, 1, "train") != a and shard_order(items, 0, "val") != a
    first = [k.split("_")[0] for k in a[:5]]
    assert len(set(first)) > 1, f"the first 5 samples are one utterance's repeats: {a[:5]}"


def test_min_shards_is_checked_at_load(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[shards]\nmin_shards = 0\n")
    with pytest.raises(ConfigError, match=r"bad\.toml.*min_shards"):
        load_config(p)


def _keys(tar):
    with tarfile.open(tar) as tf:
        return [json.loads(tf.extractfile(m).read())["key"] for m in tf if m.name.endswith(".json")]


def test_toy_set_has_min_shards_in_shuffled_order_and_resumes_exactly(toy_models, toy_root):
    cfg_path = write_config(toy_root / "loader.toml", toy_root, "loader", align={"backend": "manifest"},
                            shards={"samples_per_utterance": 5})
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "random_phoneme"])
    assert r.exit_code == 0, r.output
    assert "16 shards written, 0 up to date" in r.output, r.output  # train 8 of 5, val 8 of 2-3 (20 samples)
    folder = toy_root / "shards" / "loader" / "random_phoneme"
    train = sorted(folder.glob("train-*.tar"))
    assert len(train) == 8 and [len(_keys(t)) for t in sorted(folder.glob("val-*.tar"))] == [3] * 4 + [2] * 4
    per_shard = [_keys(t) for t in train]
    assert [len(k) for k in per_shard] == [5] * 8
    written = [k for ks in per_shard for k in ks]
    assert written == shard_order(sorted(written), 0, "train"), "not the seeded shuffled order"
    for t, ks in zip(train, per_shard):
        assert len({k.rsplit("_", 1)[0] for k in ks}) > 1, f"{t.name} holds one utterance only: {ks}"
    index = json.loads((folder / ".train-shardindex.json").read_text())
    assert [s["url"] for s in index["shardlist"]] == [t.name for t in train]
    assert [s["nsamples"] for s in index["shardlist"]] == [5] * 8
    # resume: one shard lost is the only one written again, byte for byte
    before = md5s(folder)
    train[3].unlink()
    r = CliRunner().invoke(main, ["shards", "build", "--config", str(cfg_path), "--technique", "random_phoneme"])
    assert r.exit_code == 0 and "1 shard written, 15 up to date" in r.output, r.output
    assert md5s(folder) == before


def test_webdataset_with_two_dataloader_workers_reads_the_toy_set(rp_shards):
    torch = pytest.importorskip("torch", reason="torch is not installed (the DataLoader's workers)")
    import webdataset as wds

    _, folder = rp_shards
    urls = [str(p) for p in sorted(folder.glob("train-*.tar"))]
    assert len(urls) >= 2, f"{folder}: {len(urls)} train shard(s), fewer than 2 workers"
    ds = wds.WebDataset(urls, shardshuffle=False, nodesplitter=wds.split_by_node).to_tuple("__key__")
    loader = torch.utils.data.DataLoader(ds, batch_size=None, num_workers=2)
    keys = [k for (k,) in loader]
    assert sorted(keys) == sorted(k for u in urls for k in _keys(u)) and len(keys) == 8


def test_build_seconds_deals_shards_to_workers():
    from augment.stages.check import build_seconds

    # 4 shards of 10 samples, 0.1 s each, 2 workers: 2 shards each, + 1 s start (parent and workers) + 0.5 s caches
    assert build_seconds(0.1, 0.5, 1.0, [10, 10, 10, 10], 2) == pytest.approx(1 + 1 + 0.5 + 2.0)
    # one worker in process: no worker start; more workers than shards: as many as shards
    assert build_seconds(0.1, 0.5, 1.0, [10, 10], 1) == pytest.approx(1 + 0.5 + 2.0)
    assert build_seconds(0.1, 0.0, 0.0, [30, 10], 8) == pytest.approx(3.0)  # the largest shard bounds it
    assert build_seconds(0.1, 0.5, 1.0, [], 2) == 0.0


def test_shards_plan_takes_workers_and_says_plurals(toy_root, tmp_path):
    cfg = write_config(tmp_path / "plan.toml", tmp_path, "plan", corpus={"toy": True, "toy_dir": str(toy_root / "toy")})
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    r = CliRunner().invoke(main, ["shards", "plan", "--config", str(cfg), "--technique", "lowpass", "--workers", "1",
                                  "--set", "shards.min_shards=1"])
    assert r.exit_code == 0, r.output
    assert "train: 8 samples, 24.0 s of audio, 1 shard, " in r.output, r.output
    assert "1 shards" not in r.output and "1 workers" not in r.output, r.output
    assert "12 samples in 2 shards on 1 worker process: about" in r.output, r.output
    r = CliRunner().invoke(main, ["shards", "plan", "--config", str(cfg), "--technique", "lowpass", "--workers", "0"])
    assert r.exit_code == 1 and "--workers 0 ([pipeline] workers) is not allowed" in r.output, r.output
    assert "Traceback" not in r.output
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before  # wrote nothing
