"""RTF estimators for little data, beside the paper's least-squares default (pure DSP).

The paper's estimate (eqs. (7)/(8)) ``Ĥ_p = Σ Yi Yo* / Σ |Yo|²`` is unbiased only where the
in-ear signal is a noise-free linear function of the outer one; where coherence is low it shrinks
|H|, and a label seen in only a few frames gets a noisy RTF or, with no frames, a hard fallback.
Two alternatives, both computed from the same accumulated sums:

- ``shrinkage``: each label's RTF is pulled toward a prior RTF with a weight set by how much
  outer-microphone energy the label has::

      H_p(k) = (C_p(k) + τ(k) H_prior(k)) / (A_p(k) + τ(k)),   τ(k) = n_τ · Ā(k)

  with ``C_p = Σ Yi Yo*``, ``A_p = Σ |Yo|²`` and ``Ā(k)`` the talker's mean energy per frame in bin k,
  so ``n_τ`` counts "virtual prior frames". Equivalently ``H_p = w Ĥ_p + (1 - w) H_prior`` with
  ``w = A_p / (A_p + τ)``. ``n_τ = 0`` gives exactly the paper's estimate; a label without frames
  gets the prior (instead of the mean of the other labels). Priors: the talker's speech-independent
  RTF (eq. (5)) or, for individual models, the talker-averaged RTF of the same label (eq. (8)).
- ``power-matched``: ``|H_p| = sqrt(Σ |Yi|² / Σ |Yo|²)`` (the level of the in-ear channel, not
  reduced by low coherence; it includes in-ear noise), phase from the cross-spectrum.
- ``guarded``: the paper's ratio where a label has enough frames and energy in a bin, the prior
  elsewhere, and a bound on the gain over the SI RTF unless the label's data supports more
  (:mod:`augment.dsp.guard`; issue #8).
"""

from __future__ import annotations

import numpy as np

from .rtf import fallback_rtf, least_squares_rtf, speech_dependent_rtf

ESTIMATORS = ("least-squares", "shrinkage", "power-matched", "guarded")
PRIORS = ("speech_independent", "talker_average")


def shrinkage_rtf(
    cross: np.ndarray, auto: np.ndarray, frames: np.ndarray, prior: np.ndarray, n_prior_frames: float
) -> np.ndarray:
    """Per-label RTFs shrunk toward ``prior`` (module docstring).

    Args:
        cross, auto: per-label sums, shape (P, K). frames: frames per label, shape (P,).
        prior: prior RTF, shape (K,) or (P, K).
        n_prior_frames: n_τ >= 0, weight of the prior in frames of average energy.
    Returns:
        RTFs, shape (P, K).

    >>> import numpy as np
    >>> c, a = np.array([[2.0], [0.0]]), np.array([[1.0], [0.0]])
    >>> shrinkage_rtf(c, a, np.array([1, 0]), np.array([1.0]), 1.0).real.ravel().tolist()
    [1.5, 1.0]
    """
    if n_prior_frames < 0:
        raise ValueError(f"n_prior_frames must be >= 0, got {n_prior_frames}")
    if n_prior_frames == 0:
        return speech_dependent_rtf(cross, auto, frames)[0]
    total_frames = max(int(np.sum(frames)), 1)
    tau = n_prior_frames * np.sum(auto, axis=0) / total_frames  # (K,)
    prior = np.broadcast_to(np.asarray(prior, complex), cross.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        H = (cross + tau * prior) / (auto + tau)
    H[~np.isfinite(H)] = prior[~np.isfinite(H)]
    return H


def power_matched_rtf(cross: np.ndarray, auto: np.ndarray, inear_auto: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """|H| from the in-ear/outer power ratio, phase from the cross-spectrum; fallback as LS.

    Args:
        cross, auto, inear_auto: per-label sums, shape (P, K). frames: shape (P,).
    Returns:
        RTFs, shape (P, K).
    """
    H_ls, fallback = speech_dependent_rtf(cross, auto, frames)
    with np.errstate(invalid="ignore", divide="ignore"):
        mag = np.sqrt(inear_auto / auto)
    phase = np.exp(1j * np.angle(cross))
    H = mag * phase
    bad = ~np.isfinite(H) | fallback[:, None]
    H[bad] = np.nan
    avail = ~np.any(bad, axis=1)
    if avail.any() and (~avail).any():
        H[~avail] = fallback_rtf(H, avail)  # the paper's rule, as for least squares
    elif not avail.any():
        H = H_ls
    return H


def power_matched_si(cross: np.ndarray, auto: np.ndarray, inear_auto: np.ndarray) -> np.ndarray:
    """Speech-independent power-matched RTF from per-label sums, shape (K,)."""
    c, a, i = cross.sum(0), auto.sum(0), inear_auto.sum(0)
    return np.sqrt(i / a) * np.exp(1j * np.angle(c)) if np.all(a > 0) else least_squares_rtf(c, a)
