"""Segments -> frame labels on the model grid, accuracy, and the utterance labeller.

Model grid (see :mod:`augment.dsp.stft`): frame ``l`` is centred at ``l * HOP / MODEL_FS`` seconds
(12.8 ms steps) and a signal of ``N`` samples at 5 kHz has ``n_frames(N)`` frames. A frame gets
the label of the segment that contains its centre, silence (index 0) where none does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..constants import HOP, MODEL_FS
from augment.dsp.stft import n_frames
from .inventory import Inventory
from .sphinx import AlignmentError, align_forced, align_phone_loop

__all__ = ["LabelResult", "segments_to_frame_labels", "frame_accuracy", "label_utterance"]

Segment = tuple[str, float, float]
_BACKENDS = ("auto", "forced", "phone_loop")


@dataclass(frozen=True)
class LabelResult:
    """Output of :func:`label_utterance`.

    Attributes
    ----------
    segments : list of (str, float, float)
        ``(german_symbol, start_s, duration_s)``.
    method : str
        ``"forced"`` or ``"phone_loop"`` -- the labeller that produced ``segments``.
    fallback_reason : str or None
        Why forced alignment was not used (``None`` when it was, or when the phone loop was
        requested).
    """

    segments: list[Segment]
    method: str
    fallback_reason: str | None = None


def segments_to_frame_labels(
    segments: list[Segment], n_samples_5k: int, inventory: Inventory
) -> np.ndarray:
    """Frame labels on the 5 kHz model grid.

    Parameters
    ----------
    segments : list of (str, float, float)
        ``(symbol, start_s, duration_s)``; where segments overlap, the one that starts last
        before a frame centre wins.
    n_samples_5k : int
        Signal length in samples at 5 kHz.
    inventory : Inventory
        Label set; symbols are looked up with :meth:`Inventory.index_of`.

    Returns
    -------
    np.ndarray
        int16 label indices, shape ``(n_frames(n_samples_5k),)``.

    Raises
    ------
    UnknownLabelError
        A segment symbol is not in ``inventory``.
    """
    n = n_frames(int(n_samples_5k))
    labels = np.zeros(n, dtype=np.int16)
    if not segments:
        return labels
    centres = np.arange(n) * HOP / float(MODEL_FS)
    order = sorted(range(len(segments)), key=lambda i: float(segments[i][1]))
    starts = np.array([float(segments[i][1]) for i in order])
    ends = starts + np.array([float(segments[i][2]) for i in order])
    idx = np.array([inventory.index_of(segments[i][0]) for i in order], dtype=np.int16)
    # Half-open [start, end): the segment starting last at or before each centre.
    k = np.searchsorted(starts, centres, side="right") - 1
    inside = (k >= 0) & (centres < ends[np.clip(k, 0, None)])
    labels[inside] = idx[k[inside]]
    return labels


def frame_accuracy(pred: np.ndarray, ref: np.ndarray) -> float:
    """Fraction of frames where ``pred == ref``.

    Parameters
    ----------
    pred, ref : np.ndarray
        Label arrays of equal shape (L,).

    Raises
    ------
    ValueError
        Shapes differ or the arrays are empty.
    """
    pred, ref = np.asarray(pred), np.asarray(ref)
    if pred.shape != ref.shape:
        raise ValueError(f"label shapes differ: {pred.shape} vs {ref.shape}")
    if pred.size == 0:
        raise ValueError("no frames to compare")
    return float(np.mean(pred == ref))


def label_utterance(
    audio16k: np.ndarray,
    phoneme_words: list[list[str]] | None,
    backend: str = "auto",
) -> LabelResult:
    """Phoneme segments for one utterance.

    Parameters
    ----------
    audio16k : np.ndarray
        Mono float audio in [-1, 1] at 16 kHz, shape (N,) (the outer-mic signal).
    phoneme_words : list of list of str or None
        German phonemes per word (espeak G2P of the transcript), or ``None`` if unknown.
    backend : {"auto", "forced", "phone_loop"}
        ``"auto"``: forced alignment when ``phoneme_words`` is given, falling back to the phone
        loop on :class:`AlignmentError` (the reason is recorded); ``"forced"``: forced alignment
        only (errors propagate); ``"phone_loop"``: always the phone loop.

    Returns
    -------
    LabelResult

    Raises
    ------
    ValueError
        Unknown backend, or ``"forced"`` without ``phoneme_words``.
    AlignmentError
        ``"forced"`` failed, or the phone loop failed.
    """
    if backend not in _BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {_BACKENDS}")
    if backend == "phone_loop":
        return LabelResult(align_phone_loop(audio16k), "phone_loop", None)
    if phoneme_words is None:
        if backend == "forced":
            raise ValueError("backend 'forced' needs phoneme_words")
        return LabelResult(align_phone_loop(audio16k), "phone_loop", "no transcript given")
    if backend == "forced":
        return LabelResult(align_forced(audio16k, phoneme_words), "forced", None)
    try:
        return LabelResult(align_forced(audio16k, phoneme_words), "forced", None)
    except AlignmentError as exc:
        return LabelResult(align_phone_loop(audio16k), "phone_loop", str(exc))
