"""On-the-fly generation: a shard set's samples rendered inside the data loader, new draws every epoch.

Needs what ``ovaug shards build`` needs and nothing else (no torch unless asked)::

    from augment.online import OnTheFly
    train = OnTheFly("pipelines/toy.toml", "random_phoneme", "train", normalize=True)
    len(train)              # samples of this rank per epoch (= the shard set's train samples)
    train[0]                # {"key", "epoch", "outer", "inear", ..., "recipe"}: like ShardSet[0]
    train.set_epoch(1)      # epoch 1: new crop, noise file and offset, SNR, direction, talker a

**The same samples as the shards.** The constructor plans the set exactly as ``ovaug shards
build`` does (:func:`augment.stages.pipeline.plan_set`: models, resampled speech, labels and noise
are prepared or found up to date), and sample ``k`` of epoch 0 is the ``k``-th sample of the
split's shards in index order, rendered by the shard builder's own function
(:func:`augment.stages.shards.render_sample_of`): the arrays equal the shard's decoded audio up to
the shard's encoding (24-bit FLAC: within 2**-24; ``npy``: exactly), and the recipe equals its json.

**Dynamic mixing.** Epoch ``e > 0`` seeds every draw of sample ``k`` from ``<key>@<e>`` instead
of ``<key>`` (:func:`augment.stages.shards.draw_key`): the speech utterance stays, everything drawn
is new, and any epoch is reproducible on its own.

**Order, workers, ranks, resume** (:func:`epoch_positions`). An epoch is the split's samples, in
index order or (``shuffle=True``) permuted by the seed and the epoch, cut into ``world_size``
contiguous blocks of :func:`augment.reader.per_rank_length` samples (the last filled with the first
samples again, or cut with ``drop_last``); a rank's block is served in runs of ``batch_size``
samples, run ``j`` by DataLoader worker ``j mod num_workers``. A DataLoader with that
``batch_size`` takes its batches from the workers in turn, so its batches come in the block's order
whatever the number of workers, and :meth:`OnTheFly.state_dict` after ``m`` batches (position
``m * batch_size``) resumes at the next sample: :meth:`OnTheFly.load_state_dict` before the next
iteration.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from augment.reader import EpochState, check_rank, collate, normalize_sample, per_rank_length

__all__ = ["OnTheFly", "collate", "epoch_positions"]


def epoch_positions(n: int, epoch: int = 0, *, rank: int = 0, world_size: int = 1, worker: int = 0,
                    num_workers: int = 1, batch_size: int = 1, start: int = 0, shuffle: bool = False,
                    seed: int = 0, drop_last: bool = False) -> np.ndarray:
    """The sample indices (``0 <= k < n``) one DataLoader worker of one rank yields in ``epoch``,
    from position ``start`` of the rank's block on, in the order it yields them (module docstring).

    >>> epoch_positions(10, world_size=2, rank=1).tolist()
    [5, 6, 7, 8, 9]
    >>> runs = {w: epoch_positions(10, num_workers=2, worker=w, batch_size=2).tolist() for w in (0, 1)}
    >>> runs[0], runs[1]
    ([0, 1, 4, 5, 8, 9], [2, 3, 6, 7])
    >>> epoch_positions(10, num_workers=2, worker=0, batch_size=2, start=4).tolist()
    [4, 5, 8, 9]
    """
    if not 0 <= rank < world_size:
        raise ValueError(f"rank {rank} is not in [0, {world_size})")
    if not 0 <= worker < num_workers:
        raise ValueError(f"worker {worker} is not in [0, {num_workers})")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    per = per_rank_length(n, world_size, drop_last)
    if not 0 <= start <= per:
        raise ValueError(f"start {start} is not in [0, {per}] (samples of this rank per epoch)")
    if per == 0:
        return np.zeros(0, np.int64)
    order = np.random.default_rng([seed, epoch, 2]).permutation(n) if shuffle else np.arange(n)
    block = np.resize(order, per * world_size)[rank * per:(rank + 1) * per][start:]
    runs = np.arange(len(block)) // batch_size  # run j of the remaining block goes to worker j % W
    return block[runs % num_workers == worker].astype(np.int64)


def _load_config(config):
    from augment.config import Config, load_config
    if isinstance(config, Config):
        return config
    return load_config(Path(config))


class OnTheFly(EpochState):
    """One split of a shard set, rendered on request (see the module docstring).

    Args:
        config: a pipeline file (or a loaded :class:`augment.config.Config`).
        technique: the set's technique (default: the pipeline's ``[simulate] technique``).
        split: ``train`` or ``val`` (``validation`` is taken for ``val``); ``test`` with ``test_set``.
        test_set: the test talkers' recorded pairs (``ovaug shards build --set test``).
        fields: audio fields to return (default: the set's ``[shards] fields``).
        normalize, recipe: as :class:`augment.reader.ShardSet`.
        shuffle, seed, drop_last, batch_size: the epoch order (:func:`epoch_positions`); ``seed``
            of the order defaults to the pipeline's seed (the draws always use the pipeline's).
        rank, world_size: default ``torch.distributed`` when initialized, else 0 of 1.
        echo: where the preparation's messages go (default: nowhere).
    """

    def __init__(self, config, technique: str | None = None, split: str = "train", *, test_set: bool = False,
                 fields: Sequence[str] | None = None, normalize: bool = False, recipe: bool = True,
                 shuffle: bool = False, seed: int | None = None, drop_last: bool = False, batch_size: int = 1,
                 rank: int | None = None, world_size: int | None = None, echo=None):
        from augment.stages.pipeline import plan_set

        check_rank(rank, world_size)  # before the planning
        cfg = _load_config(config)
        self.split = "val" if split == "validation" else split
        if test_set and self.split != "test":
            self.split = "test"
        plan = plan_set(cfg, technique, test_set, echo=echo or (lambda *a, **k: None))
        if self.split not in plan.shards:
            have = ", ".join(plan.shards) or "none"
            raise ValueError(f"the set {plan.technique} has no split {self.split!r} (splits: {have})")
        self.technique, self.ctx = plan.technique, plan.ctx
        self.specs = tuple(s for shard in plan.shards[self.split] for s in shard)  # shard index order
        self.fields = tuple(fields) if fields is not None else tuple(plan.ctx.fields)
        unknown = set(self.fields) - set(plan.ctx.fields)
        if unknown:
            raise ValueError(f"fields {sorted(unknown)} are not rendered by this set ([shards] fields = "
                             f"{list(plan.ctx.fields)})")
        self.normalize, self.recipe = bool(normalize), bool(recipe)
        self.shuffle, self.drop_last = bool(shuffle), bool(drop_last)
        self.seed = int(cfg.pipeline.seed if seed is None else seed)
        self.batch_size = int(batch_size)
        self._rank, self._world_size = rank, world_size
        self.epoch, self._start = 0, 0

    # --- sizes, epochs, state ---

    @property
    def num_samples(self) -> int:
        """All samples of the split per epoch (the shard set's count)."""
        return len(self.specs)

    def positions(self, worker: int = 0, num_workers: int = 1) -> np.ndarray:
        """The sample indices one worker of this rank yields next (:func:`epoch_positions`)."""
        rank, world = self._dist()
        return epoch_positions(self.num_samples, self.epoch, rank=rank, world_size=world, worker=worker,
                               num_workers=num_workers, batch_size=self.batch_size, start=self._start,
                               shuffle=self.shuffle, seed=self.seed, drop_last=self.drop_last)

    # --- samples ---

    def render(self, k: int, epoch: int | None = None) -> tuple[dict, dict]:
        """``(signals, meta)`` of sample ``k`` as the shard builder renders it: float64 arrays of
        every rendered field and the json (before any encoding or normalization)."""
        from augment.constants import AUDIO_FS
        from augment.io.shards.write import sample_json
        from augment.stages.shards import render_sample_of
        signals, meta = render_sample_of(self.specs[int(k)], self.ctx, self.epoch if epoch is None else int(epoch))
        return signals, sample_json(meta, AUDIO_FS, self.ctx.fmt, signals)

    def sample(self, k: int, epoch: int | None = None) -> dict:
        """Sample ``k`` of ``epoch`` (default: the current) like :meth:`augment.reader.ShardSet.read`:
        ``key``, ``epoch``, one float32 array per field, ``recipe``."""
        e = self.epoch if epoch is None else int(epoch)
        signals, meta = self.render(k, e)
        out: dict[str, Any] = {"key": self.specs[int(k)].key, "epoch": e}
        for name in self.fields:
            out[name] = np.asarray(signals[name], dtype=np.float32)
        if self.normalize:
            normalize_sample(out, meta)
        if self.recipe:
            out["recipe"] = meta
        return out

    def __getitem__(self, k: int) -> dict:
        return self.sample(self._checked_index(k))

    def __iter__(self) -> Iterator[dict]:
        """The rest of this rank's epoch (this DataLoader worker's runs when run in one)."""
        for k in self.positions(*self._worker()):
            yield self.sample(int(k))

    def torch(self) -> "OnTheFly":
        """This set as a ``torch.utils.data.IterableDataset`` (for a DataLoader; same state)."""
        ds = _torch_class().__new__(_torch_class())
        ds.__dict__.update(self.__dict__)
        return ds

    def __repr__(self) -> str:
        return (f"OnTheFly({self.technique!r}, {self.split!r}: {self.num_samples} samples per epoch, "
                f"{len(self)} per rank, epoch {self.epoch})")


@lru_cache(maxsize=1)
def _torch_class():
    from torch.utils.data import IterableDataset

    return type("TorchOnTheFly", (OnTheFly, IterableDataset), {
        "__module__": __name__,
        "__doc__": "An :class:`OnTheFly` that is a ``torch.utils.data.IterableDataset``.",
    })


def __getattr__(name: str):  # pickling TorchOnTheFly (DataLoader workers) finds it by name
    if name == "TorchOnTheFly":
        return _torch_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

