"""Peak memory per worker against corpus size (issue: memory stays flat in corpus size).

Builds random_phoneme shards for a speech corpus of N utterances and of 10 N (the toy corpus's
speech clips listed again under new ids, so the audio work grows but nothing else changes),
with 2 workers and 20 samples per shard, and reports

- the peak RSS of the shard workers (each shard job records its process's ``ru_maxrss`` in the
  shard's sidecar), and
- the peak RSS of the largest process of the run (the main process, which plans the shards and
  writes index and stats, or one of its workers), from ``getrusage(RUSAGE_CHILDREN)``.

Run: ``python bench/memory_flat.py [--n 60]`` (about a minute for the default).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
from pathlib import Path


def corpus(root: Path, n: int) -> Path:
    base = [json.loads(l) for l in (root / "toy" / "speech.jsonl").read_text().splitlines()]
    out = root / f"speech_{n}.jsonl"
    with open(out, "w") as f:
        for i in range(n):
            r = dict(base[i % len(base)])
            r["id"] = f"{r['id']}_r{i:06d}"
            r["source"] = str((root / "toy" / r["source"]).resolve())
            r.pop("alignment", None)
            f.write(json.dumps(r) + "\n")
    return out


def run(root: Path, n: int, workers: int) -> dict:
    manifest = corpus(root, n)
    cfg = root / f"cfg_{n}.toml"
    cfg.write_text(
        f'[pipeline]\nwork_dir = "{root}/work_{n}"\nworkers = {workers}\n'
        f'[corpus]\ntoy = true\ntoy_dir = "{root}/toy"\nspeech = "{manifest}"\n'
        f'[estimate]\noutput = "{root}/models.h5"\n'
        f'[shards]\nout_dir = "{root}/shards_{n}"\nmax_count = 20\n'
    )
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    subprocess.run([sys.executable, "-m", "augment.cli", "shards", "build", "--config", str(cfg),
                    "--technique", "random_phoneme"], check=True, capture_output=True)
    run_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    sidecars = list((root / f"shards_{n}" / "random_phoneme").glob("*.tar.json"))
    worker_kb = max(json.loads(p.read_text())["worker_peak_rss_kb"] for p in sidecars)
    return {"utterances": n, "shards": len(sidecars), "worker_peak_rss_mb": worker_kb / 1024,
            "run_peak_rss_mb": max(run_kb, before) / 1024}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=60, help="utterances of the small corpus (the large has 10 n)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    args = ap.parse_args()
    from augment.recipes.toy import generate_toy_corpus

    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        generate_toy_corpus(root / "toy")
        small = run(root, args.n, args.workers)
        large = run(root, 10 * args.n, args.workers)
    res = {"small": small, "large": large,
           "worker_growth": large["worker_peak_rss_mb"] / small["worker_peak_rss_mb"],
           "run_growth": large["run_peak_rss_mb"] / small["run_peak_rss_mb"]}
    print("| corpus | shards | peak RSS per worker | peak RSS of any process of the run |")
    print("|---|---:|---:|---:|")
    for r in (small, large):
        print(f"| {r['utterances']} utterances | {r['shards']} | {r['worker_peak_rss_mb']:.0f} MB | {r['run_peak_rss_mb']:.0f} MB |")
    print(f"growth ×10 corpus: worker {res['worker_growth']:.2f}×, run {res['run_growth']:.2f}×")
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
