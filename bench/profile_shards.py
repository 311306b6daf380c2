"""Profile one process rendering shards (cProfile), for finding hot spots.

    python bench/bench.py --work /tmp/bf --keep          # once, leaves the corpus and work dir
    python bench/profile_shards.py /tmp/bf [--impl pipeline|floor|chain] [--shards 3] [--top 30]

Runs the first ``--shards`` shard jobs of the benchmark's plan in this process (no workers)
under cProfile and prints the functions with the largest own time and the wall time per sample.
"""

from __future__ import annotations

import argparse
import os
import cProfile
import pstats
import shutil
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("work")
    ap.add_argument("--impl", default="pipeline", choices=("pipeline", "floor", "chain"))
    ap.add_argument("--shards", type=int, default=3)
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--sort", default="tottime")
    ap.add_argument("--no-profile", action="store_true", help="time only")
    a = ap.parse_args(argv)

    import baselines
    from augment.config import load_config
    from augment.stages import pipeline as P
    from augment.stages import shards as S

    work = Path(a.work)
    out = work / "out" / f"profile_{a.impl}"
    shutil.rmtree(out, ignore_errors=True)
    cfg = load_config(work / os.environ.get("BENCH_TOML", "bench.toml"), {"pipeline": {"workers": 1}, "shards": {"out_dir": str(out)}})
    plan = P.plan_set(cfg, echo=lambda *x: None)
    groups = [(split, i, g) for split, sh in plan.shards.items() for i, g in enumerate(sh)][: a.shards]
    if a.impl == "pipeline":
        jobs = [(split, i, g, plan.ctx, str(out), "x", False) for split, i, g in groups]
        fn = S.shard_job
    else:
        jobs = [(split, i, g, plan.ctx, str(out)) for split, i, g in groups]
        fn = baselines.floor_shard_job if a.impl == "floor" else baselines.chain_shard_job
    out.mkdir(parents=True, exist_ok=True)
    fn(jobs[0][:2] + (jobs[0][2][:2],) + jobs[0][3:])  # warm caches (models, devices, imports)
    n = sum(len(j[2]) for j in jobs)
    pr = None if a.no_profile else cProfile.Profile()
    t = time.perf_counter()
    if pr:
        pr.enable()
    for j in jobs:
        fn(j)
    if pr:
        pr.disable()
    wall = time.perf_counter() - t
    print(f"{a.impl}: {n} samples, {1e3 * wall / n:.2f} ms/sample{' (profiled)' if pr else ''}")
    if pr:
        pstats.Stats(pr).sort_stats(a.sort).print_stats(a.top)
    shutil.rmtree(out, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
