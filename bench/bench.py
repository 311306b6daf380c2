"""Throughput and memory benchmark of the ovaug pipeline stages, side by side with a codec floor
and a peer-style chain (see bench/README.md).

    python bench/bench.py [--quick] [--out bench/results.json] [--work DIR] [--workers N]

Every measurement runs in a fresh child process of this script (``--child TASK``), so peak
memory is per measurement and no state carries over; the parent only orchestrates, collects the
JSON the children write and prints the tables. harness.py: child runner, timing, RSS;
tasks.py: the measurements (public functions of the package only); report.py: the tables.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

# The shard runs, side by side on the same plan: (tag, label, impl, extra config keys, modules the
# workers import before the run, in every round). A new row is one line, e.g. a reduced field set:
#   ("pipeline_3f", "(c) pipeline, fields outer/inear/clean", "pipeline",
#    {"shards": {"fields": ["outer", "inear", "clean"]}}, (), True),
# (and the same with impl "floor" for its own floor: the floor encodes [shards] fields).
FIELDS_3 = ["outer", "inear", "clean"]  # a trainer that does no remixing
CHEAP_CODEC = {"flac16_fields": ["noise_outer", "noise_inear"], "flac_level": 0}
#: the paper's chain (pipelines/paper.toml's [simulate] keys): what the peer-style chain implements
PAPER_CHAIN = {"simulate": {"high_band": False, "resampler": "scipy-default", "coherence_matched": False,
                            "random_labels": "all"}}
SHARD_VARIANTS = [
    ("floor", "(a) codec floor", "floor", {}, (), True),
    ("pipeline", "(c) pipeline", "pipeline", {}, (), True),
    ("chain", "(b) peer-style chain", "chain", {}, (), True),
    ("pipeline_wds", "(c) pipeline, workers import webdataset first (the old writer's import)", "pipeline",
     {}, ("webdataset",), False),
    ("floor_3f", "(a) codec floor, [shards] fields = outer, inear, clean", "floor", {"shards": {"fields": FIELDS_3}},
     (), False),
    ("pipeline_3f", "(c) pipeline, [shards] fields = outer, inear, clean", "pipeline", {"shards": {"fields": FIELDS_3}},
     (), False),
    # the codec's cost as a choice (issue 23): noise fields 16-bit, FLAC level 0 (targets stay 24-bit)
    ("floor_cheap", "(a) codec floor, noise fields 16-bit, flac_level 0", "floor", {"shards": CHEAP_CODEC}, (), False),
    ("pipeline_cheap", "(c) pipeline, noise fields 16-bit, flac_level 0", "pipeline", {"shards": CHEAP_CODEC}, (),
     False),
]
BEFORE_VARIANTS = [
    ("floor_before", "(a) codec floor, before", "floor", {}, (), True),
    ("pipeline_before", "(c) pipeline, before", "pipeline", {}, (), True),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small corpus, smoke test (< 1 min)")
    ap.add_argument("--out", default=str(HERE / "results.json"))
    ap.add_argument("--work", default=None, help="work folder (default: a temporary folder, removed)")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--technique", default="speech_dependent_individual")
    ap.add_argument("--format", default="flac24", choices=("flac24", "npy"), help="shard audio format")
    ap.add_argument("--keep", action="store_true", help="keep the work folder")
    ap.add_argument("--compare", help="an earlier results JSON: also print a before/after table")
    ap.add_argument("--before", help="folder with another augment package (the code before a change): its "
                    "pipeline and floor run interleaved with the current ones, for a before/after in the same run")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds of the side-by-side shard runs")
    ap.add_argument("--chain-1", action="store_true", help="also run the peer chain with 1 worker")
    ap.add_argument("--dsp-only", action="store_true", help="only the DSP-only and codec measurements, in --work "
                    "(a folder an earlier run kept with --keep), --rounds interleaved rounds (with --before: both trees)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--child-args", help=argparse.SUPPRESS)
    ap.add_argument("--child-result", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        from tasks import TASKS

        out = TASKS[a.child](json.loads(a.child_args))
        Path(a.child_result).write_text(json.dumps(out))
        return 0

    import corpus
    import report
    from harness import machine_info, run_child, write_config

    if a.dsp_only:
        return dsp_only(a)

    t_all = time.perf_counter()
    W = a.workers
    work = Path(a.work).resolve() if a.work else Path(tempfile.mkdtemp(prefix="ovaug-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    spec = corpus.QUICK if a.quick else corpus.FULL
    variants = SHARD_VARIANTS + (BEFORE_VARIANTS if a.before else [])
    res: dict = {"quick": a.quick, "workers": W, "machine": machine_info(), "work": str(work),
                 "variant_names": {v[0]: v[1] for v in variants}, "variant_order": [v[0] for v in variants]}
    log = lambda msg: print(f"[{time.perf_counter() - t_all:6.1f} s] {msg}", file=sys.stderr, flush=True)  # noqa: E731
    try:
        log(f"corpus -> {work / 'corpus'}")
        t = time.perf_counter()
        res["corpus"] = corpus.generate(work / "corpus", spec, threads=W)
        res["corpus"]["wall_s"] = time.perf_counter() - t
        for sub in ("work", "models"):  # stale pipeline outputs of an earlier run with the same --work
            shutil.rmtree(work / sub, ignore_errors=True)
        cfg = write_config(work, work / "corpus", W, 10 if a.quick else 40, 1 if a.quick else 3, a.technique, a.format)
        base = {"config": str(cfg), "work": str(work)}
        log("models build (downsample, align manifest, estimate)")
        res["models"] = run_child("models", base)
        log("forced alignment")
        res["align"] = run_child("align", base)
        T, U = (12, 306) if not a.quick else (2, 20)
        log(f"estimation {T} x {U}")
        res["estimate_replicated"] = run_child("estimate_replicated", {**base, "talkers": T, "utterances": U})
        log("models build on the toy corpus, select off / auto")
        res["select_cost"] = run_child("select_cost", {**base, "workers": W, "rounds": 1 if a.quick else 2})
        log("speech corpus downsample")
        res["prep_speech"] = run_child("prep_speech", base)
        res["shards"], res["shard_runs"] = {}, []
        rounds = 1 if a.quick else a.rounds
        runs = [(v, W, k) for k in range(rounds) for v in variants if v[5] or k == 0]
        if W > 1:
            one = {"floor", "pipeline"} | ({"chain"} if a.chain_1 else set()) | ({"pipeline_before"} if a.before else set())
            runs += [(v, 1, 0) for v in variants if v[0] in one]
        for (tag, _, impl, extra, preload, _), w, k in runs:  # interleaved; the shortest run of each counts
            log(f"shards {tag}, {w} worker(s), round {k + 1}")
            r = run_child("shards", {**base, "impl": impl, "workers": w, "tag": tag, "extra": extra,
                                     "preload": list(preload)},
                          package_root=a.before if tag.endswith("_before") else None)
            r["round"], r["tag"] = k, tag
            res["shard_runs"].append(r)
            key = f"{tag}_w{w}"
            if key not in res["shards"] or r["wall_s"] < res["shards"][key]["wall_s"]:
                res["shards"][key] = r
        log("DSP only")
        n_dsp = 16 if a.quick else 150
        roots = [None, a.before] * (1 if a.quick else 2) if a.before else [None]
        for root in roots:  # interleaved, the best of each counts
            r = run_child("dsp", {**base, "n": n_dsp, "reps": 1 if (a.quick or a.before) else 2}, package_root=root)
            key = "dsp_before" if root else "dsp"
            if key not in res or r["pipeline_ms"] < res[key]["pipeline_ms"]:
                res[key] = r
        log("codec options")  # the codec's cost per [shards] choice (the current package's make_sample)
        res["codec"] = run_child("codec", {**base, "n": 8 if a.quick else 40, "reps": 1 if a.quick else 2})
        # last (its 5 kHz copies use the scipy-default resampler, so the models are rebuilt for it)
        log("DSP only, the paper's chain")
        res["dsp_paper"] = run_child("dsp", {**base, "n": n_dsp, "reps": 1 if a.quick else 2, "extra": PAPER_CHAIN})
    finally:
        if not a.keep and not a.work:
            shutil.rmtree(work, ignore_errors=True)
    sh = res["shards"]
    if W > 1 and sh.get("pipeline_w1", {}).get("md5") is not None:
        res["pipeline_outputs_identical_1_vs_W_workers"] = sh["pipeline_w1"]["md5"] == sh[f"pipeline_w{W}"]["md5"]
    for r in list(sh.values()) + res["shard_runs"]:
        r.pop("md5", None)
    res["machine"]["loadavg_at_end"] = os.getloadavg()
    res["targets"] = report.targets(res)
    res["total_wall_s"] = time.perf_counter() - t_all
    res["table_markdown"] = report.report(res)
    print(res["table_markdown"])
    if a.before:
        res["before_after_markdown"] = report.before_after(res)
        print("\nBefore (" + a.before + ") / after, same run:\n\n" + res["before_after_markdown"])
    if a.compare:
        res["compare_markdown"] = report.compare(res, json.loads(Path(a.compare).read_text()))
        print("\nBefore (" + a.compare + ") / after:\n\n" + res["compare_markdown"])
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
    print(f"\ntotal {res['total_wall_s']:.0f} s; results in {a.out}")
    return 0


def dsp_only(a) -> int:
    """``--dsp-only``: the DSP-only rows (default and paper chain, each with its FFT floor; with
    ``--before`` the other tree's too, interleaved) and the codec options, in a kept work folder."""
    import report
    from harness import machine_info, run_child

    if not a.work or not (Path(a.work) / "bench.toml").exists():
        raise SystemExit("bench: --dsp-only needs --work DIR of an earlier run kept with --keep")
    work = Path(a.work).resolve()
    base = {"config": str(work / "bench.toml"), "work": str(work)}
    t_all = time.perf_counter()
    res: dict = {"quick": a.quick, "machine": machine_info(), "work": str(work), "dsp_only": True, "runs": []}
    n = 16 if a.quick else 150
    roots = [None, a.before] if a.before else [None]
    for extra, key in ((None, "dsp"), (PAPER_CHAIN, "dsp_paper")):  # the paper chain last (its models are rebuilt)
        for k in range(max(1, a.rounds)):
            for root in roots:
                print(f"[{time.perf_counter() - t_all:6.1f} s] {key}{' before' if root else ''}, round {k + 1}",
                      file=sys.stderr, flush=True)
                r = run_child("dsp", {**base, "n": n, "reps": 1, **({"extra": extra} if extra else {})},
                              package_root=root)
                r["round"], r["before"] = k, bool(root)
                res["runs"].append({"key": key, **r})
                name = key + ("_before" if root else "")
                if name not in res or r["pipeline_ms"] < res[name]["pipeline_ms"]:
                    res[name] = r
        if extra is None:
            res["codec"] = run_child("codec", {**base, "n": 8 if a.quick else 40, "reps": 2})
    res["machine"]["loadavg_at_end"] = os.getloadavg()
    res["total_wall_s"] = time.perf_counter() - t_all
    res["table_markdown"] = report.dsp_only_report(res)
    print(res["table_markdown"])
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
    print(f"\ntotal {res['total_wall_s']:.0f} s; results in {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
