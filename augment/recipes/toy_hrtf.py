"""Synthetic spherical-head HRIRs for toy talkers that have no measured HRTFs.

The paper (Sec. V-A-4) spatializes noise with HRTFs measured individually for every talker
(8 horizontal directions, 45 degree steps, ~1.5 m). The toy corpus has no such measurements, so
each toy talker gets a synthetic set from the spherical-head model of

    C. P. Brown and R. O. Duda, "A structural model for binaural sound synthesis",
    IEEE Trans. Speech Audio Process. 6(5), 1998,

with the parts used here:

* per-ear delay (Woodworth-Schlosberg ray tracing on a rigid sphere of radius ``a``), with
  ``theta`` the angle between the source direction and the ear axis::

      T(theta) = -(a / c) cos(theta)          for 0 <= theta < pi/2
      T(theta) =  (a / c) (theta - pi/2)      for pi/2 <= theta <= pi

  (the interaural difference T(theta_R) - T(theta_L) is Woodworth's (a/c)(phi + sin phi));
* a first-order head-shadow filter per ear::

      H_hs(w, theta) = (1 + j alpha(theta) w / (2 w0)) / (1 + j w / (2 w0)),   w0 = c / a
      alpha(theta)   = (1 + alpha_min/2) + (1 - alpha_min/2) cos(pi theta / theta_min)

  with ``alpha_min = 0.1``, ``theta_min = 150 deg`` (+6 dB at high frequencies on the ear
  side, -20 dB in the shadow);
* ears at +-``ear_azimuth_deg`` (100 deg: slightly behind the interaural axis, as in
  Brown & Duda);
* one torso/shoulder reflection (amplitude ``rho``, extra delay growing towards low
  elevations), a crude stand-in for the torso echo of the structural model (no pinna model).

Talker-dependent variation: with an ``rng`` the head radius (+-5 % s.d.), each ear's azimuth
(+-3 deg s.d.), each ear's broadband gain (+-0.5 dB s.d.) and the reflection (amplitude, delay)
are drawn once per call, so two toy talkers get different but plausible sets. Without ``rng``
the nominal head is returned. The propagation delay distance / c is *not* included (as in most
HRIR databases, which window it away); every IR starts with an onset of ``onset_s``.

Everything is deterministic given the arguments (and the state of ``rng``). Pure numpy.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from augment.dsp.hrir import HRIRSet

__all__ = ["synthetic_head_hrirs", "draw_talker_head", "SPEED_OF_SOUND"]

SPEED_OF_SOUND = 343.0  # m/s
ALPHA_MIN = 0.1
THETA_MIN_DEG = 150.0


def draw_talker_head(rng: np.random.Generator, head_radius_m: float = 0.0875) -> dict[str, float]:
    """Talker-dependent head parameters (one draw each from ``rng``, in a fixed order)."""
    z = rng.standard_normal(7)
    return {
        "head_radius_m": float(head_radius_m * np.clip(1.0 + 0.05 * z[0], 0.85, 1.15)),
        "ear_offset_left_deg": float(np.clip(3.0 * z[1], -9.0, 9.0)),
        "ear_offset_right_deg": float(np.clip(3.0 * z[2], -9.0, 9.0)),
        "gain_left_db": float(np.clip(0.5 * z[3], -1.5, 1.5)),
        "gain_right_db": float(np.clip(0.5 * z[4], -1.5, 1.5)),
        "reflection_amplitude": float(np.clip(0.25 + 0.05 * z[5], 0.1, 0.4)),
        "reflection_delay_s": float(np.clip(1.0e-3 + 0.15e-3 * z[6], 0.6e-3, 1.4e-3)),
    }


def _unit(az_deg: np.ndarray, el_deg: np.ndarray) -> np.ndarray:
    """Unit direction vectors (..., 3), SOFA axes: +x front, +y left, +z up."""
    az, el = np.radians(az_deg), np.radians(el_deg)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)


def _woodworth_delay(theta: np.ndarray, a: float, c: float) -> np.ndarray:
    """Per-ear delay T(theta) in s (Brown & Duda 1998, eq. 2), theta in rad, shape of theta."""
    return np.where(theta < np.pi / 2, -(a / c) * np.cos(theta), (a / c) * (theta - np.pi / 2))


def _head_shadow(w: np.ndarray, theta: np.ndarray, a: float, c: float) -> np.ndarray:
    """First-order head-shadow response, (D, K) for theta (D,) and w (K,) in rad/s."""
    w0 = c / a
    alpha = (1 + ALPHA_MIN / 2) + (1 - ALPHA_MIN / 2) * np.cos(theta * 180.0 / THETA_MIN_DEG)
    jw = 1j * w[None, :] / (2 * w0)
    return (1 + alpha[:, None] * jw) / (1 + jw)


def synthetic_head_hrirs(
    fs: int = 48000,
    n_taps: int = 256,
    azimuths: Sequence[float] = tuple(range(0, 360, 15)),
    elevations: Sequence[float] = (0.0, -30.0, 30.0),
    head_radius_m: float = 0.0875,
    *,
    distance_m: float = 1.5,
    ear_azimuth_deg: float = 100.0,
    onset_s: float = 0.5e-3,
    rng: np.random.Generator | None = None,
    talker: str = "toy",
) -> HRIRSet:
    """Spherical-head HRIRs for all (azimuth, elevation) pairs, 2 receivers (left, right).

    Parameters
    ----------
    fs, n_taps : sampling rate (Hz) and IR length (taps).
    azimuths, elevations : degrees (SOFA: azimuth counter-clockwise from the front). The grid is
        the outer product; direction m = i_el * len(azimuths) + i_az.
    head_radius_m : nominal sphere radius (Brown & Duda use 8.75 cm).
    distance_m : stored as SourcePosition distance (the model is far-field; no 1/r, no
        propagation delay).
    ear_azimuth_deg : ears at +-this azimuth (left +, right -).
    onset_s : lead-in before the earliest possible arrival.
    rng : when given, draws the talker-dependent variation (``draw_talker_head``).
    talker : a name stored in ``source`` and ``meta``.

    Returns
    -------
    HRIRSet, ir (M, 2, n_taps) with M = len(azimuths) * len(elevations), receivers
    ("left", "right"), meta holding every model parameter.
    """
    fs = int(fs)
    n_taps = int(n_taps)
    if fs <= 0 or n_taps < 16:
        raise ValueError(f"need fs > 0 and n_taps >= 16, got fs={fs}, n_taps={n_taps}")
    c = SPEED_OF_SOUND
    params: dict[str, Any] = {
        "head_radius_m": float(head_radius_m),
        "ear_offset_left_deg": 0.0,
        "ear_offset_right_deg": 0.0,
        "gain_left_db": 0.0,
        "gain_right_db": 0.0,
        "reflection_amplitude": 0.25,
        "reflection_delay_s": 1.0e-3,
    }
    if rng is not None:
        params.update(draw_talker_head(rng, head_radius_m))
    a = params["head_radius_m"]

    az_grid, el_grid = np.meshgrid(np.asarray(azimuths, float), np.asarray(elevations, float))
    az = az_grid.reshape(-1)
    el = el_grid.reshape(-1)
    u = _unit(az, el)  # (M, 3)

    max_delay = onset_s + (a / c) * (1 + np.pi / 2) + params["reflection_delay_s"] * 1.3
    if max_delay * fs > n_taps - 8:
        raise ValueError(
            f"n_taps={n_taps} too short at fs={fs}: the model needs about {int(max_delay * fs) + 8} taps"
        )

    k = np.arange(n_taps // 2 + 1)
    f = k * fs / n_taps
    w = 2 * np.pi * f
    # Band-limit gently near Nyquist (raised cosine from 0.8 to 1.0 of fs/2), as measured HRIRs
    # are, which keeps the fractional-delay ringing short.
    x = np.clip((f / (fs / 2) - 0.8) / 0.2, 0.0, 1.0)
    taper = 0.5 + 0.5 * np.cos(np.pi * x)

    irs = np.empty((az.size, 2, n_taps))
    for r, (side, sign) in enumerate((("left", 1.0), ("right", -1.0))):
        ear_az = sign * (ear_azimuth_deg + params[f"ear_offset_{side}_deg"])
        e = _unit(np.array(ear_az), np.array(0.0))
        theta = np.arccos(np.clip(u @ e, -1.0, 1.0))  # (M,)
        delay = onset_s + a / c + _woodworth_delay(theta, a, c)  # (M,) s, >= onset_s
        # Torso reflection: later for sources below the horizon (longer path via the shoulder).
        t_refl = params["reflection_delay_s"] * (1.0 - 0.3 * np.sin(np.radians(el)))
        arrivals = np.exp(-1j * w[None, :] * delay[:, None]) * (
            1.0 + params["reflection_amplitude"] * np.exp(-1j * w[None, :] * t_refl[:, None])
        )
        gain = 10 ** (params[f"gain_{side}_db"] / 20)
        spectrum = gain * _head_shadow(w, theta, a, c) * arrivals * taper[None, :]
        irs[:, r, :] = np.fft.irfft(spectrum, n=n_taps, axis=-1)

    meta = {
        "Title": f"synthetic spherical-head HRIRs ({talker})",
        "Comment": "Brown & Duda 1998 spherical-head model (Woodworth delay + first-order head shadow "
        "+ one torso reflection); generated by ovaug.augment.recipes.toy_hrtf",
        "ListenerShortName": talker,
        "DatabaseName": "ovaug-toy",
        "License": "CC0",
        "model": "brown_duda_1998_spherical_head",
        "ear_azimuth_deg": float(ear_azimuth_deg),
        "onset_s": float(onset_s),
        "speed_of_sound": c,
        **params,
    }
    return HRIRSet(
        ir=irs,
        fs=fs,
        azimuth_deg=az,
        elevation_deg=el,
        distance_m=np.full(az.shape, float(distance_m)),
        receivers=("left", "right"),
        source=f"synthetic:{talker}",
        meta=meta,
    )
