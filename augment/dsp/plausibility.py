"""Plausibility of a paired recording: is the in-ear channel really an in-ear microphone of the
same take as the outer channel? Pure arrays in, a :class:`PairPlausibility` out (no file I/O).

The rules and their thresholds (``augment/constants.py``, ``PAIR_*``; derived in docs/determinism.md,
"Implausible pairs", from the real pairs of ``../shared/data/paired_body`` and the toy corpus against swapped,
copied and delayed variants, ``bench/pair_plausibility.py``):

* **band limitation** (swapped files, a band-limited outer): the in-ear's energy share above 2 kHz,
  ``S = 10 log10(E[2 kHz, 7 kHz] / E[50 Hz, 2 kHz])`` in dB (the upper edge capped at 0.45 fs), must
  be at least ``PAIR_MIN_HIGH_SHARE_DROP_DB`` (3 dB) below the outer's: an occluded in-ear (or
  body-conduction) microphone is low-pass. Real pairs: 8.5–32.3 dB below; swapped: as far above.
* **high-band level**: the in-ear may be at most ``PAIR_MAX_HIGH_LEVEL_EXCESS_DB`` (+6 dB) louder than
  the outer in [2 kHz, 7 kHz] (real pairs: at most +3.1 dB).
* **lag**: the lag of the in-ear re the outer, the peak of the GCC-PHAT cross-correlation over
  100 Hz–2 kHz within ±``PAIR_LAG_SEARCH_MS`` (300 ms), positive when the in-ear is later, must be
  within ±``PAIR_MAX_LAG_MS`` (10 ms). Real pairs: within 4.9 ms (EBEN's two recorders drift
  apart by 6.8 ms over 36 s, so a long take has no single lag); a 20 ms delay measures ≥ 15 ms.
* **one take**: that peak must stand at least ``PAIR_MIN_LAG_PEAK`` (6) standard deviations above
  the correlation over the searched lags; otherwise the two files share no distinct lag (another
  take's or talker's in-ear file: 3.6–5.3; real pairs: 8.5–47), and the lag it found means nothing
  (it is not reported as one, and ``align_lag = "auto"`` does not shift by it).
* **copy**: a sample-for-sample copy, or a pair whose median magnitude-squared coherence over
  100 Hz–7 kHz is ≥ ``PAIR_COPY_MIN_MSC`` (0.99) with ``|H| = |P_io / P_oo|`` within
  ``PAIR_COPY_MAX_DEV_DB`` (1 dB) of 0 dB in every bin there (real pairs: MSC ≤ 0.96, |H| off
  0 dB by ≥ 58 dB somewhere).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..constants import (
    PAIR_COPY_MAX_DEV_DB,
    PAIR_COPY_MIN_MSC,
    PAIR_HIGH_BAND_HZ,
    PAIR_LAG_BAND_HZ,
    PAIR_LAG_SEARCH_MS,
    PAIR_LOW_BAND_HZ,
    PAIR_MAX_HIGH_LEVEL_EXCESS_DB,
    PAIR_MAX_LAG_MS,
    PAIR_MIN_LAG_PEAK,
    PAIR_MIN_HIGH_SHARE_DROP_DB,
)

_TINY = 1e-30  # power floor (of a band without energy) before taking dB


@dataclass(frozen=True)
class PairPlausibility:
    """The measured statistics of one outer/in-ear pair and the rules they break.

    ``lag_ms``: in-ear re outer in ms (> 0: the in-ear is later); ``lag_samples`` the same at
    ``fs``; ``lag_peak``: the GCC peak in standard deviations of the correlation over the searched
    lags (how distinct the lag is); ``high_share_outer_db`` / ``high_share_inear_db``: energy in
    [2 kHz, 7 kHz] re [50 Hz, 2 kHz] in dB; ``high_level_diff_db``: in-ear minus outer level in
    [2 kHz, 7 kHz] in dB; ``msc_median``: median coherence over 100 Hz–7 kHz; ``h_dev_db``: the
    largest ``|20 log10 |H||`` there in dB; ``identical``: the two arrays are equal;
    ``problems``: one phrase of evidence per broken rule (empty: plausible)."""

    fs: int
    lag_ms: float
    lag_samples: int
    lag_peak: float
    high_share_outer_db: float
    high_share_inear_db: float
    high_level_diff_db: float
    msc_median: float
    h_dev_db: float
    identical: bool
    problems: tuple[str, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def high_share_drop_db(self) -> float:
        """How far (dB) the in-ear's share above 2 kHz lies below the outer's (real: ≥ 3 dB)."""
        return self.high_share_outer_db - self.high_share_inear_db


def _nperseg(fs: int) -> int:
    """Welch segment of about 64 ms, a power of two (1024 at 16 kHz)."""
    return int(2 ** round(np.log2(0.064 * fs)))


def _band(f: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return (f >= lo) & (f < hi)


def band_energy_db(psd: np.ndarray, f: np.ndarray, lo: float, hi: float) -> float:
    """Energy of a one-sided power spectral density ``psd`` (per bin, frequencies ``f`` in Hz)
    in [lo, hi) Hz, in dB (arbitrary reference; only differences are used)."""
    return float(10 * np.log10(np.sum(psd[_band(f, lo, hi)]) + _TINY))


def gcc_phat_lag(outer: np.ndarray, inear: np.ndarray, fs: int, band_hz=PAIR_LAG_BAND_HZ,
                 max_lag_ms: float = PAIR_LAG_SEARCH_MS) -> tuple[int, float]:
    """``(lag, peak)``: the lag in samples (> 0: ``inear`` later than ``outer``; both shape (N,)
    at ``fs`` Hz) at the peak of the phase-transform-weighted cross-correlation restricted to
    ``band_hz``, within ±``max_lag_ms``; ``peak``: its height in standard deviations of the
    correlation over those lags."""
    n = min(len(outer), len(inear))
    nfft = 1 << (2 * n - 1).bit_length()
    cross = np.conj(np.fft.rfft(outer[:n], nfft)) * np.fft.rfft(inear[:n], nfft)
    cross /= np.abs(cross) + _TINY
    f = np.fft.rfftfreq(nfft, 1.0 / fs)
    cross[~_band(f, *band_hz)] = 0.0
    c = np.fft.irfft(cross, nfft)
    m = min(int(round(max_lag_ms * 1e-3 * fs)), n - 1)
    c = np.concatenate([c[nfft - m:], c[: m + 1]])  # lags -m ... +m
    k = int(np.argmax(c))
    sd = float(np.std(c))
    return k - m, float(c[k] / sd) if sd > 0 else 0.0


def pair_plausibility(outer: np.ndarray, inear: np.ndarray, fs: int) -> PairPlausibility:
    """Measure the pair (both shape (N,), the same ``fs`` in Hz, cut to the shorter) and check
    it against the rules of the module docstring; the evidence of each broken rule is in
    ``problems`` (e.g. ``"in-ear lags outer by 100.0 ms (limit ±10 ms; …)"``)."""
    from scipy import signal

    n = min(len(outer), len(inear))
    xo, xi = np.asarray(outer[:n], float), np.asarray(inear[:n], float)
    nper = min(_nperseg(fs), n)
    f, poo = signal.welch(xo, fs, nperseg=nper)
    _, pii = signal.welch(xi, fs, nperseg=nper)
    _, pio = signal.csd(xo, xi, fs, nperseg=nper)
    top = min(PAIR_HIGH_BAND_HZ[1], 0.45 * fs)
    lo_band, hi_band = PAIR_LOW_BAND_HZ, (PAIR_HIGH_BAND_HZ[0], top)
    share_o = band_energy_db(poo, f, *hi_band) - band_energy_db(poo, f, *lo_band)
    share_i = band_energy_db(pii, f, *hi_band) - band_energy_db(pii, f, *lo_band)
    level = band_energy_db(pii, f, *hi_band) - band_energy_db(poo, f, *hi_band)
    wide = _band(f, PAIR_LAG_BAND_HZ[0], top)
    msc = np.abs(pio[wide]) ** 2 / (poo[wide] * pii[wide] + _TINY)
    h = np.abs(pio[wide]) / (poo[wide] + _TINY)
    msc_median = float(np.median(msc)) if msc.size else 0.0
    h_dev = float(np.max(np.abs(20 * np.log10(h + _TINY)))) if h.size else float("inf")
    identical = bool(np.array_equal(xo, xi))
    lag, peak = gcc_phat_lag(xo, xi, fs)
    lag_ms = 1e3 * lag / fs

    problems = []
    if identical:
        problems.append("the in-ear file is a sample-for-sample copy of the outer file")
    elif msc_median >= PAIR_COPY_MIN_MSC and h_dev <= PAIR_COPY_MAX_DEV_DB:
        problems.append(f"the in-ear is a copy of the outer: coherence {msc_median:.3f} and |H| within "
                        f"{h_dev:.2f} dB of 0 dB over {PAIR_LAG_BAND_HZ[0]:g} Hz–{top / 1e3:g} kHz (a copy: "
                        f"coherence ≥ {PAIR_COPY_MIN_MSC:g} and |H| within {PAIR_COPY_MAX_DEV_DB:g} dB)")
    if share_o - share_i < PAIR_MIN_HIGH_SHARE_DROP_DB and not identical:
        problems.append(f"the in-ear is not band-limited re the outer: energy above {hi_band[0] / 1e3:g} kHz "
                        f"re {lo_band[0]:g} Hz–{lo_band[1] / 1e3:g} kHz is {share_i:.1f} dB at the in-ear and "
                        f"{share_o:.1f} dB at the outer (the in-ear's must be ≥ {PAIR_MIN_HIGH_SHARE_DROP_DB:g} dB "
                        f"lower; outer and in-ear files swapped?)")
    if level > PAIR_MAX_HIGH_LEVEL_EXCESS_DB:
        problems.append(f"the in-ear is {level:.1f} dB louder than the outer above {hi_band[0] / 1e3:g} kHz "
                        f"(limit +{PAIR_MAX_HIGH_LEVEL_EXCESS_DB:g} dB; swapped files?)")
    if peak < PAIR_MIN_LAG_PEAK and not identical:
        problems.append(f"outer and in-ear share no distinct lag: the GCC-PHAT peak over {PAIR_LAG_BAND_HZ[0]:g} Hz–"
                        f"{PAIR_LAG_BAND_HZ[1] / 1e3:g} kHz is {peak:.1f} standard deviations (one take: ≥ "
                        f"{PAIR_MIN_LAG_PEAK:g}; files of different takes or talkers: about 4–5): is the in-ear "
                        "file of another recording?")
    elif abs(lag_ms) > PAIR_MAX_LAG_MS:
        problems.append(f"in-ear {'lags' if lag > 0 else 'leads'} outer by {abs(lag_ms):.1f} ms "
                        f"(limit ±{PAIR_MAX_LAG_MS:g} ms; GCC-PHAT over {PAIR_LAG_BAND_HZ[0]:g} Hz–"
                        f"{PAIR_LAG_BAND_HZ[1] / 1e3:g} kHz, peak {peak:.1f} standard deviations)")
    return PairPlausibility(int(fs), lag_ms, int(lag), peak, share_o, share_i, level, msc_median, h_dev,
                            identical, tuple(problems))


def aligned_pair(outer: np.ndarray, inear: np.ndarray, lag: int) -> tuple[np.ndarray, np.ndarray]:
    """``(outer, inear)`` with the in-ear moved earlier by ``lag`` samples (``lag`` < 0: later),
    both cut to the samples they share, so a pair whose in-ear lags by ``lag`` comes out aligned;
    each of length ``min(len) - |lag|``."""
    n = min(len(outer), len(inear))
    if lag >= 0:
        return outer[: n - lag], inear[lag:n]
    return outer[-lag:n], inear[: n + lag]
