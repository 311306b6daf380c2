"""Two ``ovaug-train compare`` output folders on the same test set (e.g. two ``--loss`` values):
per condition the paired difference a − b of each metric, per replicate and test sample (the same
replicate's shards and trainer seed, the same test sample), mean and 95 % bootstrap interval over
test utterances and replicates (``ovaug_train.compare.bootstrap_interval``). Issue 19.

    .venv/bin/python bench/compare_runs_paired.py runs/compare-compressed_complex_mse runs/compare-time_freq_l1
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ovaug_train.compare import CONDITIONS, _ci, _rows, bootstrap_interval, score_matrix, utterance_of


def paired(a: Path, b: Path, metrics=("pesq", "stoi"), n_boot: int = 2000) -> dict:
    ua, ub = (json.loads((d / "unprocessed.json").read_text()) for d in (a, b))
    if ua["index_hash"] != ub["index_hash"] or [r["key"] for r in ua["rows"]] != [r["key"] for r in ub["rows"]]:
        raise ValueError(f"{a} and {b}: not the same test set (unprocessed.json: other shards or samples)")
    out = {}
    for name, label, *_ in CONDITIONS:
        ra, rb = _rows(a, name, (0, 1, 2, 3, 4)), _rows(b, name, (0, 1, 2, 3, 4))
        reps = sorted(set(ra) & set(rb))
        if not reps:
            continue
        res = {"label": label, "replicates": reps}
        for m in metrics:
            A, keys, _ = score_matrix({r: ra[r] for r in reps}, m)
            B, kb, _ = score_matrix({r: rb[r] for r in reps}, m)
            B = B[:, [kb.index(k) for k in keys]]
            res[m] = bootstrap_interval(A - B, [utterance_of(k) for k in keys], n_boot)
        out[name] = res
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--bootstrap", type=int, default=2000)
    args = ap.parse_args()
    res = paired(Path(args.a), Path(args.b), n_boot=args.bootstrap)
    print(f"paired a − b, a = {args.a}, b = {args.b}\n")
    print("| condition | ΔPESQ a − b | ΔSTOI a − b | replicates |")
    print("|---|---|---|---|")
    for r in res.values():
        print(f"| {r['label']} | {_ci(r['pesq'])} | {_ci(r['stoi'])} | {', '.join(map(str, r['replicates']))} |")


if __name__ == "__main__":
    main()
