"""On-the-fly generation (augment/online.py): the shards' samples without shards, new draws per epoch."""

from __future__ import annotations

import json
from itertools import chain

import numpy as np
import pytest

from conftest import write_config

from augment.constants import SHARD_TECHNIQUES
from augment.online import OnTheFly, epoch_positions
from augment.reader import ShardSet

FLAC_STEP = 2.0 ** -24  # the largest error of 24-bit quantization (round to nearest)


@pytest.fixture(scope="module")
def built(toy_root, tmp_path_factory):
    """A toy pipeline with every technique's shards and the test set built."""
    from augment.config import load_config
    from augment.stages.pipeline import build_shards

    root = tmp_path_factory.mktemp("online")
    (root / "toy").symlink_to(toy_root / "toy")
    cfg = load_config(write_config(root / "online.toml", root, "online"))
    for t in SHARD_TECHNIQUES:
        build_shards(cfg, t, echo=lambda *a, **k: None)
    build_shards(cfg, test_set=True, echo=lambda *a, **k: None)
    return cfg, root / "shards" / "online"


def _assert_equals_shard(otf: OnTheFly, shards: ShardSet, exact: bool):
    assert otf.num_samples == shards.num_samples > 0
    for k in range(otf.num_samples):
        signals, meta = otf.render(k)
        stored = shards[k]
        assert stored["key"] == otf.specs[k].key
        assert json.loads(json.dumps(meta)) == stored["recipe"], f"{stored['key']}: the json differs"
        for f in meta["audio_fields"]:
            if exact:
                assert np.array_equal(np.float32(signals[f]), stored[f]), f"{stored['key']}.{f}"
            else:
                err = np.max(np.abs(signals[f] - stored[f].astype(np.float64)))
                assert err <= FLAC_STEP * (1 + 1e-9), f"{stored['key']}.{f}: {err:.3g} > 2**-24"


@pytest.mark.parametrize("technique", list(SHARD_TECHNIQUES) + ["test"])
def test_epoch_zero_equals_the_shards_decoded_audio(built, technique):
    cfg, out = built
    test_set = technique == "test"
    splits = ("test",) if test_set else ("train", "val")
    for split in splits:
        otf = OnTheFly(cfg, None if test_set else technique, split, test_set=test_set)
        _assert_equals_shard(otf, ShardSet(out / technique, split), exact=False)


def test_npy_shards_are_equal_exactly(toy_root, tmp_path):
    from augment.config import load_config
    from augment.stages.pipeline import build_shards

    (tmp_path / "toy").symlink_to(toy_root / "toy")
    cfg = load_config(write_config(tmp_path / "npy.toml", tmp_path, "npy", shards={"format": "npy"}))
    build_shards(cfg, "speech_dependent_individual", echo=lambda *a, **k: None)
    otf = OnTheFly(cfg, "speech_dependent_individual", "train")
    _assert_equals_shard(otf, ShardSet(tmp_path / "shards" / "npy" / "speech_dependent_individual", "train"),
                         exact=True)


def test_later_epochs_draw_new_recipes_reproducibly(built):
    cfg, _ = built
    a = OnTheFly(cfg, "random_phoneme", "train", fields=("outer", "inear"))
    b = OnTheFly(cfg, "random_phoneme", "train", fields=("outer", "inear"))
    drawn = ("segment", "noise_file", "noise_offset", "snr_db", "spatial")
    r0, r1, r2 = (a.sample(0, epoch=e) for e in (0, 1, 2))
    assert r1["key"] == r0["key"] and r1["recipe"]["source_id"] == r0["recipe"]["source_id"], "same utterance"
    for x, y in ((r0, r1), (r1, r2)):
        assert any(x["recipe"][d] != y["recipe"][d] for d in drawn), "a new epoch must draw anew"
        assert not np.array_equal(x["outer"], y["outer"])
    b.set_epoch(1)
    again = b[0]
    assert again["epoch"] == 1 and again["recipe"] == r1["recipe"]
    assert np.array_equal(again["outer"], r1["outer"]) and np.array_equal(again["inear"], r1["inear"])
    # every sample of epoch 1 differs from epoch 0 in some draw
    for k in range(a.num_samples):
        m0, m1 = a.render(k, 0)[1], a.render(k, 1)[1]
        assert any(m0[d] != m1[d] for d in drawn), k


@pytest.mark.parametrize("n", [1, 7, 12, 25])
@pytest.mark.parametrize("shuffle", [False, True])
def test_every_sample_exactly_once_over_workers_and_ranks(n, shuffle):
    for world in (1, 2):
        got = []
        for rank in range(world):
            for workers in (1, 2, 3):
                per_rank = [epoch_positions(n, 4, rank=rank, world_size=world, worker=w, num_workers=workers,
                                            batch_size=2, shuffle=shuffle, seed=5, drop_last=True).tolist()
                            for w in range(workers)]
                flat = sorted(chain.from_iterable(per_rank))
                assert len(flat) == len(set(flat)) == n // world, (rank, workers)
                if workers == 1:
                    got.append(flat)
            # the rank's block is the same set whatever the number of workers
        union = sorted(chain.from_iterable(got))
        assert union == sorted(set(union)) and len(union) == (n // world) * world
        if world == 1:
            assert union == list(range(n))


def _dataloader_order(order_per_worker, batch_size):
    """The batches a DataLoader gives: the workers' runs of ``batch_size`` in turn (in_order=True)."""
    runs = [[ks[i:i + batch_size] for i in range(0, len(ks), batch_size)] for ks in order_per_worker]
    out = []
    for j in range(max(len(r) for r in runs)):
        for r in runs:
            if j < len(r):
                out.extend(r[j])
    return out


@pytest.mark.parametrize("workers", [1, 2, 3])
@pytest.mark.parametrize("world", [1, 2])
def test_resume_mid_epoch_continues_at_the_next_sample(workers, world):
    n, b = 23, 2
    for rank in range(world):
        kw = dict(rank=rank, world_size=world, num_workers=workers, batch_size=b, shuffle=True, seed=1, epoch=3)
        full = _dataloader_order([epoch_positions(n, worker=w, **kw).tolist() for w in range(workers)], b)
        assert full == epoch_positions(n, **{**kw, "num_workers": 1}).tolist(), "batches come in block order"
        for m in (1, 3, 5):
            rest = _dataloader_order([epoch_positions(n, worker=w, start=m * b, **kw).tolist()
                                      for w in range(workers)], b)
            assert full[:m * b] + rest == full, (rank, m)


def test_state_dict_round_trip(built):
    cfg, _ = built
    otf = OnTheFly(cfg, "recorded", "train", batch_size=2)
    otf.set_epoch(2)
    state = otf.state_dict(consumed=4)
    assert state == {"epoch": 2, "position": 4}
    other = OnTheFly(cfg, "recorded", "train", batch_size=2)
    other.load_state_dict(state)
    assert [s["key"] for s in other] == [otf.specs[int(k)].key for k in otf.positions()][4:]
    with pytest.raises(ValueError, match="position"):
        other.load_state_dict({"epoch": 0, "position": len(other) + 1})


def test_torch_dataloader_workers_and_resume(built):
    torch = pytest.importorskip("torch", reason="torch is not installed (optional: pip install -e '.[train]')")
    from augment.reader import collate

    cfg, _ = built
    def keys(ds, workers):
        dl = torch.utils.data.DataLoader(ds.torch(), batch_size=2, num_workers=workers, collate_fn=collate)
        return [k for batch in dl for k in batch["key"]]

    ds = OnTheFly(cfg, "speech_dependent_individual", "train", fields=("outer",), recipe=False,
                  batch_size=2, shuffle=True)
    ds.set_epoch(1)
    one = keys(ds, 0)
    assert sorted(one) == sorted(s.key for s in ds.specs)
    assert keys(ds, 2) == one, "the same order with 2 DataLoader workers"
    ds.load_state_dict(ds.state_dict(consumed=4))
    assert keys(ds, 2) == one[4:]


def test_readme_on_the_fly_loop_runs_as_printed(toy_root, tmp_path):
    pytest.importorskip("torch", reason="torch is not installed (optional; the README example uses it)")
    import os
    import re
    import shutil
    import subprocess
    import sys

    from conftest import REPO

    page = (REPO / "docs" / "shards.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- online-example -->\n```python\n(.*?)```", page, re.S)
    assert m, "docs/shards.md has no on-the-fly example"
    code = m.group(1)
    assert len([line for line in code.splitlines() if line.strip()]) <= 10
    (tmp_path / "pipelines").mkdir()
    shutil.copy(REPO / "pipelines" / "toy.toml", tmp_path / "pipelines" / "toy.toml")
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "toy").symlink_to(toy_root / "toy")  # the toy corpus the pipeline names
    probe = code + "\nprint('loss', float(loss), 'batches', len(loader), 'epoch', epoch, b['key'])\n"
    r = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=dict(os.environ, PYTHONPATH=str(REPO)),
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    got = re.search(r"loss (\S+) batches (\d+) epoch (\d+)", r.stdout)
    assert got and np.isfinite(float(got.group(1))) and got.group(2) == "2" and got.group(3) == "1", r.stdout


def test_a_shard_folder_given_as_the_pipeline_says_which_file_to_give(tmp_path):
    from augment.config import ConfigError

    (tmp_path / "set").mkdir()
    (tmp_path / "set" / "config.toml").write_text("[pipeline]\nname = \"x\"\n")
    with pytest.raises(ConfigError, match=r"set: is a folder, not a configuration file; a shard set's own is .*config.toml"):
        OnTheFly(tmp_path / "set")
    with pytest.raises(ConfigError, match=r"is a folder, not a configuration file; give the pipeline's TOML file"):
        OnTheFly(tmp_path)
    with pytest.raises(ValueError, match=r"rank 3 is not in \[0, 2\)"):
        OnTheFly(write_config(tmp_path / "p.toml", tmp_path, "p"), rank=3, world_size=2)
