"""Fidelity measures of a simulated in-ear signal against a recorded one (pure DSP).

All measures use a 16 kHz STFT with 512-sample frames (32 ms) and 50 % overlap, periodic
sqrt-Hann analysis, like the downstream system in the paper (Sec. V-B), and are restricted to
**speech-active frames**: frames whose outer-microphone energy lies within ``ACTIVE_RANGE_DB``
of the utterance's loudest frame.

- Log-spectral distance (LSD), dB: per active frame the RMS over the band's bins of
  ``10 log10(P_rec / P_sim)``, then the mean over frames; over the model band ``BAND_HZ`` (the
  paper's 5 kHz models) and over the full band ``FULL_BAND_HZ`` (with the high band, issue #13).
  The model band ends at the 5 kHz path's pass-band edge (:data:`augment.dsp.resample.PASS_HZ`,
  2.3 kHz), below the transition band of the 16 → 5 → 16 kHz chain (issue #8): a perfect model
  scores ≤ 0.3 dB there (``tests/test_realism.py``), where up to 2.5 kHz it scored 2.0 dB for the
  resampler's roll-off alone.
- Octave-band level error, dB: per octave band, ``10 log10`` of the simulated over the recorded
  energy summed over the band's bins and the active frames (positive = simulation too loud);
  standard octaves 63 Hz … 8 kHz, the 8 kHz band cut at the Nyquist frequency (5.66–8 kHz).
- Magnitude-squared coherence (MSC) between simulated and recorded in-ear signals, averaged over
  the band's bins, from the same frames (Welch-style over the active frames).
- Outer↔in-ear MSC (the coherence a trainer sees between its two inputs): the same estimate
  between the outer signal and an in-ear signal (simulated, or recorded for the reference), over
  the model band and per octave band (issue #8).
"""

from __future__ import annotations

import numpy as np

from augment.constants import AUDIO_FS
from .resample import PASS_HZ
from .stft import wola_analysis

BAND_HZ = (50.0, PASS_HZ)  # Hz, model band of LSD and MSC: below the 5 kHz chain's transition band
FULL_BAND_HZ = (50.0, 8000.0)  # Hz, band of the full-band LSD (up to the 16 kHz Nyquist frequency)
ACTIVE_RANGE_DB = 40.0  # dB below the loudest frame that still counts as speech-active
OCTAVE_CENTRES_HZ = (63.0, 125.0, 250.0, 500.0, 1000.0, 2000.0, 4000.0, 8000.0)
FRAME = 512
HOP = 256
EPS = 1e-12


def _spectra(x: np.ndarray) -> np.ndarray:
    return wola_analysis(np.asarray(x, float), FRAME, HOP)


def active_frames(outer: np.ndarray, range_db: float = ACTIVE_RANGE_DB) -> np.ndarray:
    """Speech-active frames of the outer signal, shape (L,) bool."""
    e = np.sum(np.abs(_spectra(outer)) ** 2, axis=0)
    level = 10 * np.log10(e + EPS)
    return level > level.max() - range_db


def _band(fs: int, band: tuple[float, float]) -> np.ndarray:
    f = np.fft.rfftfreq(FRAME, 1.0 / fs)
    return (f >= band[0]) & (f <= band[1])


def log_spectral_distance(recorded, simulated, outer, fs: int = AUDIO_FS, band=BAND_HZ) -> float:
    """Mean LSD in dB over speech-active frames within ``band`` (see module docstring)."""
    R, S = _spectra(recorded), _spectra(simulated)
    act = active_frames(outer)
    b = _band(fs, band)
    d = 10 * np.log10((np.abs(R[b][:, act]) ** 2 + EPS) / (np.abs(S[b][:, act]) ** 2 + EPS))
    return float(np.mean(np.sqrt(np.mean(d**2, axis=0))))


def octave_level_errors(recorded, simulated, outer, fs: int = AUDIO_FS, centres=OCTAVE_CENTRES_HZ) -> dict:
    """Level error in dB per octave band ``{centre_hz: dB}`` (simulated re recorded)."""
    R, S = _spectra(recorded), _spectra(simulated)
    act = active_frames(outer)
    f = np.fft.rfftfreq(FRAME, 1.0 / fs)
    out = {}
    for c in centres:
        b = (f >= c / np.sqrt(2)) & (f < c * np.sqrt(2))
        if not b.any():
            continue
        er = np.sum(np.abs(R[b][:, act]) ** 2) + EPS
        es = np.sum(np.abs(S[b][:, act]) ** 2) + EPS
        out[float(c)] = float(10 * np.log10(es / er))
    return out


def coherence(recorded, simulated, outer, fs: int = AUDIO_FS, band=BAND_HZ) -> float:
    """Mean magnitude-squared coherence over ``band`` from the speech-active frames."""
    R, S = _spectra(recorded), _spectra(simulated)
    act = active_frames(outer)
    b = _band(fs, band)
    R, S = R[b][:, act], S[b][:, act]
    num = np.abs(np.sum(R * np.conj(S), axis=1)) ** 2
    den = np.sum(np.abs(R) ** 2, axis=1) * np.sum(np.abs(S) ** 2, axis=1) + EPS
    return float(np.mean(num / den))


def octave_coherence(a, b, outer, fs: int = AUDIO_FS, centres=OCTAVE_CENTRES_HZ) -> dict:
    """MSC between ``a`` and ``b`` per octave band ``{centre_hz: MSC}`` (mean over the band's bins),
    from the speech-active frames of ``outer``."""
    A, B = _spectra(a), _spectra(b)
    act = active_frames(outer)
    f = np.fft.rfftfreq(FRAME, 1.0 / fs)
    A, B = A[:, act], B[:, act]
    msc = np.abs(np.sum(A * np.conj(B), axis=1)) ** 2 / (
        np.sum(np.abs(A) ** 2, axis=1) * np.sum(np.abs(B) ** 2, axis=1) + EPS)
    out = {}
    for c in centres:
        band = (f >= c / np.sqrt(2)) & (f < c * np.sqrt(2))
        if band.any():
            out[float(c)] = float(np.mean(msc[band]))
    return out


def fidelity(recorded, simulated, outer, fs: int = AUDIO_FS) -> dict:
    """All measures of one utterance: ``{"lsd_db", "lsd_full_db", "msc", "octave_error_db",
    "msc_outer", "msc_outer_octave"}`` (the last two: outer↔simulated in-ear MSC)."""
    return {
        "lsd_db": log_spectral_distance(recorded, simulated, outer, fs),
        "lsd_full_db": log_spectral_distance(recorded, simulated, outer, fs, FULL_BAND_HZ),
        "msc": coherence(recorded, simulated, outer, fs),
        "octave_error_db": octave_level_errors(recorded, simulated, outer, fs),
        "msc_outer": coherence(outer, simulated, outer, fs),
        "msc_outer_octave": octave_coherence(outer, simulated, outer, fs),
    }
