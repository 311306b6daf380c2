"""Throughput benchmark of the ovaug pipeline stages, side by side with a codec floor and a
peer-style chain (see bench/README.md).

    python bench/bench.py [--quick] [--out bench/results.json] [--work DIR] [--workers N]

Every measurement runs in a fresh child process of this script (``--child TASK``), so peak
memory is per measurement and no state carries over; the parent only orchestrates, collects the
JSON the children write and prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

SEG_S = 3.0  # segment length of a sample (pipeline default)


# ============================================================================================
# helpers shared by parent and children
# ============================================================================================


def machine_info() -> dict:
    import numpy
    import scipy
    import soundfile

    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "nproc": os.cpu_count(),
        "sched_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "cpu_model": model,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "soundfile": soundfile.__version__,
        "libsndfile": soundfile.__libsndfile_version__,
        "loadavg_at_start": os.getloadavg(),
    }


def write_config(work: Path, corpus: Path, workers: int, max_count: int, spu: int, technique: str) -> Path:
    """The pipeline configuration of the benchmark (absolute paths, align backend 'manifest')."""
    text = f"""
[pipeline]
name = "bench"
seed = 0
workers = {workers}
work_dir = "{work / 'work'}"
fault_tolerant = false

[corpus]
toy = false
recordings = "{corpus / 'recordings.jsonl'}"
speech = "{corpus / 'speech.jsonl'}"
noise = "{corpus / 'noise'}"
hrtf = "{corpus / 'hrtf'}"

[align]
backend = "manifest"   # the synthesizer's timings; forced alignment is timed separately

[estimate]
output = "{work / 'models' / 'bench.h5'}"

[simulate]
technique = "{technique}"

[shards]
out_dir = "{work / 'shards'}"
max_count = {max_count}
samples_per_utterance = {spu}
"""
    path = work / "bench.toml"
    path.write_text(text)
    return path


def load_cfg(args: dict, **overrides):
    from augment.config import load_config

    return load_config(args["config"], overrides or None)


def peak_rss_children_mb() -> float:
    """Largest peak RSS of the terminated (joblib/loky) worker processes, MiB."""
    try:
        from joblib.externals.loky import get_reusable_executor

        get_reusable_executor().shutdown(wait=True)
    except Exception:  # noqa: BLE001 - no executor was created (workers == 1)
        pass
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0


def peak_rss_self_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _warm(_):
    """Import what a shard job needs (in a worker), so that timings exclude interpreter start-up."""
    import time as _t

    import augment.io.shards  # noqa: F401
    import augment.recipe  # noqa: F401
    import augment.stages.shards  # noqa: F401
    import baselines  # noqa: F401
    import h5py  # noqa: F401
    import scipy.signal  # noqa: F401

    _t.sleep(0.3)
    return os.getpid()


def warm_workers(workers: int) -> float:
    from augment.stages.common import progress_map

    t = time.perf_counter()
    if workers > 1:
        list(progress_map(_warm, list(range(2 * workers)), workers, show=False))
    else:
        import augment.stages.shards  # noqa: F401
        import baselines  # noqa: F401
        import h5py  # noqa: F401
    return time.perf_counter() - t


# ============================================================================================
# child tasks
# ============================================================================================


class StageTimer:
    """Wrap a module-level stage function so every call's wall time is recorded."""

    def __init__(self, module, name: str, log: list):
        self.module, self.name, self.log = module, name, log
        self.fn = getattr(module, name)
        setattr(module, name, self)

    def __call__(self, *a, **k):
        t = time.perf_counter()
        try:
            return self.fn(*a, **k)
        finally:
            self.log.append((self.name, time.perf_counter() - t))


def task_models(args: dict) -> dict:
    """``build_models`` (downsample -> align (manifest) -> estimate -> HDF5), each stage timed."""
    import augment.stages.pipeline as pl

    cfg = load_cfg(args)
    log: list = []
    for name in ("run_downsample", "run_align", "run_estimate"):
        StageTimer(pl, name, log)
    t = time.perf_counter()
    rep = pl.build_models(cfg, echo=lambda *a: None)
    wall = time.perf_counter() - t
    records, _, _ = pl.load_recordings(cfg)
    seconds = sum(r.duration for r in records)
    stages = {n: s for n, s in log}
    return {"wall_s": wall, "stages_s": stages, "utterances": len(records), "audio_s": seconds,
            "talkers": len({r.speaker for r in records}), "rebuilt": rep.rebuilt,
            "workers": cfg["pipeline"]["workers"]}


def task_align(args: dict) -> dict:
    """Forced alignment (espeak G2P + PocketSphinx) of the recordings' outer channels.

    The first half of the utterances is aligned with 1 worker (per-core figure, decoder created
    beforehand on one extra utterance), the second half with ``workers`` workers."""
    from augment.align.inventory import GERMAN_INVENTORY
    from augment.stages.align import run_align
    from augment.stages.common import Failures
    from augment.stages.downsample import audio_paths
    from augment.stages.pipeline import align_items, load_recordings

    cfg = load_cfg(args)
    workers = int(cfg["pipeline"]["workers"])
    src_work = Path(cfg["pipeline"]["work_dir"])
    work = Path(args["work"]) / "align"
    shutil.rmtree(work, ignore_errors=True)
    records, _, _ = load_recordings(cfg)
    items = align_items(records)
    dur = {r.id: r.duration for r in records}
    for it in items:
        dst = audio_paths(work, it.id, "outer", "16k")
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.symlink(audio_paths(src_work, it.id, "outer", "16k"), dst)
    fails = Failures("align", work / "failures.jsonl", fault_tolerant=True, max_rate=1.0)
    warm, rest = items[:1], items[1:]
    half = max(1, len(rest) // 2)
    one, many = rest[:half], rest[half:]
    run_align(warm, work, "forced", "", GERMAN_INVENTORY, fails, 1)  # decoder + G2P engine
    out = {}
    for name, group, w in (("1_worker", one, 1), (f"{workers}_workers", many, workers)):
        if not group:
            continue
        t = time.perf_counter()
        st = run_align(group, work, "forced", "", GERMAN_INVENTORY, fails, w)
        wall = time.perf_counter() - t
        audio = sum(dur[i.id] for i in group)
        out[name] = {"workers": w, "utterances": len(group), "audio_s": audio, "wall_s": wall,
                     "rt": audio / wall, "rt_per_core": audio / wall / w,
                     "methods": {m: list(st.values()).count(m) for m in set(st.values())}}
    out["failed"] = len(fails.items)
    return out


def task_estimate_replicated(args: dict) -> dict:
    """``run_estimate`` for T talkers x U utterances: the downsampled audio and label files of
    the real recordings are symlinked under new ids (utterance j of a talker -> its recording
    j mod n), so the estimator reads, analyses and accumulates T*U real utterances."""
    from augment.align.inventory import GERMAN_INVENTORY
    from augment.stages.align import label_path
    from augment.stages.common import Failures
    from augment.stages.downsample import audio_paths
    from augment.stages.estimate import run_estimate
    from augment.stages.pipeline import load_recordings

    cfg = load_cfg(args)
    workers = int(cfg["pipeline"]["workers"])
    src = Path(cfg["pipeline"]["work_dir"])
    work = Path(args["work"]) / "estimate_replicated"
    shutil.rmtree(work, ignore_errors=True)
    records, _, _ = load_recordings(cfg)
    by_talker: dict = {}
    for r in records:
        by_talker.setdefault(r.speaker, []).append(r)
    T, U = int(args["talkers"]), int(args["utterances"])
    talkers = sorted(by_talker)[:T]
    subset, seconds = {}, 0.0
    t0 = time.perf_counter()
    for t in talkers:
        recs = sorted(by_talker[t], key=lambda r: r.id)
        ids = []
        for j in range(U):
            r = recs[j % len(recs)]
            uid = f"{t}_rep{j:03d}"
            for ch in ("outer", "inear"):
                d = audio_paths(work, uid, ch, "5k")
                d.parent.mkdir(parents=True, exist_ok=True)
                os.symlink(audio_paths(src, r.id, ch, "5k"), d)
            d = label_path(work, uid)
            d.parent.mkdir(parents=True, exist_ok=True)
            os.symlink(label_path(src, r.id), d)
            ids.append(uid)
            seconds += r.duration
        subset[t] = ids
    setup = time.perf_counter() - t0
    fails = Failures("estimate", None)
    t = time.perf_counter()
    out, rebuilt = run_estimate(subset, work, GERMAN_INVENTORY, work / "models.h5", fails, workers=workers)
    wall = time.perf_counter() - t
    n = sum(len(v) for v in subset.values())
    return {"talkers": len(talkers), "utterances_per_talker": U, "utterances": n, "audio_s": seconds,
            "wall_s": wall, "rt": seconds / wall, "ms_per_utterance": 1e3 * wall / n, "workers": workers,
            "setup_s": setup, "peak_rss_parent_mb": peak_rss_self_mb(), "peak_rss_worker_mb": peak_rss_children_mb()}


def task_prep_speech(args: dict) -> dict:
    """Downsample (and label, manifest backend) the speech corpus and the noise corpus."""
    from augment.stages.pipeline import failures_for
    from augment.stages.shards import prepare_noise, prepare_speech

    cfg = load_cfg(args)
    workers = int(cfg["pipeline"]["workers"])
    import inspect

    def call(fn, **kw):  # the stage signatures have changed before (failures argument)
        params = inspect.signature(fn).parameters
        if "failures" in params:
            kw["failures"] = failures_for(cfg, "shards")
        return fn(cfg, **{k: v for k, v in kw.items() if k in params})

    t = time.perf_counter()
    ok = call(prepare_speech, workers=workers, need_labels=True)
    t_speech = time.perf_counter() - t
    t = time.perf_counter()
    noise = call(prepare_noise, workers=workers)
    t_noise = time.perf_counter() - t
    seconds = sum(r.duration for r in ok)
    return {"utterances": len(ok), "audio_s": seconds, "wall_s": t_speech, "rt": seconds / t_speech,
            "noise_files": len(noise), "noise_wall_s": t_noise, "workers": workers}


def task_shards(args: dict) -> dict:
    """One end-to-end shard run: impl = pipeline | floor | chain, with ``workers`` workers."""
    from augment.stages.common import progress_map
    from augment.stages.shards import build_shards, plan_set

    impl, workers = args["impl"], int(args["workers"])
    out_dir = Path(args["work"]) / "out" / f"{impl}_w{workers}"
    shutil.rmtree(out_dir, ignore_errors=True)
    cfg = load_cfg(args, pipeline={"workers": workers}, shards={"out_dir": str(out_dir)})
    t = time.perf_counter()
    plan = plan_set(cfg, echo=lambda *a: None)  # everything upstream is cached: planning only
    t_plan = time.perf_counter() - t
    warm_s = warm_workers(workers)
    nsamples = sum(len(g) for sh in plan.shards.values() for g in sh)
    t = time.perf_counter()
    if impl == "pipeline":
        rep = build_shards(cfg, echo=lambda *a: None)
        wall = time.perf_counter() - t
        done = sum(rep.samples.values())
        nbytes = sum(p.stat().st_size for p in (out_dir / plan.technique).glob("*.tar"))
        md5 = {}
        for idx in sorted((out_dir / plan.technique).glob("*-shardindex.json")):
            for e in json.loads(idx.read_text())["shardlist"]:
                md5[e["url"]] = e["md5"]
    else:
        import baselines

        fn = baselines.floor_shard_job if impl == "floor" else baselines.chain_shard_job
        jobs = [(split, i, group, plan.ctx, str(out_dir)) for split, sh in plan.shards.items()
                for i, group in enumerate(sh)]
        res = list(progress_map(fn, jobs, workers, show=False))
        wall = time.perf_counter() - t
        done = sum(r[1] for r in res)
        nbytes = sum(r[2] for r in res)
        md5 = None
    out = {"impl": impl, "workers": workers, "samples": done, "planned": nsamples,
           "shards": sum(len(sh) for sh in plan.shards.values()), "output_audio_s": done * SEG_S,
           "wall_s": wall, "rt": done * SEG_S / wall, "ms_per_sample_core": 1e3 * wall * workers / done,
           "bytes": nbytes, "plan_s": t_plan, "warm_s": warm_s, "technique": plan.technique, "md5": md5}
    if workers > 1:
        out["peak_rss_worker_mb"] = peak_rss_children_mb()
        out["peak_rss_parent_mb"] = peak_rss_self_mb()
    else:
        out["peak_rss_worker_mb"] = peak_rss_self_mb()  # the only process does the work
    shutil.rmtree(out_dir, ignore_errors=True)
    return out


def task_dsp(args: dict) -> dict:
    """DSP only, one process, the same samples for all: the pipeline's per-sample work
    (``augment.stages.shards._sample``) with audio decoding served from memory, vs the peer
    chain's ``peer_dsp`` on the same decoded inputs. Plus the pipeline's breakdown."""
    import numpy as np

    import augment.recipe as recipe
    import augment.stages.shards as S
    import baselines
    from augment.stages.common import read_mono

    cfg = load_cfg(args, pipeline={"workers": 1})
    plan = S.plan_set(cfg, echo=lambda *a: None)
    ctx = plan.ctx
    specs = [s for s in plan.specs][: int(args["n"])]
    decoded = {}
    inputs = {}
    for spec in specs:
        p = baselines._speech_path(ctx, spec)
        decoded[p] = read_mono(p, 16000)
        _, noise = baselines._noise_for(ctx, spec)
        inputs[spec.key] = (decoded[p][0], noise)
    real_read = S.read_mono
    S.read_mono = lambda path, fs=None: decoded.get(str(path)) or real_read(path, fs)
    speech_s = float(np.mean([len(inputs[s.key][0]) / 16000 for s in specs]))
    # warm: model file, devices, caches
    for spec in specs[: min(8, len(specs))]:
        S._sample(spec, ctx)
        baselines.peer_dsp(*inputs[spec.key], spec, ctx, np.random.default_rng(0))
    res = {"samples": len(specs), "mean_utterance_s": speech_s, "technique": ctx.technique}
    reps = int(args.get("reps", 1))

    def pipeline_times():
        out = []
        for spec in specs:
            t = time.perf_counter()
            S._sample(spec, ctx)
            out.append(time.perf_counter() - t)
        return out

    pt = min((pipeline_times() for _ in range(reps)), key=sum)
    ct = min((baselines.time_chain_dsp(specs, ctx, inputs) for _ in range(reps)), key=sum)
    res["pipeline_ms"] = 1e3 * float(np.mean(pt))
    res["chain_ms"] = 1e3 * float(np.mean(ct))
    res["pipeline_rt_core"] = SEG_S / np.mean(pt)
    res["chain_rt_core"] = SEG_S / np.mean(ct)
    res["chain_over_pipeline"] = float(np.sum(ct) / np.sum(pt))
    # breakdown of the pipeline's DSP (wrappers on the module-level functions it calls)
    log: list = []
    for mod, name in ((recipe, "simulate_inear"), (recipe, "spatialize"), (recipe, "add_white_noise"),
                      (recipe, "choose_segment"), (recipe, "mix_sample"), (recipe, "joint_clipping_rescale"),
                      (S, "render_sample"), (S, "frame_labels"), (S, "resample")):
        StageTimer(mod, name, log)
    t = time.perf_counter()
    pipeline_times()
    total = time.perf_counter() - t
    parts: dict = {}
    for n, s in log:
        parts[n] = parts.get(n, 0.0) + s
    per = {k: 1e3 * v / len(specs) for k, v in parts.items()}
    per["total_sample"] = 1e3 * total / len(specs)
    per["render_other"] = per["render_sample"] - sum(
        per.get(k, 0.0) for k in ("simulate_inear", "spatialize", "add_white_noise", "choose_segment",
                                  "mix_sample", "joint_clipping_rescale"))
    per["sample_other"] = per["total_sample"] - per["render_sample"] - per.get("frame_labels", 0) - per.get("resample", 0)
    res["pipeline_breakdown_ms"] = per
    # encode cost of the six fields (what the floor does per sample), for the table
    from augment.io.shards import make_sample

    sig, meta = S._sample(specs[0], ctx)
    t = time.perf_counter()
    for spec in specs[:20]:
        make_sample(spec.key, sig, 16000, meta, fmt=ctx.fmt)
    res["encode_six_fields_ms"] = 1e3 * (time.perf_counter() - t) / len(specs[:20])
    t = time.perf_counter()
    for spec in specs[:20]:
        read_mono(baselines._speech_path(ctx, spec), 16000)
    res["decode_speech_ms"] = 1e3 * (time.perf_counter() - t) / len(specs[:20])
    return res


TASKS = {
    "models": task_models,
    "align": task_align,
    "estimate_replicated": task_estimate_replicated,
    "prep_speech": task_prep_speech,
    "shards": task_shards,
    "dsp": task_dsp,
}


def run_child(task: str, args: dict, timeout: float = 900) -> dict:
    """Run one task in a fresh interpreter; returns its JSON result (plus its total wall time)."""
    with tempfile.NamedTemporaryFile("r", suffix=".json", delete=False) as f:
        result = f.name
    t = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--child", task, "--child-args", json.dumps(args),
         "--child-result", result],
        timeout=timeout, capture_output=True, text=True,
    )
    total = time.perf_counter() - t
    if proc.returncode != 0:
        sys.stderr.write(proc.stdout + proc.stderr)
        raise SystemExit(f"bench: child task {task} failed (exit {proc.returncode})")
    data = json.loads(Path(result).read_text())
    os.unlink(result)
    data["child_total_s"] = total
    return data


# ============================================================================================
# parent
# ============================================================================================


def ratio(a, b):
    return a / b if b else float("nan")


def report(res: dict) -> str:
    m, sh, dsp = res["machine"], res["shards"], res["dsp"]
    W = res["workers"]
    P, F, C = sh[f"pipeline_w{W}"], sh[f"floor_w{W}"], sh[f"chain_w{W}"]
    al = res["align"]
    est = res["estimate_replicated"]
    mod = res["models"]
    t = res["targets"]
    lines = [
        f"Machine: {m['nproc']} cores, {m['cpu_model']}; Python {m['python']}, numpy {m['numpy']}, "
        f"scipy {m['scipy']}, libsndfile {m['libsndfile']}. Mode: {'quick' if res['quick'] else 'full'}; "
        f"workers = {W}; technique {P['technique']}; {P['samples']} samples of {SEG_S:g} s "
        f"({P['output_audio_s'] / 60:.1f} min of output) from {res['prep_speech']['audio_s'] / 60:.1f} min of speech.",
        "",
        "| measurement | wall s | real-time factor | ratio / note | target |",
        "|---|---:|---:|---|---|",
    ]
    one = al.get("1_worker")
    if one:
        lines.append(f"| alignment, forced, 1 worker ({one['utterances']} utt., {one['audio_s']:.0f} s) | "
                     f"{one['wall_s']:.2f} | {one['rt_per_core']:.1f}x per core | | >= 30x per core: "
                     f"{'met' if t['align_rt_per_core']['met'] else 'MISSED'} |")
    many = al.get(f"{W}_workers")
    if many and W > 1:
        lines.append(f"| alignment, forced, {W} workers ({many['utterances']} utt., {many['audio_s']:.0f} s) | "
                     f"{many['wall_s']:.2f} | {many['rt']:.1f}x ({many['rt_per_core']:.1f}x per core) | | |")
    st = mod["stages_s"]
    lines.append(f"| models: downsample {mod['utterances']} pairs ({mod['audio_s']:.0f} s x 2 ch) | "
                 f"{st.get('run_downsample', 0):.2f} | {mod['audio_s'] / st.get('run_downsample', 1):.0f}x | | |")
    lines.append(f"| models: estimate {mod['talkers']} talkers x {mod['utterances'] // max(1, mod['talkers'])} utt. | "
                 f"{st.get('run_estimate', 0):.2f} | {mod['audio_s'] / st.get('run_estimate', 1):.0f}x | | |")
    lines.append(f"| estimate {est['talkers']} talkers x {est['utterances_per_talker']} utt. ({est['audio_s'] / 60:.0f} min) | "
                 f"{est['wall_s']:.2f} | {est['rt']:.0f}x | {est['ms_per_utterance']:.2f} ms/utt. | "
                 f"<= 60 s (12 x 306): {'met' if t['estimate_12x306_s']['met'] else 'MISSED'} |")
    ps = res["prep_speech"]
    lines.append(f"| downsample speech corpus ({ps['utterances']} utt.) | {ps['wall_s']:.2f} | {ps['rt']:.0f}x | | |")
    for key in (f"floor_w{W}", f"chain_w{W}", f"pipeline_w{W}"):
        r = sh[key]
        name = {"floor": "(a) codec floor", "chain": "(b) peer-style chain", "pipeline": "(c) pipeline"}[r["impl"]]
        note = ""
        if r["impl"] == "pipeline":
            note = f"pipeline/floor = {ratio(F['rt'], P['rt']):.2f}x the floor's time"
        elif r["impl"] == "chain":
            note = f"chain/pipeline = {ratio(P['rt'], C['rt']):.2f}x the pipeline's time"
        target = ""
        if r["impl"] == "pipeline":
            target = (f">= 650x: {'met' if t['shards_rt']['met'] else 'MISSED'}; <= 1.3x floor: "
                      f"{'met' if t['pipeline_over_floor']['met'] else 'MISSED'}")
        lines.append(f"| shards end-to-end, {name}, {W} workers | {r['wall_s']:.2f} | {r['rt']:.0f}x | {note} | {target} |")
    for impl in ("floor", "pipeline", "chain"):
        r1 = sh.get(f"{impl}_w1")
        if r1 and W > 1:
            rw = sh[f"{impl}_w{W}"]
            lines.append(f"| shards end-to-end, {impl}, 1 worker | {r1['wall_s']:.2f} | {r1['rt']:.0f}x | "
                         f"{W} workers = {ratio(rw['rt'], r1['rt']):.2f}x faster | |")
    lines.append(f"| DSP only, pipeline, 1 process ({dsp['samples']} samples) | | {dsp['pipeline_rt_core']:.0f}x | "
                 f"{dsp['pipeline_ms']:.2f} ms/sample | |")
    lines.append(f"| DSP only, peer chain, 1 process | | {dsp['chain_rt_core']:.0f}x | {dsp['chain_ms']:.2f} ms/sample; "
                 f"chain/pipeline = {dsp['chain_over_pipeline']:.2f}x | >= 5x: "
                 f"{'met' if t['dsp_chain_over_pipeline']['met'] else 'MISSED'} |")
    lines.append(f"| codec only (per sample, 1 process) | | | decode speech {dsp['decode_speech_ms']:.2f} ms, "
                 f"encode 6 FLAC + json {dsp['encode_six_fields_ms']:.2f} ms | |")
    lines += ["", "Peak RSS per worker (MiB): " + ", ".join(
        f"{k} {v['peak_rss_worker_mb']:.0f}" for k, v in sorted(sh.items())) +
        f"; estimation worker {est['peak_rss_worker_mb']:.0f}."]
    b = dsp["pipeline_breakdown_ms"]
    lines += ["", "Pipeline DSP per sample (ms): " + ", ".join(f"{k} {v:.2f}" for k, v in b.items())]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small corpus, smoke test (< 1 min)")
    ap.add_argument("--out", default=str(HERE / "results.json"))
    ap.add_argument("--work", default=None, help="work folder (default: a temporary folder, removed)")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--technique", default="speech_dependent_individual")
    ap.add_argument("--keep", action="store_true", help="keep the work folder")
    ap.add_argument("--skip-chain-1", action="store_true", help="skip the 1-worker run of the peer chain")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--child-args", help=argparse.SUPPRESS)
    ap.add_argument("--child-result", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        out = TASKS[a.child](json.loads(a.child_args))
        Path(a.child_result).write_text(json.dumps(out))
        return 0

    import corpus

    t_all = time.perf_counter()
    W = a.workers
    work = Path(a.work).resolve() if a.work else Path(tempfile.mkdtemp(prefix="ovaug-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    spec = corpus.QUICK if a.quick else corpus.FULL
    res: dict = {"quick": a.quick, "workers": W, "machine": machine_info(), "work": str(work)}
    log = lambda msg: print(f"[{time.perf_counter() - t_all:6.1f} s] {msg}", file=sys.stderr, flush=True)
    try:
        log(f"corpus -> {work / 'corpus'}")
        t = time.perf_counter()
        res["corpus"] = corpus.generate(work / "corpus", spec, threads=W)
        res["corpus"]["wall_s"] = time.perf_counter() - t
        max_count = 10 if a.quick else 40
        spu = 1 if a.quick else 3
        # stale pipeline outputs of an earlier run with the same --work
        for sub in ("work", "models"):
            shutil.rmtree(work / sub, ignore_errors=True)
        cfg = write_config(work, work / "corpus", W, max_count, spu, a.technique)
        base = {"config": str(cfg), "work": str(work)}
        log("models build (downsample, align manifest, estimate)")
        res["models"] = run_child("models", base)
        log("forced alignment")
        res["align"] = run_child("align", base)
        T, U = (12, 306) if not a.quick else (2, 20)
        log(f"estimation {T} x {U}")
        res["estimate_replicated"] = run_child("estimate_replicated", {**base, "talkers": T, "utterances": U})
        log("speech corpus downsample")
        res["prep_speech"] = run_child("prep_speech", base)
        res["shards"] = {}
        runs = [("floor", W), ("pipeline", W), ("chain", W)]
        if W > 1:
            runs += [("floor", 1), ("pipeline", 1)] + ([] if a.skip_chain_1 else [("chain", 1)])
        for impl, w in runs:
            log(f"shards {impl}, {w} worker(s)")
            res["shards"][f"{impl}_w{w}"] = run_child("shards", {**base, "impl": impl, "workers": w})
        log("DSP only")
        res["dsp"] = run_child("dsp", {**base, "n": 16 if a.quick else 150, "reps": 1 if a.quick else 2})
    finally:
        if not a.keep and not a.work:
            shutil.rmtree(work, ignore_errors=True)
    sh = res["shards"]
    P, F = sh[f"pipeline_w{W}"], sh[f"floor_w{W}"]
    if W > 1 and sh.get("pipeline_w1", {}).get("md5") is not None:
        res["pipeline_outputs_identical_1_vs_W_workers"] = sh["pipeline_w1"]["md5"] == P["md5"]
    for r in sh.values():
        r.pop("md5", None)
    est = res["estimate_replicated"]
    one = res["align"].get("1_worker", {})
    res["targets"] = {
        "dsp_chain_over_pipeline": {"value": res["dsp"]["chain_over_pipeline"], "target": ">= 5",
                                    "met": res["dsp"]["chain_over_pipeline"] >= 5},
        "pipeline_over_floor": {"value": ratio(F["rt"], P["rt"]), "target": "<= 1.3",
                                "met": ratio(F["rt"], P["rt"]) <= 1.3},
        "shards_rt": {"value": P["rt"], "target": ">= 650 (2 cores)", "met": P["rt"] >= 650},
        "estimate_12x306_s": {"value": est["wall_s"] * (12 * 306) / est["utterances"], "target": "<= 60",
                              "met": est["wall_s"] * (12 * 306) / est["utterances"] <= 60,
                              "measured": est["utterances"] == 12 * 306},
        "align_rt_per_core": {"value": one.get("rt_per_core"), "target": ">= 30",
                              "met": bool(one) and one["rt_per_core"] >= 30},
    }
    res["total_wall_s"] = time.perf_counter() - t_all
    table = report(res)
    res["table_markdown"] = table
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
    print(table)
    print(f"\ntotal {res['total_wall_s']:.0f} s; results in {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
