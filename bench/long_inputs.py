"""Long recordings (issue 18): peak memory per process and wall time of every stage on one
synthetic paired recording and one speech file of ``--seconds`` (default 2 h), against the
500 MB-per-worker target (see bench/README.md).

    python bench/long_inputs.py [--seconds 7200] [--workers 2] [--align-seconds 600] [--out bench/long_inputs.json]
    python bench/long_inputs.py --before DIR --seconds 600 --skip-align   # the code before, for comparison

The files are the toy corpus tiled with pauses (augment/recipes/long_recordings.py, 16 kHz pair,
22.05 kHz speech, PCM 16) in a temporary folder that is removed afterwards. Each stage runs in a
fresh child process (bench.py --child): ``models`` = ovaug models build (downsample, align with
the manifest's ground truth, estimate), ``shards`` = ovaug shards build --technique
random_phoneme (the speech file's downsampling and alignment, then the samples), ``align`` =
the phone loop (PocketSphinx) on the pair's first ``--align-seconds`` of pieces. Peak RSS:
``ru_maxrss`` of the stage's main process and the largest of its worker processes.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

TARGET_MB = 500.0  # MB per process (issue 18)


def _config(root: Path, toy: Path, long: dict, workers: int) -> Path:
    text = f"""
[pipeline]
name = "long"
seed = 0
workers = {workers}
work_dir = "{root / 'work'}"

[corpus]
toy = false
recordings = "{long['recordings']}"
speech = "{long['speech']}"
noise = "{toy / 'noise'}"
hrtf = "{toy / 'hrtf'}"

[align]
backend = "manifest"

[estimate]
output = "{root / 'models' / 'long.h5'}"

[spatial]
outer_receiver = "outer"
inear_receiver = "inear"

[shards]
out_dir = "{root / 'shards'}"
samples_per_utterance = 1
"""
    path = root / "long.toml"
    path.write_text(text)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=7200.0, help="length of the pair and of the speech file")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--align-seconds", type=float, default=600.0, help="audio of the phone-loop alignment run")
    ap.add_argument("--skip-align", action="store_true")
    ap.add_argument("--before", help="folder with another augment package (the code before)")
    ap.add_argument("--work", help="work folder (default: a temporary one, removed)")
    ap.add_argument("--out", default=str(HERE / "long_inputs.json"))
    a = ap.parse_args(argv)

    from harness import machine_info, run_child

    from augment.recipes.long_recordings import write_long_corpus
    from augment.recipes.toy import generate_toy_corpus

    root = Path(a.work or tempfile.mkdtemp(prefix="ovaug-long-"))
    res: dict = {"seconds": a.seconds, "workers": a.workers, "machine": machine_info(), "before": a.before,
                 "target_mb": TARGET_MB}
    try:
        t = time.perf_counter()
        generate_toy_corpus(root / "toy", seed=0)
        long = write_long_corpus(root / "toy", root / "long", a.seconds, seed=0)
        res["generate_s"] = time.perf_counter() - t
        cfg = _config(root, root / "toy", long, a.workers)
        base = {"config": str(cfg), "work": str(root), "seconds": a.seconds}
        stages = [("models", "long_models", {}), ("shards", "long_shards", {})]
        if not a.skip_align:
            stages.append(("align", "long_align", {"align_seconds": a.align_seconds}))
        for name, task, extra in stages:
            print(f"[long inputs] {name} ...", file=sys.stderr, flush=True)
            try:
                res[name] = run_child(task, {**base, **extra}, timeout=3600, package_root=a.before)
            except SystemExit as e:  # a stage of the code before may fail (memory): recorded
                res[name] = {"error": str(e)}
    finally:
        if not a.work:
            shutil.rmtree(root, ignore_errors=True)
    Path(a.out).write_text(json.dumps(res, indent=1))
    print(f"long recordings, {a.seconds / 3600:g} h pair + {a.seconds / 3600:g} h speech, {a.workers} workers"
          f"{' (code: ' + a.before + ')' if a.before else ''}:")
    for name in ("models", "shards", "align"):
        r = res.get(name)
        if not r:
            continue
        if "error" in r:
            print(f"  {name}: {r['error']}")
            continue
        worst = max(r["peak_rss_main_mb"], r["peak_rss_workers_mb"])
        print(f"  {name}: {r['wall_s']:.1f} s wall ({r['audio_s'] / r['wall_s']:.0f}x real time), peak RSS main "
              f"{r['peak_rss_main_mb']:.0f} MiB, workers {r['peak_rss_workers_mb']:.0f} MiB: "
              f"{'met' if worst * 1.048576 <= TARGET_MB else 'MISSED'} (<= {TARGET_MB:g} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
