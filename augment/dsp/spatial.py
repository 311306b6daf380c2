"""Noise spatialization for the outer and in-ear microphones (paper Sec. V-A-4).

The paper spatializes single-channel noise with individually measured device transfer functions
from ``N_DIRECTIONS = 8`` horizontal directions (45 degree steps, ~1.5 m):

* with probability ``P_POINT_SOURCE = 0.5`` a *point source*: the noise filtered with the
  HRTFs (outer and in-ear microphone) of one loudspeaker direction;
* otherwise *pseudo-diffuse*: time-shifted copies of the noise, each filtered with the HRTFs of a
  different direction, summed;
* then white noise is added to the in-ear noise at a random level at most -60 dB relative to
  the in-ear environmental noise (body noise lowers the inter-microphone coherence).
  The white noise's samples are a window of one fixed table of normals at an offset drawn
  per sample (:func:`add_white_noise`), not N fresh normals.

Conventions used throughout (all arrays float64, 16 kHz unless a ``fs`` says otherwise):

Tail handling / alignment: **circular convolution** over the noise length N. Output length equals
input length; the filter tail that a linear convolution would put after sample N-1 is wrapped onto
the first L-1 samples (L = number of taps). So every output sample is a steady-state filter output
(no onset ramp, no silent lead-in from the HRIRs' propagation delay), consistent with the circular
time shifts of the pseudo-diffuse copies. No alignment delay is removed or added: the HRIRs' own
onset delays are kept, identically for both microphones, so inter-microphone delays are preserved.
Equivalently ``out = fftconvolve(x, h)[:N]`` with ``out[:L-1] += fftconvolve(x, h)[N:]``.

Diffuse normalization: the sum over D directions is multiplied by ``1 / sqrt(D)``, so that for
mutually uncorrelated copies the diffuse noise has about the power of an (average) point source.
The absolute level is irrelevant for the training data (the mixer rescales the noise to the drawn
SNR), but it keeps the in-ear white-noise level and the float range comparable between modes.

Computation: the D shifted and filtered copies are summed as one composite filter. Circular
shift commutes with circular convolution, so ``sum_d roll(x, s_d) (*) h_d = x (*) g`` with
``g = sum_d roll(h_d, s_d)`` (length N), i.e. the phase ramp ``exp(-j 2 pi k s_d / N)`` is applied
to H_d rather than to X. Cost per sample: one rfft of the noise, one rfft of the stacked composite
filters of both microphones, one irfft per microphone (all length N), plus an O(D L) scatter-add.

Pseudo-diffuse copies from the whole noise file (beyond the paper, issue #8; the default,
``[spatial] diffuse_copies = "file_offsets"``): circular shifts of *one* crop repeat every event of
a non-stationary noise D times in a sample (with D wrap-around splices). Instead each direction d
takes its own part of the noise file, starting at ``offsets[d]`` (:func:`draw_spatial_mode` with
``noise_length``: offsets at least ``min(N, M // D)`` apart on the circle of the file's M samples,
so for M >= D N the D crops are disjoint and no event occurs twice in a sample; a shorter file is
used with wrap-around, the copies as far apart as it allows). Copy d is the file's samples
``[offsets[d] - (L - 1), offsets[d] + N)`` (indices modulo M) filtered *linearly* with h_d, of which
the N steady-state outputs are kept: no splice inside the crop (:func:`pseudo_diffuse_noise_from_file`).
Cost: overlap-save with short blocks (:func:`block_fft_length`, 2048 for 256 taps): batched
rffts of the blocks of the D copies, the sum over directions per block, one batched irfft for both
microphones; the IRs' block spectra are cached per device (0.5 MiB for 8 directions of 256 taps,
instead of 5.9 MiB at the segment's length), shared with the point source. ``"circular_shifts"`` is the earlier reading of the paper (above).
The point source is the same in both.

Derived in-ear path of head-only HRIR sets (beyond the paper, issue #8): see
:func:`device_from_head_hrirs`; ``[spatial] derived_inear = "leakage"`` (default, direction
dependent) or ``"insertion_loss"`` (the outer path times one filter, as before)."""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from augment.constants import (
    AUDIO_FS,
    N_DIRECTIONS,
    P_POINT_SOURCE,
    SEGMENT_SECONDS,
    WHITE_NOISE_MAX_DB,
)
from augment.dsp.hrir import DeviceHRIRs

#: Pseudo-diffuse copies: "file_offsets" (default, issue #8: each direction its own part of the
#: noise file) or "circular_shifts" (circular shifts of one crop, before #8).
DIFFUSE_COPIES = ("file_offsets", "circular_shifts")

# --------------------------------------------------------------------------------------------
# spatialization
# --------------------------------------------------------------------------------------------


def _check_noise(noise) -> np.ndarray:
    x = np.asarray(noise, dtype=np.float64)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"noise must be a non-empty 1-D array, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("noise contains NaN/inf")
    return x

def _composite_filters(irs: np.ndarray, shifts: np.ndarray, n: int, weight: float) -> np.ndarray:
    """(2, n) circular composite filters g_m = weight * sum_d roll(h_{m,d}, s_d) for irs (2, D, L).

    IRs longer than n are folded (circular convolution of length n).
    """
    _, d, L = irs.shape
    pos = (shifts[:, None] + np.arange(L)[None, :]) % n  # (D, L)
    flat = pos.reshape(-1)
    return np.stack(
        [np.bincount(flat, weights=irs[m].reshape(-1), minlength=n) for m in range(irs.shape[0])]
    ) * weight

def _circular_filter(x: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Circular convolution of x (N,) with each row of g (M, N): one rfft of x, one of g, irfft."""
    n = x.size
    X = np.fft.rfft(x)
    # Row by row: the same transforms bit for bit, but numpy's batched FFT of long rows is ~30 %
    # slower than looping over them (two rows here).
    out = np.empty(g.shape[:-1] + (n,))
    for m in range(g.shape[0]):
        out[m] = np.fft.irfft(np.fft.rfft(g[m]) * X, n=n)
    return out

def point_source_noise(noise, device: DeviceHRIRs, direction_index: int) -> tuple[np.ndarray, np.ndarray]:
    """Point-source noise at both microphones (paper Sec. V-A-4).

    ``noise`` (N,) is filtered with the outer and in-ear IRs of direction ``direction_index``
    (circular convolution over N, see module docstring). Returns ``(outer (N,), inear (N,))``.
    """
    x = _check_noise(noise)
    k = int(direction_index)
    if not 0 <= k < device.n_directions:
        raise ValueError(f"direction_index {k} out of range (D = {device.n_directions})")
    n = x.size
    if n < device.n_taps:  # IRs longer than the noise: folded composite filters
        g = _composite_filters(device.stacked[:, k : k + 1, :], np.zeros(1, dtype=np.int64), n, 1.0)
        y = _circular_filter(x, g)
        return y[0], y[1]
    # circular convolution = linear filtering of the crop preceded by its own last L - 1 samples,
    # by overlap-save blocks with the device's cached block spectra (one direction)
    # (the crop's tail and the crop written straight into the float32 overlap-save buffer)
    lead = device.n_taps - 1
    u = np.zeros((1, _overlap_save_length(n, device.n_taps)), np.float32)
    u[0, :lead] = x[n - lead :]
    u[0, lead : lead + n] = x
    y = _overlap_save(u, device, n, slice(k, k + 1))
    return y[0], y[1]


@lru_cache(maxsize=16)
def block_fft_length(n_taps: int) -> int:
    """FFT length of the overlap-save blocks the spatialization filters with: a fast length of at
    least 8 times the IRs (2048 for 256 taps), so a block keeps >= 7/8 of its outputs."""
    from scipy.fft import next_fast_len

    return int(next_fast_len(max(2048, 8 * int(n_taps)), real=True))


def _overlap_save_length(n: int, n_taps: int) -> int:
    """Length of the zero-padded input buffer :func:`_overlap_save` works on for n outputs."""
    S = block_fft_length(n_taps) - n_taps + 1
    return -(-int(n) // S) * S + int(n_taps) - 1


def _overlap_save(u: np.ndarray, device: DeviceHRIRs, n: int, dirs: slice) -> np.ndarray:
    """``y_m[i] = sum_d sum_t h_{m,d}[t] u_d[i + L - 1 - t]`` for i in [0, n), both microphones m,
    the directions ``dirs`` of ``device``: linear filtering of ``u`` (D, n + L - 1), summed over d,
    by overlap-save with blocks of :func:`block_fft_length` (the device's cached block spectra:
    one small table per device instead of spectra of the segment's length). Returns (2, n)
    float64.

    Computed in single precision (float32 blocks, complex64 spectra, ``scipy.fft``: 0.6x the
    time of double precision for 8 directions): the noise is 16- or 24-bit audio, exact in
    float32, and the result's rounding error (<= 3e-7 of its peak, about -130 dB) lies below the
    24-bit shards' quantization step; gains and SNRs are then computed in double precision on
    the returned array, so the SNR of the mix stays exact."""
    from scipy import fft as sfft

    L = device.n_taps
    F = block_fft_length(L)
    S = F - L + 1  # valid outputs per block
    nb = -(-n // S)
    d = u.shape[0]
    if u.shape[1] == nb * S + L - 1 and u.dtype == np.float32:  # already the buffer (_overlap_save_length)
        padded = u
    else:
        padded = np.zeros((d, nb * S + L - 1), np.float32)
        padded[:, : u.shape[1]] = u
    frames = np.lib.stride_tricks.sliding_window_view(padded, F, axis=-1)[:, ::S][:, :nb]  # (D, nb, F)
    X = sfft.rfft(frames, axis=-1)  # (D, nb, K) complex64
    H = device.spectra(F, np.complex64)[:, dirs]  # (2, D, K)
    Y = H[:, 0, None] * X[0]  # (2, nb, K): sum over the directions
    for j in range(1, d):
        Y += H[:, j, None] * X[j]
    y = sfft.irfft(Y, n=F, axis=-1)[:, :, L - 1 :]  # (2, nb, S)
    out = np.empty((2, nb * S))
    out.reshape(2, nb, S)[...] = y  # one pass: the blocks' valid outputs, float32 -> float64 (exact)
    return out[:, :n]

def _positions(values, d: int, modulus: int, name: str) -> np.ndarray:
    """``values`` as D integer sample positions modulo ``modulus``, shape (D,) int64; a wrong
    shape or a non-integer value is a ValueError naming ``name``."""
    v = np.asarray(values)
    if v.shape != (d,):
        raise ValueError(f"{name} must have shape ({d},), got {v.shape}")
    if not np.issubdtype(v.dtype, np.integer):
        if not np.all(np.isfinite(v)) or np.any(v != np.round(v)):
            raise ValueError(f"{name} must be integers")
    return np.mod(v.astype(np.int64), modulus)


def pseudo_diffuse_noise(noise, device: DeviceHRIRs, shifts_samples) -> tuple[np.ndarray, np.ndarray]:
    """Pseudo-diffuse noise at both microphones (paper Sec. V-A-4).

    ``out_m = (1 / sqrt(D)) * sum_d roll(noise, s_d) (*) h_{m,d}`` for m in {outer, in-ear}: copy d
    of the noise is circularly delayed by ``shifts_samples[d]`` samples and filtered (circularly)
    with direction d's IRs; all D directions are used. Shifts are taken modulo N.

    Parameters: noise (N,), device with D directions, shifts_samples (D,) integers.
    Returns ``(outer (N,), inear (N,))``.
    """
    x = _check_noise(noise)
    s = _positions(shifts_samples, device.n_directions, x.size, "shifts_samples")
    g = _composite_filters(device.stacked, s, x.size, 1.0 / np.sqrt(device.n_directions))
    y = _circular_filter(x, g)
    return y[0], y[1]

def pseudo_diffuse_noise_from_file(noise_file, device: DeviceHRIRs, offsets_samples,
                                   n_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Pseudo-diffuse noise from D parts of the whole noise file (beyond the paper, issue #8).

    ``out_m = (1 / sqrt(D)) * sum_d x_d (*) h_{m,d}`` with ``x_d`` the file's N samples from
    ``offsets_samples[d]`` on (indices modulo the file length M: a part that runs past the end
    continues at the start), filtered *linearly*: the filter's input includes the ``L - 1`` file
    samples before the offset, so no copy has a splice inside the segment (module docstring).

    Computation: overlap-save (:func:`_overlap_save`) of the D parts, each with the file's
    ``L - 1`` samples before it, with the device's cached block spectra: batched rffts of the
    blocks of all copies, the sum over directions in the frequency domain, one batched irfft per
    microphone.

    Parameters: noise_file (M,), device with D directions and L taps (L <= N), offsets_samples
    (D,) integers (taken modulo M), n_samples N. Returns ``(outer (N,), inear (N,))``.
    """
    x = np.asarray(noise_file)  # finiteness: checked on the output (cheaper); float32 kept (parts are float64)
    if not np.issubdtype(x.dtype, np.floating):
        x = x.astype(np.float64)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"noise must be a non-empty 1-D array, got shape {x.shape}")
    m = x.size
    n = int(n_samples)
    if n <= 0:
        raise ValueError(f"n_samples must be positive, got {n}")
    o = _positions(offsets_samples, device.n_directions, m, "offsets_samples")
    lead = device.n_taps - 1
    if lead >= n:
        raise ValueError(f"the segment ({n} samples) must be longer than the IRs ({device.n_taps} taps)")

    # (D, >= L - 1 + N): each part with the file's samples before it, written straight into the
    # overlap-save buffer; x[start : start + length] modulo m as slices (the file repeated)
    parts = np.zeros((o.size, _overlap_save_length(n, device.n_taps)), np.float32)  # see _overlap_save
    for d, od in enumerate(o):
        start, done = (int(od) - lead) % m, 0
        while done < n + lead:
            take = min(m - start, n + lead - done)
            parts[d, done : done + take] = x[start : start + take]
            done, start = done + take, 0
    y = _overlap_save(parts, device, n, slice(None))  # (2, N), linear: no wrap inside the segment
    if not np.isfinite(y).all():  # a NaN/inf in the parts used spreads over every output
        raise ValueError("noise contains NaN/inf")
    y *= 1.0 / np.sqrt(device.n_directions)
    return y[0], y[1]

def spatialize(noise, device: DeviceHRIRs, mode: dict, noise_file=None) -> tuple[np.ndarray, np.ndarray]:
    """Dispatch on a ``draw_spatial_mode`` dict: returns ``(outer (N,), inear (N,))``.

    ``noise`` is the segment's crop (N,); a diffuse mode with ``offsets_samples`` (copies from the
    whole file) takes its copies from ``noise_file`` (M,) instead.
    """
    if mode.get("mode") == "point":
        return point_source_noise(noise, device, mode["direction_index"])
    if mode.get("mode") == "diffuse" and mode.get("offsets_samples") is not None:
        if noise_file is None:
            raise ValueError("diffuse copies from file offsets need the whole noise file (noise_file)")
        return pseudo_diffuse_noise_from_file(noise_file, device, mode["offsets_samples"], np.asarray(noise).shape[-1])
    if mode.get("mode") == "diffuse":
        return pseudo_diffuse_noise(noise, device, mode["shifts_samples"])
    raise ValueError(f"unknown spatial mode {mode.get('mode')!r} (expected 'point' or 'diffuse')")

def draw_spatial_mode(
    rng: np.random.Generator,
    p_point: float = P_POINT_SOURCE,
    n_directions: int = N_DIRECTIONS,
    *,
    n_samples: int = int(round(SEGMENT_SECONDS * AUDIO_FS)),
    min_separation_s: float = 0.1,
    fs: int = AUDIO_FS,
    noise_length: int | None = None,
) -> dict[str, Any]:
    """Draw point-source vs pseudo-diffuse noise and its parameters (paper Sec. V-A-4).

    With ``noise_length`` M (the whole noise file's length; beyond the paper, issue #8) the
    diffuse copies come from different parts of the file instead of circular shifts of one crop:
    D offsets in [0, M) whose pairwise circular distance is at least ``min(n_samples, M // D)``
    (the same sampler as the shifts below, over the file), so for M >= D N the D segments are
    disjoint; shorter files wrap around with the copies as far apart as the file allows (at the
    1 s minimum noise length and D = 8: 0.125 s, more than the 0.1 s of the shifts). The dict then
    has ``offsets_samples`` (D ints), ``shifts_samples`` D zeros (no copy is shifted within its
    part), ``noise_length`` and ``min_spacing_samples``. The point source is drawn exactly as
    without ``noise_length`` (the same draws, the same sample).

    Draw order (fixed): one ``rng.random()`` for the mode (point if < p_point); then
    point: ``direction_index = rng.integers(n_directions)`` (uniform);
    diffuse: circular shifts for the D copies (the paper gives no shift distribution). Choice:
    D shifts in [0, n_samples), uniform over all configurations whose pairwise *circular*
    distance is at least ``min_separation_s`` (default 0.1 s = 1600 samples at 16 kHz; 8 copies
    then span at least 0.8 s of a 3 s segment). 100 ms is far beyond the correlation time of
    broadband noise, so the copies are mutually (nearly) uncorrelated, which is what makes the
    sum diffuse-like; circular shifts keep every copy exactly N samples long. Sampling without
    rejection: D sorted integers in [0, N - D*sep], the i-th plus i*sep, a uniform rotation, and
    a random assignment of the resulting shifts to directions.

    Returns a JSON-friendly dict: ``mode`` ("point" / "diffuse"), ``direction_index`` (int or
    None), ``shifts_samples`` (tuple of D ints or None), ``n_samples``.
    """
    if not 0.0 <= p_point <= 1.0:
        raise ValueError(f"p_point must be in [0, 1], got {p_point}")
    d = int(n_directions)
    if d <= 0:
        raise ValueError(f"n_directions must be positive, got {d}")
    n = int(n_samples)
    if rng.random() < p_point:
        return {"mode": "point", "direction_index": int(rng.integers(d)), "shifts_samples": None, "n_samples": n}
    if noise_length is not None:
        m = int(noise_length)
        spacing = min(n, m // d)
        if spacing < 1:
            raise ValueError(f"cannot place {d} copies in a noise file of {m} samples")
        offsets = _spaced_positions(rng, d, m, spacing)
        return {
            "mode": "diffuse",
            "direction_index": None,
            "shifts_samples": (0,) * d,
            "offsets_samples": tuple(int(o) for o in offsets),
            "noise_length": m,
            "min_spacing_samples": int(spacing),
            "n_samples": n,
        }
    sep = int(round(min_separation_s * fs))
    if sep < 0 or d * sep > n:
        raise ValueError(f"cannot place {d} shifts {sep} samples apart in {n} samples")
    shifts = _spaced_positions(rng, d, n, sep)
    return {
        "mode": "diffuse",
        "direction_index": None,
        "shifts_samples": tuple(int(s) for s in shifts),
        "n_samples": n,
    }

def _spaced_positions(rng: np.random.Generator, d: int, modulus: int, sep: int) -> np.ndarray:
    """D integers in [0, modulus), pairwise circular distance >= sep, in random order: D sorted
    integers in [0, modulus - D sep], the i-th plus i sep, a uniform rotation, a random assignment
    (three draws: ``integers(size=D)``, ``integers(modulus)``, ``permutation(D)``). Shape (D,)."""
    v = np.sort(rng.integers(0, modulus - d * sep + 1, size=d))
    pos = (v + np.arange(d) * sep + rng.integers(modulus)) % modulus
    return pos[rng.permutation(d)]

# --------------------------------------------------------------------------------------------
# white noise on the in-ear microphone
# --------------------------------------------------------------------------------------------


def draw_white_noise_level_db(rng: np.random.Generator, max_db: float = WHITE_NOISE_MAX_DB) -> float:
    """White-noise level in dB re the in-ear environmental-noise power (paper Sec. V-A-4).

    The paper: "uniformly distributed in [-inf, -60] dB", which is not a proper distribution.
    Sampler used here: the *amplitude ratio* u = 10^(level/20) is uniform on [0, 10^(max_db/20)]
    (u ~ U(0, 1e-3) for -60 dB), level_db = 20 log10(u). So the level is at most -60 dB, its
    density rises towards -60 dB (P(level > -66 dB) = 0.5, P(level > -80 dB) = 0.9), and -inf
    (u = 0, no white noise) has probability zero in practice. One ``rng.random()`` draw.
    """
    u = rng.random() * 10.0 ** (max_db / 20.0)  # [0, 10^(max_db/20))
    return float(20.0 * np.log10(u)) if u > 0.0 else float("-inf")


#: The white floor's samples: windows of one fixed table of N(0, 1) values, the same in every
#: process (:func:`white_noise_table`); a sample draws only the window's offset from its generator.
WHITE_TABLE_SEED = 0x0FA0_5EED  # a constant, not the run seed: the table is data, not a draw
WHITE_TABLE_LENGTH = 1 << 18  # 262144 values (2 MiB), ~214000 distinct 3 s windows
_white_tables: dict[int, np.ndarray] = {}


def white_noise_table(n: int) -> np.ndarray:
    """The read-only table of standard normal values the windows of length ``n`` come from.

    ``np.random.default_rng(WHITE_TABLE_SEED).standard_normal(max(WHITE_TABLE_LENGTH, 4 n))``,
    made once per process and length (a longer table starts with the shorter one's values).
    """
    length = max(WHITE_TABLE_LENGTH, 4 * int(n))
    t = _white_tables.get(length)
    if t is None:
        t = np.random.default_rng(WHITE_TABLE_SEED).standard_normal(length)
        t.setflags(write=False)
        _white_tables[length] = t
    return t


def add_white_noise(inear_noise, level_db: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Add white Gaussian noise at ``level_db`` re the power of ``inear_noise`` (N,).

    ``white`` is the window ``table[o : o + N]`` of :func:`white_noise_table` at the offset
    ``o = rng.integers(len(table) - N + 1)`` (always drawn, so the stream does not depend on the
    level; one draw instead of N normals), rescaled so that
    ``mean(white**2) / mean(inear_noise**2) == 10**(level_db/10)`` (power over the whole
    segment). Windows of different samples may overlap; at <= -60 dB re the in-ear noise that
    correlation is immaterial. ``level_db = -inf`` or an all-zero ``inear_noise`` give
    ``white = 0``. Returns ``(inear_noise + white, white)``, both (N,).
    """
    v = np.asarray(inear_noise, dtype=np.float64)
    if v.ndim != 1 or v.size == 0:
        raise ValueError(f"inear_noise must be a non-empty 1-D array, got shape {v.shape}")
    if np.isnan(level_db) or level_db == float("inf"):
        raise ValueError(f"level_db must be finite or -inf, got {level_db}")
    table = white_noise_table(v.size)
    o = int(rng.integers(table.size - v.size + 1))
    w = table[o : o + v.size]
    p_v = float(np.mean(v * v))
    if level_db == float("-inf") or p_v == 0.0:
        white = np.zeros_like(v)
    else:
        white = w * np.sqrt(p_v * 10.0 ** (level_db / 10.0) / float(np.mean(w * w)))
    return v + white, white
