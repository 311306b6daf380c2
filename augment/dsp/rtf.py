"""Least-squares RTF estimation of own-voice transfer characteristics (paper Sec. III).

Equation numbers follow the order of the display equations in the paper:

- (5)  speech-independent individual  ``H^a(k)      = Σ_l Yi Yo* / Σ_l |Yo|²``
- (6)  speech-independent averaged    ``H^avg(k)    = Σ_a Σ_l Yi Yo* / Σ_a Σ_l |Yo|²``
- (7)  speech-dependent individual    ``H^a_p'(k)   = Σ_{p(l)=p'} Yi Yo* / Σ_{p(l)=p'} |Yo|²``
- (8)  speech-dependent averaged      ``H^avg_p'(k) = Σ_a Σ_{p(l)=p'} Yi Yo* / Σ_a Σ_{p(l)=p'} |Yo|²``

Everything is derived from per-label sums: the cross-spectrum ``Σ Yi Yo*`` and the auto-spectrum
``Σ |Yo|²`` of every (talker, label). Speech-independent sums are the label sums added up, the
talker-averaged sums are the talker sums added up (pooled, *not* a mean of RTFs). Utterances of
a talker are thereby "concatenated in time" as in the paper, but in a single pass and without
holding audio.

Fallback (paper Sec. V-A-3, "averaged over the other available phoneme RTFs"; the paper does
not say how): a label with no frames gets the **unweighted mean of the complex RTFs of the
model's other labels that have frames**, the silence label (index 0) excluded unless it is the
only one available. Unweighted, because every phoneme RTF stands for one articulation class
regardless of how often it occurred in the few recordings available.

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> Yo = rng.standard_normal((3, 50)) + 1j * rng.standard_normal((3, 50))
>>> labels = np.array([1] * 25 + [2] * 25)
>>> Yi = Yo * np.where(labels == 1, 2.0, 0.5)
>>> acc = accumulate_spectra(Yo, Yi, labels, n_labels=4)
>>> H, fb = speech_dependent_rtf(acc.cross, acc.auto, acc.frames)
>>> np.round(H[1:3, 0].real, 6).tolist(), fb.tolist()
([2.0, 0.5], [True, False, False, True])
>>> np.round(H[3, 0].real, 6)  # fallback: mean of labels 1 and 2
np.float64(1.25)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SILENCE_INDEX = 0  # index of the silence class in every label inventory
FALLBACK_RULE = "unweighted mean of the complex RTFs of the other labels with frames, silence excluded"


@dataclass
class SpectraSums:
    """Accumulated sums of one talker (or a pool of talkers), per label.

    Attributes:
        cross: ``Σ Yi Yo*`` per label, complex, shape (P, K).
        auto: ``Σ |Yo|²`` per label, real, shape (P, K).
        inear_auto: ``Σ |Yi|²`` per label, real, shape (P, K) (kept for coherence and
            power-based estimators; not used by the least-squares estimate).
        frames: number of frames per label, shape (P,).
        label_utterances: number of utterances with frames of each label, shape (P,) (the
            guard's "reproduced in another recording", :mod:`augment.dsp.guard`; beyond the paper).
            None where unknown: then every label with frames counts as seen in one utterance.
    """

    cross: np.ndarray
    auto: np.ndarray
    inear_auto: np.ndarray
    frames: np.ndarray
    label_utterances: np.ndarray | None = None

    @classmethod
    def zeros(cls, n_labels: int, n_bins: int) -> "SpectraSums":
        return cls(
            np.zeros((n_labels, n_bins), complex),
            np.zeros((n_labels, n_bins)),
            np.zeros((n_labels, n_bins)),
            np.zeros(n_labels, np.int64),
            np.zeros(n_labels, np.int64),
        )

    @property
    def utterance_counts(self) -> np.ndarray:
        """:attr:`label_utterances`, or ``frames > 0`` where unknown; shape (P,)."""
        if self.label_utterances is None:
            return (np.asarray(self.frames) > 0).astype(np.int64)
        return np.asarray(self.label_utterances, np.int64)

    def __add__(self, other: "SpectraSums") -> "SpectraSums":
        return SpectraSums(
            self.cross + other.cross,
            self.auto + other.auto,
            self.inear_auto + other.inear_auto,
            self.frames + other.frames,
            self.utterance_counts + other.utterance_counts,
        )

    def pooled_over_labels(self) -> "SpectraSums":
        """All labels summed: the sums of the speech-independent estimate, shape (1, K)."""
        return SpectraSums(
            self.cross.sum(0, keepdims=True),
            self.auto.sum(0, keepdims=True),
            self.inear_auto.sum(0, keepdims=True),
            self.frames.sum(0, keepdims=True),
            self.utterance_counts.max(0, keepdims=True),
        )


def accumulate_spectra(
    Yo: np.ndarray, Yi: np.ndarray, labels: np.ndarray, n_labels: int
) -> SpectraSums:
    """Per-label cross- and auto-spectra of one utterance (numerators/denominators of eq. (7)).

    Args:
        Yo: outer-microphone STFT, shape (K, L).
        Yi: in-ear-microphone STFT, shape (K, L).
        labels: frame labels p(l) in ``0 … n_labels-1``, shape (L,).
    Returns:
        :class:`SpectraSums` with arrays of shape (n_labels, K).
    """
    Yo = np.asarray(Yo)
    Yi = np.asarray(Yi)
    labels = np.asarray(labels, dtype=np.int64)
    K, L = Yo.shape
    if Yi.shape != Yo.shape:
        raise ValueError(f"outer and in-ear STFTs differ in shape: {Yo.shape} vs {Yi.shape}")
    if labels.shape != (L,):
        raise ValueError(f"expected {L} frame labels, got shape {labels.shape}")
    if L and (labels.min() < 0 or labels.max() >= n_labels):
        raise ValueError(f"labels must lie in 0…{n_labels - 1}, got {labels.min()}…{labels.max()}")
    # bincount over (label, bin) pairs: one pass, no Python loop over frames or labels.
    idx = (labels[None, :] * K + np.arange(K)[:, None]).ravel()
    size = n_labels * K

    def binsum(w: np.ndarray) -> np.ndarray:
        return np.bincount(idx, weights=w.ravel(), minlength=size).reshape(n_labels, K)

    c = Yi * np.conj(Yo)
    return SpectraSums(
        binsum(c.real) + 1j * binsum(c.imag),
        binsum(np.abs(Yo) ** 2),
        binsum(np.abs(Yi) ** 2),
        np.bincount(labels, minlength=n_labels).astype(np.int64),
        (np.bincount(labels, minlength=n_labels) > 0).astype(np.int64),
    )


def least_squares_rtf(cross: np.ndarray, auto: np.ndarray) -> np.ndarray:
    """Least-squares RTF ``cross / auto`` (paper eqs. (5)–(8)); NaN where ``auto == 0``.

    Args:
        cross: ``Σ Yi Yo*``, shape (..., K).
        auto: ``Σ |Yo|²``, shape (..., K).
    Returns:
        complex RTF, shape (..., K).
    """
    auto = np.asarray(auto, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        H = np.asarray(cross, dtype=complex) / auto
    H[~(auto > 0)] = np.nan
    return H


def fallback_rtf(H: np.ndarray, available: np.ndarray) -> np.ndarray:
    """Fallback RTF for labels without frames (paper Sec. V-A-3, rule in :data:`FALLBACK_RULE`).

    Args:
        H: per-label RTFs, shape (P, K); rows of unavailable labels are ignored.
        available: which labels have frames, shape (P,) bool.
    Returns:
        the fallback RTF, shape (K,).
    """
    use = np.asarray(available, bool).copy()
    if use.sum() > 1 or (use.sum() == 1 and not use[SILENCE_INDEX]):
        use[SILENCE_INDEX] = False
    if not use.any():
        raise ValueError("no label has any frame: cannot estimate a speech-dependent model")
    return H[use].mean(axis=0)


def speech_dependent_rtf(
    cross: np.ndarray, auto: np.ndarray, frames: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Speech-dependent RTFs per label with the fallback filled in (eqs. (7)/(8)).

    Pass one talker's sums for the individual model, pooled sums for the talker-averaged one.

    Args:
        cross: shape (P, K). auto: shape (P, K). frames: shape (P,).
    Returns:
        ``(H, fallback)``: RTFs, shape (P, K), and which labels got the fallback, shape (P,).
    """
    H = least_squares_rtf(cross, auto)
    available = (np.asarray(frames) > 0) & np.all(np.isfinite(H), axis=1)
    fallback = ~available
    if fallback.any():
        H[fallback] = fallback_rtf(H, available)
    return H, fallback


def speech_independent_rtf(cross: np.ndarray, auto: np.ndarray) -> np.ndarray:
    """Speech-independent RTF from per-label sums (eqs. (5)/(6)): all labels pooled.

    Args:
        cross: shape (P, K). auto: shape (P, K).
    Returns:
        complex RTF, shape (K,).
    """
    return least_squares_rtf(np.sum(cross, axis=0), np.sum(auto, axis=0))
