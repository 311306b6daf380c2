"""augment.reader: arrays + recipe, len from the index, equal epochs over ranks and workers,
the paper's normalization, and the README's training loop run exactly as printed."""

import io
import json
import os
import re
import subprocess
import sys
import tarfile

import numpy as np
import pytest
import soundfile as sf

from augment.reader import ShardSet, collate, epoch_indices, per_rank_length

from conftest import REPO

FIELDS = ("outer", "inear", "clean", "clean_inear", "noise_outer", "noise_inear")


def test_len_from_the_index_and_samples_as_arrays(rp_shards):
    _, folder = rp_shards
    train, val = ShardSet(folder, "train"), ShardSet(folder, "validation")
    index = json.loads((folder / ".train-shardindex.json").read_text())
    assert len(train) == train.num_samples == sum(e["nsamples"] for e in index["shardlist"]) == 8
    assert len(val) == 4 and val.split == "val"
    with tarfile.open(folder / "train-000000.tar") as tf:
        first = {m.name.split(".", 1)[1]: tf.extractfile(m).read() for m in tf.getmembers()[:7]}
    s = train[0]
    assert set(s) == {"key", "recipe", *FIELDS}
    assert s["recipe"] == json.loads(first["json"]) and s["recipe"]["key"] == s["key"]
    for f in FIELDS:
        want, _ = sf.read(io.BytesIO(first[f"{f}.flac"]), dtype="float32")
        assert s[f].dtype == np.float32 and s[f].shape == (48000,) and np.array_equal(s[f], want)
    assert [x["key"] for x in train] == [train[i]["key"] for i in range(8)]  # no shuffle: index order
    assert train[-1]["key"] == train[7]["key"]
    with pytest.raises(IndexError):
        train[8]
    with pytest.raises(FileNotFoundError, match="splits: train, val"):
        ShardSet(folder, "test")
    only = ShardSet(folder, "train", fields=("outer", "clean"), recipe=False)[0]
    assert set(only) == {"key", "outer", "clean"}


def test_normalization_as_in_the_paper(rp_shards):
    _, folder = rp_shards
    raw, norm = ShardSet(folder, "train")[2], ShardSet(folder, "train", normalize=True)[2]
    n = raw["recipe"]["normalization"]
    for mic, fields in (("outer", ("outer",)), ("inear", ("inear",))):
        x = norm[mic].astype(float)
        assert abs(x.mean()) < 1e-3 and abs(x.std() - 1) < 1e-3  # stats of the stored (unquantized) signal
        assert np.allclose(norm[mic], (raw[mic] - n[mic]["mean"]) / n[mic]["std"], atol=1e-5)
    assert np.allclose(norm["clean"], raw["clean"] * n["target_scale"], atol=1e-5)  # the target: outer's scale
    assert np.isclose(n["target_scale"], 1 / n["outer"]["std"])
    assert np.allclose(norm["noise_outer"], raw["noise_outer"] / n["outer"]["std"], atol=1e-5)
    assert np.allclose(norm["clean_inear"], raw["clean_inear"] / n["inear"]["std"], atol=1e-5)
    # the normalized mixture is still the normalized parts, up to the mean
    assert np.allclose(norm["outer"], norm["clean"] + norm["noise_outer"] - n["outer"]["mean"] / n["outer"]["std"],
                       atol=1e-4)


@pytest.mark.parametrize("counts", [[8, 4], [500, 500, 137], [3], [1, 1, 1, 1, 1]])
@pytest.mark.parametrize("shuffle", [False, True])
@pytest.mark.parametrize("drop_last", [False, True])
def test_epochs_have_equal_lengths_on_every_rank(counts, shuffle, drop_last):
    total = sum(counts)
    starts = np.concatenate([[0], np.cumsum(counts)])
    shard_of = lambda i: int(np.searchsorted(starts, i, side="right") - 1)  # noqa: E731
    for world in (1, 2, 3, 4):
        for workers in (1, 2, 3):
            n = per_rank_length(total, world, drop_last)
            parts = {(r, w): epoch_indices(counts, 1, rank=r, world_size=world, worker=w, num_workers=workers,
                                           shuffle=shuffle, seed=7, drop_last=drop_last)
                     for r in range(world) for w in range(workers)}
            for r in range(world):  # every rank runs exactly n samples, however many workers
                assert sum(len(parts[r, w]) for w in range(workers)) == n
                assert all(abs(len(parts[r, w]) - n / workers) < 1 for w in range(workers))
            every = np.concatenate(list(parts.values()))
            if drop_last:
                assert len(set(every.tolist())) == len(every) == n * world  # nothing twice
            else:
                assert set(every.tolist()) == set(range(total))  # everything, the first ones again to fill
                assert len(every) - len(set(every.tolist())) == n * world - total
            if not shuffle and world * workers <= len(counts):  # each part reads a run of shards
                touches = sum(len({shard_of(i) for i in p}) for p in parts.values())
                assert touches <= len(counts) + world * workers - 1 + (0 if drop_last else world)
            again = epoch_indices(counts, 1, rank=world - 1, world_size=world, worker=workers - 1,
                                  num_workers=workers, shuffle=shuffle, seed=7, drop_last=drop_last)
            assert np.array_equal(again, parts[world - 1, workers - 1])  # deterministic
    e0 = epoch_indices([500, 500, 137], 0, shuffle=True, seed=7)
    e1 = epoch_indices([500, 500, 137], 1, shuffle=True, seed=7)
    assert sorted(e0.tolist()) == sorted(e1.tolist()) and not np.array_equal(e0, e1)


def test_ranks_of_a_set(rp_shards):
    _, folder = rp_shards
    keys = []
    for rank in range(3):
        d = ShardSet(folder, "train", shuffle=True, seed=1, rank=rank, world_size=3)
        d.set_epoch(4)
        assert len(d) == 3  # ceil(8 / 3)
        got = [s["key"] for s in d]
        assert got == [d[int(i)]["key"] for i in d.epoch_indices()] and len(got) == 3
        keys += got
    assert set(keys) == {s["key"] for s in ShardSet(folder, "train")}


def test_torch_dataloader_workers_read_each_sample_once(rp_shards):
    torch = pytest.importorskip("torch", reason="torch is not installed (optional)")
    _, folder = rp_shards
    data = ShardSet(folder, "train", fields=("outer",), shuffle=True)
    loader = torch.utils.data.DataLoader(data.torch(), batch_size=3, num_workers=2, collate_fn=collate)
    orders = []
    for epoch in range(2):
        loader.dataset.set_epoch(epoch)
        keys = []
        for b in loader:
            assert isinstance(b["outer"], torch.Tensor) and b["outer"].dtype == torch.float32
            assert b["outer"].shape[1] == 48000 and len(b["recipe"]) == len(b["key"]) == b["outer"].shape[0]
            keys += b["key"]
        assert sorted(keys) == sorted(s["key"] for s in ShardSet(folder, "train", recipe=False, fields=()))
        orders.append(keys)
    assert orders[0] != orders[1]


def readme_example() -> str:
    text = (REPO / "docs" / "shards.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- reader-example -->\n```python\n(.*?)```", text, re.S)
    assert m, "docs/shards.md has no reader example"
    return m.group(1)


def test_readme_training_loop_runs_as_printed(rp_shards, tmp_path):
    pytest.importorskip("torch", reason="torch is not installed (optional; the README example uses it)")
    code = readme_example()
    assert len([line for line in code.splitlines() if line.strip()]) <= 10
    _, folder = rp_shards
    (tmp_path / "shards" / "toy").mkdir(parents=True)
    (tmp_path / "shards" / "toy" / "random_phoneme").symlink_to(folder)  # the path the example names
    env = dict(os.environ, PYTHONPATH=str(REPO))
    probe = code + "\nprint('loss', float(loss), 'batches', len(loader), 'epoch', epoch)\n"
    r = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    m = re.search(r"loss (\S+) batches (\d+) epoch (\d+)", r.stdout)
    assert m and np.isfinite(float(m.group(1))) and m.group(2) == "2" and m.group(3) == "1", r.stdout


def test_shardset_resume_mid_epoch_with_a_dataloader(rp_shards):
    """batch_size=B: DataLoader batches in block order for any workers; load_state_dict resumes there."""
    torch = pytest.importorskip("torch", reason="torch is not installed (optional)")
    from augment.reader import ShardSet, collate

    _, folder = rp_shards
    def keys(ds, workers):
        dl = torch.utils.data.DataLoader(ds.torch(), batch_size=2, num_workers=workers, collate_fn=collate)
        return [k for b in dl for k in b["key"]]

    ds = ShardSet(folder, "train", fields=("outer",), recipe=False, shuffle=True, batch_size=2)
    ds.set_epoch(3)
    one = keys(ds, 0)
    assert sorted(one) == sorted(ds[i]["key"] for i in range(ds.num_samples))
    assert keys(ds, 2) == one and keys(ds, 3) == one
    ds.load_state_dict(ds.state_dict(consumed=4))
    assert keys(ds, 2) == one[4:]


def test_shardset_resume_needs_a_batch_size(rp_shards):
    from augment.reader import ShardSet

    _, folder = rp_shards
    with pytest.raises(ValueError, match="batch_size"):
        ShardSet(folder, "train").load_state_dict({"epoch": 0, "position": 2})
    ds = ShardSet(folder, "train", batch_size=2)
    parts = [ds.epoch_indices(worker=w, num_workers=3).tolist() for w in range(3)]
    assert sorted(sum(parts, [])) == list(range(ds.num_samples))


# --- shards that do not match their index (the reader audit of 2026-12-24) -------------------


def _copy_set(folder, tmp_path):
    import shutil

    out = tmp_path / "set"
    shutil.copytree(folder, out)
    return out


def test_a_shard_of_another_split_copied_over_one_is_refused(rp_shards, tmp_path):
    """A val tar copied over a train tar was read as train (a val sample trained, without a word)."""
    d = _copy_set(rp_shards[1], tmp_path)
    train = json.loads((d / ".train-shardindex.json").read_text())["shardlist"]
    val = json.loads((d / ".val-shardindex.json").read_text())["shardlist"]
    victim = d / train[1]["url"]
    victim.write_bytes((d / val[0]["url"]).read_bytes())
    with pytest.raises(ValueError, match=re.escape(f"{victim}: ") + r"\d+ bytes, but the shard index says "
                       + str(train[1]["filesize"]) + ".*ovaug shards verify"):
        ShardSet(d, "train")[train[0]["nsamples"]]
    # the same size (an index rewritten to match): the samples' own split gives it away
    index = json.loads((d / ".train-shardindex.json").read_text())
    index["shardlist"][1].update(filesize=victim.stat().st_size, nsamples=val[0]["nsamples"])
    (d / ".train-shardindex.json").write_text(json.dumps(index))
    with pytest.raises(ValueError, match=r"belongs to split 'val', but the shard is listed in the 'train' index"):
        ShardSet(d, "train")[train[0]["nsamples"]]


def test_a_shard_cut_inside_a_member_is_named(rp_shards, tmp_path):
    d = _copy_set(rp_shards[1], tmp_path)
    first = json.loads((d / ".train-shardindex.json").read_text())["shardlist"][0]
    tar = d / first["url"]
    with open(tar, "r+b") as fh:
        fh.truncate(tar.stat().st_size // 2)
    index = json.loads((d / ".train-shardindex.json").read_text())
    index["shardlist"][0]["filesize"] = tar.stat().st_size  # past the size check: the tar itself
    (d / ".train-shardindex.json").write_text(json.dumps(index))
    with pytest.raises(ValueError, match=re.escape(f"{tar}: unreadable shard (ReadError")):
        ShardSet(d, "train")[0]


def test_bad_ranks_and_fields_are_refused_when_the_set_is_made(rp_shards):
    folder = rp_shards[1]
    for kw, msg in [(dict(rank=0, world_size=0), "world_size must be >= 1"),
                    (dict(rank=2, world_size=2), r"rank 2 is not in \[0, 2\)"),
                    (dict(rank=-1, world_size=2), "rank must be >= 0"),
                    (dict(fields="outer"), "not the string 'outer'")]:
        with pytest.raises(ValueError, match=msg):
            ShardSet(folder, "train", **kw)
    with pytest.raises(FileNotFoundError, match=r"nope: no such folder"):
        ShardSet(folder.parent / "nope", "train")
    tar = sorted(folder.glob("train-*.tar"))[0]
    with pytest.raises(FileNotFoundError, match=re.escape(f"{tar}: is a file; give the shard set's folder")):
        ShardSet(tar, "train")
