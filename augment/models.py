"""A set of own-voice transfer-characteristic models derived from accumulated sums (paper Sec. III).

An :class:`RTFModelSet` holds, per training talker, the per-label :class:`~augment.rtf.SpectraSums`
and derives from them the four models of the paper:

- ``si(talker)``: speech-independent individual RTF, eq. (5); ``si(None)``: talker-averaged, eq. (6)
- ``sd(talker)``: speech-dependent individual RTFs, eq. (7); ``sd(None)``: talker-averaged, eq. (8)

Because only sums are kept, model sets can be merged (``merge``) or re-derived with another
estimator without re-reading audio.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .rtf import SpectraSums, speech_dependent_rtf, speech_independent_rtf

AVERAGE = "__average__"  # name of the talker-averaged model in dictionaries and files


@dataclass
class RTFModel:
    """The derived RTFs of one talker or of the talker average.

    Attributes:
        si: speech-independent RTF, shape (K,).
        sd: speech-dependent RTFs, shape (P, K), fallback rows filled in.
        fallback: which labels use the fallback RTF, shape (P,).
        frames: frames per label, shape (P,).
    """

    si: np.ndarray
    sd: np.ndarray
    fallback: np.ndarray
    frames: np.ndarray


@dataclass
class RTFModelSet:
    """Accumulated sums per talker plus everything needed to interpret them.

    Attributes:
        labels: ordered label inventory, index 0 = silence.
        sums: per-talker sums, each with arrays of shape (P, K).
        utterances: per talker, the utterance ids that went into the sums.
        meta: free-form provenance (fs, frame length, hop, config, manifest hash, ...).
    """

    labels: tuple[str, ...]
    sums: dict[str, SpectraSums]
    utterances: dict[str, list[str]] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    @property
    def talkers(self) -> list[str]:
        return sorted(self.sums)

    @property
    def n_bins(self) -> int:
        return next(iter(self.sums.values())).cross.shape[1]

    def pooled(self) -> SpectraSums:
        """Sums over all talkers: the numerators/denominators of eqs. (6) and (8)."""
        it = iter(self.sums[t] for t in self.talkers)
        total = next(it)
        for s in it:
            total = total + s
        return total

    def sums_of(self, talker: str | None) -> SpectraSums:
        if talker is None or talker == AVERAGE:
            return self.pooled()
        try:
            return self.sums[talker]
        except KeyError:
            raise KeyError(
                f"talker {talker!r} is not in this model set (talkers: {', '.join(self.talkers)})"
            ) from None

    def model(self, talker: str | None) -> RTFModel:
        """Derived RTFs of ``talker`` (individual) or of the talker average (``None``)."""
        s = self.sums_of(talker)
        sd, fb = speech_dependent_rtf(s.cross, s.auto, s.frames)
        return RTFModel(speech_independent_rtf(s.cross, s.auto), sd, fb, s.frames.copy())

    def si(self, talker: str | None) -> np.ndarray:
        """Speech-independent RTF, eq. (5) for a talker, eq. (6) for ``None``; shape (K,)."""
        s = self.sums_of(talker)
        return speech_independent_rtf(s.cross, s.auto)

    def sd(self, talker: str | None) -> np.ndarray:
        """Speech-dependent RTFs, eq. (7) for a talker, eq. (8) for ``None``; shape (P, K)."""
        s = self.sums_of(talker)
        return speech_dependent_rtf(s.cross, s.auto, s.frames)[0]

    def merge(self, other: "RTFModelSet") -> "RTFModelSet":
        """Model set with the sums of both (same inventory); shared talkers' sums are added."""
        if tuple(other.labels) != tuple(self.labels):
            raise ValueError("cannot merge model sets with different label inventories")
        sums = dict(self.sums)
        utts = {t: list(u) for t, u in self.utterances.items()}
        for t, s in other.sums.items():
            sums[t] = sums[t] + s if t in sums else s
            utts.setdefault(t, []).extend(other.utterances.get(t, []))
        return RTFModelSet(self.labels, sums, utts, dict(self.meta))
