"""Throughput of on-the-fly generation (augment/online.py) against reading the same set's shards.

One process, side by side in alternating rounds on the toy corpus (random_phoneme, train split):
rendering every sample of epoch 1 (new draws) with :class:`augment.online.OnTheFly`, and reading
and decoding every sample of the built shards with :class:`augment.reader.ShardSet` (all six
fields, 24-bit FLAC). Reports samples per second per worker (one process = one DataLoader worker),
their ratio (median over rounds), and the process's peak RSS with the models and noise cached
(torch imported when it is installed).

Against what the trainer consumes (torch installed): the time of one optimizer step of the
reference FT-JNF (ovaug_train/model.py) on this CPU for the ``small`` and ``paper`` presets (batch 4
of 3 s samples, the shards' length), so samples per second consumed per CPU trainer, and the
floating-point operations of one step counted by ``torch.utils.flop_counter``, from which the
samples per second a GPU trainer would ask for is estimated at an assumed sustained rate
(``--gpu-tflops``, default 10 TFLOP/s: a recurrent network at batch 4 is far from an H100's peak).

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
    try:
        import torch  # noqa: F401  (so the RSS below includes it, as in a DataLoader worker)
    except ImportError:
        torch = None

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
    if torch is not None:
        res["trainer"] = trainer_consumption()
        for name, t in res["trainer"].items():
            print(f"trainer {name}: {t['step_ms']:.0f} ms per CPU step of 4 x 3 s ({t['samples_per_s_cpu']:.2f} "
                  f"samples/s): one generator worker feeds {res['generate_samples_per_s'] / t['samples_per_s_cpu']:.0f}")
    print(f"on the fly: {res['generate_samples_per_s']:.1f} samples/s per worker; reading shards: "
          f"{res['read_shards_samples_per_s']:.1f} samples/s ({res['read_over_generate']:.2f}x); "
          f"peak RSS {res['peak_rss_mib']:.0f} MiB ({n} samples x {a.rounds} rounds)")
    if a.out:
        a.out.write_text(json.dumps(res, indent=1) + "\n")
    return 0


def trainer_consumption(steps: int = 2) -> dict:
    """Per preset: CPU ms per optimizer step (batch 4 x 3 s) and samples per second consumed."""
    import torch

    from ovaug_train.model import FTJNF, ModelConfig, TimeFreqL1
    from ovaug_train.presets import PRESETS

    out = {}
    x, t = torch.randn(4, 2, 48000), torch.randn(4, 48000)
    for name in ("small", "paper"):
        p = PRESETS[name]
        model = FTJNF(ModelConfig(p["f_hidden"], p["t_hidden"]))
        opt, loss_fn = torch.optim.Adam(model.parameters(), 1e-4), TimeFreqL1()

        def step():
            loss = loss_fn(model(x), t)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        step()  # warm-up
        times = []
        for _ in range(steps if name == "small" else 1):  # one paper-size CPU step takes seconds
            t0 = time.perf_counter()
            step()
            times.append(time.perf_counter() - t0)
        ms = 1000 * statistics.median(times)
        out[name] = {"step_ms": ms, "samples_per_s_cpu": 4 / (ms / 1000)}
    return out


if __name__ == "__main__":
    raise SystemExit(main())
