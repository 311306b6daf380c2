"""HRIR sets and the device transfer functions derived from them (arrays in, arrays out).

An :class:`HRIRSet` is what a SOFA file holds (:mod:`augment.io.sofa` reads and writes it);
a :class:`DeviceHRIRs` is the pair of outer / in-ear paths per direction that the
spatialization (:mod:`augment.dsp.spatial`) filters noise with (paper Sec. IV-B)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from augment.constants import (
    AUDIO_FS,
    DIRECTION_STEP_DEG,
    N_DIRECTIONS,
)
from augment.errors import SofaError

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

    def spectra(self, n_fft: int, dtype=np.complex128) -> np.ndarray:
        """(2, D, n_fft // 2 + 1) rfft of :attr:`stacked` zero-padded to ``n_fft``, as ``dtype``
        (computed in double precision; cached, read-only)."""
        n_fft = int(n_fft)
        if n_fft < self.n_taps:
            raise ValueError(f"n_fft {n_fft} is shorter than the IRs ({self.n_taps} taps)")
        key = (n_fft, np.dtype(dtype).str)
        out = self._spectra.get(key)
        if out is None:
            if len(self._spectra) >= 4:  # a few segment lengths at most
                self._spectra.clear()
            out = np.fft.rfft(self.stacked, n=n_fft, axis=-1).astype(dtype)
            out.setflags(write=False)
            self._spectra[key] = out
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
      Calibration of g (docs/stages.md "Spatialize", ``bench/noise_coherence.py``): with 0.5, a fixed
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


def check_ir(ir: np.ndarray, what: str) -> None:
    """Raise :class:`SofaError` (message starting with ``what``) unless ``ir`` is a finite
    (M, R, N) array with M, R, N > 0."""
    if ir.ndim != 3:
        raise SofaError(f"{what} must have shape (M, R, N), got {ir.shape}")
    for size, name in zip(ir.shape, ("directions (M = 0)", "receivers (R = 0)", "taps (N = 0)")):
        if size == 0:
            raise SofaError(f"{what} has zero {name}")
    if not np.all(np.isfinite(ir)):
        raise SofaError(f"{what} contains {int(np.count_nonzero(~np.isfinite(ir)))} NaN/inf values")

@dataclass(frozen=True, eq=False)
class HRIRSet:
    """Head-related (or device-related) impulse responses of one listener.

    Attributes
    ----------
    ir : (M, R, N) float64, M directions, R receivers, N taps. Read-only array.
    fs : int, sampling rate in Hz.
    azimuth_deg : (M,) float64 in [0, 360), counter-clockwise from the front (SOFA).
    elevation_deg : (M,) float64 in [-90, 90].
    distance_m : (M,) float64.
    receivers : tuple of R names (e.g. ``("left", "right")``).
    source : where the set came from (file path, or a description for synthetic sets).
    meta : free-form metadata (SOFA global attributes and the like).
    """

    ir: np.ndarray
    fs: int
    azimuth_deg: np.ndarray
    elevation_deg: np.ndarray
    distance_m: np.ndarray
    receivers: tuple[str, ...]
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        ir = np.array(self.ir, dtype=np.float64)
        check_ir(ir, f"{self.source or 'HRIRSet'}: impulse responses")
        m, r, n = ir.shape
        fs = int(round(float(self.fs)))
        if fs <= 0 or abs(fs - float(self.fs)) > 1e-6:
            raise SofaError(f"{self.source or 'HRIRSet'}: sampling rate must be a positive integer, got {self.fs}")
        arrays = {}
        for name in ("azimuth_deg", "elevation_deg", "distance_m"):
            a = np.array(getattr(self, name), dtype=np.float64).reshape(-1)
            if a.shape != (m,):
                raise SofaError(f"{self.source or 'HRIRSet'}: {name} must have shape ({m},), got {a.shape}")
            arrays[name] = a
        arrays["azimuth_deg"] = np.mod(arrays["azimuth_deg"], 360.0)
        arrays["azimuth_deg"][arrays["azimuth_deg"] >= 360.0] = 0.0  # mod of tiny negatives
        receivers = tuple(str(s) for s in self.receivers)
        if len(receivers) != r:
            raise SofaError(f"{self.source or 'HRIRSet'}: {len(receivers)} receiver names for R = {r}")
        ir.setflags(write=False)
        for a in arrays.values():
            a.setflags(write=False)
        object.__setattr__(self, "ir", ir)
        object.__setattr__(self, "fs", fs)
        object.__setattr__(self, "receivers", receivers)
        object.__setattr__(self, "meta", dict(self.meta))
        for k, a in arrays.items():
            object.__setattr__(self, k, a)

    @property
    def n_directions(self) -> int:
        return self.ir.shape[0]

    @property
    def n_taps(self) -> int:
        return self.ir.shape[2]

    def subset(self, indices) -> HRIRSet:
        """The set restricted to the given direction indices, shape (len(indices), R, N)."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        return HRIRSet(
            ir=self.ir[idx],
            fs=self.fs,
            azimuth_deg=self.azimuth_deg[idx],
            elevation_deg=self.elevation_deg[idx],
            distance_m=self.distance_m[idx],
            receivers=self.receivers,
            source=self.source,
            meta={**self.meta, "subset_of_indices": [int(i) for i in idx]},
        )

# --------------------------------------------------------------------------------------------
# resampling and direction selection
# --------------------------------------------------------------------------------------------


def resample_hrirs(hrirs: HRIRSet, fs_out: int) -> HRIRSet:
    """Resample every IR to ``fs_out`` with ``scipy.signal.resample_poly`` (exact ratio).

    ratio = fs_out / fs reduced by their gcd (48 k -> 16 k: up 1, down 3; 44.1 k -> 16 k: up 160,
    down 441). Taps: ceil(N * up / down). The result is multiplied by fs / fs_out so that the
    *transfer function* is kept (an IR is a filter, not a waveform: a unit impulse at 48 kHz, a
    flat 0 dB filter, must stay a flat 0 dB filter at 16 kHz; plain ``resample_poly`` would give
    -9.5 dB). So the power gain for any signal band-limited below the new Nyquist frequency is
    unchanged; content above fs_out / 2 is removed by the anti-aliasing filter.
    """
    from scipy.signal import resample_poly

    fs_out = int(fs_out)
    if fs_out <= 0:
        raise ValueError(f"fs_out must be positive, got {fs_out}")
    if fs_out == hrirs.fs:
        return hrirs
    g = math.gcd(hrirs.fs, fs_out)
    up, down = fs_out // g, hrirs.fs // g
    ir = resample_poly(hrirs.ir, up, down, axis=-1) * (hrirs.fs / fs_out)
    return HRIRSet(
        ir=ir,
        fs=fs_out,
        azimuth_deg=hrirs.azimuth_deg,
        elevation_deg=hrirs.elevation_deg,
        distance_m=hrirs.distance_m,
        receivers=hrirs.receivers,
        source=hrirs.source,
        meta={**hrirs.meta, "resampled_from_hz": hrirs.fs},
    )

def great_circle_deg(az1, el1, az2, el2) -> np.ndarray:
    """Great-circle angle in degrees between directions (broadcasting, all inputs in degrees)."""
    a1, e1, a2, e2 = (np.radians(np.asarray(v, dtype=np.float64)) for v in (az1, el1, az2, el2))
    c = np.sin(e1) * np.sin(e2) + np.cos(e1) * np.cos(e2) * np.cos(a1 - a2)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))

def select_directions(
    hrirs: HRIRSet,
    n: int = N_DIRECTIONS,
    step_deg: float = DIRECTION_STEP_DEG,
    *,
    max_deviation_deg: float = 30.0,
) -> np.ndarray:
    """Indices of the measured directions nearest to the paper's horizontal targets.

    Paper Sec. V-A-4: 8 directions in 45 degree steps on the horizontal plane. Targets are
    azimuth ``k * step_deg`` (k = 0 .. n-1), elevation 0; for each, the measured direction with
    the smallest great-circle angle is taken (ties: the lowest index). Distance is ignored.

    Returns
    -------
    (n,) int64 indices into ``hrirs.ir``.

    Raises
    ------
    SofaError if the nearest direction of some target is more than ``max_deviation_deg`` away
    (e.g. a set without horizontal directions), naming the source and the target.
    """
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    targets = np.arange(n) * float(step_deg)
    d = great_circle_deg(
        targets[:, None], 0.0, hrirs.azimuth_deg[None, :], hrirs.elevation_deg[None, :]
    )  # (n, M)
    idx = np.argmin(d, axis=1)
    dev = d[np.arange(n), idx]
    worst = int(np.argmax(dev))
    if dev[worst] > max_deviation_deg:
        raise SofaError(
            f"{hrirs.source or 'HRIRSet'}: no measured direction within {max_deviation_deg:g} deg of "
            f"azimuth {targets[worst]:g} deg on the horizontal plane (nearest is {dev[worst]:.1f} deg "
            f"away, at azimuth {hrirs.azimuth_deg[idx[worst]]:.1f}, elevation "
            f"{hrirs.elevation_deg[idx[worst]]:.1f})"
        )
    return idx.astype(np.int64)
