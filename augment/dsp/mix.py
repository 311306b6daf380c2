"""Segmenting, SNR mixing, clipping protection and normalization statistics (paper Sec. V-B).

Paper Sec. V-B: utterances are cut to 3 s (``SEGMENT_SECONDS``); own voice and environmental
noise of the same talker are mixed at an SNR at the *outer* microphone drawn uniformly from
[-10, 25] dB (``SNR_RANGE_DB``); the in-ear noise gets the same gain as the outer noise, so the
SNR difference between the microphones is preserved; then each noisy microphone signal is
mean-variance normalized independently, and the outer statistics also scale the clean target.

Stored audio is *not* normalized here: ``normalization_stats`` returns the statistics, and
``target_scale`` the factor for the target, for the training loader to apply.

All functions are pure numpy on 1-D float arrays; the only randomness is an
``np.random.Generator`` passed in by the caller.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from augment.constants import AUDIO_FS

__all__ = [
    "active_fraction_per_start",
    "choose_segment",
    "choose_noise_segment",
    "cut_segment",
    "power",
    "snr_gain",
    "mix_sample",
    "joint_clipping_rescale",
    "normalization_stats",
    "target_scale",
    "normalize",
]


def _as_1d(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN/inf")
    return a


# --------------------------------------------------------------------------------------------
# segments
# --------------------------------------------------------------------------------------------


def _active_frames(x: np.ndarray, frame_len: int, threshold_db: float) -> np.ndarray:
    """(ceil(N / frame_len),) bool: frame is active (see :func:`_active_samples`)."""
    n = x.size
    n_fr = -(-n // frame_len)
    padded = np.zeros(n_fr * frame_len)
    padded[:n] = x
    counts = np.full(n_fr, frame_len, dtype=np.float64)
    counts[-1] = n - (n_fr - 1) * frame_len
    e = np.sum(padded.reshape(n_fr, frame_len) ** 2, axis=1) / counts
    peak = float(e.max())
    if peak <= 0.0:
        return np.zeros(n_fr, dtype=bool)
    return e >= peak * 10.0 ** (threshold_db / 10.0)


def _active_samples(x: np.ndarray, frame_len: int, threshold_db: float) -> np.ndarray:
    """(N,) bool: sample lies in an active frame.

    Frames: non-overlapping, ``frame_len`` samples (the last may be shorter). A frame is active
    when its mean-square energy is >= the utterance's peak frame energy + ``threshold_db``.
    All-zero signals have no active frame.
    """
    return np.repeat(_active_frames(x, frame_len, threshold_db), frame_len)[: x.size]


def _active_counts_per_start(x: np.ndarray, seg_len: int, fs: int, frame_s: float,
                             active_threshold_db: float) -> np.ndarray:
    """Active samples in ``x[s : s + seg_len]`` for every start s, shape (N - seg_len + 1,), for
    N > seg_len (integers; :func:`active_fraction_per_start` divides by seg_len)."""
    frame_len = max(1, int(round(frame_s * fs)))
    act = _active_samples(x, frame_len, active_threshold_db)
    # cum[m] = active samples in [0, m]; a crop [s, s + seg_len) holds cum[s+seg_len-1] - cum[s-1]
    cum = np.cumsum(act, dtype=np.int64 if x.size >= 2**31 else np.int32)
    n_starts = x.size - seg_len + 1
    out = cum[seg_len - 1 :].copy()
    out[1:] -= cum[: n_starts - 1]
    return out


def active_fraction_per_start(
    speech, seg_len: int, *, fs: int = AUDIO_FS, frame_s: float = 0.02, active_threshold_db: float = -40.0
) -> np.ndarray:
    """Fraction of active samples in ``speech[s : s + seg_len]`` for every start s.

    Shape (N - seg_len + 1,); for N <= seg_len a single entry (start 0, the crop being the whole,
    zero-padded utterance, fraction relative to seg_len). Activity per ``_active_samples``
    (20 ms frames, threshold relative to the peak frame energy). Every sample of the crop
    counts, so the fraction equals the share of active 20 ms frames up to partial frames at the
    crop edges.
    """
    x = _as_1d(speech, "speech")
    seg_len = int(seg_len)
    if seg_len <= 0:
        raise ValueError(f"seg_len must be positive, got {seg_len}")
    if x.size == 0:
        return np.zeros(1)
    if x.size <= seg_len:
        frame_len = max(1, int(round(frame_s * fs)))
        return np.array([np.count_nonzero(_active_samples(x, frame_len, active_threshold_db)) / seg_len])
    return _active_counts_per_start(x, seg_len, fs, frame_s, active_threshold_db) / seg_len


def _min_count(fraction: float, seg_len: int) -> int:
    """The smallest integer c with ``c / seg_len >= fraction`` (the float comparison, exactly)."""
    c = int(np.ceil(fraction * seg_len))
    while c > 0 and (c - 1) / seg_len >= fraction:
        c -= 1
    while c / seg_len < fraction:
        c += 1
    return c


def choose_segment(
    speech,
    seg_len: int,
    rng: np.random.Generator,
    *,
    active_threshold_db: float = -40.0,
    min_active_fraction: float = 0.5,
    fs: int = AUDIO_FS,
    frame_s: float = 0.02,
) -> int:
    """Random start of a ``seg_len`` crop that is not mostly silent (paper Sec. V-B: 3 s cuts).

    Rule: 20 ms frames; a frame is active when its energy is within ``active_threshold_db``
    (-40 dB) of the utterance's peak frame energy; a crop is admissible when at least
    ``min_active_fraction`` (50 %) of its samples lie in active frames. The start is drawn
    uniformly among *all* admissible starts (computed exhaustively with a cumulative sum, one
    ``rng.integers`` draw, no rejection loop). If no start is admissible (e.g. an utterance with
    very long pauses), the start with the largest active fraction is taken (the first such);
    no draw is made then. If ``len(speech) <= seg_len`` the start is 0 and ``cut_segment`` pads
    the crop with zeros at the end (the SNR is then computed over the padded 3 s segment).

    Returns the start sample (int); apply the same start to outer and in-ear clean speech.
    (The admissible starts are found on the integer counts of active samples, the same set as
    comparing the fractions of :func:`active_fraction_per_start`.)
    """
    x = _as_1d(speech, "speech")
    seg_len = int(seg_len)
    if seg_len <= 0:
        raise ValueError(f"seg_len must be positive, got {seg_len}")
    if x.size <= seg_len:
        return 0
    counts = _active_counts_per_start(x, seg_len, fs, frame_s, active_threshold_db)
    ok = np.flatnonzero(counts >= _min_count(float(min_active_fraction), seg_len))
    if ok.size == 0:
        return int(np.argmax(counts))
    return int(ok[rng.integers(ok.size)])


def choose_noise_segment(noise, seg_len: int, rng: np.random.Generator) -> int:
    """Uniform random start of a ``seg_len`` noise crop, in [0, len(noise) - seg_len].

    Noise shorter than the segment: start 0, and ``cut_segment(..., pad="wrap")`` repeats it
    circularly (the noise is spatialized with circular convolution anyway).
    """
    n = np.asarray(noise).shape[-1]
    if n == 0:
        raise ValueError("noise is empty")
    if n <= seg_len:
        return 0
    return int(rng.integers(0, n - seg_len + 1))


def cut_segment(x, start: int, seg_len: int, pad: str = "zeros") -> np.ndarray:
    """``x[start : start + seg_len]`` (last axis), exactly ``seg_len`` long.

    Short crops are completed with zeros at the end (``pad="zeros"``, speech) or by repeating
    ``x`` from its start circularly (``pad="wrap"``, noise).
    """
    a = np.asarray(x)
    if not np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float64)
    # float32 input (a cached noise file) is converted after cutting: only the crop is copied
    seg_len = int(seg_len)
    start = int(start)
    n = a.shape[-1]
    if n == 0:
        raise ValueError("cannot cut a segment from an empty signal")
    if pad == "wrap":
        if 0 <= start and start + seg_len <= n:  # no wrap-around: a plain slice (same values)
            return a[..., start : start + seg_len].astype(np.float64)
        idx = (start + np.arange(seg_len)) % n
        return a[..., idx].astype(np.float64, copy=False)
    if pad != "zeros":
        raise ValueError(f"pad must be 'zeros' or 'wrap', got {pad!r}")
    out = np.zeros(a.shape[:-1] + (seg_len,))
    piece = a[..., start : start + seg_len]
    out[..., : piece.shape[-1]] = piece
    return out


# --------------------------------------------------------------------------------------------
# mixing
# --------------------------------------------------------------------------------------------


def power(x) -> float:
    """Mean-square power over the whole array."""
    a = np.asarray(x, dtype=np.float64)
    return float(np.mean(a * a)) if a.size else 0.0


def snr_gain(speech_outer, noise_outer, snr_db: float) -> float:
    """Noise gain g with ``10 log10(P(speech_outer) / P(g * noise_outer)) == snr_db``.

    P is the mean-square power over the whole segment (pauses and zero padding included), at the
    outer microphone (paper Sec. V-B). ``g = sqrt(P_s / (P_n 10^(snr_db/10)))``.
    Raises ValueError when either power is zero or the SNR is not finite.
    """
    if not np.isfinite(snr_db):
        raise ValueError(f"snr_db must be finite, got {snr_db}")
    ps, pn = power(_as_1d(speech_outer, "speech_outer")), power(_as_1d(noise_outer, "noise_outer"))
    if ps <= 0.0:
        raise ValueError("speech_outer has zero power; the SNR is undefined")
    if pn <= 0.0:
        raise ValueError("noise_outer has zero power; the SNR is undefined")
    return float(np.sqrt(ps / (pn * 10.0 ** (snr_db / 10.0))))


def _power_finite(a: np.ndarray, name: str) -> float:
    """Mean-square power of a 1-D float64 array; a NaN/inf anywhere makes it non-finite (one
    pass instead of a separate finiteness check)."""
    p = float(np.mean(a * a)) if a.size else 0.0
    if not np.isfinite(p):
        raise ValueError(f"{name} contains NaN/inf")
    return p


def _as_1d_array(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {a.shape}")
    return a


def mix_sample(clean_outer, clean_inear, noise_outer, noise_inear, snr_db: float, *,
               owned: bool = False) -> dict[str, Any]:
    """Mix clean own voice with spatialized noise at ``snr_db`` (outer mic), paper Sec. V-B.

    ``g = snr_gain(clean_outer, noise_outer, snr_db)`` is applied to *both* noise signals (so the
    SNR difference between microphones is preserved); ``noisy_m = clean_m + g * noise_m``.

    Returns a dict: ``clean_outer, clean_inear, noise_outer, noise_inear`` (the scaled noise
    ``g * noise``), ``noisy_outer, noisy_inear`` (all (N,) float64), ``noise_gain`` (g),
    ``snr_db`` (requested), ``measured_snr_db`` (outer, from the returned arrays),
    ``inear_snr_db`` (resulting in-ear SNR, -inf/inf where a power is zero).

    Each input's power is computed once (it doubles as the finiteness check). ``owned``: the
    caller hands the four arrays over (float64 ones are returned, or scaled in place, instead of
    copied: 3 fewer (N,) temporaries; the same values); by default the inputs are left untouched.
    """
    so, si = _as_1d_array(clean_outer, "clean_outer"), _as_1d_array(clean_inear, "clean_inear")
    vo, vi = _as_1d_array(noise_outer, "noise_outer"), _as_1d_array(noise_inear, "noise_inear")
    n = so.size
    if not (si.size == vo.size == vi.size == n):
        raise ValueError(f"all signals must have the same length, got {so.size}, {si.size}, {vo.size}, {vi.size}")
    if not np.isfinite(snr_db):
        raise ValueError(f"snr_db must be finite, got {snr_db}")
    ps, pn = _power_finite(so, "clean_outer"), _power_finite(vo, "noise_outer")
    ps_i, pv_i = _power_finite(si, "clean_inear"), _power_finite(vi, "noise_inear")
    if ps <= 0.0:
        raise ValueError("speech_outer has zero power; the SNR is undefined")
    if pn <= 0.0:
        raise ValueError("noise_outer has zero power; the SNR is undefined")
    g = float(np.sqrt(ps / (pn * 10.0 ** (snr_db / 10.0))))
    if owned:  # the caller's arrays: scaled in place (g * v and v * g are the same product)
        vo_g, vi_g = np.multiply(vo, g, out=vo), np.multiply(vi, g, out=vi)
    else:
        vo_g, vi_g = g * vo, g * vi
    pn_i = power(vi_g) if pv_i > 0.0 else 0.0
    if pn_i > 0 and ps_i > 0:
        inear_snr = 10.0 * np.log10(ps_i / pn_i)
    else:
        inear_snr = float("inf") if pn_i == 0 else float("-inf")
    return {
        "clean_outer": so if owned else so.copy(),
        "clean_inear": si if owned else si.copy(),
        "noise_outer": vo_g,
        "noise_inear": vi_g,
        "noisy_outer": so + vo_g,
        "noisy_inear": si + vi_g,
        "noise_gain": g,
        "snr_db": float(snr_db),
        "measured_snr_db": float(10.0 * np.log10(ps / power(vo_g))),
        "inear_snr_db": float(inear_snr),
    }


def joint_clipping_rescale(signals: Mapping[str, Any], limit: float = 0.99,
                           inplace: bool = False) -> tuple[dict[str, Any], float]:
    """Scale every array of one sample by one common factor so that no peak exceeds ``limit``.

    ``factor = limit / max_peak`` if the largest absolute sample over *all* ndarray values of
    ``signals`` exceeds ``limit``, else 1.0. Non-array values (gains, SNRs, labels) are copied
    unchanged; because clean, noise and noisy signals of both microphones get the same factor,
    every SNR and the outer/in-ear level relation are preserved. Stored audio (e.g. PCM16 /
    float in [-1, 1]) then cannot clip. Returns ``(new_dict, factor)``; with factor 1.0 the
    arrays are the input arrays themselves (no copies). ``inplace``: float64 arrays are scaled
    in place (the caller owns them; the same values).
    """
    if not 0.0 < limit:
        raise ValueError(f"limit must be positive, got {limit}")
    peak = 0.0
    for v in signals.values():
        if isinstance(v, np.ndarray) and v.size:
            peak = max(peak, float(v.max()), -float(v.min()))
    factor = float(limit / peak) if peak > limit else 1.0
    if factor == 1.0:
        return {k: (np.asarray(v, dtype=np.float64) if isinstance(v, np.ndarray) else v)
                for k, v in signals.items()}, factor
    out = {}
    for k, v in signals.items():
        if isinstance(v, np.ndarray):
            if inplace and v.dtype == np.float64:
                v *= factor
                out[k] = v
            else:
                out[k] = np.asarray(v, dtype=np.float64) * factor
        else:
            out[k] = v
    return out, factor


# --------------------------------------------------------------------------------------------
# normalization statistics
# --------------------------------------------------------------------------------------------


def normalization_stats(noisy) -> tuple[float, float]:
    """Mean and standard deviation of one noisy microphone signal (N,), paper Sec. V-B.

    The paper mean-variance normalizes each noisy microphone signal independently:
    ``(noisy - mean) / std``. Call it once for the outer and once for the in-ear signal.
    Raises ValueError for a constant signal (std = 0).
    """
    y = _as_1d_array(noisy, "noisy")
    if y.size == 0:
        raise ValueError("noisy is empty")
    # np.mean and np.std's own steps, the sum over y done once (np.std sums y again for its
    # mean): the same values bit for bit (tests/test_mix_stats.py); a NaN/inf anywhere makes the
    # mean non-finite, which replaces a separate finiteness pass over y
    m = np.add.reduce(y) / y.size
    if not np.isfinite(m):
        raise ValueError("noisy contains NaN/inf")
    d = np.subtract(y, m)
    np.multiply(d, d, out=d)
    mean, std = float(m), float(np.sqrt(np.add.reduce(d) / y.size))
    if std <= 0.0:
        raise ValueError("noisy signal is constant (std = 0); it cannot be variance-normalized")
    return mean, std


def target_scale(std_outer: float) -> float:
    """Factor for the clean outer target: ``1 / std_outer`` (paper Sec. V-B).

    The noisy outer signal is normalized as ``(y_o - mean_o) / std_o``; its own-voice component
    is thereby scaled by ``1 / std_o``, so the target is ``clean_outer / std_o`` ("scaled by the
    same amount as the own voice component in the noisy signal"). The mean is not subtracted
    from the target: it is an offset of the mixture, not part of the own-voice component.
    """
    if not std_outer > 0.0:
        raise ValueError(f"std_outer must be positive, got {std_outer}")
    return 1.0 / float(std_outer)


def normalize(x, mean: float, std: float) -> np.ndarray:
    """``(x - mean) / std`` (for the training loader; stored audio stays unnormalized)."""
    if not std > 0.0:
        raise ValueError(f"std must be positive, got {std}")
    return (np.asarray(x, dtype=np.float64) - mean) / std
