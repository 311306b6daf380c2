"""The in-ear channel of the comparison world (augment/recipes/compare_world.py): pure arrays.

Generative model, per 16 kHz STFT frame ``l`` (256-sample sqrt-Hann frames, hop 128) and bin ``k``
with the articulation class ``c(l)`` of the phoneme at the frame centre::

    Y_i(k, l) = H_{t,c(l)}(f_k) X(k, l) (1 + sqrt(q_t(f_k)) z(k, l)),   z ~ CN(0, 1) i.i.d.

    H_{t,c}(f) = [1 + (g - 1) / (1 + (f / f0)^2)]                          low-frequency boost
                 * [h + (1 - h) / sqrt(1 + (f / (fc r_c))^12)]               low pass with a floor h
                 * exp(-j 2 pi f tau)                                        delay
    q_t(f)    = 10^((q0 + s log2(max(f, 63) / 125)) / 10)                   incoherent / coherent power

``g = 10^((G_t + dG_c) / 20)``, ``fc``, ``tau``, ``h`` = 10^(-D_t / 20) (D_t: dB of the floor below
the pass band, so the in-ear channel keeps energy above 2.5 kHz) are the talker's; ``dG_c``,
``r_c`` the class's. The multiplicative ``z`` makes the channel partially coherent with the outer
microphone: the expected magnitude-squared coherence of the own-voice parts in a band where
``H`` is constant is ``1 / (1 + q_t(f))``, falling with frequency (``s > 0``), as in the recorded
TAPS pairs (docs/stages.md: octave-band MSC 0.06-0.50, 63 Hz-2 kHz); with ``H`` changing with the
phonemes it is lower still. Body noise (low-passed Gaussian noise) and a microphone noise floor
are added by :func:`world_inear`.

Nothing here reads or writes files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, sosfilt

from augment.constants import AUDIO_FS
from augment.dsp.stft import wola_analysis, wola_synthesis

WORLD_FRAME = 256  # samples at 16 kHz, STFT frame of the world's channel
WORLD_HOP = 128  # samples
WORLD_CLASSES = ("silence", "vowel", "nasal", "approximant", "fricative", "plosive")
# class -> (extra low-frequency gain dG_c in dB, factor r_c on the talker's cut-off)
WORLD_CLASS_MODIFIERS = {
    "silence": (0.0, 1.0),
    "vowel": (2.0, 1.0),
    "nasal": (6.0, 0.8),
    "approximant": (3.0, 0.9),
    "fricative": (-6.0, 1.3),
    "plosive": (-2.0, 1.1),
}


@dataclass(frozen=True)
class WorldTalker:
    """One talker's in-ear channel parameters (module docstring)."""

    lf_gain_db: float  # dB, G_t
    lf_corner_hz: float  # Hz, f0
    cutoff_hz: float  # Hz, fc
    floor_db: float  # dB, D_t: the high-frequency floor below the pass band
    delay_ms: float  # ms, tau
    incoherent_db_125: float  # dB, q0: incoherent / coherent own-voice power at 125 Hz
    incoherent_slope_db: float  # dB per octave, s
    body_noise_db: float  # dB re the active speech power of the outer signal
    mic_noise_dbfs: float  # dBFS, white noise floor of the in-ear microphone


def draw_world_talker(rng: np.random.Generator) -> WorldTalker:
    """A talker's parameters from ``rng`` (seeded by the caller from the world seed and talker id)."""
    return WorldTalker(
        lf_gain_db=float(rng.uniform(8.0, 14.0)),
        lf_corner_hz=float(rng.uniform(400.0, 700.0)),
        cutoff_hz=float(rng.uniform(1300.0, 2000.0)),
        floor_db=float(rng.uniform(18.0, 26.0)),
        delay_ms=float(rng.uniform(0.2, 0.4)),
        incoherent_db_125=float(rng.uniform(-4.0, 0.0)),
        incoherent_slope_db=float(rng.uniform(1.5, 2.5)),
        body_noise_db=float(rng.uniform(-40.0, -30.0)),
        mic_noise_dbfs=float(rng.uniform(-72.0, -66.0)),
    )


def world_transfer(p: WorldTalker, cls: str, freqs_hz: np.ndarray) -> np.ndarray:
    """``H_{t,c}(f)`` (complex, shape of ``freqs_hz``) of talker ``p`` and class ``cls``."""
    dg, rc = WORLD_CLASS_MODIFIERS[cls]
    g = 10.0 ** ((p.lf_gain_db + dg) / 20.0)
    f = np.asarray(freqs_hz, float)
    h = 10.0 ** (-p.floor_db / 20.0)
    boost = 1.0 + (g - 1.0) / (1.0 + (f / p.lf_corner_hz) ** 2)
    lowpass = h + (1.0 - h) / np.sqrt(1.0 + (f / (p.cutoff_hz * rc)) ** 12)
    return boost * lowpass * np.exp(-2j * np.pi * f * p.delay_ms * 1e-3)


def incoherent_ratio(p: WorldTalker, freqs_hz: np.ndarray) -> np.ndarray:
    """``q_t(f)``: incoherent over coherent own-voice power per frequency (linear, shape of freqs)."""
    f = np.maximum(np.asarray(freqs_hz, float), 63.0)
    return 10.0 ** ((p.incoherent_db_125 + p.incoherent_slope_db * np.log2(f / 125.0)) / 10.0)


def world_own_voice_inear(outer: np.ndarray, classes, p: WorldTalker, rng: np.random.Generator,
                          fs: int = AUDIO_FS) -> np.ndarray:
    """The in-ear own voice (N,) of the outer own voice ``outer`` (N,) at ``fs`` = 16 kHz.

    ``classes``: the articulation class of each frame (hop :data:`WORLD_HOP`, frames as in
    :func:`augment.dsp.stft.wola_analysis`); ``rng`` draws ``z``. No noise is added here.
    """
    X = wola_analysis(np.asarray(outer, np.float64), WORLD_FRAME, WORLD_HOP)  # (K, L)
    if len(classes) != X.shape[1]:
        raise ValueError(f"{len(classes)} frame classes for {X.shape[1]} frames")
    freqs = np.fft.rfftfreq(WORLD_FRAME, 1.0 / fs)
    table = {c: world_transfer(p, c, freqs) for c in WORLD_CLASSES}
    H = np.stack([table[c] for c in classes], axis=1)
    q = np.sqrt(incoherent_ratio(p, freqs))[:, None]
    z = (rng.standard_normal(X.shape) + 1j * rng.standard_normal(X.shape)) / np.sqrt(2.0)
    return wola_synthesis(H * X * (1.0 + q * z), len(outer), WORLD_FRAME, WORLD_HOP)


def world_inear(outer: np.ndarray, classes, p: WorldTalker, rng: np.random.Generator,
                fs: int = AUDIO_FS) -> np.ndarray:
    """The recorded in-ear signal (N,): :func:`world_own_voice_inear` plus body noise (Gaussian,
    4th-order low pass at 300 Hz, ``body_noise_db`` below the outer signal's active power) and
    the microphone's white noise floor (``mic_noise_dbfs``)."""
    outer = np.asarray(outer, np.float64)
    y = world_own_voice_inear(outer, classes, p, rng, fs)
    sos = butter(4, 300.0, btype="low", fs=fs, output="sos")
    u = sosfilt(sos, rng.standard_normal(len(outer)))
    active = outer[np.abs(outer) > 1e-3]
    p_speech = float(np.mean(active ** 2)) if active.size else 1e-6
    u *= np.sqrt(p_speech * 10 ** (p.body_noise_db / 10) / max(float(np.mean(u ** 2)), 1e-20))
    return y + u + rng.standard_normal(len(outer)) * 10 ** (p.mic_noise_dbfs / 20)
