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


def padded_frames_buffer(shape: tuple[int, ...], n_samples: int, frame_length: int = FRAME_LENGTH,
                         hop: int = HOP) -> tuple[np.ndarray, slice]:
    """The zero buffer :func:`_frames` frames a signal of ``n_samples`` from, shape
    ``shape + (total,)``, and the slice of its last axis the signal goes into: a caller that writes
    its signals there directly (:func:`frames_of_buffer`) saves a copy of them."""
    L = n_frames(n_samples, hop)
    pad_front = frame_length - hop
    total = (L - 1) * hop + frame_length
    return np.zeros(tuple(shape) + (total,)), slice(pad_front, pad_front + int(n_samples))


def frames_of_buffer(padded: np.ndarray, frame_length: int = FRAME_LENGTH, hop: int = HOP) -> np.ndarray:
    """The frames of a :func:`padded_frames_buffer`, a view, shape (..., L, frame_length)."""
    return np.lib.stride_tricks.sliding_window_view(padded, frame_length, axis=-1)[..., ::hop, :]


def _frames(x: np.ndarray, frame_length: int, hop: int) -> np.ndarray:
    """Zero-padded frames of the last axis: shape (..., L, frame_length)."""
    padded, where = padded_frames_buffer(x.shape[:-1], x.shape[-1], frame_length, hop)
    if np.result_type(x.dtype, np.float64) != np.float64:
        padded = padded.astype(np.result_type(x.dtype, np.float64))
    padded[..., where] = x
    return frames_of_buffer(padded, frame_length, hop)


def wola_analysis(x: np.ndarray, frame_length: int = FRAME_LENGTH, hop: int = HOP) -> np.ndarray:
    """STFT with a square-root Hann analysis window (paper Sec. IV-A, first step).

    Args:
        x: time signal, shape (..., N).
    Returns:
        complex spectra, shape (..., K, L) with K = frame_length // 2 + 1 and L = n_frames(N)
        (a view of :func:`frame_spectra`'s frame-major array).
    """
    return np.swapaxes(frame_spectra(x, frame_length, hop), -1, -2)


def frame_spectra(x: np.ndarray, frame_length: int = FRAME_LENGTH, hop: int = HOP) -> np.ndarray:
    """:func:`wola_analysis` in frame-major layout, shape (..., L, K), contiguous: the layout the
    FFT writes, for chains that combine spectra per frame and synthesize them again
    (:func:`synthesis_from_frames`) without a transposed copy."""
    x = np.asarray(x)
    return spectra_of_frames(_frames(x, frame_length, hop), frame_length)


def spectra_of_frames(frames: np.ndarray, frame_length: int = FRAME_LENGTH) -> np.ndarray:
    """Windowed spectra of frames (:func:`frames_of_buffer`), frame-major, shape (..., L, K)."""
    return np.fft.rfft(np.multiply(frames, sqrt_hann(frame_length)), axis=-1)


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
    return synthesis_from_frames(np.swapaxes(np.asarray(X), -1, -2), n_samples, frame_length, hop)


def synthesis_from_frames(Y: np.ndarray, n_samples: int, frame_length: int = FRAME_LENGTH,
                          hop: int = HOP) -> np.ndarray:
    """:func:`wola_synthesis` of frame-major spectra, shape (..., L, K) (:func:`frame_spectra`'s
    layout); the same values. Returns shape (..., N)."""
    frames = np.fft.irfft(Y, n=frame_length, axis=-1)
    frames *= sqrt_hann(frame_length)
    L = frames.shape[-2]
    total = (L - 1) * hop + frame_length
    out = np.zeros(frames.shape[:-2] + (total,))
    # With 50 % overlap every output sample gets exactly two frames: add even and odd frames
    # as two non-overlapping blocks each (vectorized overlap-add, into views of the output).
    ratio = frame_length // hop
    if frame_length % hop == 0:
        for r in range(ratio):
            sub = frames[..., r::ratio, :]
            m = sub.shape[-2]
            if m == 0:
                continue
            start = r * hop
            # splitting the last axis of a unit-stride slice: always a view of ``out``
            view = out[..., start : start + m * frame_length].reshape(sub.shape)
            view += sub
    else:  # pragma: no cover - not used on the paper's grid
        for l in range(L):
            out[..., l * hop : l * hop + frame_length] += frames[..., l, :]
    pad_front = frame_length - hop
    return out[..., pad_front : pad_front + n_samples]
