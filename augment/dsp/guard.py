"""Guarded per-label RTF estimation (beyond the paper; issue #8, item 1). Pure DSP.

The paper's estimate (eqs. (7)/(8)) ``Ĥ_p(k) = C_p(k) / A_p(k)`` with ``C_p = Σ_{p(l)=p} Yi Yo*``
and ``A_p = Σ_{p(l)=p} |Yo|²`` is taken at face value for every label with at least one frame.
On real pairs a label seen in a few frames, or in frames with almost no outer energy in a bin,
gets single-bin gains of tens of dB over the talker's speech-independent RTF (TAPS: median +34 dB
for labels of 2 frames), which the simulation then applies to every corpus frame of that label.
The guarded estimate keeps the paper's ratio where the data carries it and a prior elsewhere:

1. **Evidence.** Label ``p`` counts as available in bin ``k`` only if it has at least
   :data:`MIN_FRAMES` frames *and* either its outer energy in the bin is at least
   :data:`MIN_ENERGY_FRAMES` frames' worth of the talker's mean, ``A_p(k) ≥ n_E · Ā(k)`` with
   ``Ā(k) = Σ_p A_p(k) / Σ_p n_p``, or its estimate stands clearly above its own noise,
   ``|Ĥ_p(k)| ≥`` :data:`EVIDENCE_Z` ``σ_p(k)`` (σ below): a quiet bin of a clean pair, such as a
   nasal's anti-resonance on the toy corpus, is estimated well although it has little energy.
   Elsewhere the label takes the **prior** in that bin: the talker's speech-independent RTF
   (eq. (5); eq. (6) for the talker-averaged model) or, with ``prior = "talker_average"``, the
   talker-averaged RTF of the same label (eq. (8), itself guarded) for individual models.
2. **Bound.** ``|H_p(k)|`` is at most :data:`MAX_GAIN_DB` above ``|H_SI(k)|`` (magnitude clipped,
   phase kept) unless the data supports more: the cap is ``max(b |H_SI(k)|, |Ĥ_p(k)| − z σ_p(k))``,
   the lower end of a ``z =`` :data:`SUPPORT_Z` confidence interval of the label's own estimate,
   with the least-squares standard error ``σ_p² = 2 R_p / ((n_p − 1) A_p)`` (``R_p`` the label's
   least-squares residual ``Σ |Yi − Ĥ_p Yo|²``; the factor 2 counts the 50 %-overlapping frames
   as half as many independent ones), and only for a label seen in at least
   :data:`SUPPORT_MIN_UTTERANCES` utterances: within one recording the frames are not independent
   enough for σ (on the TAPS pairs, one utterance per talker, bins 12 dB over the SI RTF reach
   z = 10 in SI notches), so a gain beyond the bound must recur in another recording. A model
   from one utterance per talker (``UTTERANCES=1``) therefore never exceeds the bound.

With ``MIN_FRAMES = 1``, ``MIN_ENERGY_FRAMES = 0`` and no bound (``max_gain_db = inf``) this is the
paper's estimate for every label with frames. How the thresholds were chosen (measured on the
TAPS pairs): docs/stages.md, "Guarded estimation".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_FRAMES = 8  # frames (12.8 ms hops at 5 kHz): fewer -> the label takes the prior in every bin
MIN_ENERGY_FRAMES = 3.0  # frames of the talker's mean outer energy per bin: less -> prior in that bin
MAX_GAIN_DB = 12.0  # dB, bound of |H_p / H_SI| per bin unless the label's own data supports more
EVIDENCE_Z = 3.0  # standard errors: a bin with less energy still counts when |H_p| exceeds this many
SUPPORT_Z = 3.0  # standard errors: a gain beyond the bound must survive this lower confidence limit
SUPPORT_MIN_UTTERANCES = 2  # ... and the label must occur in this many utterances of the talker
OVERLAP_FACTOR = 2.0  # frames per independent frame at 50 % overlap (in the standard error)
GUARD_RULE = (
    f"a label takes the prior in bins where it has < {MIN_FRAMES} frames, or < {MIN_ENERGY_FRAMES:g} frames' "
    f"worth of the talker's mean outer energy and |H_p| < {EVIDENCE_Z:g} standard errors; |H_p/H_SI| <= +{MAX_GAIN_DB:g} dB unless the lower "
    f"{SUPPORT_Z:g}-sigma limit of the label's own estimate, seen in >= {SUPPORT_MIN_UTTERANCES} utterances, is higher"
)


@dataclass(frozen=True)
class GuardParams:
    """The guard's thresholds (module constants by default)."""

    min_frames: int = MIN_FRAMES
    min_energy_frames: float = MIN_ENERGY_FRAMES
    evidence_z: float = EVIDENCE_Z
    max_gain_db: float = MAX_GAIN_DB
    support_z: float = SUPPORT_Z
    support_min_utterances: int = SUPPORT_MIN_UTTERANCES

    @classmethod
    def from_params(cls, params: dict | None) -> "GuardParams":
        p = dict(params or {})
        return cls(int(p.get("min_frames", MIN_FRAMES)), float(p.get("min_energy_frames", MIN_ENERGY_FRAMES)),
                   float(p.get("evidence_z", EVIDENCE_Z)),
                   float(p.get("max_gain_db", MAX_GAIN_DB)), float(p.get("support_z", SUPPORT_Z)),
                   int(p.get("support_min_utterances", SUPPORT_MIN_UTTERANCES)))


@dataclass
class GuardResult:
    """A guarded speech-dependent model.

    Attributes:
        H: RTFs, shape (P, K).
        prior_bins: bins where a label with frames took the prior (too little evidence), (P, K) bool.
        clipped_bins: bins whose magnitude was clipped to the bound, (P, K) bool.
        supported_bins: bins above the bound kept because the label's data supports them, (P, K) bool.
    """

    H: np.ndarray
    prior_bins: np.ndarray
    clipped_bins: np.ndarray
    supported_bins: np.ndarray

    @property
    def acted(self) -> np.ndarray:
        """Labels (with frames) whose estimate the guard changed in some bin, shape (P,)."""
        return np.any(self.prior_bins | self.clipped_bins, axis=1)


def least_squares_residual(cross: np.ndarray, auto: np.ndarray, inear_auto: np.ndarray) -> np.ndarray:
    """``Σ |Yi − Ĥ Yo|²`` for the least-squares ``Ĥ = C / A`` from the sums: ``I − |C|² / A``
    (0 where ``A = 0``: then ``I`` is unexplained, but there is no estimate to judge). Shape of ``auto``."""
    auto = np.asarray(auto, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.asarray(inear_auto, float) - np.abs(cross) ** 2 / auto
    return np.where(auto > 0, np.maximum(r, 0.0), 0.0)


def residual_power(cross: np.ndarray, auto: np.ndarray, inear_auto: np.ndarray, H: np.ndarray) -> np.ndarray:
    """In-ear power a fixed per-label transfer leaves unexplained, from the sums alone.

    ``Σ_l |Yi − H Yo|² = Σ|Yi|² − 2 Re(H* Σ Yi Yo*) + |H|² Σ|Yo|²`` (exact for an ``H`` that is
    constant over the summed frames; beyond the paper).

    Args:
        cross, auto, inear_auto: sums, shape (..., K). H: transfer, broadcastable to them.
    Returns:
        residual power, shape (..., K), >= 0 (rounding clipped).
    """
    H = np.asarray(H, complex)
    r = np.asarray(inear_auto, float) - 2.0 * np.real(np.conj(H) * cross) + np.abs(H) ** 2 * np.asarray(auto, float)
    return np.maximum(r, 0.0)


def level_residual(auto: np.ndarray, inear_auto: np.ndarray, H: np.ndarray) -> np.ndarray:
    """In-ear power a transfer's *level* leaves unexplained: ``max(Σ|Yi|² − |H|² Σ|Yo|², 0)``.

    For the least-squares ``H = C / A`` this is :func:`residual_power` (``I − |C|²/A``); for the
    power-matched transfer (``|H|² = I / A``) it is 0: that transfer already carries the in-ear
    power, so nothing incoherent is to be added on top (issue #20; beyond the paper).

    Args:
        auto, inear_auto: sums, shape (..., K). H: transfer, broadcastable to them.
    Returns:
        shape (..., K), >= 0.
    """
    r = np.asarray(inear_auto, float) - np.abs(np.asarray(H, complex)) ** 2 * np.asarray(auto, float)
    return np.maximum(r, 0.0)


def guarded_rtf(
    cross: np.ndarray,
    auto: np.ndarray,
    inear_auto: np.ndarray,
    frames: np.ndarray,
    si: np.ndarray,
    prior: np.ndarray | None = None,
    params: GuardParams = GuardParams(),
    utterances: np.ndarray | None = None,
) -> GuardResult:
    """Guarded speech-dependent RTFs of one talker or of a pool (module docstring).

    Args:
        cross, auto, inear_auto: per-label sums, shape (P, K). frames: frames per label, (P,).
        si: the speech-independent RTF of the same sums (eq. (5)/(6)), shape (K,): the bound's
            reference and the default prior.
        prior: prior RTFs, shape (K,) or (P, K); None = ``si``.
        utterances: utterances with frames of each label, shape (P,); None = 1 for every label.
    Returns:
        :class:`GuardResult`; labels without frames get the prior (their ``prior_bins`` are False:
        that is the fallback, not the guard).
    """
    cross = np.asarray(cross, complex)
    auto = np.asarray(auto, float)
    frames = np.asarray(frames)
    si = np.asarray(si, complex)
    P, K = auto.shape
    prior = np.broadcast_to(np.asarray(si if prior is None else prior, complex), (P, K))
    total = max(int(frames.sum()), 1)
    mean_auto = auto.sum(axis=0) / total  # (K,) talker's mean outer energy per frame
    with np.errstate(invalid="ignore", divide="ignore"):
        H_ls = cross / auto
        eq_frames = auto / mean_auto
    seen = frames > 0
    # least-squares standard error (module docstring), inf for one frame or no energy
    n_eff = np.maximum(frames[:, None] / OVERLAP_FACTOR - 1.0 / OVERLAP_FACTOR, 0.0)  # (n - 1) / 2
    r_ls = least_squares_residual(cross, auto, inear_auto)
    with np.errstate(invalid="ignore", divide="ignore"):
        se = np.sqrt(r_ls / (n_eff * auto))
    se = np.where(np.isfinite(se), se, np.inf)
    clear = np.abs(np.where(np.isfinite(H_ls), H_ls, 0.0)) >= params.evidence_z * se
    evidence = ((frames[:, None] >= params.min_frames) & ((eq_frames >= params.min_energy_frames) | clear)
                & np.isfinite(H_ls))
    H = np.where(evidence, H_ls, prior)
    prior_bins = seen[:, None] & ~evidence
    # bound re |H_SI|, raised to the lower confidence limit where the label's data supports it
    bound = 10.0 ** (params.max_gain_db / 20.0) * np.abs(si)
    n_utt = np.ones(P, np.int64) if utterances is None else np.asarray(utterances)
    may = evidence & (n_utt >= params.support_min_utterances)[:, None] & np.isfinite(se)
    lower = np.where(may, np.abs(H_ls) - params.support_z * se, 0.0)
    cap = np.maximum(bound, lower)
    over = np.abs(H) > cap * (1.0 + 1e-12)
    H = np.where(over, cap * np.exp(1j * np.angle(H)), H)
    supported = evidence & (np.abs(H) > bound * (1.0 + 1e-12))
    return GuardResult(H.astype(complex), prior_bins, over & seen[:, None], supported)


def max_gain_db(H: np.ndarray, si: np.ndarray) -> np.ndarray:
    """Largest per-bin ``20 log10 |H_p / H_SI|`` of each label, dB, shape (P,)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        g = 20.0 * np.log10(np.abs(H) / np.abs(np.asarray(si))[None, :])
    g = np.where(np.isfinite(g), g, np.where(np.abs(H) > 0, np.inf, -np.inf))
    return g.max(axis=1)
