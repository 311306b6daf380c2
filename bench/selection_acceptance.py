"""Acceptance of ``[estimate] select = "auto"`` on a real set: nested cross-validation (issue #20, item d).

On the work folder of a built pipeline (``ovaug models build`` has downsampled and labelled the
pairs), every recording of the manifest (all splits, ``--train-only`` for the train split) is one
talker's utterance. The selection's folds (:func:`augment.stages.selection.folds_of`) are scored
for every candidate (:func:`augment.stages.selection._fold_job`, the same simulation and criterion
as ``models build``). Then, for each *outer* fold, the selection is run on the other recordings
alone (its own inner folds, models without the outer fold's recordings) and the setting it chooses
is scored on the outer fold: the selection's held-out score. It is compared with every fixed
candidate's mean over the same outer folds (the best of them is chosen with hindsight, so the
comparison favours the fixed settings). With fewer inner folds than
:data:`augment.constants.SELECT_MIN_FOLDS` the selection takes its documented fallback.

Printed: per candidate the mean ± s.e. over the outer folds of J, LSD, the mean and the largest
(any fold, any octave) |MSC deviation|, and the largest |MSC bias| (per octave, the mean over the
folds of MSC_sim − MSC_rec: how far the simulation is from the recordings on average, which a
single held-out talker's own coherence does not blur); the nested selection's choices, its held-out J and LSD, and the gap to the
best fixed candidate (acceptance: selected ≤ best + 0.3 dB).

    .venv/bin/python bench/selection_acceptance.py --config pipelines/taps.toml [--json out.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from augment.config import load_config
from augment.dsp.selection import candidate_grid, candidate_name, candidate_table, choose, standard_error
from pair_work import sums_per_utterance, utterances_by_talker
from augment.stages.selection import _fold_job, folds_of


def fold_scores(work, utts, sums, hb, inv, candidates, seed, resampler) -> dict:
    """``{fold id: {candidate name: FoldScore}}`` for the folds of ``utts``."""
    talker_of = {u: t for t, us in utts.items() for u in us}
    out = {}
    for fid, kind, held in folds_of(utts):
        out[fid] = _fold_job((work, kind, held, utts, talker_of, {u: sums[u] for u in talker_of},
                              {u: hb[u] for u in talker_of}, inv, candidates, {"prior": "speech_independent"},
                              seed, resampler))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--train-only", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    cfg = load_config(args.config)
    work, inv, utts = utterances_by_talker(cfg, not args.train_only)
    utts = {t: sorted(u) for t, u in utts.items()}
    sums, hb = sums_per_utterance(work, inv, utts, str(cfg.estimate.hb_noise_floor))
    candidates = candidate_grid()
    resampler = cfg.simulate.resampler
    outer = fold_scores(work, utts, sums, hb, inv, candidates, args.seed, resampler)
    table = candidate_table(outer, candidates)
    for r in table:  # the MSC bias per octave: mean over the outer folds of MSC_sim − MSC_rec
        d = np.mean([outer[f][r["name"]].msc_diff for f in outer], axis=0)
        r["msc_bias"] = [float(x) for x in d]
        r["msc_bias_max"] = float(np.nanmax(np.abs(d)))
    nested = {}
    for fid, kind, held in folds_of(utts):
        inner_utts = {t: [u for u in us if u not in held] for t, us in utts.items()}
        inner_utts = {t: us for t, us in inner_utts.items() if us}
        inner = fold_scores(work, inner_utts, sums, hb, inv, candidates, args.seed, resampler)
        setting, reason, decided = choose(candidate_table(inner, candidates), len(inner))
        name = candidate_name(setting)
        sc = outer[fid][name]
        nested[fid] = {"chosen": name, "decided": decided, "inner_folds": len(inner),
                       "criterion_db": sc.criterion_db, "lsd_db": sc.lsd_db, "msc_dev_max": sc.msc_dev_max,
                       "msc_diff": list(sc.msc_diff)}
    sel_j = np.array([v["criterion_db"] for v in nested.values()])
    sel_l = np.array([v["lsd_db"] for v in nested.values()])
    best_j = min(table, key=lambda r: r["criterion_db"])
    best_l = min(table, key=lambda r: r["lsd_db"])
    print(f"{args.config}: {len(outer)} outer folds ({', '.join(outer)})")
    print("| candidate | J / dB | LSD / dB | MSC dev mean | MSC dev max (any fold) | MSC bias max (mean over folds) |\n"
          "|---|---:|---:|---:|---:|---:|")
    for r in table:
        print(f"| {r['name']} | {r['criterion_db']:.2f} ± {r['criterion_se_db']:.2f} | {r['lsd_db']:.2f} ± "
              f"{r['lsd_se_db']:.2f} | {r['msc_dev']:.3f} | {r['msc_dev_max']:.2f} | {r['msc_bias_max']:.2f} |")
    for fid, v in nested.items():
        print(f"nested {fid}: {v['chosen']}{'' if v['decided'] else ' (fallback)'} from {v['inner_folds']} inner folds: "
              f"J {v['criterion_db']:.2f}, LSD {v['lsd_db']:.2f} dB, MSC dev max {v['msc_dev_max']:.2f}")
    bias = np.nanmax(np.abs(np.mean([v["msc_diff"] for v in nested.values()], axis=0)))
    print(f"selected (nested): J {sel_j.mean():.2f} ± {standard_error(sel_j):.2f}, LSD {sel_l.mean():.2f} ± "
          f"{standard_error(sel_l):.2f} dB, MSC bias max {bias:.2f}")
    print(f"best fixed by J: {best_j['name']} J {best_j['criterion_db']:.2f}; selected − best {sel_j.mean() - best_j['criterion_db']:+.2f} dB")
    print(f"best fixed by LSD: {best_l['name']} LSD {best_l['lsd_db']:.2f}; selected − best {sel_l.mean() - best_l['lsd_db']:+.2f} dB")
    if args.json:
        args.json.write_text(json.dumps({"table": table, "nested": nested,
                                         "selected_criterion_db": float(sel_j.mean()), "selected_lsd_db": float(sel_l.mean()),
                                         "best_fixed_criterion": best_j["name"], "best_fixed_lsd": best_l["name"]},
                                        indent=1, default=str))


if __name__ == "__main__":
    main()
