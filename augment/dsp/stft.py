"""WOLA analysis and synthesis on the model grid (paper Sec. IV-A and V-A-3).

The model grid: 5 kHz, 128-sample frames, hop 64 (50 % overlap), periodic square-root Hann
window for analysis and synthesis. The squared window (a periodic Hann) sums to one at 50 %
overlap, so analysis followed by synthesis is the identity.

Frame convention (used by every stage, labels included): the signal is padded with ``hop``
zeros in front, so frame ``l`` covers samples ``[l*hop - hop, l*hop + hop)`` and is *centred*
on sample ``l*hop``, i.e. at time ``l * hop / fs`` (12.8 ms steps). ``n_frames(N)`` frames cover
``N`` samples completely (every sample lies in two frames).

>>> import numpy as np
>>> x = np.random.default_rng(0).standard_normal(1000)
>>> X = wola_analysis(x)
>>> X.shape
(65, 17)
>>> bool(np.allclose(wola_synthesis(X, len(x)), x))
True
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from augment.constants import FRAME_LENGTH, HOP


@lru_cache(maxsize=8)
def sqrt_hann(frame_length: int = FRAME_LENGTH) -> np.ndarray:
    """Periodic square-root Hann window, shape (frame_length,) (computed once per length; read-only)."""
    n = np.arange(frame_length)
    w = np.sqrt(0.5 - 0.5 * np.cos(2.0 * np.pi * n / frame_length))
    w.setflags(write=False)
    return w


def n_frames(n_samples: int, hop: int = HOP) -> int:
    """Number of STFT frames for a signal of ``n_samples`` samples: ``ceil(N / hop) + 1``.

    >>> n_frames(0), n_frames(1), n_frames(64), n_frames(65)
    (1, 2, 2, 3)
    """
    return -(-int(n_samples) // hop) + 1


def frame_centres(n_samples: int, fs: float, hop: int = HOP) -> np.ndarray:
    """Centre time in seconds of each frame, shape (n_frames,)."""
    return np.arange(n_frames(n_samples, hop)) * hop / float(fs)


def _frames(x: np.ndarray, frame_length: int, hop: int) -> np.ndarray:
    """Zero-padded frames of the last axis: shape (..., L, frame_length)."""
    n = x.shape[-1]
    L = n_frames(n, hop)
    pad_front = frame_length - hop
    total = (L - 1) * hop + frame_length
    padded = np.zeros(x.shape[:-1] + (total,), dtype=np.result_type(x.dtype, np.float64))
    padded[..., pad_front : pad_front + n] = x
    return np.lib.stride_tricks.sliding_window_view(padded, frame_length, axis=-1)[..., ::hop, :]


def wola_analysis(x: np.ndarray, frame_length: int = FRAME_LENGTH, hop: int = HOP) -> np.ndarray:
    """STFT with a square-root Hann analysis window (paper Sec. IV-A, first step).

    Args:
        x: time signal, shape (..., N).
    Returns:
        complex spectra, shape (..., K, L) with K = frame_length // 2 + 1 and L = n_frames(N).
    """
    x = np.asarray(x)
    frames = _frames(x, frame_length, hop) * sqrt_hann(frame_length)
    return np.swapaxes(np.fft.rfft(frames, axis=-1), -1, -2)


def wola_synthesis(
    X: np.ndarray, n_samples: int, frame_length: int = FRAME_LENGTH, hop: int = HOP
) -> np.ndarray:
    """Inverse STFT with square-root Hann synthesis window and overlap-add (paper Sec. IV-A).

    Args:
        X: spectra, shape (..., K, L).
        n_samples: length N of the output (as given to :func:`wola_analysis`).
    Returns:
        real time signal, shape (..., N), aligned with the analysed input to the sample.
    """
    X = np.asarray(X)
    frames = np.fft.irfft(np.swapaxes(X, -1, -2), n=frame_length, axis=-1) * sqrt_hann(frame_length)
    L = frames.shape[-2]
    total = (L - 1) * hop + frame_length
    out = np.zeros(frames.shape[:-2] + (total,))
    # With 50 % overlap every output sample gets exactly two frames: add even and odd frames
    # as two non-overlapping blocks each (vectorized overlap-add).
    ratio = frame_length // hop
    if frame_length % hop == 0:
        for r in range(ratio):
            sub = frames[..., r::ratio, :]
            m = sub.shape[-2]
            if m == 0:
                continue
            start = r * hop
            block = sub.reshape(sub.shape[:-2] + (m * frame_length,))
            out[..., start : start + m * frame_length] += block
    else:  # pragma: no cover - not used on the paper's grid
        for l in range(L):
            out[..., l * hop : l * hop + frame_length] += frames[..., l, :]
    pad_front = frame_length - hop
    return out[..., pad_front : pad_front + n_samples]
