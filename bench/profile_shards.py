"""Profile one process rendering shards (cProfile), for finding hot spots.

    python bench/bench.py --work /tmp/bf --keep          # once, leaves the corpus and work dir
    python bench/profile_shards.py /tmp/bf [--impl pipeline|floor|chain] [--shards 3] [--top 30]
    PYTHONPATH=/tmp/old-tree python bench/profile_shards.py /tmp/bf --stages   # the same table for another tree

Runs the first ``--shards`` shard jobs of the benchmark's plan in this process (no workers)
under cProfile and prints the functions with the largest own time and the wall time per sample.
``--stages``: instead, the cumulative time per sample of the DSP's stage functions
(:data:`STAGES`, profiled; compare two trees by running both, alternately).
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


#: the DSP's stages as ``(file name, function)``: what ``--stages`` reports (cumulative, per sample)
STAGES = [
    ("recipe.py", "render_sample"), ("shards.py", "model_inputs"), ("simulate.py", "frame_rtfs"),
    ("mix.py", "choose_segment"), ("simulate.py", "simulate_inear_segment"),
    ("simulate.py", "_low_band_range"), ("polyphase.py", "resample_range"), ("simulate.py", "simulate_inear_5k"),
    ("high_band.py", "join_high_band"), ("spatial.py", "spatialize"), ("spatial.py", "add_white_noise"),
    ("mix.py", "mix_sample"), ("mix.py", "joint_clipping_rescale"), ("mix.py", "normalization_stats"),
    ("write.py", "make_sample"), ("audio.py", "read_mono"),
]


def stage_table(stats: pstats.Stats, n: int) -> str:
    """Markdown rows: the cumulative ms per sample of each of :data:`STAGES` (0 where not called)."""
    cum: dict[tuple[str, str], float] = {}
    for (fname, _, func), (_, _, _, ct, _) in stats.stats.items():
        key = (os.path.basename(fname), func)
        cum[key] = cum.get(key, 0.0) + ct
    rows = ["| stage | ms per sample (profiled) |", "|---|---:|"]
    rows += [f"| {f}:{fn} | {1e3 * cum.get((f, fn), 0.0) / n:.3f} |" for f, fn in STAGES]
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("work")
    ap.add_argument("--impl", default="pipeline", choices=("pipeline", "floor", "chain"))
    ap.add_argument("--shards", type=int, default=3)
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--sort", default="tottime")
    ap.add_argument("--no-profile", action="store_true", help="time only")
    ap.add_argument("--stages", action="store_true", help="the DSP stages' cumulative ms per sample")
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
    if pr and a.stages:
        print(stage_table(pstats.Stats(pr), n))
    elif pr:
        pstats.Stats(pr).sort_stats(a.sort).print_stats(a.top)
    shutil.rmtree(out, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
