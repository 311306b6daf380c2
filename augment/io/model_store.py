"""HDF5 store of an :class:`~augment.dsp.models.RTFModelSet` (one file per model set).

Layout (schema version 3; documented in docs/model-file.md):

``/`` attributes
    ``format`` = "ovaug-rtf-models", ``schema_version`` = 3, ``fs`` (Hz), ``frame_length``,
    ``hop`` (samples), ``window``, ``estimator``, ``fallback_rule``, ``package_version``,
    ``manifest_hash``, ``inputs_hash``, ``config`` (JSON), ``seed``, ``selection`` (JSON: how
    talkers/utterances were chosen), ``label_method`` (JSON: utterance id -> labeller used);
    the high band (:mod:`augment.dsp.high_band`, beyond the paper): ``high_band`` (bool),
    ``hb_fs`` (Hz), ``hb_frame_length``, ``hb_hop``, ``hb_window``, ``hb_crossover_hz``
    ([low, high]), ``hb_min_auto_db``, ``hb_max_gain_db``, ``hb_rule``; the guard
    (:mod:`augment.dsp.guard`, beyond the paper): ``guard_min_frames``, ``guard_min_energy_frames``,
    ``guard_max_gain_db``, ``guard_support_z``, ``guard_support_min_utterances``, ``guard_rule``
    (the thresholds; they act only with ``estimator`` = "guarded").
``/labels``
    the ordered label inventory (UTF-8 strings, index 0 = silence).
``/talkers/<talker>/`` and ``/average/`` each hold
    ``si_rtf`` (K,) complex128, ``sd_rtf`` (P, K) complex128, ``frame_counts`` (P,) int64,
    ``fallback`` (P,) bool. The talker groups also hold the sums the RTFs were derived from:
    ``cross`` (P, K) complex128 = Σ Yi Yo*, ``auto`` (P, K) float64 = Σ |Yo|²,
    ``inear_auto`` (P, K) float64 = Σ |Yi|², and ``utterances`` (ids used).
    The average group's RTFs are recomputed from the pooled talker sums.
    Every group also holds the residual in-ear power of its transfers (schema 3; the
    coherence-matched model, :mod:`augment.dsp.coherence`): ``residual`` (P, K) float64 =
    Σ |Yi − H_p Yo|² over each label's frames with the stored ``sd_rtf``, ``residual_frames`` (P,)
    int64 (the frames summed), ``si_residual`` (K,) = the same over all frames with ``si_rtf``,
    ``outer_energy`` (P,) = Σ_k Σ_l |Yo|² per label (in ``/average/``: the talkers' own
    residuals summed, the within-talker unexplained power); with the high band ``hb_residual``
    (HB_BINS,); and the guard's record ``guard_prior_bins``, ``guard_clipped_bins`` (P,) int64
    (bins where a label took the prior / was clipped to the bound; zeros for other estimators).
    The talker groups hold ``label_utterances`` (P,) int64 (utterances with frames of the label).
    With ``high_band`` true, the talker groups also hold ``hb_cross`` (HB_BINS,) complex128
    = Σ Yi Yo* on the 16 kHz grid, ``hb_auto``, ``hb_inear_auto`` (HB_BINS,) float64,
    ``hb_frames`` (scalar int64), and every group ``hb_rtf`` (HB_BINS,) complex128 (guarded
    least squares) and ``hb_fallback`` (HB_BINS,) bool (bins replaced by the guard). With
    ``[estimate] hb_noise_floor`` other than "off" (issue #20) the talker groups also hold
    ``hb_noise_subtracted`` (HB_BINS,) float64, the in-ear noise taken off ``hb_inear_auto``
    (which is net of it: the raw sum is ``hb_inear_auto + hb_noise_subtracted``), and ``/``
    the attribute ``hb_noise_floor_rule``.
    Every group also holds the coherence-matched model's coefficient variances derived from its
    residuals (:func:`augment.dsp.coherence.incoherent_model`; stored so that shard workers read
    them instead of running the NNLS again): ``incoherent_v_si`` (K,), ``incoherent_v_sd`` (P, K)
    and, with the high band, ``incoherent_v_hb`` (HB_BINS,) float64. Files without them (written
    before) are read as before and the variances derived on use.

Schema versions 1 (before the high band) and 2 (before the residuals and the guard) are refused
with a message to rebuild the file (``ovaug models build --force``); ``ovaug models build``
rebuilds such a file by itself.

Files are written to a temporary name and renamed, so a reader never sees a partial file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from .. import __version__
from .atomic import atomic_path
from ..constants import FRAME_LENGTH, HOP, MODEL_FS, WINDOW
from augment.dsp import guard
from augment.dsp import high_band as hbm
from ..errors import OvaugError, output_error
from augment.dsp.models import AVERAGE, RTFModelSet
from augment.dsp.rtf import FALLBACK_RULE, SpectraSums

FORMAT = "ovaug-rtf-models"
SCHEMA_VERSION = 3  # 3: residuals + guard (issue #8); 2: the high band (issue #13); 1: the paper's 5 kHz models only
_BEFORE = {1: "made before the high-band transfer, issue #13",
           2: "made before the residual powers and the guard, issue #8"}
ESTIMATOR = "least-squares"


_SCHEMA3 = ("label_utterances", "residual", "residual_frames", "si_residual", "outer_energy")


class ModelFileError(OvaugError, ValueError):
    """A model file that cannot be used; the message names the file and the cause."""


def _str_array(values) -> np.ndarray:
    return np.array([str(v) for v in values], dtype=h5py.string_dtype("utf-8"))


def save_models(path: str | os.PathLike, models: RTFModelSet) -> Path:
    """Write ``models`` to ``path`` atomically (temporary file, fsync, rename)."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise output_error(e, path.parent) from None
    meta = dict(models.meta)
    try:
        with atomic_path(path, ".h5") as tmp, h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["fs"] = int(meta.pop("fs", MODEL_FS))
            f.attrs["frame_length"] = int(meta.pop("frame_length", FRAME_LENGTH))
            f.attrs["hop"] = int(meta.pop("hop", HOP))
            f.attrs["window"] = str(meta.pop("window", WINDOW))
            f.attrs["estimator"] = str(meta.pop("estimator", ESTIMATOR))
            f.attrs["estimator_params"] = json.dumps(meta.pop("estimator_params", {}) or {}, sort_keys=True)
            f.attrs["fallback_rule"] = FALLBACK_RULE
            f.attrs["package_version"] = __version__
            for key in ("manifest_hash", "inputs_hash"):
                f.attrs[key] = str(meta.pop(key, ""))
            f.attrs["seed"] = int(meta.pop("seed", 0))
            for key in ("config", "selection", "label_method", "simulate"):
                f.attrs[key] = json.dumps(meta.pop(key, {}), sort_keys=True)
            f.attrs["extra"] = json.dumps(meta, sort_keys=True, default=str)
            f.attrs["high_band"] = bool(models.has_high_band)
            f.attrs["hb_fs"] = hbm.HB_FS
            f.attrs["hb_frame_length"] = hbm.HB_FRAME
            f.attrs["hb_hop"] = hbm.HB_HOP
            f.attrs["hb_window"] = hbm.HB_WINDOW
            f.attrs["hb_crossover_hz"] = np.array([hbm.CROSSOVER_LOW_HZ, hbm.CROSSOVER_HIGH_HZ])
            f.attrs["hb_min_auto_db"] = hbm.MIN_AUTO_DB
            f.attrs["hb_max_gain_db"] = hbm.MAX_GAIN_DB
            f.attrs["hb_rule"] = hbm.HB_RULE
            if models.has_high_band and any(h.noise_subtracted is not None for h in models.hb_sums.values()):
                f.attrs["hb_noise_floor_rule"] = hbm.NOISE_FLOOR_RULE
            f.attrs["guard_min_frames"] = guard.MIN_FRAMES
            f.attrs["guard_min_energy_frames"] = guard.MIN_ENERGY_FRAMES
            f.attrs["guard_max_gain_db"] = guard.MAX_GAIN_DB
            f.attrs["guard_support_z"] = guard.SUPPORT_Z
            f.attrs["guard_support_min_utterances"] = guard.SUPPORT_MIN_UTTERANCES
            f.attrs["guard_rule"] = guard.GUARD_RULE
            f.create_dataset("labels", data=_str_array(models.labels))
            for talker in models.talkers:
                g = f.create_group(f"talkers/{talker}")
                s = models.sums[talker]
                _write_model(g, models, talker)
                g.create_dataset("cross", data=s.cross)
                g.create_dataset("auto", data=s.auto)
                g.create_dataset("inear_auto", data=s.inear_auto)
                g.create_dataset("label_utterances", data=s.utterance_counts)
                g.create_dataset("utterances", data=_str_array(models.utterances.get(talker, [])))
                if models.has_high_band:
                    h = models.hb_sums[talker]
                    g.create_dataset("hb_cross", data=np.asarray(h.cross, complex))
                    g.create_dataset("hb_auto", data=np.asarray(h.auto, float))
                    g.create_dataset("hb_inear_auto", data=np.asarray(h.inear_auto, float))
                    g.create_dataset("hb_frames", data=np.int64(h.frames))
                    if h.noise_subtracted is not None:  # [estimate] hb_noise_floor (issue #20)
                        g.create_dataset("hb_noise_subtracted", data=np.asarray(h.noise_subtracted, float))
            _write_model(f.create_group("average"), models, None)
    except OSError as e:  # read-only folder, full disk: one line naming the file
        raise output_error(e, path) from None
    return path


def _write_model(g: h5py.Group, models: RTFModelSet, talker: str | None) -> None:
    m = models.model(talker)
    g.create_dataset("si_rtf", data=m.si)
    g.create_dataset("sd_rtf", data=m.sd)
    g.create_dataset("frame_counts", data=m.frames)
    g.create_dataset("fallback", data=m.fallback)
    g.create_dataset("residual", data=m.residual)
    g.create_dataset("residual_frames", data=np.asarray(m.frames, np.int64))
    g.create_dataset("si_residual", data=m.si_residual)
    g.create_dataset("outer_energy", data=m.energy)
    P = len(m.frames)
    gr = m.guard
    g.create_dataset("guard_prior_bins", data=np.zeros(P, np.int64) if gr is None else gr.prior_bins.sum(1))
    g.create_dataset("guard_clipped_bins", data=np.zeros(P, np.int64) if gr is None else gr.clipped_bins.sum(1))
    hb = models.high_band(talker)
    if hb is not None:
        g.create_dataset("hb_rtf", data=hb[0])
        g.create_dataset("hb_fallback", data=hb[1])
        g.create_dataset("hb_residual", data=m.hb_residual)
    if m.residual is not None and m.energy is not None and float(np.sum(m.energy)) > 0:
        inc = m.incoherent()  # derived data, stored so that shard workers need not run the NNLS again
        g.create_dataset("incoherent_v_si", data=inc.v_si)
        g.create_dataset("incoherent_v_sd", data=inc.v_sd)
        if inc.v_hb is not None:
            g.create_dataset("incoherent_v_hb", data=inc.v_hb)


def is_model_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a model file of ovaug (HDF5 with ``format = "ovaug-rtf-models"``), of any
    schema version: ovaug's own output, which a rerun may replace (:mod:`augment.io.guard`)."""
    try:
        with h5py.File(path, "r") as f:
            return str(f.attrs.get("format", "")) == FORMAT
    except (OSError, ValueError):
        return False


def read_attrs(path: str | os.PathLike) -> dict:
    """The root attributes of a model file (JSON fields decoded), after the schema check."""
    path = Path(path)
    with _open(path) as f:
        return _attrs(f)


def _attrs(f: h5py.File) -> dict:
    out = {}
    for k, v in f.attrs.items():
        if isinstance(v, np.generic):
            v = v.item()
        if k in ("config", "selection", "label_method", "extra", "estimator_params", "simulate"):
            v = json.loads(v)
        elif isinstance(v, np.ndarray):
            v = v.tolist()
        out[k] = v
    return out


def _open(path: Path) -> h5py.File:
    if not path.exists():
        raise ModelFileError(f"{path}: model file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise ModelFileError(f"{path}: not a readable HDF5 file ({e})") from None
    fmt = f.attrs.get("format")
    version = f.attrs.get("schema_version")
    if fmt != FORMAT:
        f.close()
        raise ModelFileError(f"{path}: not an ovaug model file (format attribute {fmt!r})")
    if version is None or int(version) != SCHEMA_VERSION:
        f.close()
        why = f" ({_BEFORE[int(version)]})" if version is not None and int(version) in _BEFORE else ""
        raise ModelFileError(
            f"{path}: model file has schema version {version}{why}, this ovaug ({__version__}) reads "
            f"version {SCHEMA_VERSION}; rebuild it with `ovaug models build --force` (or `ovaug estimate`)"
        )
    return f


def load_models(path: str | os.PathLike) -> RTFModelSet:
    """Read a model set; refuses other schema versions and files containing NaN/Inf."""
    path = Path(path)
    with _open(path) as f:
        labels = tuple(s.decode() if isinstance(s, bytes) else str(s) for s in f["labels"][()])
        sums, utts, hb = {}, {}, {}
        has_hb = bool(f.attrs.get("high_band", False))
        for talker, g in f["talkers"].items():
            missing = [k for k in _SCHEMA3 if k not in g]
            if missing:
                raise ModelFileError(f"{path}: dataset talkers/{talker}/{missing[0]} is missing; the model "
                                     "file is corrupt (rebuild it with `ovaug models build --force`)")
            sums[talker] = SpectraSums(
                g["cross"][()], g["auto"][()], g["inear_auto"][()], g["frame_counts"][()], g["label_utterances"][()]
            )
            utts[talker] = [u.decode() if isinstance(u, bytes) else str(u) for u in g["utterances"][()]]
            _check_finite(path, f"talkers/{talker}", g)
            if has_hb:
                missing = [k for k in ("hb_cross", "hb_auto", "hb_inear_auto", "hb_frames") if k not in g]
                if missing:
                    raise ModelFileError(f"{path}: dataset talkers/{talker}/{missing[0]} is missing "
                                         "although the file says it has a high band; the model file is corrupt")
                hb[talker] = hbm.HighBandSums(g["hb_cross"][()], g["hb_auto"][()], g["hb_inear_auto"][()],
                                              int(g["hb_frames"][()]),
                                              g["hb_noise_subtracted"][()] if "hb_noise_subtracted" in g else None)
                if hb[talker].auto.shape != (hbm.HB_BINS,):
                    raise ModelFileError(f"{path}: dataset talkers/{talker}/hb_auto has shape "
                                         f"{hb[talker].auto.shape}, expected ({hbm.HB_BINS},)")
        _check_finite(path, "average", f["average"])
        meta = _attrs(f)
        cache = {key: inc for key, inc in ((t, _incoherent(g, len(labels))) for t, g in f["talkers"].items())
                 if inc is not None}
        avg = _incoherent(f["average"], len(labels))
        if avg is not None:
            cache[AVERAGE] = avg
    return RTFModelSet(labels, sums, utts, meta, hb, incoherent_cache=cache)


def _incoherent(g: h5py.Group, n_labels: int):
    """The stored coherence-matched variances of a group (:mod:`augment.dsp.coherence`), or None
    when the file has none (written before they were stored: derived again on use)."""
    from augment.dsp.coherence import IncoherentModel

    if "incoherent_v_si" not in g or "incoherent_v_sd" not in g:
        return None
    v_sd = g["incoherent_v_sd"][()]
    if v_sd.ndim != 2 or v_sd.shape[0] != n_labels:
        return None  # not this inventory's: derive again
    return IncoherentModel(g["incoherent_v_si"][()], v_sd,
                           g["incoherent_v_hb"][()] if "incoherent_v_hb" in g else None)


def _check_finite(path: Path, name: str, g: h5py.Group) -> None:
    for key, ds in g.items():
        if ds.dtype.kind in "fc" and not np.all(np.isfinite(ds[()])):
            raise ModelFileError(
                f"{path}: dataset {name}/{key} contains NaN or Inf values; the model file is "
                "corrupt or was estimated from silent input"
            )


def load_rtfs(path: str | os.PathLike, talker: str | None) -> tuple[np.ndarray, np.ndarray]:
    """``(si_rtf (K,), sd_rtf (P, K))`` of a talker or of the average (``None``), as stored."""
    path = Path(path)
    with _open(path) as f:
        name = "average" if talker in (None, AVERAGE) else f"talkers/{talker}"
        if name not in f:
            raise ModelFileError(f"{path}: no model for talker {talker!r}")
        g = f[name]
        _check_finite(path, name, g)
        return g["si_rtf"][()], g["sd_rtf"][()]


def describe_models(path) -> list[str]:
    """The lines of ``ovaug models inspect``: provenance, grid, labels, and per talker (and the
    average) frames, labels seen, fallbacks and the SI RTF's range; per label with frames: frames,
    outer energy (in frames of the model's mean frame energy), the largest per-bin gain
    |H_p/H_SI| in dB and what the guard did (issue #8)."""
    from ..dsp.guard import max_gain_db

    m = load_models(path)
    meta = m.meta
    out = [f"{path}: schema {meta['schema_version']}, ovaug {meta['package_version']}, estimator {meta['estimator']}",
           f"grid: {meta['fs']} Hz, frame {meta['frame_length']}, hop {meta['hop']}, window {meta['window']}",
           f"labels: {len(m.labels)} ({' '.join(m.labels[:15])}{' …' if len(m.labels) > 15 else ''})",
           f"manifest hash: {meta['manifest_hash']}  selection: {json.dumps(meta['selection'].get('chosen', {}))}"]
    freqs = np.fft.rfftfreq(meta["frame_length"], 1 / meta["fs"])
    band = (freqs >= 100) & (freqs <= 2000)
    if meta["estimator"] == "guarded":
        out.append(f"guard: {meta.get('guard_rule', '')}")
    sim = meta.get("simulate") or {}
    out.append("built for [simulate] " + (", ".join(f"{k} = {json.dumps(v)}" for k, v in sorted(sim.items()))
                                          if sim else "(not recorded: a file from before issue #20)"))
    from ..dsp.selection import selection_lines, selection_of

    if selection_of(meta):
        out += selection_lines(selection_of(meta))
    for t in m.talkers + [None]:
        mod = m.model(t)
        g = 20 * np.log10(np.abs(mod.si[band]) + 1e-12)
        out.append(
            f"  {t or 'average':12s} utterances {len(m.utterances.get(t, sum(m.utterances.values(), []))):3d}  "
            f"frames {int(mod.frames.sum()):6d}  labels seen {int((mod.frames > 0).sum()):3d}/{len(m.labels)}  "
            f"fallback {int(mod.fallback.sum()):3d}  SI |H| 100-2000 Hz {g.min():+.1f}…{g.max():+.1f} dB")
        gain = max_gain_db(mod.sd, mod.si)
        mean_frame = float(np.sum(mod.energy)) / max(int(np.sum(mod.frames)), 1)
        out.append(f"    {'label':6s} {'frames':>6s} {'energy':>8s} {'max |H_p/H_SI|':>15s}  guard")
        for p in np.flatnonzero(mod.frames > 0):
            what = "-"
            if mod.guard is not None:
                acts = [f"{k} {int(n)} bins" for k, n in (("prior", mod.guard.prior_bins[p].sum()),
                                                             ("clipped", mod.guard.clipped_bins[p].sum()),
                                                             ("supported", mod.guard.supported_bins[p].sum())) if n]
                what = ", ".join(acts) or "-"
            out.append(f"    {m.labels[p]:6s} {int(mod.frames[p]):6d} {mod.energy[p] / mean_frame:8.1f} "
                       f"{gain[p]:+12.1f} dB  {what}")
    return out
