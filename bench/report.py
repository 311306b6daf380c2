"""The benchmark's report: targets, the markdown tables of one run, before/after tables."""

from __future__ import annotations

from harness import ratio
from tasks import SEG_S

RSS_TARGET_MB = 200


def targets(res: dict) -> dict:
    """The targets of the issues, from one run's results."""
    W, sh, dsp = res["workers"], res["shards"], res["dsp"]
    P, F = sh[f"pipeline_w{W}"], sh[f"floor_w{W}"]
    est = res["estimate_replicated"]
    one = res["align"].get("1_worker", {})
    over_floor = ratio(F["rt"], P["rt"])
    rss = max(P["peak_rss_sidecar_mb"] or 0.0, P["peak_rss_worker_mb"])
    est_s = est["wall_s"] * (12 * 306) / est["utterances"]
    sel = res.get("select_cost") or {}
    return {
        "dsp_chain_over_pipeline": {"value": dsp["chain_over_pipeline"], "target": ">= 3",
                                    "met": dsp["chain_over_pipeline"] >= 3},
        "pipeline_over_floor": {"value": over_floor, "target": "<= 1.5 (issue 23)", "met": over_floor <= 1.5},
        "dsp_over_fft_floor": {"value": dsp.get("pipeline_over_fft_floor"), "target": "<= 2 (issue 23)",
                               "met": bool(dsp.get("pipeline_over_fft_floor")) and dsp["pipeline_over_fft_floor"] <= 2},
        "peer_over_paper_chain": {"value": (res.get("dsp_paper") or {}).get("chain_over_pipeline"),
                                  "target": ">= 4 (issue 23)",
                                  "met": (res.get("dsp_paper") or {}).get("chain_over_pipeline", 0) >= 4},
        "worker_peak_rss_mb": {"value": rss, "target": f"<= {RSS_TARGET_MB} (torch installed)",
                               "met": rss <= RSS_TARGET_MB, "torch_installed": res["machine"]["torch_installed"]},
        "shards_rt": {"value": P["rt"], "target": ">= 650 (2 cores)", "met": P["rt"] >= 650},
        "estimate_12x306_s": {"value": est_s, "target": "<= 60", "met": est_s <= 60,
                              "measured": est["utterances"] == 12 * 306},
        "align_rt_per_core": {"value": one.get("rt_per_core"), "target": ">= 30",
                              "met": bool(one) and one["rt_per_core"] >= 30},
        # issue #20: "at most a few seconds per talker" read as <= 3 s per train talker, in CPU
        # seconds of the process tree (what the machine spends; wall time grows with other load)
        "select_s_per_talker": {"value": sel.get("extra_cpu_s_per_talker"), "target": "<= 3 CPU s (issue 20)",
                                "met": bool(sel) and sel["extra_cpu_s_per_talker"] <= 3},
    }


def _met(t: dict, key: str) -> str:
    return "met" if t[key]["met"] else "**missed**"


def _load(r: dict) -> str:
    """The 1-minute load average at the end of a measurement (absent in results before issue 23)."""
    v = r.get("loadavg")
    return "" if v is None else f"{v:.2f}"


def _fft(d: dict, which: str) -> str:
    """A DSP row's FFT floor (bench/fft_floor.py) and the chain's time over it."""
    f = d.get(f"{which}_fft_floor_ms")
    return "" if f is None else f"{f:.2f} ({d[f'{which}_over_fft_floor']:.2f}x)"


def report(res: dict) -> str:
    """The markdown tables (and notes) of one run."""
    m, sh, dsp, t = res["machine"], res["shards"], res["dsp"], res["targets"]
    W, names = res["workers"], res["variant_names"]
    P, F, C = sh[f"pipeline_w{W}"], sh[f"floor_w{W}"], sh[f"chain_w{W}"]
    al, est, mod, ps = res["align"], res["estimate_replicated"], res["models"], res["prep_speech"]
    L = [
        f"Machine: {m['nproc']} cores, {m['cpu_model']} (SIMD flags: {', '.join(m.get('cpu_simd_flags', [])) or '?'}; "
        f"numpy's SIMD dispatch: {m.get('numpy_simd', '?')}; load average at start "
        f"{' / '.join(f'{x:.1f}' for x in m.get('loadavg_at_start', ()))}, at the end "
        f"{' / '.join(f'{x:.1f}' for x in m.get('loadavg_at_end', ())) or '?'}); Python {m['python']}, numpy {m['numpy']}, "
        f"scipy {m['scipy']}, libsndfile {m['libsndfile']}, torch {'installed' if m['torch_installed'] else 'not installed'}. "
        f"{'Quick' if res['quick'] else 'Full'} run, {W} workers, technique `{P['technique']}`: {P['samples']} samples "
        f"of {SEG_S:g} s ({P['output_audio_s'] / 60:.1f} min of output) from {ps['audio_s'] / 60:.1f} min of speech; "
        f"real-time factor = audio seconds / wall seconds (shards: seconds of output).",
        "",
        "| stage / chain | wall s | real-time factor | CPU ms per sample | side by side | FFT floor ms per sample (time / floor) | load avg (1 min, end) | target |",
        "|---|---:|---:|---:|---|---:|---:|---|",
    ]
    one, many = al.get("1_worker"), al.get(f"{W}_workers")
    if one:
        L.append(f"| alignment, forced, 1 worker ({one['utterances']} utt., {one['audio_s']:.0f} s) | "
                 f"{one['wall_s']:.2f} | {one['rt_per_core']:.1f}x per core | | | | {_load(one)} | >= 30x per core: "
                 f"{_met(t, 'align_rt_per_core')} |")
    if many and W > 1:
        L.append(f"| alignment, forced, {W} workers ({many['utterances']} utt., {many['audio_s']:.0f} s) | "
                 f"{many['wall_s']:.2f} | {many['rt']:.1f}x | | {many['rt_per_core']:.1f}x per core | | {_load(many)} | |")
    L.append(f"| models build: downsample + align (manifest) + estimate, {mod['utterances']} pairs "
             f"({mod['audio_s']:.0f} s) | {mod['wall_s']:.2f} | {mod['audio_s'] / mod['wall_s']:.0f}x | | | | {_load(mod)} | |")
    sc = res.get("select_cost")
    if sc:  # issue #20: the cross-validated choice of settings on the toy corpus
        L.append(f"| models build --force, toy corpus, select = \"auto\" ({sc['folds']} folds) vs \"off\", "
                 f"{sc['workers']} worker(s) | {sc['auto']['wall_s']:.2f} vs {sc['off']['wall_s']:.2f} | | | "
                 f"+{sc['extra_wall_s_per_talker']:.2f} s wall, +{sc['extra_cpu_s_per_talker']:.2f} s CPU per train "
                 f"talker ({sc['train_talkers']}) | | {_load(sc['auto'])} | a few s per talker: "
                 f"{_met(t, 'select_s_per_talker')} |")
    L.append(f"| estimate {est['talkers']} talkers x {est['utterances_per_talker']} utt. ({est['audio_s'] / 60:.0f} min) | "
             f"{est['wall_s']:.2f} | {est['rt']:.0f}x | | {est['ms_per_utterance']:.2f} ms per utt. | | {_load(est)} | "
             f"12 x 306 <= 60 s: {_met(t, 'estimate_12x306_s')} |")
    L.append(f"| downsample speech corpus ({ps['utterances']} utt., 22.05 -> 16 kHz) | {ps['wall_s']:.2f} | "
             f"{ps['rt']:.0f}x | | | | {_load(ps)} | |")
    for key, r in sorted(sh.items(), key=lambda kv: (-kv[1]["workers"], res["variant_order"].index(kv[1]["tag"]))):
        side, target = "", ""
        if r is P:
            side = (f"{ratio(F['rt'], P['rt']):.2f}x the floor's time "
                    f"({ratio(P['cpu_ms_per_sample'], F['cpu_ms_per_sample']):.2f}x its CPU)")
            target = f">= 650x: {_met(t, 'shards_rt')}; <= 1.5x floor: {_met(t, 'pipeline_over_floor')}"
        elif r is C:
            side = f"{ratio(P['rt'], C['rt']):.2f}x the pipeline's time"
        elif r["workers"] == 1 and f"{r['tag']}_w{W}" in sh and W > 1:
            side = f"speed-up with {W} workers: {ratio(sh[r['tag'] + f'_w{W}']['rt'], r['rt']):.2f}x"
        elif r["workers"] == W and r["impl"] == "pipeline":
            own = sh.get(f"floor{r['tag'][len('pipeline'):]}_w{W}", F)  # pipeline_X against floor_X
            side = f"{ratio(own['rt'], r['rt']):.2f}x {'its' if own is not F else 'the'} floor's time"
        L.append(f"| shards end-to-end, {names[r['tag']]}, {r['workers']} worker{'s' if r['workers'] > 1 else ''} | "
                 f"{r['wall_s']:.2f} | {r['rt']:.0f}x | {r['cpu_ms_per_sample']:.1f} | {side} | | {_load(r)} | {target} |")
    L.append(f"| DSP only, (c) pipeline, 1 process ({dsp['samples']} samples) | | {dsp['pipeline_rt_core']:.0f}x | "
             f"{dsp['pipeline_ms']:.2f} | | {_fft(dsp, 'pipeline')} | {_load(dsp)} | <= 2x its FFT floor: "
             f"{_met(t, 'dsp_over_fft_floor')} |")
    L.append(f"| DSP only, (b) peer-style chain, 1 process | | {dsp['chain_rt_core']:.0f}x | {dsp['chain_ms']:.2f} | "
             f"{dsp['chain_over_pipeline']:.2f}x the pipeline's time | {_fft(dsp, 'chain')} | {_load(dsp)} | "
             f">= 3x: {_met(t, 'dsp_chain_over_pipeline')} |")
    dp = res.get("dsp_paper")
    if dp:
        L.append(f"| DSP only, (c) pipeline with the paper's chain (no high band, scipy-default resampler, no "
                 f"coherence-matched part), 1 process | | {dp['pipeline_rt_core']:.0f}x | {dp['pipeline_ms']:.2f} | "
                 f"peer-style chain {dp['chain_over_pipeline']:.2f}x its time ({dp['chain_ms']:.2f} ms) | "
                 f"{_fft(dp, 'pipeline')} | {_load(dp)} | peer >= 4x: {_met(t, 'peer_over_paper_chain')} |")
    L.append(f"| codec only, 1 process | | | {dsp['decode_speech_ms'] + dsp['encode_fields_ms']:.2f} | "
             f"decode speech {dsp['decode_speech_ms']:.2f} + encode {dsp['encoded_fields']} FLAC + json "
             f"{dsp['encode_fields_ms']:.2f} | | | |")
    if res.get("codec"):
        L += ["", codec_table(res)]
    L += ["", memory_table(res)]
    runs = res.get("shard_runs", [])
    if runs:
        spread: dict = {}
        for r in runs:
            spread.setdefault(f"{r['tag']}_w{r['workers']}", []).append(r["rt"])
        L += ["", "All shard runs (x real time, in order of rounds): " + "; ".join(
            f"{k} " + " / ".join(f"{x:.0f}" for x in v) for k, v in spread.items()) + "."]
    if "pipeline_outputs_identical_1_vs_W_workers" in res:
        L += ["", f"Pipeline shards with 1 and {W} workers byte-identical: "
                  f"{res['pipeline_outputs_identical_1_vs_W_workers']}."]
    L += ["", "Other processes' (and the hypervisor's) share of the machine during the counted runs: " + ", ".join(
        f"{k} {100 * v.get('foreign_share', 0):.0f} % ({100 * v.get('steal_share', 0):.0f} %)"
        for k, v in sorted(sh.items())) + f"; DSP run {100 * dsp.get('foreign_share', 0):.0f} %."]
    return "\n".join(L)


def codec_table(res: dict) -> str:
    """The codec's cost per ``[shards]`` choice (tasks.task_codec): its floor per sample, bytes,
    and the quantization SNR it costs the targets and the noise fields."""
    c = res["codec"]
    base = c["options"][0]
    L = [f"Codec per `[shards]` choice, 1 process, {c['samples']} pipeline samples, six fields + json "
         "(quantization SNR: the smallest over the samples; signal / (decoded - float64)):", "",
         "| choice | ms per sample | x default | bytes per sample | x default | SNR clean, clean_inear dB | "
         "SNR outer, inear dB | SNR noise_outer, noise_inear dB |", "|---|---:|---:|---:|---:|---:|---:|---:|"]

    def db(o, *fs):
        v = [o["min_quantization_snr_db"].get(f) for f in fs]
        return " / ".join("exact" if x is None else f"{x:.0f}" for x in v)

    for o in c["options"]:
        L.append(f"| {o['name']} | {o['ms_per_sample']:.2f} | {ratio(o['ms_per_sample'], base['ms_per_sample']):.2f} | "
                 f"{o['bytes_per_sample'] / 1024:.0f} KiB | {ratio(o['bytes_per_sample'], base['bytes_per_sample']):.2f} | "
                 f"{db(o, 'clean', 'clean_inear')} | {db(o, 'outer', 'inear')} | {db(o, 'noise_outer', 'noise_inear')} |")
    return "\n".join(L)


def memory_table(res: dict) -> str:
    """Peak RSS per shard worker of every shard run (torch installed or not: the machine line)."""
    sh, names, t = res["shards"], res["variant_names"], res["targets"]
    W = res["workers"]
    L = ["| shard run | workers | peak RSS per worker, MiB (sidecars) | ru_maxrss of the workers, MiB | "
         "heavy modules in the workers | target |", "|---|---:|---:|---:|---|---|"]
    for key, r in sorted(sh.items(), key=lambda kv: (-kv[1]["workers"], res["variant_order"].index(kv[1]["tag"]))):
        side = r.get("peak_rss_sidecar_mb")
        target = f"<= {RSS_TARGET_MB} MiB: {_met(t, 'worker_peak_rss_mb')}" if key == f"pipeline_w{W}" else ""
        L.append(f"| {names[r['tag']]} | {r['workers']} | {'' if side is None else f'{side:.0f}'} | "
                 f"{r['peak_rss_worker_mb']:.0f} | {', '.join(r.get('worker_modules') or []) or 'none'} | {target} |")
    est = res["estimate_replicated"]
    L.append(f"| (estimation, for scale) | {est['workers']} | | {est['peak_rss_worker_mb']:.0f} | | |")
    return "\n".join(L)


def before_after(res: dict) -> str:
    """Before/after table of one run with ``--before`` (interleaved runs, best of each)."""
    W, sh, d, b = res["workers"], res["shards"], res["dsp"], res["dsp_before"]
    L = ["| measurement | before | after | after / before |", "|---|---:|---:|---:|"]

    def row(name, x, y, fmt="{:.2f}"):
        L.append(f"| {name} | {fmt.format(x)} | {fmt.format(y)} | {ratio(y, x):.2f} |")

    for w in sorted({W, 1}, reverse=True):
        if f"pipeline_before_w{w}" in sh:
            pb, pa = sh[f"pipeline_before_w{w}"], sh[f"pipeline_w{w}"]
            row(f"shards end-to-end, pipeline, {w} worker(s), x real time", pb["rt"], pa["rt"], "{:.0f}")
            row(f"shards end-to-end, pipeline, {w} worker(s), CPU ms per sample", pb["cpu_ms_per_sample"],
                pa["cpu_ms_per_sample"], "{:.1f}")
            row(f"peak RSS per pipeline worker ({w} worker(s)), MiB", pb["peak_rss_worker_mb"],
                pa["peak_rss_worker_mb"], "{:.0f}")
    if f"floor_before_w{W}" in sh:
        fb, fa = sh[f"floor_before_w{W}"], sh[f"floor_w{W}"]
        row(f"shards end-to-end, codec floor, {W} workers, x real time", fb["rt"], fa["rt"], "{:.0f}")
        row(f"pipeline / floor (time), {W} workers", fb["rt"] / sh[f"pipeline_before_w{W}"]["rt"],
            fa["rt"] / sh[f"pipeline_w{W}"]["rt"])
    row("DSP only, pipeline, ms per sample", b["pipeline_ms"], d["pipeline_ms"])
    row("DSP only, peer chain / pipeline", b["chain_over_pipeline"], d["chain_over_pipeline"])
    row("decode speech + encode fields + json, ms per sample", b["decode_speech_ms"] + b["encode_fields_ms"],
        d["decode_speech_ms"] + d["encode_fields_ms"])
    return "\n".join(L)


def compare(new: dict, old: dict) -> str:
    """Before/after table of two result files (same machine assumed); rows missing in either are left out."""
    W = new["workers"]
    rows = [
        ("alignment, 1 worker, x real time", lambda r: r["align"]["1_worker"]["rt_per_core"]),
        ("estimate 12 x 306 (or quick), s", lambda r: r["estimate_replicated"]["wall_s"]),
        ("downsample speech corpus, x real time", lambda r: r["prep_speech"]["rt"]),
        (f"shards (a) floor, {W} workers, x real time", lambda r: r["shards"][f"floor_w{W}"]["rt"]),
        (f"shards (b) chain, {W} workers, x real time", lambda r: r["shards"][f"chain_w{W}"]["rt"]),
        (f"shards (c) pipeline, {W} workers, x real time", lambda r: r["shards"][f"pipeline_w{W}"]["rt"]),
        ("shards (c) pipeline, 1 worker, x real time", lambda r: r["shards"]["pipeline_w1"]["rt"]),
        ("pipeline / floor (time)", lambda r: r["targets"]["pipeline_over_floor"]["value"]),
        ("DSP pipeline, ms per sample", lambda r: r["dsp"]["pipeline_ms"]),
        ("DSP chain / pipeline", lambda r: r["dsp"]["chain_over_pipeline"]),
        (f"peak RSS per pipeline worker ({W}w), MiB", lambda r: r["shards"][f"pipeline_w{W}"]["peak_rss_worker_mb"]),
    ]
    L = ["| measurement | before | after | after / before |", "|---|---:|---:|---:|"]
    for name, get in rows:
        try:
            a, b = get(old), get(new)
            L.append(f"| {name} | {a:.2f} | {b:.2f} | {b / a:.2f} |")
        except (KeyError, TypeError, ZeroDivisionError):
            continue
    return "\n".join(L)


def dsp_only_report(res: dict) -> str:
    """The table of ``bench.py --dsp-only``: each chain's CPU ms per sample, its FFT floor, the
    peer chain's time; the best of the interleaved rounds (and every round's figure)."""
    m = res["machine"]
    L = [f"Machine: {m['nproc']} cores, {m['cpu_model']} (SIMD flags: {', '.join(m.get('cpu_simd_flags', []))}; "
         f"numpy's SIMD dispatch: {m.get('numpy_simd', '?')}; load average at start "
         f"{' / '.join(f'{x:.1f}' for x in m.get('loadavg_at_start', ()))}, at the end "
         f"{' / '.join(f'{x:.1f}' for x in m.get('loadavg_at_end', ()))}); numpy {m['numpy']}, scipy {m['scipy']}. "
         "DSP only, 1 process, CPU time per sample (process_time), best of the interleaved rounds.", "",
         "| chain | samples | CPU ms per sample | FFT floor ms (time / floor) | peer-style chain ms (peer / this) | "
         "others' share | load avg | every round, ms |", "|---|---:|---:|---:|---:|---:|---:|---|"]
    names = {"dsp": "(c) default chain", "dsp_before": "(c) default chain, before",
             "dsp_paper": "(c) paper chain", "dsp_paper_before": "(c) paper chain, before"}
    for key, label in names.items():
        d = res.get(key)
        if not d:
            continue
        rounds = [r["pipeline_ms"] for r in res["runs"] if r["key"] + ("_before" if r["before"] else "") == key]
        L.append(f"| {label} | {d['samples']} | {d['pipeline_ms']:.2f} | {_fft(d, 'pipeline')} | "
                 f"{d['chain_ms']:.2f} ({d['chain_over_pipeline']:.2f}x) | {100 * d.get('foreign_share', 0):.0f} % | "
                 f"{_load(d)} | {' / '.join(f'{x:.2f}' for x in rounds)} |")
    if res.get("codec"):
        L += ["", codec_table(res)]
    return "\n".join(L)
