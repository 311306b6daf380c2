"""Sample-rate conversion with exact rational ratios (paper Sec. V-A-3: models at 5 kHz).

``resample_poly`` applies a linear-phase FIR centred on each output sample, so the output is
time-aligned with the input (no group delay to compensate).

Two low-pass designs (the paper says only "5 kHz"; neither is more the paper's than the other):

* ``"sharp"`` (the default, beyond the paper; issue #8): for every conversion to or from the
  model rate ``MODEL_FS`` (5 kHz), a longer Kaiser-window FIR whose pass band is flat to
  :data:`PASS_HZ` (2.3 kHz, ripple ≤ ±0.01 dB) and whose stop band starts at :data:`STOP_HZ`
  (2.6 kHz) with :data:`STOP_DB` (60 dB) rejection. What folds (down) or images (up) into
  ``[0, 5 kHz − STOP_HZ]`` = ``[0, 2.4 kHz]`` comes from the stop band, so the band the high-band
  crossover keeps (``augment.dsp.high_band``: the low band up to 2.4 kHz) is alias- and image-free
  to −60 dB. Kaiser's formulas (``scipy.signal.kaiserord``: beta 5.65; 969 taps at the 80 kHz
  rate of 16 ↔ 5 kHz), odd length, symmetric, so ``resample_poly`` centres it exactly as its own
  design. Other ratios (e.g. 22.05 → 16 kHz) use ``resample_poly``'s default.
* ``"scipy-default"``: ``resample_poly``'s own design for every ratio (Kaiser, beta 5, 10 zero
  crossings per side, cut-off at the lower Nyquist rate); the filter before issue #8. At 16 ↔ 5
  kHz it is −0.6 / −2.4 / −6.0 dB at 2.2 / 2.3 / 2.4 kHz (round trip) and a 2.6 kHz tone folds
  to 2.4 kHz at only −10.7 dB (one downsampling).

Filters are designed once per ratio and cached (deterministic: no randomness, no state).
Conversions to or from the model rate with few polyphase phases (``up * down`` <= 256: 8, 16, 32,
48 kHz) evaluate the same FIR in blocks with FFTs on an absolute grid (:mod:`augment.dsp.polyphase`:
the same sums to <= 2e-15 of the peak, and any output range computable from a window of the
input, bit for bit); other ratios call ``resample_poly``.

>>> import numpy as np
>>> resample(np.ones(16000), 16000, 5000).shape
(5000,)
>>> rational_ratio(44100, 5000)
(50, 441)
>>> len(resampling_fir(16000, 5000)), len(resampling_fir(16000, 5000, "scipy-default"))
(969, 321)
"""

from __future__ import annotations

from fractions import Fraction
from functools import lru_cache

import numpy as np
from scipy.signal import firwin, kaiserord, resample_poly

from augment.constants import MAX_FS, MIN_FS, MODEL_FS  # noqa: F401  (the accepted input rate range, re-exported)
from .polyphase import BlockPlan, block_plan, block_plan_supported, resample_range

RESAMPLERS = ("sharp", "scipy-default")  # low-pass designs, see the module docstring
DEFAULT_RESAMPLER = "sharp"
PASS_HZ = 2300.0  # Hz, "sharp": pass-band edge of the 5 kHz path (flat to here)
STOP_HZ = 2600.0  # Hz, "sharp": stop-band edge (what folds below 5 kHz - STOP_HZ = 2.4 kHz is rejected)
STOP_DB = 60.0  # dB, "sharp": stop-band rejection (and pass-band ripple 10^(-60/20): ±0.009 dB)
SCIPY_ZERO_CROSSINGS = 10  # resample_poly's default half length, in zero crossings per side


def rational_ratio(fs_in: int, fs_out: int) -> tuple[int, int]:
    """Reduced ``(up, down)`` with ``fs_out / fs_in == up / down`` exactly."""
    if int(fs_in) != fs_in or int(fs_out) != fs_out or fs_in <= 0 or fs_out <= 0:
        raise ValueError(f"sampling rates must be positive integers, got {fs_in} and {fs_out}")
    r = Fraction(int(fs_out), int(fs_in))
    return r.numerator, r.denominator


def _check_method(method: str) -> None:
    if method not in RESAMPLERS:
        raise ValueError(f"unknown resampler {method!r}; choose one of {', '.join(RESAMPLERS)}")


@lru_cache(maxsize=32)
def _fir(fs_in: int, fs_out: int, method: str) -> np.ndarray:
    up, down = rational_ratio(fs_in, fs_out)
    rate = fs_in * up  # Hz, the rate the FIR runs at (= fs_out * down)
    if method == "sharp" and min(fs_in, fs_out) == MODEL_FS:  # the 5 kHz path
        numtaps, beta = kaiserord(STOP_DB, (STOP_HZ - PASS_HZ) / (rate / 2.0))
        h = firwin(numtaps | 1, (PASS_HZ + STOP_HZ) / 2.0, window=("kaiser", beta), fs=rate)
    else:  # resample_poly's default design, exactly
        m = max(up, down)
        h = firwin(2 * SCIPY_ZERO_CROSSINGS * m + 1, 1.0 / m, window=("kaiser", 5.0))
    h.setflags(write=False)
    return h


def resampling_fir(fs_in: int, fs_out: int, method: str = DEFAULT_RESAMPLER) -> np.ndarray:
    """The low-pass FIR used from ``fs_in`` to ``fs_out`` Hz, at the rate ``fs_in * up``.

    Odd length, symmetric (linear phase), DC gain 1 (``resample_poly`` multiplies it by ``up``).
    Designed once per ratio and cached; read-only. Shape (n_taps,).
    """
    _check_method(method)
    return _fir(int(fs_in), int(fs_out), method)


def conversion_plan(fs_in: int, fs_out: int, method: str = DEFAULT_RESAMPLER) -> BlockPlan:
    """The block evaluation (:mod:`augment.dsp.polyphase`) of :func:`resampling_fir` from ``fs_in``
    to ``fs_out``: what :func:`resample` uses to or from the model rate (cached per ratio and
    method: called twice per rendered sample)."""
    _check_method(method)
    return _conversion_plan(int(fs_in), int(fs_out), method)


@lru_cache(maxsize=32)
def _conversion_plan(fs_in: int, fs_out: int, method: str) -> BlockPlan:
    up, down = rational_ratio(fs_in, fs_out)
    if not block_plan_supported(up, down):
        raise ValueError(f"{fs_in} -> {fs_out} Hz has too many phases for the block evaluation")
    return block_plan(resampling_fir(fs_in, fs_out, method), up, down)


def resample(x: np.ndarray, fs_in: int, fs_out: int, n_out: int | None = None,
             method: str = DEFAULT_RESAMPLER) -> np.ndarray:
    """Resample the last axis of ``x`` from ``fs_in`` to ``fs_out`` Hz.

    Args:
        x: signal, shape (..., N).
        n_out: if given, the output is cut or zero-padded to exactly this length (used to map a
            round trip 16 kHz -> 5 kHz -> 16 kHz back onto the original sample grid).
        method: the low-pass design, one of :data:`RESAMPLERS` (module docstring).
    Returns:
        resampled signal, shape (..., ceil(N * fs_out / fs_in)) or (..., n_out), float64.
    """
    x = np.asarray(x, dtype=np.float64)
    _check_method(method)
    up, down = rational_ratio(fs_in, fs_out)
    if up == down == 1:
        y = x
    elif MODEL_FS in (int(fs_in), int(fs_out)) and block_plan_supported(up, down) and x.shape[-1] > 0:
        plan = conversion_plan(fs_in, fs_out, method)
        n = x.shape[-1]
        m1 = -(-n * up // down)
        rows = x.reshape(-1, n)
        y = np.stack([resample_range(plan, r, 0, n, 0, m1) for r in rows]).reshape(x.shape[:-1] + (m1,))
    else:
        y = resample_poly(x, up, down, axis=-1, window=resampling_fir(fs_in, fs_out, method))
    if n_out is not None:
        if y.shape[-1] >= n_out:
            y = y[..., :n_out]
        else:
            pad = [(0, 0)] * (y.ndim - 1) + [(0, n_out - y.shape[-1])]
            y = np.pad(y, pad)
    return y
