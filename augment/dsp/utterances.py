"""Splitting a long recording into utterances at its quietest points (issue 18). Pure DSP.

A recording longer than ``max_len`` samples is cut into pieces of ``max_len // 2`` to
``max_len`` samples. From the start ``s`` of the current piece, the cut is the frame boundary
``c`` in ``[s + max_len // 2, min(s + max_len, n - max_len // 2)]`` whose surrounding window of
``quiet_frames`` frames (``quiet_frames // 2`` before, the rest after ``c``) has the lowest mean
frame energy (the first such boundary on ties); the next piece starts at ``c``; a rest of at most
``max_len`` samples is the last piece. So every piece but the last ends in a pause where there is
one, no piece is shorter than ``max_len // 2`` (the last one neither: the window stops
``max_len // 2`` before the end), and the rule depends on nothing but the frame energies
(deterministic, no state). The stages use it with the constants of :mod:`augment.constants`
(``MAX_UTTERANCE_SECONDS`` = 60 s, 10 ms frames, a 200 ms quiet window).

>>> import numpy as np
>>> e = np.ones(100); e[40] = 0.0                 # one quiet frame: frame 40
>>> quiet_cuts(e, frame_len=10, n_samples=1000, max_len=600, quiet_frames=2)
[(0, 400), (400, 1000)]
>>> quiet_cuts(e[:50], 10, 500, 600, 2)         # short enough: one piece
[(0, 500)]
"""

from __future__ import annotations

import numpy as np


def frame_energies(x: np.ndarray, frame_len: int) -> np.ndarray:
    """Mean square of consecutive frames of ``frame_len`` samples of ``x`` (shape (N,), full scale
    1); the last frame may be shorter. Returns shape (ceil(N / frame_len),), float64, in full-scale
    units squared. Applied block by block to a long file (blocks of whole frames), it gives the
    same values as on the whole signal."""
    x = np.asarray(x, dtype=np.float64)
    if frame_len < 1:
        raise ValueError(f"frame_len must be >= 1, got {frame_len}")
    n_full = len(x) // frame_len
    out = np.empty(-(-len(x) // frame_len))
    if n_full:
        out[:n_full] = np.mean(np.square(x[: n_full * frame_len]).reshape(n_full, frame_len), axis=1)
    if len(out) > n_full:
        out[n_full] = np.mean(np.square(x[n_full * frame_len :]))
    return out


def quiet_cuts(energy: np.ndarray, frame_len: int, n_samples: int, max_len: int,
               quiet_frames: int) -> list[tuple[int, int]]:
    """The pieces ``[(start, stop), ...]`` (samples, covering ``[0, n_samples)`` without gaps) of
    the split rule of the module docstring.

    Args:
        energy: frame energies of the signal (:func:`frame_energies`), shape (ceil(n_samples / frame_len),).
        frame_len: samples per energy frame (cuts fall on multiples of it).
        n_samples: length of the signal, samples.
        max_len: longest piece, samples (``>= 2 frame_len``).
        quiet_frames: frames of the window whose mean energy decides a cut (>= 1).
    """
    energy = np.asarray(energy, dtype=np.float64)
    if max_len < 2 * frame_len or quiet_frames < 1:
        raise ValueError(f"need max_len >= 2 frame_len and quiet_frames >= 1, got {max_len}, {frame_len}, {quiet_frames}")
    if len(energy) != -(-n_samples // frame_len):
        raise ValueError(f"{len(energy)} energy frames for {n_samples} samples of {frame_len}-sample frames")
    if n_samples <= max_len:
        return [(0, int(n_samples))]
    half = quiet_frames // 2
    loud = float(np.max(energy))  # frames beyond the signal count as its loudest
    padded = np.concatenate([np.full(half, loud), energy, np.full(quiet_frames - half, loud)])
    min_len = max_len // 2
    pieces, s = [], 0
    while n_samples - s > max_len:
        lo, hi = s + min_len, min(s + max_len, n_samples - min_len)
        j0, j1 = -(-lo // frame_len), hi // frame_len
        if j1 < j0:  # no frame boundary in the window (it is shorter than a frame)
            cut = lo
        else:  # window sums around boundaries j0 ... j1 (frames j - half ... j - half + quiet_frames - 1)
            sums = np.convolve(padded[j0 : j1 + quiet_frames], np.ones(quiet_frames), mode="valid")
            cut = (j0 + int(np.argmin(sums))) * frame_len
        pieces.append((s, cut))
        s = cut
    pieces.append((s, int(n_samples)))
    return pieces
