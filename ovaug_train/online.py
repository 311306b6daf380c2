"""Training data rendered on the fly (``ovaug-train train --on-the-fly PIPELINE``): the same
interface as :class:`ovaug_train.data.ShardSet` (``len``, ``ordered``, ``epoch``), with samples from
:class:`augment.online.OnTheFly` instead of tar shards.

This is the one part of the trainer that imports ``augment``: the shard path (ovaug_train/data.py)
imports nothing of it, which is its proof that any trainer can read the shards. Training epoch
``e`` renders epoch ``e`` of the set (epoch 0: the shard set's samples; later epochs: new crop,
noise, SNR, direction and talker a for every utterance); validation is always epoch 0, in order,
so its loss compares across epochs.
"""

from __future__ import annotations

from .data import DataError, TRAIN_FIELDS, example_from_signals


class OnTheFlySet:
    """One split of a pipeline's set, rendered per sample (``technique``: the set's, or the pipeline's)."""

    def __init__(self, pipeline: str, technique: str, split: str):
        from augment.errors import OvaugError
        from augment.online import OnTheFly

        try:
            self.data = OnTheFly(pipeline, technique or None, split, fields=TRAIN_FIELDS, recipe=True,
                                 shuffle=True)
        except (OvaugError, ValueError) as e:
            raise DataError(f"{pipeline}: {e}") from None
        self.n = self.data.num_samples
        if self.n == 0:
            raise DataError(f"{pipeline}: split {split!r} of {self.data.technique} has no samples")

    def __len__(self) -> int:
        return self.n

    def _example(self, k: int, epoch: int):
        s = self.data.sample(k, epoch)
        return example_from_signals(s["key"], s, s["recipe"])

    def ordered(self):
        """Epoch 0 in index order (validation, test): the shard set's samples."""
        for k in range(self.n):
            yield self._example(k, 0)

    def epoch(self, seed: int, epoch: int, buffer: int = 0, skip: int = 0):
        """Epoch ``epoch``'s samples (new draws for epoch > 0), shuffled by ``seed`` and the epoch;
        ``skip`` resumes mid-epoch. ``buffer`` is unused (the order is a full permutation)."""
        self.data.seed = int(seed)
        self.data.load_state_dict({"epoch": int(epoch), "position": int(skip)})
        for k in self.data.positions():
            yield self._example(int(k), epoch)
