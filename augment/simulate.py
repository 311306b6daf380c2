"""In-ear own-voice simulation with transfer-characteristic models (paper Sec. IV).

All functions are pure: arrays in, arrays out. The chain for one utterance is

16 kHz outer signal -> 5 kHz -> WOLA analysis (128/64, sqrt-Hann) -> per-frame RTF
(smoothed, eq. (11)) times the outer STFT, eq. (9)/(10)/(12) -> WOLA synthesis -> 16 kHz,
time-aligned with the input to the sample and of the same length.

Techniques (paper Sec. IV-B/C/D, plus a baseline):

==============================  ===============================================================
``speech_independent_individual``  talker a's SI RTF for every frame, eq. (10)
``speech_independent_averaged``    the talker-averaged SI RTF, eq. (10) with H^avg
``speech_dependent_individual``    talker a's RTF of the frame's label p(l), smoothed, eq. (11)-(12)
``speech_dependent_averaged``      the talker-averaged RTF of p(l), smoothed, eq. (11)-(12)
``random_phoneme``                 talker a's SD RTFs, each frame a uniform random label (Sec. IV-D)
``lowpass``                        baseline: a fixed Butterworth low-pass (no model), as in
                                   body-conduction work such as EBEN
==============================  ===============================================================

Smoothing starts from the first frame's RTF (``H~(0) = Ĥ_{p(0)}``); α = 0 switches it off.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, sosfiltfilt

from .constants import AUDIO_FS, MODEL_FS, SMOOTHING_ALPHA
from .resample import resample
from .stft import n_frames, wola_analysis, wola_synthesis

TECHNIQUES = (
    "speech_independent_individual",
    "speech_independent_averaged",
    "speech_dependent_individual",
    "speech_dependent_averaged",
    "random_phoneme",
    "lowpass",
)
INDIVIDUAL_TECHNIQUES = (
    "speech_independent_individual",
    "speech_dependent_individual",
    "random_phoneme",
)
LABEL_TECHNIQUES = ("speech_dependent_individual", "speech_dependent_averaged")
LOWPASS_CUTOFF_HZ = 1500.0  # Hz, cut-off of the low-pass baseline
LOWPASS_ORDER = 4  # Butterworth order, applied forward-backward (zero phase, so order 8 in |H|)


def smooth_rtfs(H: np.ndarray, alpha: float) -> np.ndarray:
    """Recursive smoothing of a per-frame RTF sequence, paper eq. (11).

    ``H~(l) = α H~(l-1) + (1-α) Ĥ(l)``, with ``H~(0) = Ĥ(0)``.

    Args:
        H: per-frame RTFs, shape (L, K).
        alpha: smoothing constant in [0, 1); 0 returns ``H`` unchanged.
    Returns:
        smoothed RTFs, shape (L, K).

    >>> import numpy as np
    >>> smooth_rtfs(np.array([[1.0], [0.0], [0.0]]), 0.5)[:, 0].tolist()
    [1.0, 0.5, 0.25]
    """
    if not 0.0 <= alpha < 1.0:
        raise ValueError(f"alpha must lie in [0, 1), got {alpha}")
    H = np.asarray(H)
    if alpha == 0.0 or len(H) == 0:
        return H.copy()
    out = np.empty_like(H)
    out[0] = H[0]
    # Runs of equal RTFs could be done in closed form; the loop is over frames only (K-vectors).
    b = 1.0 - alpha
    prev = H[0]
    for l in range(1, len(H)):
        prev = alpha * prev + b * H[l]
        out[l] = prev
    return out


def rtf_sequence(sd_rtfs: np.ndarray, labels: np.ndarray, alpha: float) -> np.ndarray:
    """Per-frame RTFs ``H~_{p(l)}(k)`` from label-wise RTFs (eq. (11)).

    Args:
        sd_rtfs: speech-dependent RTFs, shape (P, K).
        labels: frame labels p(l), shape (L,), values in 0…P-1.
    Returns:
        shape (L, K).
    """
    labels = np.asarray(labels)
    if labels.size and (labels.min() < 0 or labels.max() >= len(sd_rtfs)):
        raise ValueError(f"labels must lie in 0…{len(sd_rtfs) - 1}")
    return smooth_rtfs(sd_rtfs[labels], alpha)


def apply_rtfs(So: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Simulated in-ear STFT ``Ŝi(k,l) = H(k,l) So(k,l)``, paper eqs. (9), (10), (12).

    Args:
        So: outer STFT, shape (K, L).
        H: RTF per frame, shape (L, K), or one RTF for all frames, shape (K,).
    Returns:
        shape (K, L).
    """
    H = np.asarray(H)
    return So * (H[:, None] if H.ndim == 1 else H.T)


def random_labels(n: int, n_labels: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform random labels p_rnd(l) in 0…P-1, independent of the speech (paper Sec. IV-D)."""
    return rng.integers(0, n_labels, size=n)


def simulate_inear_5k(x5: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Simulate the in-ear signal at the model rate: WOLA with per-frame or fixed RTFs.

    Args:
        x5: outer signal at 5 kHz, shape (N,).
        H: shape (L, K) with L = n_frames(N), or (K,).
    Returns:
        simulated in-ear signal at 5 kHz, shape (N,).
    """
    So = wola_analysis(x5)
    if H.ndim == 2 and H.shape[0] != So.shape[1]:
        raise ValueError(f"{H.shape[0]} frame RTFs for {So.shape[1]} frames")
    return wola_synthesis(apply_rtfs(So, H), len(x5))


def lowpass_baseline(x: np.ndarray, fs: int = AUDIO_FS, cutoff_hz: float = LOWPASS_CUTOFF_HZ) -> np.ndarray:
    """Fixed zero-phase Butterworth low-pass: the speech-agnostic baseline."""
    sos = butter(LOWPASS_ORDER, cutoff_hz, btype="low", fs=fs, output="sos")
    return sosfiltfilt(sos, np.asarray(x, float))


def frame_rtfs(
    technique: str,
    si_rtf: np.ndarray,
    sd_rtfs: np.ndarray,
    n: int,
    labels: np.ndarray | None,
    alpha: float,
    rng: np.random.Generator | None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The RTF of every frame for a technique, and the labels it used.

    Args:
        technique: one of :data:`TECHNIQUES` except ``lowpass``.
        si_rtf: SI RTF of the chosen model (talker a or average), shape (K,).
        sd_rtfs: SD RTFs of the chosen model, shape (P, K).
        n: number of frames L.
        labels: frame labels p(l), shape (L,) (speech-dependent techniques only).
        rng: generator for ``random_phoneme``.
    Returns:
        ``(H, labels_used)`` with ``H`` of shape (L, K) or (K,).
    """
    if technique.startswith("speech_independent"):
        return si_rtf, None
    if technique in LABEL_TECHNIQUES:
        if labels is None:
            raise ValueError(f"technique {technique} needs frame labels p(l)")
        labels = np.asarray(labels)
        if labels.shape != (n,):
            raise ValueError(f"expected {n} frame labels, got {labels.shape[0]}")
        return rtf_sequence(sd_rtfs, labels, alpha), labels
    if technique == "random_phoneme":
        if rng is None:
            raise ValueError("random_phoneme needs a random generator")
        labels = random_labels(n, len(sd_rtfs), rng)
        return rtf_sequence(sd_rtfs, labels, alpha), labels
    raise ValueError(f"unknown technique {technique!r}; choose one of {', '.join(TECHNIQUES)}")


def simulate_inear(
    x: np.ndarray,
    technique: str,
    si_rtf: np.ndarray | None = None,
    sd_rtfs: np.ndarray | None = None,
    labels: np.ndarray | None = None,
    alpha: float = SMOOTHING_ALPHA,
    rng: np.random.Generator | None = None,
    fs: int = AUDIO_FS,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Simulated in-ear own voice for an outer own-voice signal (paper Sec. IV-A).

    Args:
        x: outer-microphone own voice at ``fs``, shape (N,).
        technique: one of :data:`TECHNIQUES`.
        si_rtf, sd_rtfs: the chosen model's RTFs, shapes (K,) and (P, K).
        labels: frame labels on the 5 kHz model grid, shape (n_frames(N5),).
    Returns:
        ``(y, labels_used)``: simulated in-ear signal at ``fs``, shape (N,), time-aligned with
        ``x``; the labels used per frame (None for SI techniques and the baseline).
    """
    x = np.asarray(x, float)
    if technique == "lowpass":
        return lowpass_baseline(x, fs), None
    x5 = resample(x, fs, MODEL_FS)
    H, used = frame_rtfs(technique, si_rtf, sd_rtfs, n_frames(len(x5)), labels, alpha, rng)
    y5 = simulate_inear_5k(x5, H)
    return resample(y5, MODEL_FS, fs, n_out=len(x)), used
