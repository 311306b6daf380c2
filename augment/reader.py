"""Read a shard set for training: arrays, the recipe, exact epoch lengths over workers and ranks.

Needs numpy and soundfile only (torch is optional; nothing here imports it unless asked)::

    from augment.reader import ShardSet
    train = ShardSet("shards/toy/random_phoneme", "train", normalize=True)
    len(train)          # samples of this rank per epoch (the index's nsamples, summed)
    train[0]            # {"key", "outer", "inear", "clean", ..., "recipe"}: float32 arrays + the json

A sample is a dict: ``key``, one float32 array per audio field the set stores (all six, ``outer``,
``inear``, ``clean``, ``clean_inear``, ``noise_outer``, ``noise_inear``, or the subset of the
build's ``[shards] fields``, named in the json's ``audio_fields``), or those in ``fields``, and
``recipe``, the sample's json (technique, talker a, SNR, spatial mode, normalization statistics, ...).

**Epochs.** Iterating gives one epoch of this rank's samples; :meth:`ShardSet.set_epoch` picks the
epoch (as with ``DistributedSampler``). Its order (:meth:`ShardSet.epoch_indices`) depends only
on the seed, the epoch, the number of ranks and the number of loader workers:

1. the shards in index order, or (``shuffle=True``) permuted by the seed and the epoch;
2. their samples concatenated, then cut into ``world_size`` contiguous blocks of exactly
   ``len(self)`` samples each: ``ceil(N / world_size)`` with the first samples repeated to fill
   the last block, or ``floor`` with ``drop_last=True``. So every rank runs the same number of
   steps (no rank waits for another at the end of an epoch);
3. each rank's block cut into one contiguous part per DataLoader worker (sizes differ by at most
   one; the parts add up to the block), so each shard is read by one worker (two at a boundary);
4. with ``shuffle=True`` each worker's part permuted (seed, epoch, rank, worker).

**Resume** (``batch_size=B``): the rank's block (the order above for one worker) is instead served
in runs of ``B`` samples, run ``j`` by DataLoader worker ``j mod num_workers``, so a DataLoader
with ``batch_size=B`` gives its batches in the block's order whatever the number of workers, and
:meth:`ShardSet.state_dict` after ``m`` batches (``consumed = m * B``) and
:meth:`ShardSet.load_state_dict` resume at the next sample (as :mod:`augment.online` does).

Samples are read by random access (the tar members' offsets, scanned once per shard and
process), so a worker reads only its own samples.

**Normalization** (``normalize=True``, paper Sec. V-B) from the statistics stored in each sample:
``outer`` and ``inear`` are mean-variance normalized with their own mean and standard deviation;
the other fields are scaled by the standard deviation of the microphone they belong to, without
the mean (``clean`` by the stored ``target_scale`` = 1 / std of the noisy outer signal, so the
target is scaled exactly like the own voice in the normalized input; ``noise_outer`` by
1 / std_outer; ``clean_inear`` and ``noise_inear`` by 1 / std_inear).

**torch.** :meth:`ShardSet.torch` gives the same set as a ``torch.utils.data.IterableDataset``
for a ``DataLoader`` with any number of workers; ranks come from ``torch.distributed`` when it is
initialized (or pass ``rank`` / ``world_size``); :func:`collate` stacks a batch (tensors where
torch is installed, recipes as a list).
"""

from __future__ import annotations

import io
import json
import math
import os
import sys
import tarfile
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from augment.constants import AUDIO_FIELDS
from augment.io.shards.index import shard_index_paths

__all__ = ["ShardSet", "collate", "normalize_sample", "epoch_indices"]


def normalize_sample(sample: dict, recipe: dict | None = None) -> dict:
    """Normalize a sample's audio fields in place with its stored statistics (see module docstring)."""
    r = recipe if recipe is not None else sample["recipe"]
    n = r["normalization"]
    mo, so = float(n["outer"]["mean"]), float(n["outer"]["std"])
    mi, si = float(n["inear"]["mean"]), float(n["inear"]["std"])
    ts = float(n.get("target_scale", 1.0 / so))
    rules = {"outer": (mo, 1.0 / so), "inear": (mi, 1.0 / si), "clean": (0.0, ts),
             "noise_outer": (0.0, 1.0 / so), "clean_inear": (0.0, 1.0 / si), "noise_inear": (0.0, 1.0 / si)}
    for name, (mean, scale) in rules.items():
        if name in sample:
            x = sample[name]
            sample[name] = ((x - mean) * scale).astype(x.dtype, copy=False)
    return sample


def epoch_indices(counts: Sequence[int], epoch: int = 0, *, rank: int = 0, world_size: int = 1,
                  worker: int = 0, num_workers: int = 1, shuffle: bool = False, seed: int = 0,
                  drop_last: bool = False) -> np.ndarray:
    """The samples one worker of one rank reads in an epoch, as indices in index order (the
    ``i`` of ``ShardSet[i]``); see the module docstring for the rules.

    ``counts`` are the samples per shard in index order. Every rank gets
    :func:`per_rank_length` samples; the workers of a rank together get exactly that many.
    """
    if not 0 <= rank < world_size:
        raise ValueError(f"rank {rank} is not in [0, {world_size})")
    if not 0 <= worker < num_workers:
        raise ValueError(f"worker {worker} is not in [0, {num_workers})")
    counts = np.asarray(counts, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)])
    order = np.arange(len(counts))
    if shuffle:
        order = np.random.default_rng([seed, epoch]).permutation(len(counts))
    flat = (np.concatenate([np.arange(starts[s], starts[s + 1]) for s in order]) if len(counts)
            else np.zeros(0, np.int64))
    n = per_rank_length(len(flat), world_size, drop_last)
    if n == 0:
        return np.zeros(0, np.int64)
    flat = np.resize(flat, n * world_size)  # fills the last block with the first samples again
    block = flat[rank * n:(rank + 1) * n]
    part = block[worker * n // num_workers:(worker + 1) * n // num_workers]
    if shuffle:
        part = part[np.random.default_rng([seed, epoch, rank, worker, 1]).permutation(len(part))]
    return part.astype(np.int64)


def per_rank_length(total: int, world_size: int, drop_last: bool = False) -> int:
    """Samples per rank and epoch: ``ceil(total / world_size)``, or ``floor`` with ``drop_last``."""
    return total // world_size if drop_last else math.ceil(total / world_size)


@lru_cache(maxsize=256)
def _scan(path: str, size: int, mtime_ns: int) -> tuple:
    """Samples of a tar as ``((key, ((field, offset, size), ...)), ...)`` (headers only)."""
    samples: list[tuple[str, list]] = []
    try:
        with tarfile.open(path, "r:") as tf:
            for m in tf:
                if not m.isfile():
                    continue
                base = m.name.rsplit("/", 1)[-1]
                key, dot, field = base.partition(".")
                if not dot:
                    continue
                if not samples or samples[-1][0] != key:
                    samples.append((key, []))
                samples[-1][1].append((field, m.offset_data, m.size))
                if m.offset_data + m.size > size:  # the member's data runs past the end of the file
                    raise tarfile.ReadError("unexpected end of data")
    except (tarfile.TarError, EOFError) as e:
        raise ValueError(f"{path}: unreadable shard ({type(e).__name__}: {e}); "
                         f"`ovaug shards verify {Path(path).parent}` says more") from None
    return tuple((k, tuple(f)) for k, f in samples)


def _members(path: Path, filesize: int | None = None, directory: Path | None = None) -> tuple:
    """:func:`_scan` of ``path``; with ``filesize`` (the index's), a file of another size is an
    error: another build's or split's shard copied over it, or a truncated one."""
    try:
        st = path.stat()
    except OSError as e:
        raise ValueError(f"{path}: shard missing or unreadable ({e.strerror or e})") from None
    if filesize is not None and st.st_size != filesize:
        raise ValueError(f"{path}: {st.st_size} bytes, but the shard index says {filesize} (a shard of another "
                         f"build or split copied over it, or a truncated one; run `ovaug shards verify "
                         f"{directory or path.parent}`)")
    return _scan(str(path), st.st_size, st.st_mtime_ns)


def _decode(field: str, data: bytes) -> np.ndarray:
    if field.endswith(".npy"):
        return np.load(io.BytesIO(data), allow_pickle=False).astype(np.float32, copy=False)
    import soundfile as sf

    from augment.io.interrupts import sigint_deferred

    with sigint_deferred():  # soundfile's in-memory I/O calls back into Python: a Ctrl-C is not lost there
        x, _ = sf.read(io.BytesIO(data), dtype="float32")
    return x


def check_rank(rank: int | None, world_size: int | None) -> None:
    """ValueError for a rank / world size that cannot be (checked when the stream is made, not when
    it is first iterated): world_size >= 1, rank >= 0, and rank < world_size when both are given
    (one alone takes the other from torch.distributed, or 0 of 1)."""
    if world_size is not None and int(world_size) < 1:
        raise ValueError(f"world_size must be >= 1, got {world_size}")
    if rank is not None and int(rank) < 0:
        raise ValueError(f"rank must be >= 0, got {rank}")
    if rank is not None and world_size is not None and not int(rank) < int(world_size):
        raise ValueError(f"rank {rank} is not in [0, {world_size})")


class EpochState:
    """Ranks, epochs and the resume position of a sample stream (:class:`ShardSet`,
    :class:`augment.online.OnTheFly`): needs ``_rank``, ``_world_size``, ``num_samples``,
    ``drop_last``, ``batch_size``, ``epoch`` and ``_start``."""

    def _dist(self) -> tuple[int, int]:
        rank, world = self._rank, self._world_size
        if rank is None or world is None:
            r, w = 0, 1
            dist = sys.modules.get("torch.distributed")
            if dist is not None and dist.is_available() and dist.is_initialized():
                r, w = dist.get_rank(), dist.get_world_size()
            rank = r if rank is None else rank
            world = w if world is None else world
        return int(rank), int(world)

    def __len__(self) -> int:
        """Samples this rank gets per epoch (equal on every rank)."""
        return per_rank_length(self.num_samples, self._dist()[1], self.drop_last)

    def _checked_index(self, i: int) -> int:
        """``i`` as an index in ``[0, num_samples)`` (negative from the end), else IndexError."""
        i = int(i)
        if i < 0:
            i += self.num_samples
        if not 0 <= i < self.num_samples:
            raise IndexError(f"sample {i} out of range for {self.num_samples} samples")
        return i

    @staticmethod
    def _worker() -> tuple[int, int]:
        """``(worker id, number of workers)`` of the DataLoader worker running this, else ``(0, 1)``."""
        tud = sys.modules.get("torch.utils.data")
        info = tud.get_worker_info() if tud is not None else None
        return (info.id, info.num_workers) if info is not None else (0, 1)

    def set_epoch(self, epoch: int) -> None:
        """Choose the epoch the next iteration gives, from its first sample (call before each
        epoch, on every rank)."""
        if int(epoch) < 0:
            raise ValueError(f"epoch must be >= 0, got {epoch}")
        self.epoch, self._start = int(epoch), 0

    def state_dict(self, consumed: int = 0) -> dict:
        """Where to resume: ``{"epoch", "position"}`` after ``consumed`` more samples of this
        rank's epoch (``batches * batch_size`` for a DataLoader with ``batch_size``)."""
        return {"epoch": self.epoch, "position": self._start + int(consumed)}

    def load_state_dict(self, state: dict) -> None:
        """Resume: the next iteration starts at ``state["position"]`` of epoch ``state["epoch"]``."""
        if self.batch_size is None:
            raise ValueError(f"resuming mid-epoch needs {type(self).__name__}(..., batch_size=B) with the "
                             "DataLoader's B")
        position = int(state["position"])
        if not 0 <= position <= len(self):
            raise ValueError(f"position {position} is not in [0, {len(self)}] (samples of this rank per epoch)")
        self.set_epoch(int(state["epoch"]))
        self._start = position


class ShardSet(EpochState):
    """One split of a shard set folder (see the module docstring).

    Args:
        directory: the set's folder (``shards/<name>/<technique>``).
        split: ``train``, ``val`` or ``test`` (``validation`` is taken for ``val``).
        fields: audio fields to decode (default: every audio field the sample stores, all six
            or the set's ``[shards] fields``); fewer is faster. A field the set does not store
            raises ValueError when read.
        normalize: normalize as in the paper (:func:`normalize_sample`).
        recipe: include the sample's json as ``recipe``.
        shuffle, seed, drop_last: the epoch order (:func:`epoch_indices`).
        rank, world_size: this process's rank; default: ``torch.distributed`` when it is
            initialized, else 0 of 1.
    """

    def __init__(self, directory: str | os.PathLike, split: str = "train", *, fields: Sequence[str] | None = None,
                 normalize: bool = False, recipe: bool = True, shuffle: bool = False, seed: int = 0,
                 drop_last: bool = False, rank: int | None = None, world_size: int | None = None,
                 batch_size: int | None = None):
        self.directory = Path(directory)
        self.split = "val" if split == "validation" else split
        if not self.directory.is_dir():
            raise FileNotFoundError(f"{self.directory}: " + ("is a file; give the shard set's folder" if self.directory.exists()
                                                            else "no such folder"))
        indexes = shard_index_paths(self.directory)
        if self.split not in indexes:
            have = ", ".join(indexes) or "none"
            raise FileNotFoundError(f"{self.directory}: no shard index for split {self.split!r} (splits: {have})")
        self.index_path = indexes[self.split]
        index = json.loads(self.index_path.read_text(encoding="utf-8"))
        self.shards = [self.index_path.parent / e["url"] for e in index["shardlist"]]
        self.counts = [int(e["nsamples"]) for e in index["shardlist"]]
        self.filesizes = [int(e["filesize"]) if isinstance(e.get("filesize"), int) else None for e in index["shardlist"]]
        if isinstance(fields, str):
            raise ValueError(f"fields must be a sequence of field names, e.g. ({fields!r},), not the string {fields!r}")
        self.fields = tuple(fields) if fields is not None else None  # None: what each sample stores
        unknown = set(self.fields or ()) - set(AUDIO_FIELDS)
        if unknown:
            raise ValueError(f"unknown audio fields {sorted(unknown)}; choose from {AUDIO_FIELDS}")
        self.normalize, self.recipe = bool(normalize), bool(recipe)
        self.shuffle, self.seed, self.drop_last = bool(shuffle), int(seed), bool(drop_last)
        self._rank, self._world_size = rank, world_size
        check_rank(rank, world_size)
        if batch_size is not None and int(batch_size) < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.batch_size = None if batch_size is None else int(batch_size)
        self.epoch, self._start = 0, 0
        self._starts = np.concatenate([[0], np.cumsum(self.counts)]).astype(int)

    # --- sizes and epochs ---

    @property
    def num_samples(self) -> int:
        """All samples of the split (the index's ``nsamples``, summed)."""
        return int(sum(self.counts))

    def epoch_indices(self, epoch: int | None = None, worker: int = 0, num_workers: int = 1) -> np.ndarray:
        """Indices (``self[i]``) one worker of this rank reads in ``epoch`` (default: the current)."""
        rank, world = self._dist()
        e = self.epoch if epoch is None else epoch
        if self.batch_size is None:
            return epoch_indices(self.counts, e, rank=rank, world_size=world, worker=worker,
                                 num_workers=num_workers, shuffle=self.shuffle, seed=self.seed,
                                 drop_last=self.drop_last)
        if not 0 <= worker < num_workers:
            raise ValueError(f"worker {worker} is not in [0, {num_workers})")
        block = epoch_indices(self.counts, e, rank=rank, world_size=world, shuffle=self.shuffle, seed=self.seed,
                              drop_last=self.drop_last)[self._start:]
        runs = np.arange(len(block)) // self.batch_size
        return block[runs % num_workers == worker]

    # --- samples ---

    def read(self, shard: int, position: int) -> dict:
        """Sample ``position`` of shard ``shard`` (index order) as a dict of arrays + the recipe."""
        path = self.shards[shard]
        members = _members(path, self.filesizes[shard], self.directory)
        if len(members) != self.counts[shard]:
            raise ValueError(f"{path}: {len(members)} samples but the index says {self.counts[shard]} "
                             f"(run `ovaug shards verify {self.directory}`)")
        key, fields = members[position]
        names = self.fields if self.fields is not None else AUDIO_FIELDS
        want = {f"{n}.flac" for n in names} | {f"{n}.npy" for n in names}
        out: dict[str, Any] = {"key": key}
        meta = None
        with open(path, "rb") as fh:
            for name, offset, size in fields:
                if name in want or name == "json":
                    fh.seek(offset)
                    data = fh.read(size)
                    if name == "json":
                        meta = json.loads(data)
                    else:
                        out[name.rsplit(".", 1)[0]] = _decode(name, data)
        split = meta.get("split") if isinstance(meta, dict) else None
        if split is not None and split != self.split:
            raise ValueError(f"{path}: sample {key!r} belongs to split {split!r}, but the shard is listed in the "
                             f"{self.split!r} index (a shard of another split copied over it? run "
                             f"`ovaug shards verify {self.directory}`)")
        missing = [n for n in (self.fields or ()) if n not in out]
        if missing:
            stored = meta.get("audio_fields") if isinstance(meta, dict) else None
            why = f" (the set stores {', '.join(stored)}: [shards] fields)" if stored else ""
            raise ValueError(f"{path}: sample {key!r} has no {', '.join(missing)}{why}")
        if self.fields is None and not {"outer", "inear"} <= set(out):
            raise ValueError(f"{path}: sample {key!r} has no {' or '.join(f for f in ('outer', 'inear') if f not in out)}")
        if self.normalize:
            if meta is None:
                raise ValueError(f"{path}: sample {key!r} has no json to normalize with")
            normalize_sample(out, meta)
        if self.recipe:
            out["recipe"] = meta
        return out

    def __getitem__(self, i: int) -> dict:
        """Sample ``i`` of the split in index order (random access; ``0 <= i < num_samples``)."""
        i = self._checked_index(i)
        shard = int(np.searchsorted(self._starts, i, side="right") - 1)
        return self.read(shard, i - int(self._starts[shard]))

    def __iter__(self) -> Iterator[dict]:
        """One epoch of this rank (this DataLoader worker's part when run in one)."""
        worker, num_workers = self._worker()
        for i in self.epoch_indices(worker=worker, num_workers=num_workers):
            yield self[int(i)]

    def torch(self) -> "ShardSet":
        """This set as a ``torch.utils.data.IterableDataset`` (for a DataLoader; same arguments)."""
        ds = _torch_class().__new__(_torch_class())
        ds.__dict__.update(self.__dict__)
        return ds

    def __repr__(self) -> str:
        return (f"ShardSet({str(self.directory)!r}, {self.split!r}: {self.num_samples} samples in "
                f"{len(self.shards)} shards, {len(self)} per rank)")


def collate(batch: list[dict]) -> dict:
    """A batch from samples: audio fields stacked (torch tensors where torch is installed, else
    numpy), ``key`` and ``recipe`` as lists."""
    try:
        import torch

        stack = lambda xs: torch.from_numpy(np.stack(xs))  # noqa: E731
    except ImportError:
        stack = np.stack
    out: dict[str, Any] = {}
    for k in batch[0]:
        vals = [b[k] for b in batch]
        out[k] = stack(vals) if isinstance(vals[0], np.ndarray) else vals
    return out


@lru_cache(maxsize=1)
def _torch_class():
    from torch.utils.data import IterableDataset

    cls = type("TorchShardSet", (ShardSet, IterableDataset), {
        "__module__": __name__,
        "__doc__": "A :class:`ShardSet` that is a ``torch.utils.data.IterableDataset``.",
    })
    return cls


def __getattr__(name: str):  # pickling TorchShardSet (DataLoader workers) finds it by name
    if name == "TorchShardSet":
        return _torch_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
