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
Cost: one batched rfft of the D copies and one batched irfft for both microphones of length N
(the IR spectra cached per device, shared with the point source) plus a short correction of the
first L - 1 outputs (one small batched FFT). ``"circular_shifts"`` is the earlier reading of the paper (above).
The point source is the same in both.

Derived in-ear path of head-only HRIR sets (beyond the paper, issue #8): see
:func:`device_from_head_hrirs`; ``[spatial] derived_inear = "leakage"`` (default, direction
dependent) or ``"insertion_loss"`` (the outer path times one filter, as before).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .constants import (
    AUDIO_FS,
    DIRECTION_STEP_DEG,
    N_DIRECTIONS,
    P_POINT_SOURCE,
    SEGMENT_SECONDS,
    WHITE_NOISE_MAX_DB,
)
from .io.sofa import HRIRSet, resample_hrirs, select_directions

__all__ = [
    "DeviceHRIRs",
    "DEFAULT_INSERTION_LOSS_DB",
    "CONTRALATERAL_SHARE",
    "DERIVED_INEAR_MODELS",
    "DIFFUSE_COPIES",
    "pseudo_diffuse_noise_from_file",
    "insertion_loss_db",
    "design_insertion_loss_fir",
    "device_from_head_hrirs",
    "device_from_receivers",
    "point_source_noise",
    "pseudo_diffuse_noise",
    "spatialize",
    "draw_spatial_mode",
    "draw_white_noise_level_db",
    "add_white_noise",
    "white_noise_table",
]

#: Passive attenuation (insertion loss) of an occluding, closed-vent in-ear earpiece, as
#: (frequency Hz, gain dB) breakpoints, interpolated linearly in dB over log frequency and held
#: constant outside. See ``insertion_loss_db`` for the rationale.
DEFAULT_INSERTION_LOSS_DB: tuple[tuple[float, float], ...] = (
    (0.0, -5.0),
    (200.0, -5.0),
    (500.0, -10.0),
    (1000.0, -20.0),
    (2000.0, -30.0),
    (8000.0, -30.0),
)

#: In-ear path models for head-only HRIR sets (:func:`device_from_head_hrirs`): "leakage" (default,
#: direction dependent, issue #8) and "insertion_loss" (outer path times one filter, before #8).
DERIVED_INEAR_MODELS = ("leakage", "insertion_loss")
#: "leakage": amplitude of the path excited at the contralateral ear re the ipsilateral one (0.5 =
#: -6 dB), calibrated to a published direction dependence of an in-ear device's outer-microphone
#: -> ear-canal path (see :func:`device_from_head_hrirs`).
CONTRALATERAL_SHARE = 0.5
#: Pseudo-diffuse copies: "file_offsets" (default, issue #8: each direction its own part of the
#: noise file) or "circular_shifts" (circular shifts of one crop, before #8).
DIFFUSE_COPIES = ("file_offsets", "circular_shifts")


# --------------------------------------------------------------------------------------------
# device transfer functions
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class DeviceHRIRs:
    """Device impulse responses for the D selected directions (paper Sec. V-A-4).

    Attributes
    ----------
    outer : (D, N) IRs loudspeaker -> outer microphone.
    inear : (D, N) IRs loudspeaker -> in-ear microphone (same N; shorter inputs are zero-padded).
    azimuth_deg : (D,) direction azimuths (SOFA convention, [0, 360)).
    inear_derived : True when ``inear`` was derived from ``outer`` with an insertion-loss filter
        (``device_from_head_hrirs``), False for measured device receivers.
    meta : provenance (source set, receivers, selected indices, insertion-loss curve ...).
    fs : sampling rate in Hz (``AUDIO_FS`` = 16 kHz for training data).
    """

    outer: np.ndarray
    inear: np.ndarray
    azimuth_deg: np.ndarray
    inear_derived: bool
    meta: dict[str, Any] = field(default_factory=dict)
    fs: int = AUDIO_FS

    def __post_init__(self) -> None:
        outer = np.atleast_2d(np.asarray(self.outer, dtype=np.float64))
        inear = np.atleast_2d(np.asarray(self.inear, dtype=np.float64))
        if outer.ndim != 2 or inear.ndim != 2 or outer.shape[0] != inear.shape[0]:
            raise ValueError(f"outer and inear must be (D, N) with the same D, got {outer.shape}, {inear.shape}")
        if outer.shape[0] == 0 or outer.shape[1] == 0 or inear.shape[1] == 0:
            raise ValueError(f"empty device IRs: outer {outer.shape}, inear {inear.shape}")
        if not (np.all(np.isfinite(outer)) and np.all(np.isfinite(inear))):
            raise ValueError("device IRs contain NaN/inf")
        n = max(outer.shape[1], inear.shape[1])
        outer = np.pad(outer, ((0, 0), (0, n - outer.shape[1])))
        inear = np.pad(inear, ((0, 0), (0, n - inear.shape[1])))
        az = np.asarray(self.azimuth_deg, dtype=np.float64).reshape(-1)
        if az.shape != (outer.shape[0],):
            raise ValueError(f"azimuth_deg must have shape ({outer.shape[0]},), got {az.shape}")
        for a in (outer, inear, az):
            a.setflags(write=False)
        object.__setattr__(self, "outer", outer)
        object.__setattr__(self, "inear", inear)
        object.__setattr__(self, "azimuth_deg", az)
        object.__setattr__(self, "inear_derived", bool(self.inear_derived))
        object.__setattr__(self, "meta", dict(self.meta))
        object.__setattr__(self, "fs", int(self.fs))
        object.__setattr__(self, "_spectra", {})

    def spectra(self, n_fft: int) -> np.ndarray:
        """(2, D, n_fft // 2 + 1) rfft of :attr:`stacked` zero-padded to ``n_fft`` (cached, read-only)."""
        n_fft = int(n_fft)
        if n_fft < self.n_taps:
            raise ValueError(f"n_fft {n_fft} is shorter than the IRs ({self.n_taps} taps)")
        out = self._spectra.get(n_fft)
        if out is None:
            if len(self._spectra) >= 4:  # a few segment lengths at most
                self._spectra.clear()
            out = np.fft.rfft(self.stacked, n=n_fft, axis=-1)
            out.setflags(write=False)
            self._spectra[n_fft] = out
        return out

    @property
    def n_directions(self) -> int:
        return self.outer.shape[0]

    @property
    def n_taps(self) -> int:
        return self.outer.shape[1]

    @property
    def stacked(self) -> np.ndarray:
        """(2, D, N): outer (index 0) and in-ear (index 1) IRs."""
        return np.stack([self.outer, self.inear])


def insertion_loss_db(freqs_hz, breakpoints: Sequence[tuple[float, float]] = DEFAULT_INSERTION_LOSS_DB) -> np.ndarray:
    """Insertion-loss gain in dB at ``freqs_hz`` (shape of ``freqs_hz``), negative = attenuation.

    The default curve models the passive attenuation of an occluding, closed-vent in-ear earpiece
    between the outer (concha) microphone and the in-ear microphone: about -5 dB up to 200 Hz,
    -10 dB at 500 Hz, -20 dB at 1 kHz and -30 dB from 2 kHz up. Rationale: at low frequencies
    sound reaches the occluded ear canal through leaks around the seal / the vent and through
    the earpiece body, so passive attenuation is small; above 1-2 kHz the shell blocks the canal
    and attenuation of closed in-ear devices and earplugs typically reaches 25-35 dB (e.g. the
    closed-vent Hearpiece used in the paper, Denk et al. 2019; earplug attenuation data of the
    ISO 4869 kind). It is a modelling assumption for toy / head-only HRTF sets, not a
    measurement; pass measured breakpoints or a measured FIR where they exist. Interpolation is
    linear in dB over log2 frequency (frequencies below 1 Hz are treated as 1 Hz), constant
    beyond the first and last breakpoint.
    """
    bp = np.asarray(breakpoints, dtype=np.float64)
    if bp.ndim != 2 or bp.shape[1] != 2 or bp.shape[0] < 1:
        raise ValueError(f"breakpoints must be (K, 2) (frequency Hz, gain dB), got shape {bp.shape}")
    if np.any(np.diff(bp[:, 0]) < 0):
        raise ValueError("breakpoint frequencies must be non-decreasing")
    lf = np.log2(np.maximum(np.asarray(freqs_hz, dtype=np.float64), 1.0))
    return np.interp(lf, np.log2(np.maximum(bp[:, 0], 1.0)), bp[:, 1])


def design_insertion_loss_fir(
    breakpoints: Sequence[tuple[float, float]] = DEFAULT_INSERTION_LOSS_DB,
    fs: int = AUDIO_FS,
    n_taps: int = 64,
) -> np.ndarray:
    """Minimum-phase FIR (n_taps,) whose magnitude follows ``insertion_loss_db(breakpoints)``.

    Design: a linear-phase FIR of length 2 n_taps - 1 for the *squared* magnitude
    (``scipy.signal.firwin2``, Hann window), converted with ``scipy.signal.minimum_phase``
    (homomorphic, ``half=True``), which returns n_taps taps with the square root of that
    magnitude, i.e. the target curve (within about 1 dB for 64 taps at 16 kHz). Minimum phase
    adds no bulk delay, so the derived in-ear IR is not artificially delayed against the outer one
    (a linear-phase design would delay it by (n_taps - 1) / 2 samples).
    """
    from scipy.signal import firwin2, minimum_phase

    n_taps = int(n_taps)
    if n_taps < 4:
        raise ValueError(f"n_taps must be >= 4, got {n_taps}")
    grid = np.linspace(0.0, fs / 2.0, 1025)
    target_power = 10.0 ** (2.0 * insertion_loss_db(grid, breakpoints) / 20.0)
    h_lin = firwin2(2 * n_taps - 1, grid, target_power, fs=fs, window="hann")
    return minimum_phase(h_lin, method="homomorphic", n_fft=max(8192, 16 * n_taps), half=True)


def _receiver_index(hrirs: HRIRSet, receiver: int | str) -> int:
    if isinstance(receiver, str):
        if receiver not in hrirs.receivers:
            raise ValueError(f"{hrirs.source}: no receiver {receiver!r} (have {hrirs.receivers})")
        return hrirs.receivers.index(receiver)
    r = int(receiver)
    if not 0 <= r < len(hrirs.receivers):
        raise ValueError(f"{hrirs.source}: receiver index {r} out of range (R = {len(hrirs.receivers)})")
    return r


def _selected(hrirs: HRIRSet, fs: int, n: int, step_deg: float, max_deviation_deg: float):
    h = resample_hrirs(hrirs, fs)
    idx = select_directions(h, n=n, step_deg=step_deg, max_deviation_deg=max_deviation_deg)
    return h, idx


def _device_meta(hrirs: HRIRSet, h: HRIRSet, idx, outer: str, inear: str | None, **extra) -> dict:
    """Provenance of a device set: source, receivers, selected directions."""
    return {
        "source": hrirs.source,
        "outer_receiver": outer,
        "inear_receiver": inear,
        "selected_indices": [int(i) for i in idx],
        "elevation_deg": [float(e) for e in h.elevation_deg[idx]],
        **extra,
    }


def _contralateral_index(hrirs: HRIRSet, r: int) -> int:
    """The other ear of a head set: "left" <-> "right" by name, else the other of two receivers."""
    names = [str(n).lower() for n in hrirs.receivers]
    if names[r] in ("left", "right") and {"left", "right"} <= set(names):
        return names.index("right" if names[r] == "left" else "left")
    if len(names) == 2:
        return 1 - r
    raise ValueError(
        f"{hrirs.source}: cannot tell the contralateral ear among receivers {hrirs.receivers} for the "
        f"leakage in-ear model; name the receivers left/right or set [spatial] derived_inear = \"insertion_loss\""
    )


def _min_phase_fir(grid_hz: np.ndarray, gain: np.ndarray, fs: int, n_taps: int) -> np.ndarray:
    """Minimum-phase FIR (n_taps,) with magnitude ``gain`` (linear) on ``grid_hz`` (0 ... fs/2):
    the design of :func:`design_insertion_loss_fir` for an arbitrary magnitude."""
    from scipy.signal import firwin2, minimum_phase

    h_lin = firwin2(2 * n_taps - 1, grid_hz, np.asarray(gain, float) ** 2, fs=fs, window="hann")
    return minimum_phase(h_lin, method="homomorphic", n_fft=max(8192, 16 * n_taps), half=True)


def device_from_head_hrirs(
    hrirs: HRIRSet,
    outer_receiver: int | str = 0,
    insertion_loss: Sequence[tuple[float, float]] | np.ndarray = DEFAULT_INSERTION_LOSS_DB,
    *,
    fs: int = AUDIO_FS,
    n_directions: int = N_DIRECTIONS,
    step_deg: float = DIRECTION_STEP_DEG,
    max_deviation_deg: float = 30.0,
    il_taps: int = 64,
    model: str = "leakage",
    contralateral_share: float = CONTRALATERAL_SHARE,
) -> DeviceHRIRs:
    """Device IRs from a head-only HRIR set: one ear = outer mic, in-ear mic derived from it.

    Steps: resample to ``fs`` (``resample_hrirs``), pick the paper's 8 horizontal directions
    (``select_directions``), take receiver ``outer_receiver`` as the outer microphone ``o_d`` and
    derive the in-ear microphone (linear convolutions, so N grows by ``il_taps - 1``; ``outer`` is
    zero-padded to the same length):

    * ``model = "insertion_loss"`` (before issue #8): ``inear_d = o_d * h_il``, ``h_il`` the
      minimum-phase insertion-loss FIR of ``design_insertion_loss_fir`` (curve:
      ``insertion_loss_db``), or, when ``insertion_loss`` is a 1-D array, that FIR itself (at
      ``fs``). The outer IR times one fixed filter: outer and in-ear noise are fully coherent for
      point *and* pseudo-diffuse noise; only the white in-ear noise lowers their coherence.
    * ``model = "leakage"`` (default; beyond the paper, issue #8): two paths into the occluded
      canal, ``inear_d = (o_d + g c_d) * h_lk``, with ``c_d`` the contralateral ear's IR and
      ``g = contralateral_share`` (0.5, -6 dB). The first is the leakage through and around the
      earpiece (vent, seal, housing) excited at the ear itself; the second stands for what reaches
      the canal excited elsewhere on the head (bone and tissue conduction, leaks away from the
      microphone), which the contralateral ear's response represents: its share and its delay re
      the outer microphone follow the head's level and time differences, so the outer -> in-ear
      relation depends on the direction and pseudo-diffuse noise is less coherent between the
      microphones than a point source. ``h_lk`` is the minimum-phase FIR of the insertion-loss
      curve divided by the diffuse-field gain of ``o + g c``, ``sqrt(sum_d |o_d + g c_d|^2 /
      sum_d |o_d|^2)`` over the selected directions, so that the in-ear level of diffuse noise
      follows the insertion-loss curve (point sources deviate from it by direction).
      Calibration of g (README "Spatialize", ``bench/noise_coherence.py``): with 0.5, a fixed
      outer -> in-ear filter fitted for the ipsilateral direction cancels >= 10 dB of the in-ear
      noise (100 Hz - 2 kHz) from -65 to +55 degrees around it, one fitted for diffuse noise from
      -100 to +85 degrees (ARI nh898; KU100 and KEMAR: +-60 and +-85 degrees), close to what was
      found for a fixed feedforward controller of an in-ear headphone (about -65 to +45 and -90
      to +90 degrees; Rivera Benois, Roden, Blau, Doclo, IEEE/ACM TASLP 30, 2022, arXiv
      2105.06894); 0.4 or 0.6 widen or narrow these by 20-40 degrees. A model, not a measurement;
      with a 1-D ``insertion_loss`` FIR the curve is that FIR's magnitude.

    Device sets with a measured in-ear receiver (``device_from_receivers``) are used as they are.

    Returns ``DeviceHRIRs`` with ``inear_derived=True``; D = n_directions.
    """
    from scipy.signal import fftconvolve

    if model not in DERIVED_INEAR_MODELS:
        raise ValueError(f"unknown in-ear model {model!r}; choose one of {', '.join(DERIVED_INEAR_MODELS)}")
    r = _receiver_index(hrirs, outer_receiver)
    h, idx = _selected(hrirs, fs, n_directions, step_deg, max_deviation_deg)
    il = np.asarray(insertion_loss, dtype=np.float64)
    if il.ndim == 1:
        h_il = il
        il_desc: Any = {"fir_taps": int(il.size)}
    else:
        h_il = design_insertion_loss_fir(il, fs=fs, n_taps=il_taps)
        il_desc = {"breakpoints_hz_db": [[float(a), float(b)] for a, b in il], "fir_taps": int(il_taps)}
    if h_il.size == 0 or not np.all(np.isfinite(h_il)):
        raise ValueError("insertion-loss FIR must be non-empty and finite")
    outer = h.ir[idx, r, :]
    extra: dict[str, Any] = {"inear_model": model}
    if model == "insertion_loss":
        inear = fftconvolve(outer, h_il[None, :], axes=-1)
    else:
        g = float(contralateral_share)
        if not (np.isfinite(g) and g >= 0.0):
            raise ValueError(f"contralateral_share must be finite and >= 0, got {contralateral_share}")
        c = _contralateral_index(hrirs, r)
        excitation = outer + g * h.ir[idx, c, :]
        n_grid = 1025
        grid = np.linspace(0.0, fs / 2.0, n_grid)
        n_fft = 2 * (n_grid - 1)
        P_o = np.sum(np.abs(np.fft.rfft(outer, n=max(n_fft, outer.shape[-1]), axis=-1)) ** 2, axis=0)
        P_e = np.sum(np.abs(np.fft.rfft(excitation, n=max(n_fft, outer.shape[-1]), axis=-1)) ** 2, axis=0)
        if P_o.size != n_grid:  # IRs longer than the grid: read the power on the grid
            f_p = np.fft.rfftfreq(max(n_fft, outer.shape[-1]), 1.0 / fs)
            P_o, P_e = np.interp(grid, f_p, P_o), np.interp(grid, f_p, P_e)
        floor = 1e-12 * max(float(P_o.max()), 1e-300)
        diffuse_gain = np.sqrt((P_e + floor) / (P_o + floor))
        if il.ndim == 1:  # a given FIR: its magnitude is the curve
            il_mag, taps = np.abs(np.fft.rfft(h_il, n=n_fft)), max(int(h_il.size), 4)
        else:
            il_mag, taps = 10.0 ** (insertion_loss_db(grid, il) / 20.0), il_taps
        h_lk = _min_phase_fir(grid, il_mag / diffuse_gain, fs, taps)
        inear = fftconvolve(excitation, h_lk[None, :], axes=-1)
        extra.update(contralateral_receiver=hrirs.receivers[c], contralateral_share=g)
    return DeviceHRIRs(
        outer=outer,
        inear=inear,
        azimuth_deg=h.azimuth_deg[idx],
        inear_derived=True,
        fs=fs,
        meta=_device_meta(hrirs, h, idx, hrirs.receivers[r], None, insertion_loss=il_desc, **extra),
    )


def device_from_receivers(
    hrirs: HRIRSet,
    outer: int | str = 0,
    inear: int | str = 1,
    *,
    fs: int = AUDIO_FS,
    n_directions: int = N_DIRECTIONS,
    step_deg: float = DIRECTION_STEP_DEG,
    max_deviation_deg: float = 30.0,
) -> DeviceHRIRs:
    """Device IRs from a set that holds both microphones as receivers (a real device set).

    Resamples to ``fs``, picks the 8 horizontal directions and takes receivers ``outer`` and
    ``inear`` (index or name). ``inear_derived=False``.
    """
    ro, ri = _receiver_index(hrirs, outer), _receiver_index(hrirs, inear)
    if ro == ri:
        raise ValueError("outer and inear must be different receivers")
    h, idx = _selected(hrirs, fs, n_directions, step_deg, max_deviation_deg)
    return DeviceHRIRs(
        outer=h.ir[idx, ro, :],
        inear=h.ir[idx, ri, :],
        azimuth_deg=h.azimuth_deg[idx],
        inear_derived=False,
        fs=fs,
        meta=_device_meta(hrirs, h, idx, hrirs.receivers[ro], hrirs.receivers[ri]),
    )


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
    # the device's cached IR spectra: one rfft of the noise, one (batched) irfft for both mics
    y = np.fft.irfft(device.spectra(n)[:, k] * np.fft.rfft(x), n=n, axis=-1)
    return y[0], y[1]


def pseudo_diffuse_noise(noise, device: DeviceHRIRs, shifts_samples) -> tuple[np.ndarray, np.ndarray]:
    """Pseudo-diffuse noise at both microphones (paper Sec. V-A-4).

    ``out_m = (1 / sqrt(D)) * sum_d roll(noise, s_d) (*) h_{m,d}`` for m in {outer, in-ear}: copy d
    of the noise is circularly delayed by ``shifts_samples[d]`` samples and filtered (circularly)
    with direction d's IRs; all D directions are used. Shifts are taken modulo N.

    Parameters: noise (N,), device with D directions, shifts_samples (D,) integers.
    Returns ``(outer (N,), inear (N,))``.
    """
    x = _check_noise(noise)
    s = np.asarray(shifts_samples)
    if s.shape != (device.n_directions,):
        raise ValueError(f"shifts_samples must have shape ({device.n_directions},), got {s.shape}")
    if not np.issubdtype(s.dtype, np.integer):
        if not np.all(np.isfinite(s)) or np.any(s != np.round(s)):
            raise ValueError("shifts_samples must be integers")
    s = np.mod(s.astype(np.int64), x.size)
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

    Computation: one rfft per copy and one irfft per microphone of length N (the point source's
    transforms; the IR spectra cached on the device), i.e. circular convolution, plus the exact
    correction of its first ``L - 1`` outputs, where the circular wrap used the part's last
    samples instead of the file's samples before it: ``c = (h * (before - last))[L-1 : 2L-2]``.

    Parameters: noise_file (M,), device with D directions and L taps (L <= N), offsets_samples
    (D,) integers (taken modulo M), n_samples N. Returns ``(outer (N,), inear (N,))``.
    """
    x = np.asarray(noise_file, dtype=np.float64)  # finiteness: checked on the output (cheaper)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"noise must be a non-empty 1-D array, got shape {x.shape}")
    m = x.size
    n = int(n_samples)
    if n <= 0:
        raise ValueError(f"n_samples must be positive, got {n}")
    o = np.asarray(offsets_samples)
    if o.shape != (device.n_directions,):
        raise ValueError(f"offsets_samples must have shape ({device.n_directions},), got {o.shape}")
    if not np.issubdtype(o.dtype, np.integer):
        if not np.all(np.isfinite(o)) or np.any(o != np.round(o)):
            raise ValueError("offsets_samples must be integers")
    o = np.mod(o.astype(np.int64), m)
    lead = device.n_taps - 1
    if lead >= n:
        raise ValueError(f"the segment ({n} samples) must be longer than the IRs ({device.n_taps} taps)")

    def part(start: int, length: int) -> np.ndarray:  # x[start : start + length], modulo m
        start %= m
        if start + length <= m:
            return x[start : start + length]
        return x[(start + np.arange(length)) % m]

    parts = np.empty((o.size, n))  # (D, N)
    before = np.empty((o.size, lead))  # (D, L - 1): the file's samples before each part
    for d, od in enumerate(o):
        parts[d] = part(int(od), n)
        before[d] = part(int(od) - lead, lead)
    X = np.fft.rfft(parts, axis=-1)  # (D, K), one batched transform
    H = device.spectra(n)  # (2, D, K), cached per device
    Y = H[:, 0] * X[0]  # (2, K): sum over the directions, both microphones at once
    for d in range(1, o.size):
        Y += H[:, d] * X[d]
    y = np.fft.irfft(Y, n=n, axis=-1)  # (2, N)
    if lead:  # the first L - 1 outputs: the file's samples before each part instead of the wrap
        E = before - parts[:, n - lead :]  # (D, L - 1)
        nc = 1 << int(np.ceil(np.log2(device.n_taps + lead - 1)))
        C = (device.spectra(nc) * np.fft.rfft(E, n=nc, axis=-1)[None]).sum(axis=1)  # (2, nc // 2 + 1)
        y[:, :lead] += np.fft.irfft(C, n=nc, axis=-1)[:, lead : 2 * lead]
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
