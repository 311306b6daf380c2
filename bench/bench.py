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


def write_config(work: Path, corpus: Path, workers: int, max_count: int, spu: int, technique: str,
                 fmt: str = "flac24") -> Path:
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
format = "{fmt}"
"""
    path = work / "bench.toml"
    path.write_text(text)
    return path


def load_cfg(args: dict, **overrides):
    from augment.config import load_config

    return load_config(args["config"], overrides or None)


def _proc_cpu_ticks(pid: str) -> int:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return int(fields[11]) + int(fields[12])  # utime + stime (fields 14 and 15)
    except (OSError, IndexError, ValueError):
        return 0


def _tree_cpu_ticks() -> int:
    """CPU ticks of this process and its live children (the joblib/loky workers)."""
    me = str(os.getpid())
    total = _proc_cpu_ticks("self")
    for pid in os.listdir("/proc"):
        if pid.isdigit():
            try:
                with open(f"/proc/{pid}/stat") as f:
                    ppid = f.read().rsplit(")", 1)[1].split()[1]
            except (OSError, IndexError):
                continue
            if ppid == me:
                total += _proc_cpu_ticks(pid)
    return total


def _machine_ticks() -> tuple[int, int]:
    """(busy, steal) CPU ticks of the whole machine since boot (/proc/stat)."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:9]]
    return v[0] + v[1] + v[2] + v[5] + v[6], v[7]  # user nice system irq softirq; steal


class Measure:
    """Wall time, CPU time of this process tree, and CPU time others used meanwhile.

    ``foreign_share`` = CPU seconds of other processes / (wall x cores): how much of the machine
    other work took during the measurement (0 on an otherwise idle machine); ``steal_share`` the
    same for time the hypervisor gave to other guests."""

    def __enter__(self):
        self.hz = os.sysconf("SC_CLK_TCK")
        self.c0, (self.b0, self.s0), self.t0 = _tree_cpu_ticks(), _machine_ticks(), time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.t0
        self.cpu = (_tree_cpu_ticks() - self.c0) / self.hz
        b, st = _machine_ticks()
        self.foreign = max(0.0, (b - self.b0) / self.hz - self.cpu)
        cap = self.wall * (os.cpu_count() or 1)
        self.foreign_share = self.foreign / cap if cap else 0.0
        self.steal_share = (st - self.s0) / self.hz / cap if cap else 0.0
        return False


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

    import augment.io.shards.write
    import augment.dsp.recipe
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
    from augment.io.workdir import audio_paths
    from augment.stages.align import align_items
    from augment.stages.common import load_recordings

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
        with Measure() as m:
            st = run_align(group, work, "forced", "", GERMAN_INVENTORY, fails, w)
        wall = m.wall
        audio = sum(dur[i.id] for i in group)
        out[name] = {"workers": w, "utterances": len(group), "audio_s": audio, "wall_s": wall,
                     "rt": audio / wall, "rt_per_core": audio / wall / w, "cpu_s": m.cpu,
                     "rt_per_cpu_s": audio / m.cpu if m.cpu else None, "foreign_share": m.foreign_share,
                     "methods": {m: list(st.values()).count(m) for m in set(st.values())}}
    out["failed"] = len(fails.items)
    out["breakdown_1_core"] = _align_breakdown(src_work, records[: int(args.get("breakdown", 16))])
    return out


def _align_breakdown(work: Path, records) -> dict:
    """Where forced alignment spends its time, on a few utterances (the aligner's internals)."""
    try:
        from augment.align import sphinx as S
        from augment.align import text_to_phoneme_words
        from augment.io.audio import read_mono
        from augment.io.workdir import audio_paths

        t = dict.fromkeys(("read", "g2p", "pcm", "decode_pass1_words", "decode_pass2_phones", "segments"), 0.0)
        audio = 0.0
        for r in records:
            t0 = time.perf_counter()
            x, _ = read_mono(audio_paths(work, r.id, "outer", "16k"), 16000)
            t1 = time.perf_counter()
            words = S.arpabet_words(text_to_phoneme_words(r.text, r.language or "de"))
            t2 = time.perf_counter()
            pcm = S._to_pcm(x)
            t3 = time.perf_counter()
            with S._DECODERS.lock:
                dec = S._DECODERS.forced()
                names = S._register_words(dec, words)
                dec.set_align_text(" ".join(names))
                S._decode(dec, pcm)
                t4 = time.perf_counter()
                dec.set_alignment()
                S._decode(dec, pcm)
                al = dec.get_alignment()
            t5 = time.perf_counter()
            S._alignment_to_segments(al, words, names)
            t6 = time.perf_counter()
            for k, a, b in (("read", t0, t1), ("g2p", t1, t2), ("pcm", t2, t3), ("decode_pass1_words", t3, t4),
                            ("decode_pass2_phones", t4, t5), ("segments", t5, t6)):
                t[k] += b - a
            audio += len(x) / 16000
        total = sum(t.values())
        return {"utterances": len(records), "audio_s": audio, "rt": audio / total,
                "share": {k: v / total for k, v in t.items()}}
    except Exception as e:  # noqa: BLE001 - internals of another module; informative only
        return {"error": f"{type(e).__name__}: {e}"}


def task_estimate_replicated(args: dict) -> dict:
    """``run_estimate`` for T talkers x U utterances: the downsampled audio and label files of
    the real recordings are symlinked under new ids (utterance j of a talker -> its recording
    j mod n), so the estimator reads, analyses and accumulates T*U real utterances."""
    from augment.align.inventory import GERMAN_INVENTORY
    from augment.io.workdir import label_path
    from augment.stages.common import Failures
    from augment.io.workdir import audio_paths
    from augment.stages.estimate import run_estimate
    from augment.stages.common import load_recordings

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
    with Measure() as m:
        run_estimate(subset, work, GERMAN_INVENTORY, work / "models.h5", fails, workers=workers)
    wall = m.wall
    n = sum(len(v) for v in subset.values())
    return {"talkers": len(talkers), "utterances_per_talker": U, "utterances": n, "audio_s": seconds,
            "wall_s": wall, "rt": seconds / wall, "ms_per_utterance": 1e3 * wall / n, "workers": workers,
            "cpu_s": m.cpu, "foreign_share": m.foreign_share,
            "setup_s": setup, "peak_rss_parent_mb": peak_rss_self_mb(), "peak_rss_worker_mb": peak_rss_children_mb()}


def task_prep_speech(args: dict) -> dict:
    """Downsample (and label, manifest backend) the speech corpus and the noise corpus."""
    from augment.stages.common import failures_for
    from augment.stages.pipeline import prepare_noise, prepare_speech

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
    from augment.stages.pipeline import build_shards, plan_set

    impl, workers = args["impl"], int(args["workers"])
    out_dir = Path(args["work"]) / "out" / f"{args.get('tag', impl)}_w{workers}"
    shutil.rmtree(out_dir, ignore_errors=True)
    cfg = load_cfg(args, pipeline={"workers": workers}, shards={"out_dir": str(out_dir)})
    t = time.perf_counter()
    plan = plan_set(cfg, echo=lambda *a: None)  # everything upstream is cached: planning only
    t_plan = time.perf_counter() - t
    warm_s = warm_workers(workers)
    nsamples = sum(len(g) for sh in plan.shards.values() for g in sh)
    m = Measure().__enter__()
    if impl == "pipeline":
        rep = build_shards(cfg, echo=lambda *a: None)
        m.__exit__()
        wall = m.wall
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
        m.__exit__()
        wall = m.wall
        done = sum(r[1] for r in res)
        nbytes = sum(r[2] for r in res)
        md5 = None
    out = {"impl": impl, "workers": workers, "samples": done, "planned": nsamples,
           "shards": sum(len(sh) for sh in plan.shards.values()), "output_audio_s": done * SEG_S,
           "wall_s": wall, "rt": done * SEG_S / wall, "ms_per_sample_core": 1e3 * wall * workers / done,
           "bytes": nbytes, "plan_s": t_plan, "warm_s": warm_s, "technique": plan.technique, "md5": md5,
           "cpu_s": m.cpu, "cpu_ms_per_sample": 1e3 * m.cpu / done, "foreign_share": m.foreign_share,
           "steal_share": m.steal_share}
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

    import augment.dsp.recipe as recipe
    import augment.stages.shards as S
    import baselines
    from augment.io.audio import read_mono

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

    pts, cts = [], []
    with Measure() as m:
        for _ in range(reps):  # interleaved, best of reps: drifts of the machine hit both alike
            pts.append(pipeline_times())
            cts.append(baselines.time_chain_dsp(specs, ctx, inputs))
    pt, ct = min(pts, key=sum), min(cts, key=sum)
    res["foreign_share"], res["steal_share"] = m.foreign_share, m.steal_share
    res["pipeline_ms"] = 1e3 * float(np.mean(pt))
    res["chain_ms"] = 1e3 * float(np.mean(ct))
    res["pipeline_rt_core"] = SEG_S / np.mean(pt)
    res["chain_rt_core"] = SEG_S / np.mean(ct)
    res["chain_over_pipeline"] = float(np.sum(ct) / np.sum(pt))
    # breakdown of the pipeline's DSP (wrappers on the module-level functions it calls)
    log: list = []
    parts_render = ("simulate_inear", "frame_rtfs", "simulate_inear_segment", "spatialize", "add_white_noise",
                    "choose_segment", "mix_sample", "joint_clipping_rescale")
    for mod, name in [(recipe, n) for n in parts_render if hasattr(recipe, n)] + [
            (S, "render_sample"), (S, "frame_labels")] + [(S, n) for n in ("resample",) if hasattr(S, n)]:
        StageTimer(mod, name, log)
    t = time.perf_counter()
    pipeline_times()
    total = time.perf_counter() - t
    parts: dict = {}
    for n, s in log:
        parts[n] = parts.get(n, 0.0) + s
    per = {k: 1e3 * v / len(specs) for k, v in parts.items()}
    per["total_sample"] = 1e3 * total / len(specs)
    per["render_other"] = per["render_sample"] - sum(per.get(k, 0.0) for k in parts_render)
    per["sample_other"] = per["total_sample"] - per["render_sample"] - per.get("frame_labels", 0) - per.get("resample", 0)
    # names: what stages/shards.py's _sample does around render_sample gets a "stage_" prefix
    rename = {"resample": "stage_resample_for_n5", "frame_labels": "stage_frame_labels", "sample_other": "stage_other",
              "render_other": "render_other"}
    res["pipeline_breakdown_ms"] = {rename.get(k, k): v for k, v in per.items()}
    # encode cost of the six fields (what the floor does per sample), for the table
    from augment.io.shards.write import make_sample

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


def run_child(task: str, args: dict, timeout: float = 900, package_root: str | None = None) -> dict:
    """Run one task in a fresh interpreter; returns its JSON result (plus its total wall time).

    ``package_root``: a folder holding another ``augment`` package (e.g. the code before an
    optimization) that the child imports instead of the installed one."""
    with tempfile.NamedTemporaryFile("r", suffix=".json", delete=False) as f:
        result = f.name
    env = os.environ.copy()
    if package_root:
        env["PYTHONPATH"] = os.pathsep.join([str(Path(package_root).resolve())] + (
            [env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    t = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--child", task, "--child-args", json.dumps(args),
         "--child-result", result],
        timeout=timeout, capture_output=True, text=True, env=env, check=False,
    )
    total = time.perf_counter() - t
    if proc.returncode != 0:
        sys.stderr.write(proc.stdout + proc.stderr)
        raise SystemExit(f"bench: child task {task} failed (exit {proc.returncode})")
    data = json.loads(Path(result).read_text())
    os.unlink(result)
    data["child_total_s"] = total
    data["package_root"] = package_root
    return data


# ============================================================================================
# parent
# ============================================================================================


def ratio(a, b):
    return a / b if b else float("nan")


def _met(t: dict, key: str) -> str:
    return "met" if t[key]["met"] else "**missed**"


def report(res: dict) -> str:
    """The markdown table (and notes) of one run."""
    m, sh, dsp, t = res["machine"], res["shards"], res["dsp"], res["targets"]
    W = res["workers"]
    P, F, C = sh[f"pipeline_w{W}"], sh[f"floor_w{W}"], sh[f"chain_w{W}"]
    al, est, mod, ps = res["align"], res["estimate_replicated"], res["models"], res["prep_speech"]
    L = [
        f"Machine: {m['nproc']} cores, {m['cpu_model']}; Python {m['python']}, numpy {m['numpy']}, "
        f"scipy {m['scipy']}, libsndfile {m['libsndfile']}. {'Quick' if res['quick'] else 'Full'} run, "
        f"{W} workers, technique `{P['technique']}`: {P['samples']} samples of {SEG_S:g} s "
        f"({P['output_audio_s'] / 60:.1f} min of output) from {ps['audio_s'] / 60:.1f} min of speech; "
        f"real-time factor = audio seconds / wall seconds (shards: seconds of output).",
        "",
        "| stage / chain | wall s | real-time factor | CPU ms per sample | side by side | target |",
        "|---|---:|---:|---:|---|---|",
    ]
    one, many = al.get("1_worker"), al.get(f"{W}_workers")
    if one:
        L.append(f"| alignment, forced, 1 worker ({one['utterances']} utt., {one['audio_s']:.0f} s) | "
                 f"{one['wall_s']:.2f} | {one['rt_per_core']:.1f}x per core | | | >= 30x per core: "
                 f"{_met(t, 'align_rt_per_core')} |")
    if many and W > 1:
        L.append(f"| alignment, forced, {W} workers ({many['utterances']} utt., {many['audio_s']:.0f} s) | "
                 f"{many['wall_s']:.2f} | {many['rt']:.1f}x | | {many['rt_per_core']:.1f}x per core | |")
    st = mod["stages_s"]
    L.append(f"| models: downsample {mod['utterances']} pairs ({mod['audio_s']:.0f} s, 2 ch, 16 + 5 kHz) | "
             f"{st.get('run_downsample', 0):.2f} | {mod['audio_s'] / max(1e-9, st.get('run_downsample', 0)):.0f}x | | | |")
    L.append(f"| models: estimate {mod['talkers']} talkers x {mod['utterances'] // max(1, mod['talkers'])} utt. | "
             f"{st.get('run_estimate', 0):.2f} | {mod['audio_s'] / max(1e-9, st.get('run_estimate', 0)):.0f}x | | | |")
    L.append(f"| estimate {est['talkers']} talkers x {est['utterances_per_talker']} utt. ({est['audio_s'] / 60:.0f} min) | "
             f"{est['wall_s']:.2f} | {est['rt']:.0f}x | | {est['ms_per_utterance']:.2f} ms per utt. | "
             f"12 x 306 <= 60 s: {_met(t, 'estimate_12x306_s')} |")
    L.append(f"| downsample speech corpus ({ps['utterances']} utt., 22.05 -> 16 kHz) | {ps['wall_s']:.2f} | "
             f"{ps['rt']:.0f}x | | | |")
    names = {"floor": "(a) codec floor", "chain": "(b) peer-style chain", "pipeline": "(c) pipeline",
             "floor_before": "(a) codec floor, before", "pipeline_before": "(c) pipeline, before"}
    for r in (F, C, P):
        side, target = "", ""
        if r is P:
            side = f"{ratio(F['rt'], P['rt']):.2f}x the floor's time"
            target = (f">= 650x: {_met(t, 'shards_rt')}; <= 1.3x floor: {_met(t, 'pipeline_over_floor')}")
        elif r is C:
            side = f"{ratio(P['rt'], C['rt']):.2f}x the pipeline's time"
        L.append(f"| shards end-to-end, {names[r['impl']]}, {W} workers | {r['wall_s']:.2f} | {r['rt']:.0f}x | "
                 f"{r['cpu_ms_per_sample']:.1f} | {side} | {target} |")
    if W > 1:
        for impl in ("floor", "chain", "pipeline"):
            r1 = sh.get(f"{impl}_w1")
            if r1:
                rw = sh[f"{impl}_w{W}"]
                L.append(f"| shards end-to-end, {names[impl]}, 1 worker | {r1['wall_s']:.2f} | {r1['rt']:.0f}x | "
                         f"{r1['cpu_ms_per_sample']:.1f} | {W} workers: {ratio(rw['rt'], r1['rt']):.2f}x faster | |")
    L.append(f"| DSP only, (c) pipeline, 1 process ({dsp['samples']} samples) | | {dsp['pipeline_rt_core']:.0f}x | "
             f"{dsp['pipeline_ms']:.2f} | | |")
    L.append(f"| DSP only, (b) peer-style chain, 1 process | | {dsp['chain_rt_core']:.0f}x | {dsp['chain_ms']:.2f} | "
             f"{dsp['chain_over_pipeline']:.2f}x the pipeline's time | >= 5x: {_met(t, 'dsp_chain_over_pipeline')} |")
    L.append(f"| codec only, 1 process | | | {dsp['decode_speech_ms'] + dsp['encode_six_fields_ms']:.2f} | "
             f"decode speech {dsp['decode_speech_ms']:.2f} + encode 6 FLAC + json {dsp['encode_six_fields_ms']:.2f} | |")
    L += ["", "Peak RSS per worker process (MiB): " + ", ".join(
        f"{names[v['impl']]} {v['workers']}w {v['peak_rss_worker_mb']:.0f}" for _, v in sorted(sh.items()))
        + f"; estimation {est['peak_rss_worker_mb']:.0f}."]
    b = dsp["pipeline_breakdown_ms"]
    L += ["", "Pipeline DSP per sample (ms, 1 process): " + ", ".join(f"{k} {v:.2f}" for k, v in b.items()) + "."]
    bd = al.get("breakdown_1_core", {})
    if "share" in bd:
        L += ["", f"Forced alignment, 1 core ({bd['utterances']} utt., {bd['rt']:.1f}x real time): " + ", ".join(
            f"{k} {100 * v:.0f} %" for k, v in bd["share"].items()) + "."]
    runs = res.get("shard_runs", [])
    if runs:
        spread = {}
        for r in runs:
            spread.setdefault(f"{r['impl']}_w{r['workers']}", []).append(r["rt"])
        L += ["", "All shard runs (x real time, in order of rounds): " + "; ".join(
            f"{k} " + " / ".join(f"{x:.0f}" for x in v) for k, v in spread.items()) + "."]
    L += ["", "Other processes' (and the hypervisor's) share of the machine during the counted runs: " + ", ".join(
        f"{k} {100 * v.get('foreign_share', 0):.0f} % ({100 * v.get('steal_share', 0):.0f} %)"
        for k, v in sorted(sh.items())) + f"; DSP run {100 * dsp.get('foreign_share', 0):.0f} %."]
    return "\n".join(L)


def before_after(res: dict) -> str:
    """Before/after table of one run with ``--before`` (interleaved runs, best of each)."""
    W, sh, d, b = res["workers"], res["shards"], res["dsp"], res["dsp_before"]
    L = ["| measurement | before | after | after / before |", "|---|---:|---:|---:|"]

    def row(name, x, y, fmt="{:.2f}"):
        L.append(f"| {name} | {fmt.format(x)} | {fmt.format(y)} | {y / x:.2f} |")

    for w in sorted({W, 1}, reverse=True):
        if f"pipeline_before_w{w}" in sh:
            pb, pa = sh[f"pipeline_before_w{w}"], sh[f"pipeline_w{w}"]
            row(f"shards end-to-end, pipeline, {w} worker(s), x real time", pb["rt"], pa["rt"], "{:.0f}")
            row(f"shards end-to-end, pipeline, {w} worker(s), CPU ms per sample", pb["cpu_ms_per_sample"],
                pa["cpu_ms_per_sample"], "{:.1f}")
    if f"floor_before_w{W}" in sh:
        fb, fa = sh[f"floor_before_w{W}"], sh[f"floor_w{W}"]
        row(f"shards end-to-end, codec floor, {W} workers, x real time", fb["rt"], fa["rt"], "{:.0f}")
        row(f"pipeline / floor (time), {W} workers", fb["rt"] / sh[f"pipeline_before_w{W}"]["rt"],
            fa["rt"] / sh[f"pipeline_w{W}"]["rt"])
        row(f"peak RSS per pipeline worker ({W} workers), MiB", sh[f"pipeline_before_w{W}"]["peak_rss_worker_mb"],
            sh[f"pipeline_w{W}"]["peak_rss_worker_mb"], "{:.0f}")
    row("DSP only, pipeline, ms per sample", b["pipeline_ms"], d["pipeline_ms"])
    row("DSP only, peer chain / pipeline", b["chain_over_pipeline"], d["chain_over_pipeline"])
    row("decode speech + encode 6 FLAC + json, ms per sample", b["decode_speech_ms"] + b["encode_six_fields_ms"],
        d["decode_speech_ms"] + d["encode_six_fields_ms"])
    for k in ("simulate_inear", "stage_resample_for_n5", "spatialize", "choose_segment", "mix_sample",
              "joint_clipping_rescale", "total_sample"):
        bb, aa = b["pipeline_breakdown_ms"], d["pipeline_breakdown_ms"]
        if k == "simulate_inear":
            x = bb.get("simulate_inear", 0.0)
            y = aa.get("frame_rtfs", 0.0) + aa.get("simulate_inear_segment", 0.0) + aa.get("simulate_inear", 0.0)
            row("DSP: in-ear simulation, ms per sample", x, y)
        elif k in bb and k in aa:
            row(f"DSP: {k}, ms per sample", bb[k], aa[k])
    return "\n".join(L)


def compare(new: dict, old: dict) -> str:
    """Before/after table of two result files (same machine assumed)."""
    W = new["workers"]
    rows = [
        ("alignment, 1 worker, x real time", lambda r: r["align"]["1_worker"]["rt_per_core"], True),
        ("estimate 12 x 306 (or quick), s", lambda r: r["estimate_replicated"]["wall_s"], False),
        ("downsample speech corpus, x real time", lambda r: r["prep_speech"]["rt"], True),
        (f"shards (a) floor, {W} workers, x real time", lambda r: r["shards"][f"floor_w{W}"]["rt"], True),
        (f"shards (b) chain, {W} workers, x real time", lambda r: r["shards"][f"chain_w{W}"]["rt"], True),
        (f"shards (c) pipeline, {W} workers, x real time", lambda r: r["shards"][f"pipeline_w{W}"]["rt"], True),
        ("shards (c) pipeline, 1 worker, x real time", lambda r: r["shards"]["pipeline_w1"]["rt"], True),
        ("pipeline / floor (time)", lambda r: r["targets"]["pipeline_over_floor"]["value"], False),
        ("DSP pipeline, ms per sample", lambda r: r["dsp"]["pipeline_ms"], False),
        ("DSP chain / pipeline", lambda r: r["dsp"]["chain_over_pipeline"], True),
        ("encode 6 FLAC + json, ms per sample", lambda r: r["dsp"]["encode_six_fields_ms"], False),
        (f"peak RSS per pipeline worker ({W}w), MiB", lambda r: r["shards"][f"pipeline_w{W}"]["peak_rss_worker_mb"], False),
    ]
    L = ["| measurement | before | after | after / before |", "|---|---:|---:|---:|"]
    for name, get, _ in rows:
        try:
            a, b = get(old), get(new)
            L.append(f"| {name} | {a:.2f} | {b:.2f} | {b / a:.2f} |")
        except (KeyError, TypeError, ZeroDivisionError):
            continue
    return "\n".join(L)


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
                    "pipeline runs interleaved with the current one, for a before/after in the same run")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds of the side-by-side shard runs")
    ap.add_argument("--chain-1", action="store_true", help="also run the peer chain with 1 worker")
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
        cfg = write_config(work, work / "corpus", W, max_count, spu, a.technique, a.format)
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
        res["shards"], res["shard_runs"] = {}, []
        rounds = 1 if a.quick else a.rounds
        impls = ["floor", "pipeline", "chain"] + (["floor_before", "pipeline_before"] if a.before else [])
        runs = [(impl, W, k) for k in range(rounds) for impl in impls]
        if W > 1:
            runs += [("floor", 1, 0), ("pipeline", 1, 0)] + ([("chain", 1, 0)] if a.chain_1 else [])
            runs += [("pipeline_before", 1, 0)] if a.before else []
        for impl, w, k in runs:  # interleaved rounds; the best (shortest) run of each counts
            log(f"shards {impl}, {w} worker(s), round {k + 1}")
            name, _, variant = impl.partition("_")
            r = run_child("shards", {**base, "impl": name, "workers": w, "tag": impl},
                          package_root=a.before if variant == "before" else None)
            r["round"], r["impl"] = k, impl
            res["shard_runs"].append(r)
            key = f"{impl}_w{w}"
            if key not in res["shards"] or r["wall_s"] < res["shards"][key]["wall_s"]:
                res["shards"][key] = r
        log("DSP only")
        n_dsp = 16 if a.quick else 150
        variants = [None, a.before] * (1 if a.quick else 2) if a.before else [None]
        for k, root in enumerate(variants):  # interleaved, the best of each counts
            r = run_child("dsp", {**base, "n": n_dsp, "reps": 1 if (a.quick or a.before) else 2},
                          package_root=root)
            key = "dsp_before" if root else "dsp"
            if key not in res or r["pipeline_ms"] < res[key]["pipeline_ms"]:
                res[key] = r
    finally:
        if not a.keep and not a.work:
            shutil.rmtree(work, ignore_errors=True)
    sh = res["shards"]
    P, F = sh[f"pipeline_w{W}"], sh[f"floor_w{W}"]
    if W > 1 and sh.get("pipeline_w1", {}).get("md5") is not None:
        res["pipeline_outputs_identical_1_vs_W_workers"] = sh["pipeline_w1"]["md5"] == P["md5"]
    for r in list(sh.values()) + res["shard_runs"]:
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
    if a.before:
        res["before_after_markdown"] = before_after(res)
        Path(a.out).write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
        print("\nBefore (" + a.before + ") / after, same run:\n\n" + res["before_after_markdown"])
    if a.compare:
        old = json.loads(Path(a.compare).read_text())
        res["compare_markdown"] = compare(res, old)
        Path(a.out).write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
        print("\nBefore (" + a.compare + ") / after:\n\n" + res["compare_markdown"])
    print(f"\ntotal {res['total_wall_s']:.0f} s; results in {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
