"""The rational FIR resampler of :mod:`augment.dsp.resample`, evaluated in blocks on an absolute grid
with FFTs (the 16 ↔ 5 kHz conversions of the simulation chain). Pure DSP.

The conversion is the one ``scipy.signal.resample_poly`` computes with the same FIR ``h`` (odd
length ``T``, centre ``c = (T − 1) / 2``), from ``fs_in`` to ``fs_out = fs_in · U / D``::

    y[m] = U · Σ_n x[n] h[m D − n U + c]            (zero outside 0 ≤ index < T)

Polyphase form: with ``m = q U + p`` (output phase ``p``) and ``n = (q + i) D + s`` (input phase
``s``), ``y[q U + p] = Σ_s Σ_i g[p, s, i] x_s[q + i]`` where ``x_s[t] = x[t D + s]`` and
``g[p, s, i] = U h[p D + c − (i D + s) U]``: ``U · D`` short correlations of ``span`` taps
(13 for 16 ↔ 5 kHz with the 969-tap "sharp" FIR: 194 taps per 5 kHz output sample, 61 per
16 kHz one). They are computed per **block** of :data:`BLOCK_Q` consecutive ``q`` (``Q U``
outputs from ``Q D`` inputs: 320 samples at 5 kHz = 1024 at 16 kHz) by one real FFT of
:data:`FFT_SIZE` points per input phase, a product and sum over the input phases per output
phase, and one inverse FFT per output phase. Blocks sit on an absolute grid (block ``b`` holds
outputs ``[b Q U, (b + 1) Q U)``) and each reads exactly the inputs
``x[(b Q + i_min) D : (b Q + i_min + Q + span − 1) D]`` (zeros outside the signal), so a block
computed for a window of the signal (:func:`resample_range`) is bit for bit the same block of
the whole signal's conversion: the crop-only simulation (:func:`augment.dsp.simulate.simulate_inear_segment`)
relies on it. Every operation is per row or elementwise (no BLAS product, whose summation order
depends on the matrix shape: measured, a window's rows differed from the whole's in the last bit).

Cost at 16 ↔ 5 kHz (this project's 2-core machine, quiet; ``bench/resampler_response.py``): a
3 s round trip with the 969-tap "sharp" FIR takes 2.3 ms against 4.8 ms with ``resample_poly``
(one direction on a 3.3 s window: 1.0–1.3 ms against 2.3–2.9 ms); with the 321-tap
"scipy-default" FIR 1.45 ms against 1.5 ms (the blocks' cost hardly depends on the filter's
length). The results agree with ``resample_poly``'s to ≤ 2e-15 of the peak (FFT rounding).

>>> import numpy as np
>>> from augment.dsp.resample import conversion_plan
>>> plan = conversion_plan(16000, 5000)  # the "sharp" FIR
>>> x = np.random.default_rng(0).standard_normal(5000)
>>> whole = resample_range(plan, x, 0, len(x), 0, 1563)  # all of ceil(5000 * 5 / 16) outputs
>>> a, b = input_range(plan, 700, 900)  # what the blocks holding outputs 700 ... 899 read
>>> part = resample_range(plan, x[max(a, 0):b], max(a, 0), len(x), 700, 900)
>>> bool(np.array_equal(part, whole[700:900]))
True
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

BLOCK_Q = 64  # q-indices per block: 64 U outputs from 64 D inputs (1024 samples at 16 kHz, 320 at 5 kHz)
FFT_SIZE = 80  # points of each block's FFTs (>= BLOCK_Q + span - 1; 2^4 * 5, a fast size)
MAX_PHASES = 256  # U * D above this (e.g. 44.1 -> 5 kHz) is left to resample_poly (one FFT per phase)
MAX_BLOCKS = 1024  # blocks per batch of FFTs (about 20 s of 16 kHz audio; bounds the working memory)


@dataclass(frozen=True)
class BlockPlan:
    """The polyphase filters of one conversion in the frequency domain.

    Attributes:
        up, down: U and D.
        i_min: first input offset (in q units) of a block, relative to its first q (<= 0).
        span: taps per polyphase filter (inputs per phase beyond the block: span - 1).
        filters: FFTs of the time-reversed filters ``g[p, s, ::-1]``, shape (U, D, FFT_SIZE // 2 + 1).
    """

    up: int
    down: int
    i_min: int
    span: int
    filters: np.ndarray

    @property
    def out_per_block(self) -> int:
        return BLOCK_Q * self.up

    @property
    def in_per_block(self) -> int:
        return BLOCK_Q * self.down


def block_plan_supported(up: int, down: int) -> bool:
    """Whether a conversion by ``up / down`` goes through blocks (few phases) or resample_poly."""
    return up * down <= MAX_PHASES and up != down


@lru_cache(maxsize=16)
def _plan(h_bytes: bytes, up: int, down: int) -> BlockPlan:
    h = np.frombuffer(h_bytes, np.float64) * up
    T = len(h)
    c = (T - 1) // 2
    # taps used by output phase p: input offsets r = i D + s with 0 <= p D + c - r U < T
    r_lo = min(-((T - 1 - p * down - c) // up) for p in range(up))
    r_hi = max((p * down + c) // up for p in range(up))
    i_min, i_max = r_lo // down, r_hi // down
    span = i_max - i_min + 1
    if BLOCK_Q + span - 1 > FFT_SIZE:
        raise ValueError(f"a FIR of {T} taps at {up}/{down} needs blocks longer than {FFT_SIZE} points")
    g = np.zeros((up, down, span))
    for p in range(up):
        for r in range(r_lo, r_hi + 1):
            j = p * down + c - r * up
            if 0 <= j < T:
                i, s = divmod(r, down)
                g[p, s, i - i_min] = h[j]
    F = np.fft.rfft(g[:, :, ::-1], n=FFT_SIZE, axis=-1)
    F.setflags(write=False)
    return BlockPlan(up, down, i_min, span, F)


def block_plan(h: np.ndarray, up: int, down: int) -> BlockPlan:
    """The :class:`BlockPlan` of FIR ``h`` (odd length, resample_poly's convention) at ``up/down``;
    cached per filter."""
    h = np.ascontiguousarray(h, np.float64)
    if len(h) % 2 != 1:
        raise ValueError(f"the FIR must have an odd length, got {len(h)}")
    return _plan(h.tobytes(), int(up), int(down))


def input_range(plan: BlockPlan, m0: int, m1: int) -> tuple[int, int]:
    """Input samples ``[a, b)`` the blocks holding outputs ``[m0, m1)`` read (may reach below 0 or
    beyond the signal: those are zeros)."""
    b0, b1 = _blocks(plan, m0, m1)
    return ((b0 * BLOCK_Q + plan.i_min) * plan.down,
            (b1 * BLOCK_Q + plan.i_min + plan.span - 1) * plan.down)


def _blocks(plan: BlockPlan, m0: int, m1: int) -> tuple[int, int]:
    if m1 <= m0:
        raise ValueError(f"empty output range [{m0}, {m1})")
    per = plan.out_per_block
    return m0 // per, -(-m1 // per)


def resample_range(plan: BlockPlan, x: np.ndarray, x_start: int, n_total: int, m0: int, m1: int) -> np.ndarray:
    """Outputs ``[m0, m1)`` of the conversion of a signal of ``n_total`` samples (module docstring).

    Args:
        plan: :func:`block_plan` of the conversion.
        x: samples ``[x_start, x_start + len(x))`` of the signal, shape (n,); they must cover
            :func:`input_range` of the outputs wherever it lies inside ``[0, n_total)``.
        m0, m1: the output samples wanted (absolute indices; beyond the signal's output length
            they are the filter's tail over zeros).
    Returns:
        shape (m1 - m0,), float64; each sample bit for bit the whole signal's.

    Long ranges are computed :data:`MAX_BLOCKS` blocks at a time (the same blocks, so the same
    values; memory stays that of a few seconds of audio, not of the whole recording).
    """
    x = np.asarray(x, np.float64)
    a, b = input_range(plan, m0, m1)
    lo, hi = max(a, 0), min(b, n_total)
    if lo < hi and (lo < x_start or hi > x_start + len(x)):
        raise ValueError(f"input [{x_start}, {x_start + len(x)}) does not cover [{lo}, {hi}) for outputs [{m0}, {m1})")
    b0, b1 = _blocks(plan, m0, m1)
    if b1 - b0 <= MAX_BLOCKS:
        return _range_of_blocks(plan, x, x_start, n_total, m0, m1)
    per = plan.out_per_block
    cuts = [m0] + [k * per for k in range(b0 + MAX_BLOCKS, b1, MAX_BLOCKS)] + [m1]
    return np.concatenate([_range_of_blocks(plan, x, x_start, n_total, c0, c1) for c0, c1 in zip(cuts, cuts[1:])])


def _range_of_blocks(plan: BlockPlan, x: np.ndarray, x_start: int, n_total: int, m0: int, m1: int) -> np.ndarray:
    """:func:`resample_range` for one batch of blocks (inputs already checked)."""
    U, D, span = plan.up, plan.down, plan.span
    b0, b1 = _blocks(plan, m0, m1)
    a, b = input_range(plan, m0, m1)
    lo, hi = max(a, 0), min(b, n_total)
    if lo == a and hi == b:  # inside the signal: the phases straight from x (one copy)
        xp = x[a - x_start : b - x_start]
    else:  # zeros outside it
        xp = np.zeros(b - a)
        if lo < hi:
            xp[lo - a : hi - a] = x[lo - x_start : hi - x_start]
    comp = np.ascontiguousarray(xp.reshape(-1, D).T)  # (D, (b1 - b0) Q + span - 1): x_s[t]
    nb = b1 - b0
    st = comp.strides
    segs = np.lib.stride_tricks.as_strided(comp, (nb, D, BLOCK_Q + span - 1), (BLOCK_Q * st[1], st[0], st[1]),
                                           writeable=False)
    X = np.fft.rfft(segs, n=FFT_SIZE, axis=-1)  # (nb, D, F)
    F = plan.filters
    Y = X[:, 0, None, :] * F[None, :, 0, :]  # (nb, U, F); elementwise, so per block exact
    for s in range(1, D):
        Y += X[:, s, None, :] * F[None, :, s, :]
    y = np.fft.irfft(Y, n=FFT_SIZE, axis=-1)[:, :, span - 1 : span - 1 + BLOCK_Q]  # (nb, U, Q)
    y = y.transpose(0, 2, 1).reshape(-1)  # outputs [b0 Q U, b1 Q U): a new array (the reshape copies)
    off = b0 * BLOCK_Q * U
    return y[m0 - off : m1 - off]  # a view of it (no second copy)
