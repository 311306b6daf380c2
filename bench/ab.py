"""A/B timing of two versions of the package on a kept benchmark work folder, alternating runs.

    python bench/bench.py --work /tmp/bw --keep            # once: corpus, models, labels
    python bench/ab.py /tmp/bw --before /tmp/old-tree [--rounds 3] [--workers 1] [--what dsp shards floor]

``--before`` is a folder holding the other ``augment`` package (e.g. ``git worktree add
/tmp/old-tree <commit>``). Each round runs every measurement once with the current package and
once with the other one, alternating, each in a fresh process (bench.py's child tasks); the
medians over the rounds and their ratio are printed. On a shared or virtual machine whose speed
drifts by 10-20 % from minute to minute, this is what makes a before/after trustworthy.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def main(argv=None) -> int:
    import harness

    ap = argparse.ArgumentParser()
    ap.add_argument("work")
    ap.add_argument("--before", required=True)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--what", nargs="+", default=["dsp", "shards", "floor"], choices=("dsp", "shards", "floor"))
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    work = Path(a.work).resolve()
    base = {"config": str(work / "bench.toml"), "work": str(work)}
    tasks = {
        "dsp": ("dsp", {**base, "n": 150, "reps": 1}, [("pipeline_ms", "DSP pipeline, ms per sample"),
                                                         ("chain_over_pipeline", "DSP chain / pipeline"),
                                                         ("encode_fields_ms", "encode fields + json, ms")]),
        "shards": ("shards", {**base, "impl": "pipeline", "workers": a.workers, "tag": "ab"},
                   [("rt", f"pipeline end-to-end, {a.workers} worker(s), x real time"),
                    ("cpu_ms_per_sample", "pipeline end-to-end, CPU ms per sample"),
                    ("peak_rss_worker_mb", "pipeline peak RSS per worker, MiB")]),
        "floor": ("shards", {**base, "impl": "floor", "workers": a.workers, "tag": "ab"},
                  [("rt", f"codec floor, {a.workers} worker(s), x real time"),
                   ("cpu_ms_per_sample", "codec floor, CPU ms per sample")]),
    }
    got: dict = {}
    for k in range(a.rounds):
        for what in a.what:
            task, args, _ = tasks[what]
            for variant, root in (("after", None), ("before", a.before)) if k % 2 == 0 else (
                    ("before", a.before), ("after", None)):
                r = harness.run_child(task, args, package_root=root)
                got.setdefault((what, variant), []).append(r)
                print(f"round {k + 1} {what} {variant}: " + ", ".join(
                    f"{key} {r[key]:.2f}" for key, _ in tasks[what][2]), file=sys.stderr, flush=True)
    lines = [f"A/B, {a.rounds} alternating rounds, medians (before = {a.before}):", "",
             "| measurement | before | after | after / before |", "|---|---:|---:|---:|"]
    for what in a.what:
        for key, name in tasks[what][2]:
            b = statistics.median(r[key] for r in got[(what, "before")])
            c = statistics.median(r[key] for r in got[(what, "after")])
            lines.append(f"| {name} | {b:.2f} | {c:.2f} | {c / b:.2f} |")
    text = "\n".join(lines)
    print(text)
    if a.out:
        Path(a.out).write_text(json.dumps({"table_markdown": text, "runs": {
            f"{w}/{v}": rs for (w, v), rs in got.items()}}, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
