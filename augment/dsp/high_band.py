"""High-band own-voice leakage above the 5 kHz model band (beyond the paper; issue #13).

The paper applies its RTF models at 5 kHz, so a simulated in-ear signal is empty above 2.5 kHz
(≈ −70 dB re the outer signal, plus faint resampler images near 5 kHz) while the in-ear noise of
the same sample is full band: a cue no real device gives. Real in-ear own voice is attenuated
there, not absent. This module adds a **speech-independent high-band transfer** on a 16 kHz STFT
grid (512-sample frames = 32 ms, hop 256, periodic sqrt-Hann: the grid of the downstream system
and of :mod:`augment.dsp.fidelity`), estimated by least squares exactly like the paper's low band
(eqs. (5)/(6), with bins of 31.25 Hz instead of 39.1 Hz):

- individual: ``Hhb^a(k) = Σ_l Yi Yo* / Σ_l |Yo|²`` over all frames of talker a;
- talker-averaged: the same with the sums pooled over the talkers (not a mean of RTFs).

**Guard** (the low band's rule, fallback then bound): a bin whose outer energy ``Σ |Yo|²`` lies
more than :data:`MIN_AUTO_DB` below the strongest bin above :data:`CROSSOVER_LOW_HZ` (nothing
to estimate from, e.g. a recording made at 8 kHz), or whose estimate exceeds
:data:`MAX_GAIN_DB`, is unreliable: a talker's unreliable bins take the talker-averaged
value; the average's own unreliable bins are set to 0 (nothing is added there: the paper's
behaviour) or, above the bound, clipped to it with their phase kept.

**Crossover** (joining the bands): a linear-phase (zero-phase, real) complementary pair on the
same 16 kHz grid, ``L(f) + W(f) = 1``: ``L = 1`` up to :data:`CROSSOVER_LOW_HZ`, a raised cosine
down to 0 at :data:`CROSSOVER_HIGH_HZ`, ``W = 1 − L``. The simulated in-ear signal is

    ``Si(k, l) = L(k) · STFT16[y5k](k, l) + W(k) · Hhb(k) · So(k, l)``

with ``y5k`` the paper's 5 kHz-model output at 16 kHz (every technique, unchanged) and ``So``
the outer STFT. With the default resampler (:mod:`augment.dsp.resample`, ``"sharp"``) the 5 kHz path
is flat to 2.3 kHz (±0.02 dB) and alias-free to −60 dB up to 2.4 kHz; with ``"scipy-default"`` (the
filter before issue #8) it is flat (±0.04 dB) below 2.1 kHz with aliasing < −50 dB, and at 2.4 kHz
−6 dB with aliasing at −13 dB (white noise, docs/stages.md "High band"). So the low band is kept where it
is clean and the resampler's transition band, aliasing and images above 2.4 kHz are replaced by
the high band. Real gains per bin delay
nothing, so the bands stay time-aligned (each carries its own estimated phase); with equal
transfers the sum is the input (``L + W = 1`` and the WOLA identity) up to the resampler's
roll-off inside the transition band (≤ 0.06 dB at 2.35 kHz with ``"sharp"``, ≤ 0.66 dB at
2.27 kHz with ``"scipy-default"``; measured, ``bench/resampler_response.py``); what the join changes
below 1.9 kHz is ≤ −84 dB (white noise, Welch).

Choices measured (docs/measured.md, high band): no smoothing of the sums over frequency
(pooling ±2 or ±6 bins changed the toy's full-band LSD by ≤ 0.06 dB and made TAPS and EBEN worse);
the least-squares phase, not a magnitude-only transfer with a fitted delay (equal level errors
and LSDs within 0.3 dB, the toy's high-band coherence 0.728 vs 0.711; its impulse response is less
compact where the pairs are incoherent: 59 % of the energy within ±1 ms on TAPS vs 92 %).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from augment.constants import AUDIO_FS, TRANSIENT_BAND_HZ, TRANSIENT_DB
from .stft import frames_of_buffer, padded_frames_buffer, spectra_of_frames, synthesis_from_frames, wola_analysis

HB_FS = AUDIO_FS  # Hz (16 kHz), rate of the high-band transfer and of the signals it is applied to
HB_FRAME = 512  # samples at HB_FS = 32 ms STFT frame (the downstream system's, paper Sec. V-B)
HB_HOP = 256  # samples at HB_FS = 16 ms, 50 % overlap
HB_WINDOW = "sqrt-hann"  # periodic, analysis and synthesis
HB_BINS = HB_FRAME // 2 + 1  # 257 one-sided bins, 0 ... 8 kHz, 31.25 Hz apart
CROSSOVER_LOW_HZ = 2100.0  # Hz, L = 1 (the 5 kHz model alone) up to here
CROSSOVER_HIGH_HZ = 2400.0  # Hz, W = 1 (the high-band transfer alone) from here
MIN_AUTO_DB = -60.0  # dB re the strongest outer bin above CROSSOVER_LOW_HZ: less is unreliable
MAX_GAIN_DB = 6.0  # dB, |Hhb| bound, a garbage guard (pooled above 2.1 kHz: toy <= -6.5, TAPS <= -1.9 dB)
#: in-ear noise-floor correction of the high-band sums (issue #20, ``[estimate] hb_noise_floor``):
#: the quietest fraction of a recording's frames by outer energy where no silence labels are given
NOISE_FRAME_FRACTION = 0.10
NOISE_MIN_FRAMES = 4  # frames at least, for the floor (and silence labels used only from this many)
NOISE_SMOOTH_BINS = 4  # the floor is averaged over ±4 bins (±125 Hz) of the 16 kHz grid
NOISE_KEEP = 0.05  # of a recording's high-band residual stays at least (-13 dB): nothing goes negative
NOISE_FLOOR_RULE = (
    "per recording: mean in-ear power per 16 kHz bin over the frames labelled silence (>= 4), else "
    "the quietest 10 % by outer energy (>= 4 frames), as a share of the mean in-ear power averaged "
    "over +-4 bins; excess: n_frames x (that - the talker's lowest recording floor), recording: "
    "n_frames x that, taken off sum |Yi|^2, at most 95 % of the recording's least-squares residual"
)
HB_RULE = (
    "least squares on the 16 kHz grid; bins with outer energy < -60 dB re the strongest bin above "
    "2.1 kHz or |H| > +6 dB take the talker average (the average's own: 0 / clipped to +6 dB)"
)


def hb_freqs() -> np.ndarray:
    """Centre frequencies of the high-band grid in Hz, shape (HB_BINS,)."""
    return np.fft.rfftfreq(HB_FRAME, 1.0 / HB_FS)


@dataclass
class HighBandSums:
    """Accumulated high-band spectra of one talker (or a pool of talkers).

    Attributes:
        cross: ``Σ Yi Yo*`` per bin, complex, shape (HB_BINS,).
        auto: ``Σ |Yo|²``, shape (HB_BINS,).
        inear_auto: ``Σ |Yi|²``, shape (HB_BINS,) (for coherence; not used by least squares).
        frames: number of 16 kHz frames summed.
    """

    cross: np.ndarray
    auto: np.ndarray
    inear_auto: np.ndarray
    frames: int
    #: what the in-ear noise-floor correction took off ``inear_auto`` (:func:`noise_floor_subtraction`;
    #: ``inear_auto`` is already net of it), shape (HB_BINS,); None: no correction (issue #20)
    noise_subtracted: np.ndarray | None = None
    #: one recording's in-ear noise floor per frame (:func:`in_ear_noise_floor`), shape (HB_BINS,),
    #: for :func:`noise_floor_corrected`; not kept in sums of several recordings (None)
    noise_floor: np.ndarray | None = None

    @classmethod
    def zeros(cls, n_bins: int = HB_BINS) -> "HighBandSums":
        return cls(np.zeros(n_bins, complex), np.zeros(n_bins), np.zeros(n_bins), 0)

    def __add__(self, other: "HighBandSums") -> "HighBandSums":
        a, b = self.noise_subtracted, other.noise_subtracted
        sub = None if a is None and b is None else \
            (np.zeros(len(self.auto)) if a is None else a) + (np.zeros(len(other.auto)) if b is None else b)
        return HighBandSums(self.cross + other.cross, self.auto + other.auto,
                            self.inear_auto + other.inear_auto, int(self.frames) + int(other.frames), sub)


def in_ear_transients(Yo: np.ndarray, Yi: np.ndarray, band_hz: float = TRANSIENT_BAND_HZ,
                      threshold_db: float = TRANSIENT_DB) -> np.ndarray:
    """Frames with an in-ear event the outer signal does not carry (clicks, handling, body noise;
    issue #20): the in-ear power above ``band_hz`` is more than ``threshold_db`` over the
    utterance's median frame *and* so is its ratio to the outer power there.

    On the EBEN in-ear pair recorded in quiet, 3 of its 180 frames (0.7 % of all frames; none
    on the long one, none on TAPS) are 25–30 dB above the in-ear floor above 4 kHz with nothing in
    the outer signal; in the high band's residual they made the incoherent part 5 dB too loud on
    the other recordings. Own voice (both channels louder) and pauses (both quieter) are kept.

    Args:
        Yo, Yi: outer and in-ear STFTs on the high-band grid, shape (HB_BINS, L).
    Returns:
        shape (L,) bool, True = transient (left out of the sums).
    """
    f = np.fft.rfftfreq(2 * (Yo.shape[0] - 1), 1.0 / HB_FS)
    b = f >= band_hz
    if Yo.shape[1] == 0 or not b.any():
        return np.zeros(Yo.shape[1], bool)
    p_in = np.sum(np.abs(Yi[b]) ** 2, axis=0)
    p_out = np.sum(np.abs(Yo[b]) ** 2, axis=0)
    tiny = np.finfo(float).tiny
    ratio = p_in / np.maximum(p_out, tiny)
    k = 10.0 ** (threshold_db / 10.0)
    return (p_in > k * max(float(np.median(p_in)), tiny)) & (ratio > k * max(float(np.median(ratio)), tiny))


def noise_frames(Yo: np.ndarray, silence: np.ndarray | None = None, fraction: float = NOISE_FRAME_FRACTION,
                 min_frames: int = NOISE_MIN_FRAMES) -> np.ndarray:
    """Frames of a recording without own voice, for its in-ear noise floor (issue #20): the
    frames labelled silence (``silence``) where at least ``min_frames`` are, else the quietest
    ``fraction`` of the frames by outer energy ``Σ_k |Yo(k,l)|²`` (at least ``min_frames``, at most
    all; ties broken by frame index).

    Args:
        Yo: outer STFT, shape (K, L). silence: shape (L,) bool, or None (no labels).
    Returns:
        shape (L,) bool.

    >>> noise_frames(np.array([[3.0, 1.0, 2.0, 0.5]]), fraction=0.5, min_frames=1).tolist()
    [False, True, False, True]
    """
    L = Yo.shape[1]
    if silence is not None:
        silence = np.asarray(silence, bool)
        if silence.shape != (L,):
            raise ValueError(f"silence labels for {silence.shape} frames, the STFT has {L}")
        if int(silence.sum()) >= min_frames:
            return silence.copy()
    n = min(L, max(int(min_frames), int(np.ceil(float(fraction) * L))))
    out = np.zeros(L, bool)
    out[np.argsort(np.sum(np.abs(Yo) ** 2, axis=0), kind="stable")[:n]] = True
    return out


def in_ear_noise_floor(Yi: np.ndarray, frames: np.ndarray, half_bins: int = NOISE_SMOOTH_BINS) -> np.ndarray:
    """Mean in-ear power per bin over the frames without own voice (:func:`noise_frames`): the
    expected contribution of the in-ear noise (sensor, ambient leakage) to one frame, shape (K,).

    Smoothed over frequency as a share: the floor's ratio to the mean in-ear power over all frames
    is averaged over ``±half_bins`` bins (fewer at the edges) and multiplied back, so the
    estimate's scatter (a per-bin mean of 18 frames scatters by ±24 %) does not bias the capped
    subtraction of :func:`noise_floor_subtraction` upwards, and a steep spectral edge (a band-limited
    sensor) is not smeared into the bins beyond it. ``half_bins = 0``: per bin."""
    frames = np.asarray(frames, bool)
    if not frames.any():
        return np.zeros(Yi.shape[0])
    P = np.abs(Yi) ** 2
    p = np.mean(P[:, frames], axis=1)
    if half_bins <= 0:
        return p
    m = np.mean(P, axis=1)
    share = np.where(m > 0, p / np.where(m > 0, m, 1.0), 0.0)
    c = np.concatenate([[0.0], np.cumsum(share)])
    k = np.arange(len(p))
    lo, hi = np.maximum(k - half_bins, 0), np.minimum(k + half_bins + 1, len(p))
    return (c[hi] - c[lo]) / (hi - lo) * m


def noise_floor_subtraction(cross: np.ndarray, auto: np.ndarray, inear_auto: np.ndarray, n_frames: int,
                            floor: np.ndarray, keep: float = NOISE_KEEP) -> np.ndarray:
    """What to take off one recording's in-ear sum ``Σ|Yi|²`` for its noise floor (issue #20)::

        s(k) = min(n N(k), (1 − keep) r(k)),   r(k) = max(Σ|Yi|² − |Σ Yi Yo*|² / Σ|Yo|², 0)

    ``n N(k)`` is the noise's expected power over the ``n`` summed frames (``N`` from
    :func:`in_ear_noise_floor`); ``r`` the recording's own least-squares residual, of which at
    least the fraction ``keep`` stays, so neither the residual nor ``Σ|Yi|²`` goes negative and the
    coherent part is untouched (in-ear noise uncorrelated with the outer signal adds nothing to
    ``Σ Yi Yo*`` in expectation). Shape (K,), >= 0.
    """
    cross, auto, inear_auto = np.asarray(cross, complex), np.asarray(auto, float), np.asarray(inear_auto, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        coherent = np.where(auto > 0, np.abs(cross) ** 2 / np.where(auto > 0, auto, 1.0), 0.0)
    resid = np.maximum(inear_auto - coherent, 0.0)
    return np.minimum(float(n_frames) * np.maximum(np.asarray(floor, float), 0.0), (1.0 - float(keep)) * resid)


def high_band_spectra(outer: np.ndarray, inear: np.ndarray, noise_floor: bool = False,
                      silence: np.ndarray | None = None) -> HighBandSums:
    """Cross- and auto-spectra of one 16 kHz utterance pair on the high-band grid (the sums of
    eq. (5) on the 16 kHz grid; beyond the paper), over its frames without an in-ear transient
    (:func:`in_ear_transients`).

    With ``noise_floor`` (``[estimate] hb_noise_floor``, issue #20) the sums also carry the
    recording's in-ear noise floor (:func:`in_ear_noise_floor` over :func:`noise_frames` of the
    kept frames), which :func:`noise_floor_corrected` takes off ``Σ|Yi|²`` per talker.

    Args:
        outer, inear: the recorded outer and in-ear signals at HB_FS, shape (N,) each.
        noise_floor: correct for the in-ear noise floor. silence: per 16 kHz frame (all frames of
            the signal), True where the aligner labelled silence; None: the quietest frames.
    Returns:
        :class:`HighBandSums` over the frames kept, arrays of shape (HB_BINS,).
    """
    outer, inear = np.asarray(outer, float), np.asarray(inear, float)
    if outer.shape != inear.shape or outer.ndim != 1:
        raise ValueError(f"outer and in-ear signals must be 1-D and of one length, got {outer.shape} and {inear.shape}")
    Yo = wola_analysis(outer, HB_FRAME, HB_HOP)
    Yi = wola_analysis(inear, HB_FRAME, HB_HOP)
    keep = ~in_ear_transients(Yo, Yi)
    Yo, Yi = Yo[:, keep], Yi[:, keep]
    cross, auto, inear_auto = np.sum(Yi * np.conj(Yo), axis=1), np.sum(np.abs(Yo) ** 2, axis=1), np.sum(np.abs(Yi) ** 2, axis=1)
    if not noise_floor:
        return HighBandSums(cross, auto, inear_auto, int(Yo.shape[1]))
    sil = None if silence is None else np.asarray(silence, bool)[keep]
    return HighBandSums(cross, auto, inear_auto, int(Yo.shape[1]), noise_floor=in_ear_noise_floor(Yi, noise_frames(Yo, sil)))


#: how :func:`noise_floor_corrected` treats a talker's recordings (``[estimate] hb_noise_floor``)
NOISE_FLOOR_MODES = ("off", "excess", "recording")


def noise_floor_corrected(recordings: list["HighBandSums"], mode: str = "excess") -> list["HighBandSums"]:
    """One talker's per-recording high-band sums with the in-ear noise taken off ``Σ|Yi|²``
    (issue #20; each recording from :func:`high_band_spectra` with ``noise_floor=True``)::

        "recording": s_r(k) = n_r N_r(k)                     (its whole floor)
        "excess":    s_r(k) = n_r max(N_r(k) − min_r' N_r'(k), 0)   (what exceeds the talker's quietest floor)

    each at most :func:`noise_floor_subtraction`'s share of the recording's residual. "excess"
    keeps the floor every recording of the talker shares (the sensor's self-noise, which the
    recorded in-ear signals carry in the speech frames too) and removes what a noisier recording
    adds (ambient noise leaking in); a talker with one recording is unchanged. "off": unchanged.
    Returns: the same list, ``inear_auto`` net of ``s_r`` and ``noise_subtracted = s_r``.
    """
    if mode not in NOISE_FLOOR_MODES:
        raise ValueError(f"hb_noise_floor {mode!r}: use one of {', '.join(NOISE_FLOOR_MODES)}")
    if mode == "off" or not recordings:
        return list(recordings)
    if any(r.noise_floor is None for r in recordings):
        raise ValueError("the noise-floor correction needs each recording's floor (high_band_spectra(noise_floor=True))")
    ref = np.min([r.noise_floor for r in recordings], axis=0) if mode == "excess" else 0.0
    out = []
    for r in recordings:
        sub = noise_floor_subtraction(r.cross, r.auto, r.inear_auto, r.frames, r.noise_floor - ref)
        out.append(HighBandSums(r.cross, r.auto, r.inear_auto - sub, r.frames, sub))
    return out


def silence_on_high_band_grid(labels_5k: np.ndarray, n_samples: int, silence_label: int = 0) -> np.ndarray:
    """Per 16 kHz frame of an ``n_samples``-sample signal, whether the 5 kHz model frame nearest
    its centre is labelled silence (``labels_5k`` on the model grid: frame l centred at
    ``l · HOP / MODEL_FS``). Shape (n_frames(n_samples, HB_HOP),) bool."""
    from augment.constants import HOP, MODEL_FS
    from .stft import frame_centres

    labels_5k = np.asarray(labels_5k)
    t = frame_centres(n_samples, HB_FS, HB_HOP)
    idx = np.clip(np.rint(t * MODEL_FS / HOP).astype(np.int64), 0, max(len(labels_5k) - 1, 0))
    return labels_5k[idx] == silence_label if len(labels_5k) else np.zeros(len(t), bool)


def high_band_rtf(
    sums: HighBandSums,
    fallback: np.ndarray | None = None,
    min_auto_db: float = MIN_AUTO_DB,
    max_gain_db: float = MAX_GAIN_DB,
) -> tuple[np.ndarray, np.ndarray]:
    """Guarded least-squares high-band transfer ``Σ Yi Yo* / Σ |Yo|²`` (eqs. (5)/(6) on the 16 kHz
    grid; guard and fallback beyond the paper, see the module docstring).

    Args:
        sums: one talker's sums (individual) or the pooled sums (talker average), shape (K,).
        fallback: the talker-averaged transfer for unreliable bins, shape (K,); None for the
            average itself (unreliable bins: 0 below the energy floor, clipped above the bound).
    Returns:
        ``(H, unreliable)``: complex transfer, shape (K,), and which bins were replaced, (K,) bool.
    """
    cross = np.asarray(sums.cross, complex)
    auto = np.asarray(sums.auto, float)
    if cross.shape != auto.shape or auto.ndim != 1:
        raise ValueError(f"high-band sums must be 1-D and of one shape, got {cross.shape} and {auto.shape}")
    f = np.fft.rfftfreq(2 * (len(auto) - 1), 1.0 / HB_FS)
    above = f >= CROSSOVER_LOW_HZ
    ref = float(np.max(auto[above])) if above.any() else 0.0
    floor = ref * 10.0 ** (min_auto_db / 10.0)
    empty = ~(auto > floor) if ref > 0 else np.ones(len(auto), bool)
    with np.errstate(invalid="ignore", divide="ignore"):
        H = np.where(empty, 0.0, cross / np.where(empty, 1.0, auto))
    bound = 10.0 ** (max_gain_db / 20.0)
    loud = np.abs(H) > bound
    unreliable = empty | loud
    if fallback is not None:
        H = np.where(unreliable, np.asarray(fallback, complex), H)
    else:  # empty bins are 0 already
        H = np.where(loud, bound * np.exp(1j * np.angle(H)), H)
    return H.astype(complex), unreliable


def crossover_weights(freqs_hz: np.ndarray | None = None, low_hz: float = CROSSOVER_LOW_HZ,
                      high_hz: float = CROSSOVER_HIGH_HZ) -> tuple[np.ndarray, np.ndarray]:
    """The complementary crossover pair ``(L, W)``, ``L + W = 1`` (beyond the paper).

    ``L`` is 1 up to ``low_hz``, a raised cosine in between, 0 from ``high_hz``; real and
    non-negative, so as gains on an STFT grid they are zero-phase (time-aligned).

    Args:
        freqs_hz: frequencies, shape (K,); default the high-band grid (:func:`hb_freqs`).
    Returns:
        ``(L, W)``, each shape (K,).
    """
    f = hb_freqs() if freqs_hz is None else np.asarray(freqs_hz, float)
    t = np.clip((f - low_hz) / (high_hz - low_hz), 0.0, 1.0)
    low = 0.5 * (1.0 + np.cos(np.pi * t))
    low[f <= low_hz] = 1.0
    low[f >= high_hz] = 0.0
    return low, 1.0 - low


@lru_cache(maxsize=1)
def _default_crossover() -> tuple[np.ndarray, np.ndarray, int, int]:
    """:func:`crossover_weights` on the high-band grid, computed once (read-only), and the bins
    ``k1 <= k2`` where the transition lies: ``L == 1, W == 0`` below ``k1``, ``L == 0, W == 1``
    from ``k2`` on (exactly)."""
    low, high = crossover_weights()
    low.setflags(write=False)
    high.setflags(write=False)
    k1 = int(np.flatnonzero(low != 1.0)[0])  # below: L == 1, so W == 1 - 1 == 0
    k2 = int(np.flatnonzero(low != 0.0)[-1]) + 1  # from here L == 0, so W == 1 - 0 == 1
    return low, high, k1, k2


def join_high_band(y_low: np.ndarray, x: np.ndarray, hb_rtf: np.ndarray, inc_v: np.ndarray | None = None,
                   inc_z: np.ndarray | None = None) -> np.ndarray:
    """The in-ear own voice: the 5 kHz-model low band joined with the high band (see module
    docstring, ``Si = L · STFT16[y5k] + W · Hhb · So``; beyond the paper).

    Args:
        y_low: the paper's simulated in-ear signal at HB_FS (5 kHz model), shape (N,).
        x: the outer signal it was simulated from, at HB_FS, shape (N,).
        hb_rtf: high-band transfer on the 16 kHz grid, shape (HB_BINS,).
        inc_v, inc_z: the coherence-matched model's incoherent part on this grid (beyond the
            paper; :mod:`augment.dsp.coherence`): variances (HB_BINS,) and coefficients (L16, HB_BINS),
            added as ``W · sqrt(v e) Z``; None: none.
    Returns:
        shape (N,), time-aligned with ``x``.

    Computed in the FFT's frame-major layout, and per bin only the terms that are not exactly
    zero: below the crossover ``L = 1, W = 0`` (the low band's spectrum itself), above it
    ``L = 0, W = 1`` (``Hhb · So``); the same values as the formula over all bins (issue 23).
    """
    y_low, x = np.asarray(y_low, float), np.asarray(x, float)
    hb_rtf = np.asarray(hb_rtf)
    if y_low.shape != x.shape:
        raise ValueError(f"low band and outer signal differ in shape: {y_low.shape} vs {x.shape}")
    if hb_rtf.shape != (HB_BINS,):
        raise ValueError(f"high-band transfer must have shape ({HB_BINS},), got {hb_rtf.shape}")
    low, high, k1, k2 = _default_crossover()
    padded, where = padded_frames_buffer((2,), len(x), HB_FRAME, HB_HOP)
    padded[0, where], padded[1, where] = y_low, x
    S = spectra_of_frames(frames_of_buffer(padded, HB_FRAME, HB_HOP), HB_FRAME)  # (2, L, K): one call for both
    Y, X = S[0], S[1]  # Y: the low band's spectrum, overwritten by the joined one
    t = slice(k1, k2)
    Y[:, t] = low[t] * Y[:, t] + (high[t] * hb_rtf[t]) * X[:, t]
    np.multiply(high[k2:] * hb_rtf[k2:], X[:, k2:], out=Y[:, k2:])
    if inc_z is not None:
        from .coherence import incoherent_spectrum

        Y = Y + high * incoherent_spectrum(X.T, inc_v, inc_z).T
    return synthesis_from_frames(Y, len(x), HB_FRAME, HB_HOP)
