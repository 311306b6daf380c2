"""SD − SI gap with and without the coherence-matched part, per real set (issue #20, deliverable 2).

On the work folder of a built pipeline (``ovaug models build`` has downsampled and labelled the
pairs), every held-out fold of the selection (:func:`augment.stages.selection.folds_of`: leave one
utterance out for talkers with >= 2 utterances, leave one talker out with >= 3 talkers) is
simulated with the speech-independent and the speech-dependent technique of the fold's model
(the held-out talker's own for an utterance fold, the others' average for a talker fold), and
scored against the recorded in-ear signal (:func:`augment.dsp.selection.fold_score`). Reported:
LSD (50–2300 Hz) of SI and SD, the gap SI − SD, and the **shuffled-label control** (SD with the
utterance's label segments in a random order, :func:`augment.stages.evaluate.shuffled_segments`):
``shuf − SD`` is the part of SD's advantage that comes from matching the labels to the speech (the
speech dependence the recordings show, where it is > 0), the rest of SI − SD is level. Also SD's
criterion J and its MSC deviation (mean and largest per octave, :mod:`augment.dsp.selection`).
Incoherent models (rows):

- ``none``: no coherence-matched part (the paper's transfers only);
- ``pooled-fallback``: issue #8's coherence-matched part (a label's own ratio from 8 frames, else
  the talker's pooled ratio; the default);
- ``label-shrinkage`` (``n0`` 8 or 64 frames; its prior without ``sil``; with the SI part from the
  SD residual): the label's ratio shrunk toward the pooled one by frame count
  (:func:`augment.dsp.coherence.shrunk_label_ratios`);
- ``SD residual pooled for every label and SI``: no speech dependence in the incoherent part;
- ``envelope-following b=β``: :func:`augment.dsp.coherence.envelope_variances`, the incoherent part
  scaled with the outer frame's energy to the power 1 − β and its power envelope (±2 bins) to β.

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
from augment.dsp.coherence import incoherent_model
from augment.dsp.selection import fold_score, recorded_pair
from augment.dsp.simulate import model_length, simulate_inear
from augment.io.audio import read_mono
from augment.io.hashing import rng_for
from augment.io.workdir import audio_paths, frame_labels
from pair_work import sums_per_utterance, utterances_by_talker
from augment.stages.evaluate import shuffled_segments
from augment.stages.selection import _fold_models, folds_of

VARIANTS = {
    "none": None,
    "pooled-fallback": {"label_model": "pooled-fallback"},
    "label-shrinkage": {"label_model": "label-shrinkage"},
    "label-shrinkage n0=64": {"label_model": "label-shrinkage", "min_frames": 64},
    "label-shrinkage, prior w/o sil": {"label_model": "label-shrinkage", "no_sil": True},
    "label-shrinkage, SI from SD residual": {"label_model": "label-shrinkage", "si_source": "sd_residual"},
    "SD residual pooled for every label and SI": {"label_model": "label-shrinkage", "si_source": "sd_residual",
                                                  "min_frames": 10**9},
    "envelope-following b=0.3": {"envelope": 0.3},
    "envelope-following b=0.5": {"envelope": 0.5},
    "envelope-following b=0.7": {"envelope": 0.7},
    "envelope-following b=1": {"envelope": 1.0},
}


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
    work, inv, utts = utterances_by_talker(cfg, args.all_splits)
    sums, hb = sums_per_utterance(work, inv, utts, str(cfg.estimate.hb_noise_floor))
    talker_of = {u: t for t, us in utts.items() for u in us}
    rows: dict[str, dict[str, list[float]]] = {v: {"si": [], "sd": [], "shuf": [], "sd_j": [], "sd_msc": [], "sd_msc_max": []}
                                               for v in VARIANTS}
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
                if vname == "none":
                    inc = None
                elif "envelope" in v:
                    inc = m.incoherent(envelope=v["envelope"])
                else:
                    inc = incoherent_model(m.residual, m.energy, m.frames, m.si_residual, m.hb_residual,
                                           m.hb_energy, **v)
                for tech, key, lb in (("speech_independent_individual", "si", lab),
                                      ("speech_dependent_individual", "sd", lab),
                                      ("speech_dependent_individual", "shuf", shuf)):
                    y, _ = simulate_inear(xo, tech, m.si, m.sd, lb, args.alpha, rng_for(args.seed, f"select/{u}"),
                                          hb_rtf=m.hb if args.high_band else None, resampler=cfg.simulate.resampler,
                                          incoherent=inc)
                    fs = fold_score(pair, y)
                    rows[vname][key].append(fs.lsd_db)
                    if key == "sd":
                        rows[vname]["sd_j"].append(fs.criterion_db)
                        rows[vname]["sd_msc"].append(fs.msc_dev)
                        rows[vname]["sd_msc_max"].append(fs.msc_dev_max)
    out = {}
    print(f"{args.config}: {len(folds)} folds ({', '.join(f[0] for f in folds)}), estimator {args.estimator}, "
          f"high band {'on' if args.high_band else 'off'}, alpha {args.alpha:g}")
    print(f"{'incoherent model':<28} {'SI LSD':>8} {'SD LSD':>8} {'SDshuf':>8} {'SI-SD':>7} {'s.e.':>6} "
          f"{'shuf-SD':>8} {'s.e.':>6} {'SD J':>6} {'MSCdev':>6} {'max':>5}")
    for vname, r in rows.items():
        si, sd, sh = np.array(r["si"]), np.array(r["sd"]), np.array(r["shuf"])
        g, c = si - sd, sh - sd
        out[vname] = {"si_lsd_db": float(si.mean()), "sd_lsd_db": float(sd.mean()),
                      "sd_shuffled_lsd_db": float(sh.mean()), "gap_db": float(g.mean()), "gap_se_db": _se(g),
                      "label_gain_db": float(c.mean()), "label_gain_se_db": _se(c),
                      "sd_criterion_db": float(np.mean(r["sd_j"])), "sd_msc_dev": float(np.mean(r["sd_msc"])),
                      "sd_msc_dev_max": float(np.max(r["sd_msc_max"])),
                      "gap_per_utterance_db": [float(x) for x in g], "label_gain_per_utterance_db": [float(x) for x in c]}
        print(f"{vname:<28} {si.mean():8.2f} {sd.mean():8.2f} {sh.mean():8.2f} {g.mean():+7.2f} {_se(g):6.2f} "
              f"{c.mean():+8.2f} {_se(c):6.2f} {np.mean(r['sd_j']):6.2f} {np.mean(r['sd_msc']):6.3f} "
              f"{np.max(r['sd_msc_max']):5.2f}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
