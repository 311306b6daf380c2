"""SOFA HRIR files: read, write, resample, pick the paper's 8 horizontal directions.

Paper Sec. V-A-4: noise is spatialized with device transfer functions measured from
``N_DIRECTIONS = 8`` loudspeakers in ``DIRECTION_STEP_DEG = 45`` degree steps on the horizontal
plane at about 1.5 m. This module is the file layer only: it reads SOFA files (AES69) with
``h5py`` alone (no netCDF / SOFA library), converts source positions to azimuth / elevation /
distance, and selects the measured directions nearest to the paper's eight.

Supported conventions: ``SimpleFreeFieldHRIR`` and ``GeneralFIR`` (both store ``Data.IR`` with
shape (M, R, N) = (measurements, receivers, taps); a 4-D ``GeneralFIR-E`` style array (M, R, E, N)
with a single emitter E = 1 is squeezed).

Coordinates (SOFA, AES69): azimuth counter-clockwise from the front (+x) towards the left (+y),
elevation upwards from the horizontal plane. Every azimuth returned here is wrapped to
``[0, 360)`` degrees, whatever range the file uses (0..360 or -180..180). A file that stores
clockwise azimuths (not SOFA, but some home-made files do) is read with ``clockwise_azimuth=True``.

Receiver names: ``ReceiverDescriptions`` when present; for two-receiver head sets otherwise the
data decide (the ear that is louder for sources on the left, azimuth ~90 deg, is "left"), because
``ReceiverPosition`` is filled inconsistently across databases (FHK_HRIR_L2354 puts receiver 0 at
-y although it holds the left ear). This assumes the SOFA azimuth convention; a file with
clockwise azimuths *and* no ``clockwise_azimuth=True`` would get mirrored names."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from augment.dsp.hrir import HRIRSet, check_ir
from augment.errors import SofaError

SUPPORTED_CONVENTIONS = ("SimpleFreeFieldHRIR", "GeneralFIR", "GeneralFIR-E")


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------


def _attr_str(value: Any) -> str:
    """An HDF5 / netCDF attribute as a Python string (bytes, numpy bytes or arrays thereof)."""
    if isinstance(value, np.ndarray):
        if value.size == 1:
            value = value.reshape(-1)[0]
        else:
            return " ".join(_attr_str(v) for v in value.reshape(-1))
    if isinstance(value, (bytes, np.bytes_)):
        return value.decode("utf-8", errors="replace")
    return str(value)

def _positions_to_spherical(pos: np.ndarray, ptype: str, units: str, where: str) -> np.ndarray:
    """(M, 3) positions -> (M, 3) azimuth deg, elevation deg, distance m.

    ``ptype`` is the SOFA ``Type`` attribute ("spherical" or "cartesian"); ``units`` the SOFA
    ``Units`` attribute, e.g. "degree, degree, metre" (radians are recognised too).
    """
    ptype = ptype.strip().lower()
    units_l = units.strip().lower()
    if ptype.startswith("cart"):
        x, y, z = pos[:, 0], pos[:, 1], pos[:, 2]
        if units_l and not ("met" in units_l or units_l in ("m",)):
            raise SofaError(f"{where}: unsupported cartesian units {units!r}")
        dist = np.sqrt(x * x + y * y + z * z)
        az = np.degrees(np.arctan2(y, x))
        el = np.degrees(np.arctan2(z, np.hypot(x, y)))
        return np.stack([az, el, dist], axis=1)
    if ptype.startswith("spher") or ptype == "":
        parts = [u.strip() for u in units_l.split(",")] if units_l else []
        angles_in_rad = bool(parts) and parts[0].startswith("rad")
        out = pos.astype(np.float64).copy()
        if angles_in_rad:
            out[:, :2] = np.degrees(out[:, :2])
        return out
    raise SofaError(f"{where}: unsupported position type {ptype!r} (expected spherical or cartesian)")

def _lateral_receiver_names(ir: np.ndarray, az: np.ndarray, el: np.ndarray) -> tuple[str, str] | None:
    """("left", "right") or ("right", "left") for a 2-receiver head set, from the data.

    Receiver 0 is the left ear when it gets clearly more energy (> 3 dB on average) than
    receiver 1 for sources on the left (azimuth 30..150 deg, |elevation| < 30) and less for
    sources on the right (210..330 deg). None when the set does not tell (no lateral sources,
    or no clear level difference, e.g. a device set).
    """
    a = np.mod(az, 360.0)
    near = np.abs(el) < 30.0
    left_src = near & (a > 30.0) & (a < 150.0)
    right_src = near & (a > 210.0) & (a < 330.0)
    if not (left_src.any() and right_src.any()):
        return None
    e = np.sum(ir[:, :2, :] ** 2, axis=-1) + 1e-30  # (M, 2)
    d = 10.0 * np.log10(e[:, 0] / e[:, 1])
    dl, dr = float(np.mean(d[left_src])), float(np.mean(d[right_src]))
    if dl > 3.0 and dr < -3.0:
        return ("left", "right")
    if dl < -3.0 and dr > 3.0:
        return ("right", "left")
    return None

def _receiver_names(h5, r: int, where: str, ir=None, sph=None, meta=None) -> tuple[str, ...]:
    """Receiver names, in this order of trust:

    1. ``ReceiverDescriptions`` if stored (written by ``write_sofa``);
    2. for 2 receivers, the data itself (``_lateral_receiver_names``): the ear that is louder for
       sources on the left (SOFA azimuth 90 deg) is the left ear. ``ReceiverPosition`` is not
       used consistently across databases (e.g. FHK_HRIR_L2354 puts receiver 0 at -y, the right,
       although receiver 0 holds the left-ear data); a conflict is recorded
       in ``meta["receiver_position_conflict"]``;
    3. the y sign of ``ReceiverPosition`` (SOFA: +y is the listener's left);
    4. ``r0, r1, ...``.
    """
    if "ReceiverDescriptions" in h5:
        try:
            raw = np.asarray(h5["ReceiverDescriptions"][()]).reshape(-1)
            names = tuple(_attr_str(v).strip() for v in raw)
            if len(names) == r and all(names):
                return names
        except Exception:  # noqa: BLE001 - fall through to positions
            pass
    by_data = None
    if r == 2 and ir is not None and sph is not None:
        by_data = _lateral_receiver_names(ir, sph[:, 0], sph[:, 1])
    by_pos = _receiver_names_from_positions(h5, r, where)
    if by_data is not None:
        if by_pos is not None and by_pos != by_data and meta is not None:
            meta["receiver_position_conflict"] = (
                f"ReceiverPosition implies {by_pos}, the data (interaural level differences) imply "
                f"{by_data}; the data were trusted"
            )
        return by_data
    if by_pos is not None:
        return by_pos
    return tuple(f"r{i}" for i in range(r))

def _receiver_names_from_positions(h5, r: int, where: str) -> tuple[str, ...] | None:
    """left/right from the y sign of ``ReceiverPosition`` for 2 receivers, else None."""
    if "ReceiverPosition" in h5:
        try:
            rp = np.asarray(h5["ReceiverPosition"][()], dtype=np.float64)
            rp = rp.reshape(rp.shape[0], rp.shape[1], -1)[:, :, 0] if rp.ndim == 3 else rp.reshape(-1, 3)
            ptype = _attr_str(h5["ReceiverPosition"].attrs.get("Type", "cartesian"))
            units = _attr_str(h5["ReceiverPosition"].attrs.get("Units", "metre"))
            if rp.shape[0] == r and rp.shape[1] == 3:
                if ptype.strip().lower().startswith("spher"):
                    sph = _positions_to_spherical(rp, ptype, units, where)
                    y = sph[:, 2] * np.cos(np.radians(sph[:, 1])) * np.sin(np.radians(sph[:, 0]))
                else:
                    y = rp[:, 1]
                if r == 2 and y[0] * y[1] < 0:
                    return tuple("left" if v > 0 else "right" for v in y)
        except Exception:  # noqa: BLE001
            pass
    return None

def read_sofa(path: str | os.PathLike, *, clockwise_azimuth: bool = False) -> HRIRSet:
    """Read a SOFA HRIR file with h5py.

    Parameters
    ----------
    path : SOFA file (HDF5 / netCDF-4).
    clockwise_azimuth : set when the file's azimuths grow clockwise (not SOFA-conformant); the
        azimuth is then negated so that the returned set uses the SOFA convention.

    Returns
    -------
    HRIRSet with ``ir`` (M, R, N) float64, ``fs`` (Hz), azimuth / elevation / distance (M,),
    receiver names (see module docstring), ``meta`` = the file's global attributes plus
    ``position_type`` / ``position_units`` (and ``receiver_position_conflict``,
    ``data_delay_samples`` where they apply). ``Data.Delay`` is not applied to the IRs.

    Raises
    ------
    SofaError naming the file and the cause: not HDF5 / unreadable, unsupported conventions,
    missing ``Data.IR`` / ``Data.SamplingRate`` / ``SourcePosition``, zero directions or
    receivers, one sampling rate per measurement that varies, NaN in the IR.
    """
    import h5py

    where = os.fspath(path)
    if not os.path.exists(where):
        raise SofaError(f"{where}: no such file")
    try:
        is_h5 = h5py.is_hdf5(where)
    except Exception as exc:  # noqa: BLE001
        raise SofaError(f"{where}: unreadable ({exc})") from exc
    if not is_h5:
        raise SofaError(f"{where}: not an HDF5/netCDF-4 file, so not a SOFA file")
    try:
        with h5py.File(where, "r") as h5:
            attrs = {k: _attr_str(v) for k, v in h5.attrs.items() if k not in ("_NCProperties",)}
            conv = attrs.get("SOFAConventions", "")
            if conv and conv not in SUPPORTED_CONVENTIONS:
                raise SofaError(
                    f"{where}: SOFAConventions {conv!r} not supported (expected one of "
                    f"{', '.join(SUPPORTED_CONVENTIONS)})"
                )
            if "Data.IR" not in h5:
                raise SofaError(f"{where}: missing variable Data.IR")
            ir = np.asarray(h5["Data.IR"][()], dtype=np.float64)
            if ir.ndim == 4 and ir.shape[2] == 1:  # GeneralFIR-E with a single emitter: MREN
                ir = ir[:, :, 0, :]
            check_ir(ir, f"{where}: Data.IR")
            m, r, n = ir.shape
            if "Data.SamplingRate" not in h5:
                raise SofaError(f"{where}: missing variable Data.SamplingRate")
            fs_all = np.asarray(h5["Data.SamplingRate"][()], dtype=np.float64).reshape(-1)
            if fs_all.size == 0 or not np.all(np.isfinite(fs_all)) or np.any(fs_all <= 0):
                raise SofaError(f"{where}: invalid Data.SamplingRate {fs_all}")
            if np.ptp(fs_all) > 0:
                raise SofaError(f"{where}: Data.SamplingRate varies across measurements")
            fs_units = _attr_str(h5["Data.SamplingRate"].attrs.get("Units", "hertz")).lower()
            fs = float(fs_all[0]) * (1000.0 if fs_units.startswith("k") else 1.0)
            if abs(fs - round(fs)) > 1e-6:
                raise SofaError(f"{where}: non-integer sampling rate {fs} Hz")
            if "SourcePosition" not in h5:
                raise SofaError(f"{where}: missing variable SourcePosition")
            sp_ds = h5["SourcePosition"]
            sp = np.asarray(sp_ds[()], dtype=np.float64)
            sp = sp.reshape(sp.shape[0], -1) if sp.ndim >= 2 else sp.reshape(1, -1)
            if sp.shape[1] != 3:
                raise SofaError(f"{where}: SourcePosition must be (M, 3), got {sp.shape}")
            if sp.shape[0] == 1 and m > 1:
                sp = np.repeat(sp, m, axis=0)
            if sp.shape[0] != m:
                raise SofaError(f"{where}: SourcePosition has {sp.shape[0]} rows for M = {m} IRs")
            ptype = _attr_str(sp_ds.attrs.get("Type", "spherical"))
            units = _attr_str(sp_ds.attrs.get("Units", "degree, degree, metre"))
            sph = _positions_to_spherical(sp, ptype, units, where)
            if clockwise_azimuth:
                sph[:, 0] = -sph[:, 0]
            name_notes: dict[str, Any] = {}
            receivers = _receiver_names(h5, r, where, ir=ir, sph=sph, meta=name_notes)
            delay = None
            if "Data.Delay" in h5:
                delay = np.asarray(h5["Data.Delay"][()], dtype=np.float64)
    except SofaError:
        raise
    except OSError as exc:
        raise SofaError(f"{where}: unreadable HDF5 file ({exc})") from exc
    except (KeyError, TypeError, ValueError) as exc:
        raise SofaError(f"{where}: malformed SOFA content ({exc})") from exc

    if not np.all(np.isfinite(sph)):
        raise SofaError(f"{where}: SourcePosition contains NaN/inf")
    az = sph[:, 0]
    meta: dict[str, Any] = dict(attrs)
    meta.update(name_notes)
    meta["position_type"] = ptype
    meta["position_units"] = units
    if delay is not None and np.any(delay != 0):
        # Broadband delays are not applied to the IRs; they are kept for the record.
        meta["data_delay_samples"] = delay.tolist()
    return HRIRSet(
        ir=ir,
        fs=int(round(fs)),
        azimuth_deg=az,
        elevation_deg=sph[:, 1],
        distance_m=sph[:, 2],
        receivers=receivers,
        source=where,
        meta=meta,
    )

# --------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------


def write_sofa(path: str | os.PathLike, hrirs: HRIRSet, *, title: str | None = None, date: str | None = None) -> None:
    """Write ``hrirs`` as a minimal SimpleFreeFieldHRIR 1.0 file (HDF5 via h5py).

    Contents: the SOFA global attributes required by AES69 for SimpleFreeFieldHRIR, netCDF-style
    dimension scales M, R, N, C, I, E, S; ``Data.IR`` (M, R, N), ``Data.SamplingRate`` (I,),
    ``Data.Delay`` (I, R) zeros, ``SourcePosition`` (M, C) spherical "degree, degree, metre",
    ``ListenerPosition``/``ListenerView``/``ListenerUp`` (I, C), ``ReceiverPosition`` (R, C, I)
    (left +y / right -y at 0.0875 m when the receivers are named so, else zero),
    ``EmitterPosition`` (E, C, I), and ``ReceiverDescriptions`` (R, S) holding the receiver names.
    Used to store the synthetic toy HRTF sets (``augment.recipes.toy_hrtf``).
    """
    import h5py

    where = os.fspath(path)
    ir = np.asarray(hrirs.ir, dtype=np.float64)
    m, r, n = ir.shape
    # A fixed date (and no HDF5 object timestamps) keeps the file byte-reproducible.
    now = date or str(hrirs.meta.get("DateCreated", "1970-01-01 00:00:00"))
    gattrs = {
        "Conventions": "SOFA",
        "Version": "1.0",
        "SOFAConventions": "SimpleFreeFieldHRIR",
        "SOFAConventionsVersion": "1.0",
        "APIName": "ovaug.augment.io.sofa",
        "APIVersion": "0.1",
        "DataType": "FIR",
        "RoomType": "free field",
        "Title": title or str(hrirs.meta.get("Title", "HRIRs")),
        "DateCreated": now,
        "DateModified": now,
        "AuthorContact": str(hrirs.meta.get("AuthorContact", "n/a")),
        "Organization": str(hrirs.meta.get("Organization", "n/a")),
        "License": str(hrirs.meta.get("License", "n/a")),
        "Comment": str(hrirs.meta.get("Comment", "")),
        "ListenerShortName": str(hrirs.meta.get("ListenerShortName", "")),
        "DatabaseName": str(hrirs.meta.get("DatabaseName", "")),
        "Origin": str(hrirs.source),
    }
    rec_pos = np.zeros((r, 3, 1))
    for i, name in enumerate(hrirs.receivers):
        low = name.strip().lower()
        if low in ("l", "left") or low.startswith("left"):
            rec_pos[i, 1, 0] = 0.0875
        elif low in ("r", "right") or low.startswith("right"):
            rec_pos[i, 1, 0] = -0.0875
    names = [s.encode("utf-8") for s in hrirs.receivers]
    s_len = max(1, max(len(b) for b in names))
    try:
        with h5py.File(where, "w") as h5:
            for k, v in gattrs.items():
                h5.attrs[k] = np.bytes_(v)
            dims = {"M": m, "R": r, "N": n, "C": 3, "I": 1, "E": 1, "S": s_len}
            for name, size in dims.items():
                d = h5.create_dataset(name, data=np.zeros(size, dtype=">f4"), track_times=False)
                d.make_scale(f"This is a netCDF dimension but not a netCDF variable. {size:9d}")

            def var(name, data, dim_names, **attrs):
                ds = h5.create_dataset(name, data=data, track_times=False)
                for i, dn in enumerate(dim_names):
                    ds.dims[i].attach_scale(h5[dn])
                for k, v in attrs.items():
                    ds.attrs[k] = np.bytes_(v)
                return ds

            var("Data.IR", ir, ("M", "R", "N"))
            var("Data.SamplingRate", np.array([float(hrirs.fs)]), ("I",), Units="hertz")
            var("Data.Delay", np.zeros((1, r)), ("I", "R"))
            sp = np.stack([hrirs.azimuth_deg, hrirs.elevation_deg, hrirs.distance_m], axis=1)
            var("SourcePosition", sp, ("M", "C"), Type="spherical", Units="degree, degree, metre")
            var("ListenerPosition", np.zeros((1, 3)), ("I", "C"), Type="cartesian", Units="metre")
            var("ListenerView", np.array([[1.0, 0.0, 0.0]]), ("I", "C"), Type="cartesian", Units="metre")
            var("ListenerUp", np.array([[0.0, 0.0, 1.0]]), ("I", "C"))
            var("ReceiverPosition", rec_pos, ("R", "C", "I"), Type="cartesian", Units="metre")
            var("EmitterPosition", np.zeros((1, 3, 1)), ("E", "C", "I"), Type="cartesian", Units="metre")
            desc = np.array([np.bytes_(b.ljust(s_len, b"\0")) for b in names], dtype=f"S{s_len}")
            h5.create_dataset("ReceiverDescriptions", data=desc, track_times=False)
    except OSError as exc:
        raise SofaError(f"{where}: cannot write ({exc})") from exc
