"""The benchmark's measurements. Each task runs in its own child process (harness.run_child),
takes a JSON-able dict and returns one, and uses the package's public functions only (nothing
is monkeypatched): ``augment.stages.pipeline.build_models``, ``augment.stages.align.run_align``,
``augment.stages.estimate.run_estimate``, ``augment.stages.shards.prepare_speech`` /
``prepare_noise`` / ``plan_set`` / ``build_shards`` / ``regenerate_sample``,
``augment.recipe.render_sample``.

Common arguments: ``config`` (the benchmark's TOML), ``work`` (the work folder) and ``extra``
(optional config keys merged over the configuration, e.g. ``{"shards": {"fields": [...]}}``).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

from harness import (Measure, load_cfg, peak_rss_children_mb, peak_rss_self_mb, probe_workers, shutdown_workers,
                     warm_workers)

SEG_S = 3.0  # segment length of a sample (pipeline default)
QUIET = lambda *a, **k: None  # noqa: E731


def task_models(args: dict) -> dict:
    """``build_models`` (downsample -> align (manifest) -> estimate -> HDF5), timed as a whole."""
    from augment.stages.pipeline import build_models
    from augment.stages.common import load_recordings

    cfg = load_cfg(args)
    with Measure() as m:
        rep = build_models(cfg, echo=QUIET)
    records, _, _ = load_recordings(cfg)
    return {"wall_s": m.wall, "cpu_s": m.cpu, "utterances": len(records), "audio_s": sum(r.duration for r in records),
            "talkers": len({r.speaker for r in records}), "rebuilt": rep.rebuilt,
            "workers": cfg.pipeline.workers, "foreign_share": m.foreign_share, "loadavg": m.loadavg}


def _fresh_work(args: dict, name: str):
    """``(cfg, workers, the pipeline's work folder, an emptied <work>/<name> folder, recordings)``."""
    from augment.stages.common import load_recordings

    cfg = load_cfg(args)
    work = Path(args["work"]) / name
    shutil.rmtree(work, ignore_errors=True)
    records, _, _ = load_recordings(cfg)
    return cfg, int(cfg.pipeline.workers), Path(cfg.pipeline.work_dir), work, records


def task_align(args: dict) -> dict:
    """Forced alignment (espeak G2P + PocketSphinx) of the recordings' outer channels.

    The first half of the utterances is aligned with 1 worker (per-core figure, decoder created
    beforehand on one extra utterance), the second half with ``workers`` workers."""
    from augment.align.inventory import GERMAN_INVENTORY
    from augment.stages.align import run_align
    from augment.stages.common import Failures
    from augment.io.workdir import audio_paths
    from augment.stages.align import align_items

    cfg, workers, src_work, work, records = _fresh_work(args, "align")
    items = align_items(records)
    dur = {r.id: r.duration for r in records}
    for it in items:
        dst = audio_paths(work, it.id, "outer", "16k")
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.symlink(audio_paths(src_work, it.id, "outer", "16k"), dst)
    fails = Failures("align", work / "failures.jsonl", fault_tolerant=True, max_rate=1.0)
    first, rest = items[:1], items[1:]
    half = max(1, len(rest) // 2)
    one, many = rest[:half], rest[half:]
    run_align(first, work, "forced", "", GERMAN_INVENTORY, fails, 1)  # decoder + G2P engine
    out = {}
    for name, group, w in (("1_worker", one, 1), (f"{workers}_workers", many, workers)):
        if not group:
            continue
        with Measure() as m:
            st = run_align(group, work, "forced", "", GERMAN_INVENTORY, fails, w)
        audio = sum(dur[i.id] for i in group)
        out[name] = {"workers": w, "utterances": len(group), "audio_s": audio, "wall_s": m.wall,
                     "rt": audio / m.wall, "rt_per_core": audio / m.wall / w, "cpu_s": m.cpu,
                     "foreign_share": m.foreign_share, "loadavg": m.loadavg,
                     "methods": {k: list(st.values()).count(k) for k in set(st.values())}}
    out["failed"] = len(fails.items)
    return out


def task_estimate_replicated(args: dict) -> dict:
    """``run_estimate`` for T talkers x U utterances: the downsampled audio and label files of
    the real recordings are symlinked under new ids (utterance j of a talker -> its recording
    j mod n), so the estimator reads, analyses and accumulates T*U real utterances."""
    from augment.align.inventory import GERMAN_INVENTORY
    from augment.io.workdir import label_path
    from augment.stages.common import Failures
    from augment.io.workdir import audio_paths
    from augment.stages.estimate import run_estimate

    cfg, workers, src, work, records = _fresh_work(args, "estimate_replicated")
    by_talker: dict = {}
    for r in records:
        by_talker.setdefault(r.speaker, []).append(r)
    T, U = int(args["talkers"]), int(args["utterances"])
    subset, seconds = {}, 0.0
    for t in sorted(by_talker)[:T]:
        recs = sorted(by_talker[t], key=lambda r: r.id)
        ids = []
        for j in range(U):
            r = recs[j % len(recs)]
            uid = f"{t}_rep{j:03d}"
            for ch in ("outer", "inear"):
                for rate in ("5k", "16k"):  # the estimator reads 5k; the inputs hash fingerprints both
                    d = audio_paths(work, uid, ch, rate)
                    d.parent.mkdir(parents=True, exist_ok=True)
                    os.symlink(audio_paths(src, r.id, ch, rate), d)
            d = label_path(work, uid)
            d.parent.mkdir(parents=True, exist_ok=True)
            os.symlink(label_path(src, r.id), d)
            ids.append(uid)
            seconds += r.duration
        subset[t] = ids
    with Measure() as m:
        run_estimate(subset, work, GERMAN_INVENTORY, work / "models.h5", Failures("estimate", None), workers=workers)
    shutdown_workers()
    n = sum(len(v) for v in subset.values())
    return {"talkers": len(subset), "utterances_per_talker": U, "utterances": n, "audio_s": seconds,
            "wall_s": m.wall, "rt": seconds / m.wall, "ms_per_utterance": 1e3 * m.wall / n, "workers": workers,
            "cpu_s": m.cpu, "foreign_share": m.foreign_share, "loadavg": m.loadavg,
            "peak_rss_parent_mb": peak_rss_self_mb(), "peak_rss_worker_mb": peak_rss_children_mb()}


def task_prep_speech(args: dict) -> dict:
    """Downsample (and label, manifest backend) the speech corpus, then the noise corpus."""
    from augment.stages.pipeline import prepare_noise, prepare_speech

    cfg = load_cfg(args)
    workers = int(cfg.pipeline.workers)
    with Measure() as m:
        ok = prepare_speech(cfg, workers, need_labels=True)
    with Measure() as mn:
        noise = prepare_noise(cfg, workers)
    seconds = sum(r.duration for r in ok)
    return {"utterances": len(ok), "audio_s": seconds, "wall_s": m.wall, "rt": seconds / m.wall,
            "noise_files": len(noise), "noise_wall_s": mn.wall, "workers": workers, "loadavg": m.loadavg}


def task_shards(args: dict) -> dict:
    """One end-to-end shard run: ``impl`` = pipeline | floor | chain with ``workers`` workers.

    ``extra``: config keys of this variant (the floor encodes ``[shards] fields`` when given);
    ``preload``: modules the workers import before the run (e.g. webdataset, to show what the
    old writer's import cost). Peak RSS per worker: the largest ``worker_peak_rss_kb`` of the
    pipeline's shard sidecars, and ``ru_maxrss`` of the ended workers (the process itself with
    1 worker); ``worker_modules``: the heavy modules (webdataset, torch) found in the workers."""
    from augment.stages.common import progress_map
    from augment.stages.pipeline import build_shards, plan_set

    impl, workers = args["impl"], int(args["workers"])
    out_dir = Path(args["work"]) / "out" / f"{args.get('tag', impl)}_w{workers}"
    shutil.rmtree(out_dir, ignore_errors=True)
    cfg = load_cfg(args, {"pipeline": {"workers": workers}, "shards": {"out_dir": str(out_dir)}})
    t = time.perf_counter()
    plan = plan_set(cfg, echo=QUIET)  # everything upstream is cached: planning only
    t_plan = time.perf_counter() - t
    warm_s = warm_workers(workers, tuple(args.get("preload", ())))
    nsamples = sum(len(g) for sh in plan.shards.values() for g in sh)
    folder = out_dir / plan.technique
    md5, sidecar_rss = None, None
    if impl == "pipeline":
        with Measure() as m:
            rep = build_shards(cfg, echo=QUIET)
        done = sum(rep.samples.values())
        nbytes = sum(p.stat().st_size for p in folder.glob("*.tar"))
        md5 = {}
        for idx in sorted(folder.glob(".*-shardindex.json")):
            for e in json.loads(idx.read_text())["shardlist"]:
                md5[e["url"]] = e["md5"]
        sidecar_rss = max(json.loads(p.read_text())["worker_peak_rss_kb"] for p in folder.glob(".*.tar.json")) / 1024
    else:
        import baselines

        fn = baselines.floor_shard_job if impl == "floor" else baselines.chain_shard_job
        fields = list(cfg.shards.fields)
        jobs = [(split, i, group, plan.ctx, str(folder), fields) for split, sh in plan.shards.items()
                for i, group in enumerate(sh)]
        with Measure() as m:
            res = list(progress_map(fn, jobs, workers, show=False))
        done = sum(r[1] for r in res)
        nbytes = sum(r[2] for r in res)
    probes = probe_workers(workers)
    out = {"impl": impl, "workers": workers, "samples": done, "planned": nsamples, "extra": args.get("extra"),
           "preload": list(args.get("preload", ())),
           "shards": sum(len(sh) for sh in plan.shards.values()), "output_audio_s": done * SEG_S,
           "wall_s": m.wall, "rt": done * SEG_S / m.wall, "ms_per_sample_core": 1e3 * m.wall * workers / done,
           "bytes": nbytes, "plan_s": t_plan, "warm_s": warm_s, "technique": plan.technique, "md5": md5,
           "cpu_s": m.cpu, "cpu_ms_per_sample": 1e3 * m.cpu / done, "foreign_share": m.foreign_share, "loadavg": m.loadavg,
           "steal_share": m.steal_share, "peak_rss_sidecar_mb": sidecar_rss,
           "worker_modules": sorted({mod for _, mods, _ in probes for mod in mods}),
           "worker_pids_probed": len({pid for pid, _, _ in probes})}
    if workers > 1:
        shutdown_workers()
        out["peak_rss_worker_mb"] = peak_rss_children_mb()
        out["peak_rss_parent_mb"] = peak_rss_self_mb()
    else:
        out["peak_rss_worker_mb"] = peak_rss_self_mb()  # the only process does the work
    shutil.rmtree(out_dir, ignore_errors=True)
    return out


# --- DSP only ---------------------------------------------------------------------------------


def pipeline_dsp(speech, spec, ctx):
    """What ``stages.shards`` does for one sample between decoding its speech and encoding it:
    ``stages.shards.render_spec`` (talker and noise draws, model RTFs, frame labels, device HRIRs
    and the noise file cached per process as in the pipeline, ``render_sample``)."""
    from augment.stages.shards import render_spec

    return render_spec(spec, ctx, speech)[:2]


def task_dsp(args: dict) -> dict:
    """DSP only, one process, the same samples for both: :func:`pipeline_dsp` vs the peer chain's
    ``baselines.peer_dsp`` on the same decoded inputs (interleaved, best of ``reps``); plus the
    codec's share (decode the speech, encode six fields + json). The first sample is checked to
    equal ``regenerate_sample`` (what the shard holds) exactly, so the DSP timed is the pipeline's."""
    import numpy as np

    import baselines
    import fft_floor
    from augment.io.shards.write import make_sample
    from augment.dsp.recipe import tune_allocator
    from augment.io.audio import read_mono
    from augment.io.hashing import rng_for
    from augment.stages.pipeline import plan_set, regenerate_sample

    tune_allocator()  # what render_sample's processes do
    cfg = load_cfg(args, {"pipeline": {"workers": 1}})
    plan = plan_set(cfg, echo=QUIET)
    ctx = plan.ctx
    specs = [s for s in plan.specs if s.kind != "recorded"][: int(args["n"])]
    speech = {s.key: read_mono(baselines.speech_path(ctx, s), 16000)[0] for s in specs}
    noise = {s.key: baselines.noise_for(ctx, s)[1] for s in specs}
    ref, _ = regenerate_sample(cfg, specs[0].key)
    got, _ = pipeline_dsp(speech[specs[0].key], specs[0], ctx)
    if sorted(got) != sorted(ref) or any(not np.array_equal(got[k], ref[k]) for k in ref):
        raise SystemExit("bench: pipeline_dsp does not reproduce the pipeline's sample; update bench/tasks.py")
    for spec in specs[: min(8, len(specs))]:  # warm: model file, devices, caches
        pipeline_dsp(speech[spec.key], spec, ctx)
        baselines.peer_dsp(speech[spec.key], noise[spec.key], spec, ctx, np.random.default_rng(0))

    # CPU time of this process per sample (process_time): on a shared machine the wall time also
    # counts the waits for a core (issue 23's runs had other processes at 50-70 % of the machine)
    def pipeline_times():
        out = []
        for spec in specs:
            t = time.process_time()
            pipeline_dsp(speech[spec.key], spec, ctx)
            out.append(time.process_time() - t)
        return out

    def chain_times():
        out = []
        for spec in specs:
            t = time.process_time()
            baselines.peer_dsp(speech[spec.key], noise[spec.key], spec, ctx, rng_for(ctx.seed, spec.key))
            out.append(time.process_time() - t)
        return out

    # the FFT floor of each chain: its own FFT calls (recorded on one untimed pass, after the
    # warm-up above filled the caches) replayed alone (bench/fft_floor.py)
    p_calls, c_calls = [], []
    for spec in specs:
        p_calls += fft_floor.record_ffts(pipeline_dsp, speech[spec.key], spec, ctx)[1]
        c_calls += fft_floor.record_ffts(baselines.peer_dsp, speech[spec.key], noise[spec.key], spec, ctx,
                                         rng_for(ctx.seed, spec.key))[1]
    p_fft, c_fft = fft_floor.prepare(p_calls), fft_floor.prepare(c_calls)
    fft_floor.replay(p_fft), fft_floor.replay(c_fft)  # warm pocketfft's plan caches

    pts, cts, pfs, cfs = [], [], [], []
    with Measure() as m:
        for _ in range(int(args.get("reps", 1))):  # interleaved: drifts of the machine hit both alike
            pts.append(pipeline_times())
            pfs.append(fft_floor.replay(p_fft))
            cts.append(chain_times())
            cfs.append(fft_floor.replay(c_fft))
    pt, ct = min(pts, key=sum), min(cts, key=sum)
    n = len(specs)
    res = {"samples": n, "technique": ctx.technique, "foreign_share": m.foreign_share,
           "steal_share": m.steal_share, "loadavg": m.loadavg,
           "mean_utterance_s": float(np.mean([len(x) / 16000 for x in speech.values()])),
           "pipeline_ms": 1e3 * float(np.mean(pt)), "chain_ms": 1e3 * float(np.mean(ct)),
           "pipeline_rt_core": SEG_S / float(np.mean(pt)), "chain_rt_core": SEG_S / float(np.mean(ct)),
           "chain_over_pipeline": float(np.sum(ct) / np.sum(pt)), "matches_pipeline": True,
           "pipeline_fft_floor_ms": 1e3 * min(pfs) / n, "chain_fft_floor_ms": 1e3 * min(cfs) / n,
           "pipeline_fft_calls": fft_floor.summary(p_calls), "chain_fft_calls": fft_floor.summary(c_calls),
           "clock": "process_time"}
    res["pipeline_over_fft_floor"] = res["pipeline_ms"] / res["pipeline_fft_floor_ms"]
    res["chain_over_fft_floor"] = res["chain_ms"] / res["chain_fft_floor_ms"]
    sig, meta = regenerate_sample(cfg, specs[0].key)
    n = min(20, len(specs))
    t = time.process_time()
    for spec in specs[:n]:
        make_sample(spec.key, sig, 16000, meta, fmt=ctx.fmt)
    res["encode_fields_ms"] = 1e3 * (time.process_time() - t) / n
    res["encoded_fields"] = len(sig)
    t = time.process_time()
    for spec in specs[:n]:
        read_mono(baselines.speech_path(ctx, spec), 16000)
    res["decode_speech_ms"] = 1e3 * (time.process_time() - t) / n
    return res



#: the codec choices of ``[shards]`` timed by :func:`task_codec`: (name, format, flac16_fields, flac_level)
NOISE_FIELDS = ["noise_outer", "noise_inear"]
CODEC_OPTIONS = [
    ("flac24, level 5 (default)", "flac24", [], 5),
    ("flac24, level 0", "flac24", [], 0),
    ("flac24, noise fields 16-bit", "flac24", NOISE_FIELDS, 5),
    ("flac24, noise fields 16-bit, level 0", "flac24", NOISE_FIELDS, 0),
    ("flac, all six fields 16-bit", "flac24", ["outer", "inear", "clean", "clean_inear"] + NOISE_FIELDS, 5),
    ("npy float32", "npy", [], 5),
]


def task_codec(args: dict) -> dict:
    """The codec's cost per choice (issue 23): ``n`` pipeline samples (``regenerate_sample``, all
    six fields), each encoded with every option of :data:`CODEC_OPTIONS` by ``make_sample`` (its
    fields + json; interleaved, best of ``reps``): ms per sample, bytes per sample, and the
    quantization SNR of each field (signal power / power of decoded - float64 signal; the
    smallest over the samples; npy: float32 rounding)."""
    import numpy as np

    from augment.io.shards.write import decode_audio, make_sample
    from augment.dsp.recipe import tune_allocator
    from augment.stages.pipeline import plan_set, regenerate_sample

    tune_allocator()
    cfg = load_cfg(args, {"pipeline": {"workers": 1}})
    plan = plan_set(cfg, echo=QUIET)
    specs = [s for s in plan.specs if s.kind != "recorded"][: int(args["n"])]
    samples = [regenerate_sample(cfg, s.key) for s in specs]
    best: dict = {}
    for _ in range(int(args.get("reps", 2))):
        for name, fmt, f16, level in CODEC_OPTIONS:
            bits = {f: 16 for f in f16}
            t = time.process_time()
            enc = [make_sample(s.key, sig, 16000, meta, fmt=fmt, bits=bits, flac_level=level)
                   for s, (sig, meta) in zip(specs, samples)]
            dt = time.process_time() - t
            if name not in best or dt < best[name]["s"]:
                best[name] = {"s": dt, "enc": enc}
    out = {"samples": len(specs), "options": []}
    for name, fmt, f16, level in CODEC_OPTIONS:
        enc = best[name]["enc"]
        snr: dict = {}
        for (sig, _), e in zip(samples, enc):
            for f, x in sig.items():
                y, _ = decode_audio(e[f"{f}.{'npy' if fmt == 'npy' else 'flac'}"], fmt)
                err = float(np.sum((y.astype(np.float64) - x) ** 2))
                val = 10 * np.log10(float(np.sum(x ** 2)) / err) if err > 0 else float("inf")
                snr[f] = min(snr.get(f, float("inf")), val)
        nbytes = [sum(len(v) for k, v in e.items() if k != "__key__") for e in enc]
        out["options"].append({"name": name, "format": fmt, "flac16_fields": f16, "flac_level": level,
                               "ms_per_sample": 1e3 * best[name]["s"] / len(specs),
                               "bytes_per_sample": float(np.mean(nbytes)),
                               "min_quantization_snr_db": {k: (None if not np.isfinite(v) else float(v))
                                                           for k, v in snr.items()}})
    return out


# --- long recordings (issue 18; bench/long_inputs.py) -------------------------------------------


def _long_result(m, audio_s: float) -> dict:
    shutdown_workers()
    return {"wall_s": m.wall, "cpu_s": m.cpu, "audio_s": audio_s, "rt": audio_s / m.wall if m.wall else None,
            "peak_rss_main_mb": peak_rss_self_mb(), "peak_rss_workers_mb": peak_rss_children_mb(),
            "foreign_share": m.foreign_share, "loadavg": m.loadavg}


def task_long_models(args: dict) -> dict:
    """``build_models`` on the long pair (downsample, align with the manifest's ground truth, estimate)."""
    from augment.stages.pipeline import build_models

    cfg = load_cfg(args)
    with Measure() as m:
        build_models(cfg, echo=QUIET)
    out = _long_result(m, float(args["seconds"]))
    from augment.stages.common import load_recordings

    out["utterances"] = len(load_recordings(cfg)[0])
    return out


def task_long_shards(args: dict) -> dict:
    """``build_shards`` (random_phoneme) with the long speech file: its downsampling, alignment
    (manifest) and the samples; the models are up to date."""
    from augment.stages.pipeline import build_shards

    cfg = load_cfg(args)
    with Measure() as m:
        rep = build_shards(cfg, "random_phoneme", echo=QUIET)
    out = _long_result(m, float(args["seconds"]))
    out["samples"] = rep.samples
    return out


def task_long_align(args: dict) -> dict:
    """Phone-loop alignment (PocketSphinx, what a piece without transcript gets) of the long pair's
    first pieces, covering ``align_seconds`` s, into a fresh label folder."""
    from augment.align.inventory import GERMAN_INVENTORY
    from augment.stages.align import align_items, run_align
    from augment.stages.common import Failures, load_recordings

    cfg = load_cfg(args)
    records, _, _ = load_recordings(cfg)
    chosen, total = [], 0.0
    for r in records:
        if total >= float(args["align_seconds"]):
            break
        chosen.append(r)
        total += r.duration
    work = Path(cfg.pipeline.work_dir)
    shutil.rmtree(work / "labels", ignore_errors=True)
    with Measure() as m:
        run_align(align_items(chosen), work, "phone_loop", None, GERMAN_INVENTORY, Failures("align"),
                  int(cfg.pipeline.workers), "align")
    out = _long_result(m, total)
    out["utterances"] = len(chosen)
    return out


def task_select_cost(args: dict) -> dict:
    """What ``[estimate] select = "auto"`` (issue #20's cross-validated choice of settings) adds to
    ``models build`` on the toy corpus: the toy corpus generated into ``<work>/select_toy``, its
    downsampling and alignment done once (select = "off"), then ``build_models(force=True)`` with
    select "off" and "auto" interleaved over ``rounds`` rounds (the fastest of each counts),
    ``workers`` as configured. Returns the times of both and the difference per train talker."""
    from augment.config import load_config
    from augment.dsp.selection import selection_of
    from augment.io.model_store import load_models
    from augment.recipes.toy import generate_toy_corpus
    from augment.stages.common import load_recordings
    from augment.stages.pipeline import build_models

    root = Path(args["work"]) / "select_toy"
    shutil.rmtree(root, ignore_errors=True)
    generate_toy_corpus(root / "toy", seed=0)
    cfgs = {}
    for sel in ("off", "auto"):
        path = root / f"{sel}.toml"
        path.write_text(f"""[pipeline]
name = "select-{sel}"
seed = 0
workers = {int(args.get("workers", 1))}
work_dir = "{root / 'work'}"

[corpus]
toy = true
toy_dir = "{root / 'toy'}"

[estimate]
output = "{root / f'{sel}.h5'}"
select = "{sel}"
""")
        cfgs[sel] = load_config(path)
    build_models(cfgs["off"], echo=QUIET)  # downsampling and alignment, shared by both
    best: dict = {}
    for _ in range(int(args.get("rounds", 2))):
        for sel in ("off", "auto"):
            with Measure() as m:
                build_models(cfgs[sel], echo=QUIET, force=True)
            r = {"wall_s": m.wall, "cpu_s": m.cpu, "foreign_share": m.foreign_share, "loadavg": m.loadavg}
            if sel not in best or r["wall_s"] < best[sel]["wall_s"]:
                best[sel] = r
    records, _, _ = load_recordings(cfgs["auto"])
    talkers = len({r.speaker for r in records if r.split == "train"})
    folds = len((selection_of(load_models(root / "auto.h5").meta) or {}).get("folds", []))
    return {"off": best["off"], "auto": best["auto"], "train_talkers": talkers, "folds": folds,
            "workers": int(cfgs["auto"].pipeline.workers),
            "extra_wall_s_per_talker": (best["auto"]["wall_s"] - best["off"]["wall_s"]) / max(talkers, 1),
            "extra_cpu_s_per_talker": (best["auto"]["cpu_s"] - best["off"]["cpu_s"]) / max(talkers, 1)}


TASKS = {
    "codec": task_codec,
    "models": task_models,
    "align": task_align,
    "estimate_replicated": task_estimate_replicated,
    "prep_speech": task_prep_speech,
    "shards": task_shards,
    "dsp": task_dsp,
    "long_models": task_long_models,
    "long_shards": task_long_shards,
    "long_align": task_long_align,
    "select_cost": task_select_cost,
}
