"""SD − SI gap with and without the coherence-matched part, per real set (issue #20, deliverable 2).

On the work folder of a built pipeline (``ovaug models build`` has downsampled and labelled the
pairs), every held-out fold of the selection (:func:`augment.stages.selection.folds_of`: leave one
utterance out for talkers with >= 2 utterances, leave one talker out with >= 3 talkers) is
simulated with the speech-independent and the speech-dependent technique of the fold's model
(the held-out talker's own for an utterance fold, the others' average for a talker fold), and
scored against the recorded in-ear signal (:func:`augment.dsp.selection.fold_score`). Reported:
LSD (50–2300 Hz) of SI and SD and the gap SI − SD, per incoherent model:

- ``none``: no coherence-matched part (the paper's transfers only);
- ``pooled-fallback``: the coherence-matched part of issue #8 (a label's own ratio from 8 frames,
  else the talker's pooled ratio; :data:`augment.constants.INCOHERENT_MODELS`);
- ``label-shrinkage``: the label's ratio shrunk toward the talker's pooled ratio by frame count
  (:func:`augment.dsp.coherence.shrunk_label_ratios`);
- ``label-shrinkage-si-pooled``: that, and the SI technique's incoherent part from the SD transfers'
  pooled residual (``si_source = "sd_residual"``).

Same random draws for every row (one generator per held-out utterance from the seed).

    .venv/bin/python bench/sd_si_gap.py --config pipelines/taps.toml [--estimator guarded] [--high-band]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from augment.config import load_config
from augment.constants import AUDIO_FS
import augment.dsp.coherence as coherence
from augment.dsp.coherence import incoherent_model
from augment.dsp.selection import fold_score, recorded_pair
from augment.dsp.simulate import model_length, simulate_inear
from augment.io.audio import read_mono
from augment.io.hashing import rng_for
from augment.io.workdir import audio_paths, frame_labels
from augment.stages.common import inventory_for, load_recordings
from augment.stages.estimate import _job
from augment.stages.evaluate import shuffled_segments
from augment.stages.selection import _fold_models, folds_of

_COMPLEX_NORMALS = coherence.complex_normals

VARIANTS = {
    "none": None,
    "pooled-fallback": {"label_model": "pooled-fallback", "si_source": "si_residual"},
    "label-shrinkage": {"label_model": "label-shrinkage", "si_source": "si_residual"},
    "label-shrinkage-si-pooled": {"label_model": "label-shrinkage", "si_source": "sd_residual"},
    "label-shrinkage, prior w/o sil": {"label_model": "label-shrinkage", "si_source": "si_residual", "no_sil": True},
    "label-shrinkage n0=64": {"label_model": "label-shrinkage", "si_source": "si_residual", "min_frames": 64},
    "label-shrinkage n0=2": {"label_model": "label-shrinkage", "si_source": "si_residual", "min_frames": 2},
    "pooled-fallback min 2 frames": {"label_model": "pooled-fallback", "si_source": "si_residual", "min_frames": 2},
    "pooled only (n0=inf), SI pooled": {"label_model": "label-shrinkage", "si_source": "sd_residual", "min_frames": 10**9},
    # diagnostic: the same model with unit-modulus coefficients (random phase, |Z| = 1), to see how
    # much of the gap the draws' own log-power spread takes away (not a model on offer)
    "bin-scaled (R_p(k)/A_p(k), |So(k,l)|^2)": {"bin": 0},
    "band-scaled, +-2 bins": {"bin": 2},
    "band-scaled, +-8 bins": {"bin": 8},
    "pooled-fallback, |Z| = 1": {"label_model": "pooled-fallback", "si_source": "si_residual", "unit": True},
}


_INCOHERENT_SPECTRUM = coherence.incoherent_spectrum


_HALF = [0]


def _band(a: np.ndarray) -> np.ndarray:
    """Sum over +-h bins along the last axis (h = _HALF[0])."""
    h = _HALF[0]
    if h == 0:
        return a
    c = np.cumsum(np.pad(a, [(0, 0)] * (a.ndim - 1) + [(h + 1, h)]), axis=-1)
    return c[..., 2 * h + 1:] - c[..., : -2 * h - 1]


def _bin_spectrum(So, v, z):
    vt = v[None, :] if v.ndim == 1 else v
    return (np.sqrt(vt * _band(np.abs(So.T) ** 2)) * z).T


def _bin_model(m, auto, min_frames=8):
    from augment.dsp.coherence import IncoherentModel

    auto = _band(auto)
    ok = (m.frames >= min_frames)[:, None] & (auto > 0)
    pooled = m.residual[m.frames > 0].sum(0) / np.maximum(auto[m.frames > 0].sum(0), 1e-30)
    v_sd = np.where(ok, m.residual / np.where(auto > 0, auto, 1.0), pooled[None, :])
    return IncoherentModel(m.si_residual / np.maximum(auto.sum(0), 1e-30), v_sd, None)


def _unit_modulus(rng, n_frames, n_bins, real_dc=True):
    z = _COMPLEX_NORMALS(rng, n_frames, n_bins, real_dc)
    a = np.abs(z)
    return np.where(a > 0, z / np.maximum(a, 1e-12), 1).astype(np.complex64)


def _se(x: np.ndarray) -> float:
    return float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--estimator", default="guarded", choices=("least-squares", "guarded", "power-matched"))
    ap.add_argument("--high-band", action="store_true")
    ap.add_argument("--alpha", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--all-splits", action="store_true", help="every recording of the manifest, not only the train split")
    args = ap.parse_args()
    cfg = load_config(args.config)
    work = Path(cfg.pipeline.work_dir)
    records, _, _ = load_recordings(cfg)
    inv = inventory_for(cfg)
    utts: dict[str, list[str]] = {}
    for r in records:
        if r.split == "train" or args.all_splits:
            utts.setdefault(r.speaker, []).append(r.id)
    sums, hb = {}, {}
    for t in utts:
        for u in utts[t]:
            _, (s, h), err = _job((work, u, inv))
            if err is not None:
                raise SystemExit(f"{u}: {err}")
            sums[u], hb[u] = s, h
    talker_of = {u: t for t, us in utts.items() for u in us}
    rows: dict[str, dict[str, list[float]]] = {v: {"si": [], "sd": [], "shuf": []} for v in VARIANTS}
    folds = folds_of(utts)
    for fid, kind, held in folds:
        base, who = _fold_models(kind, held, utts, talker_of, sums, hb, inv.symbols)
        mset = (base if args.estimator == "least-squares" else base.with_estimator(args.estimator, prior="speech_independent")
                if args.estimator == "guarded" else base.with_estimator(args.estimator))
        m = mset.model(who)
        for u in held:
            xo, _ = read_mono(audio_paths(work, u, "outer", "16k"), AUDIO_FS)
            xi, _ = read_mono(audio_paths(work, u, "inear", "16k"), AUDIO_FS)
            n = min(len(xo), len(xi))
            xo, xi = xo[:n], xi[:n]
            lab = frame_labels(work, u, model_length(n), inv)
            pair = recorded_pair(xi, xo, AUDIO_FS)
            shuf = shuffled_segments(lab, rng_for(args.seed, f"shuffle/{u}"))
            for vname, v in VARIANTS.items():
                v = dict(v or {})
                if v.pop("no_sil", False):
                    v["prior_labels"] = np.array([p != "sil" for p in inv.symbols])
                coherence.complex_normals = _unit_modulus if v.pop("unit", False) else _COMPLEX_NORMALS
                binned = "bin" in v
                _HALF[0] = v.pop("bin", 0)
                coherence.incoherent_spectrum = _bin_spectrum if binned else _INCOHERENT_SPECTRUM
                if binned:
                    inc = _bin_model(m, mset.sums_of(who).auto)
                else:
                    inc = None if vname == "none" else incoherent_model(
                        m.residual, m.energy, m.frames, m.si_residual, m.hb_residual, m.hb_energy, **v)
                for tech, key, lb in (("speech_independent_individual", "si", lab),
                                      ("speech_dependent_individual", "sd", lab),
                                      ("speech_dependent_individual", "shuf", shuf)):
                    y, _ = simulate_inear(xo, tech, m.si, m.sd, lb, args.alpha, rng_for(args.seed, f"select/{u}"),
                                          hb_rtf=m.hb if args.high_band else None, resampler=cfg.simulate.resampler,
                                          incoherent=inc)
                    rows[vname][key].append(fold_score(pair, y).lsd_db)
    out = {}
    print(f"{args.config}: {len(folds)} folds ({', '.join(f[0] for f in folds)}), estimator {args.estimator}, "
          f"high band {'on' if args.high_band else 'off'}, alpha {args.alpha:g}")
    print(f"{'incoherent model':<28} {'SI LSD':>8} {'SD LSD':>8} {'SDshuf':>8} {'SI-SD':>7} {'s.e.':>6} "
          f"{'shuf-SD':>8} {'s.e.':>6}")
    for vname, r in rows.items():
        si, sd, sh = np.array(r["si"]), np.array(r["sd"]), np.array(r["shuf"])
        g, c = si - sd, sh - sd
        out[vname] = {"si_lsd_db": float(si.mean()), "sd_lsd_db": float(sd.mean()),
                      "sd_shuffled_lsd_db": float(sh.mean()), "gap_db": float(g.mean()), "gap_se_db": _se(g),
                      "label_gain_db": float(c.mean()), "label_gain_se_db": _se(c),
                      "gap_per_utterance_db": [float(x) for x in g], "label_gain_per_utterance_db": [float(x) for x in c]}
        print(f"{vname:<28} {si.mean():8.2f} {sd.mean():8.2f} {sh.mean():8.2f} {g.mean():+7.2f} {_se(g):6.2f} "
              f"{c.mean():+8.2f} {_se(c):6.2f}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
