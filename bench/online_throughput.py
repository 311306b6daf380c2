"""Throughput of on-the-fly generation (augment/online.py) against reading the same set's shards.

One process, side by side in alternating rounds on the toy corpus (random_phoneme, train split):
rendering every sample of epoch 1 (new draws) with :class:`augment.online.OnTheFly`, and reading
and decoding every sample of the built shards with :class:`augment.reader.ShardSet` (all six
fields, 24-bit FLAC). Reports samples per second per worker (one process = one DataLoader worker),
their ratio (median over rounds), and the process's peak RSS with the models and noise cached.

    python bench/online_throughput.py --out bench/online.json     # part of make bench
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args(argv)

    from augment.config import load_config
    from augment.online import OnTheFly
    from augment.reader import ShardSet
    from augment.recipes.toy import generate_toy_corpus
    from augment.stages.pipeline import build_shards

    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        generate_toy_corpus(root / "toy", seed=0)
        (root / "p.toml").write_text('[pipeline]\nname = "p"\nseed = 0\nworkers = 1\n[corpus]\ntoy = true\n'
                                     'toy_dir = "toy"\n')
        import os
        cwd = os.getcwd()
        os.chdir(root)
        try:
            cfg = load_config(Path("p.toml"))
            build_shards(cfg, "random_phoneme", echo=lambda *x, **k: None)
            otf = OnTheFly(cfg, "random_phoneme", "train")
            shards = ShardSet(root / "shards" / "p" / "random_phoneme", "train")
            n = otf.num_samples
            otf.sample(0, 1), shards[0]  # warm the caches (models, noise, HRTFs, tar scans)
            gen, read = [], []
            for _ in range(a.rounds):
                t = time.perf_counter()
                for k in range(n):
                    otf.sample(k, 1)
                gen.append(n / (time.perf_counter() - t))
                t = time.perf_counter()
                for k in range(n):
                    shards[k]
                read.append(n / (time.perf_counter() - t))
        finally:
            os.chdir(cwd)
    res = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
           "samples": n, "rounds": a.rounds,
           "generate_samples_per_s": statistics.median(gen), "read_shards_samples_per_s": statistics.median(read),
           "read_over_generate": statistics.median(r / g for r, g in zip(read, gen)),
           "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    print(f"on the fly: {res['generate_samples_per_s']:.1f} samples/s per worker; reading shards: "
          f"{res['read_shards_samples_per_s']:.1f} samples/s ({res['read_over_generate']:.2f}x); "
          f"peak RSS {res['peak_rss_mib']:.0f} MiB ({n} samples x {a.rounds} rounds)")
    if a.out:
        a.out.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
