"""``ovaug-train compare``: the paper's downstream comparison (Sec. V, Figs. 3-4) on one corpus.

Trains models of one preset (``small`` by default) for every condition and seed, fine-tunes the
SD-individual models on the recorded shards, evaluates every model on the test shards and
writes one table of ΔPESQ / ΔSTOI / ΔESTOI over the noisy outer signal (mean over seeds and the
seed spread) plus a PNG. The shards come first (``make compare`` builds them with ``ovaug``
from ``pipelines/compare.toml``); this command only reads ``<shard root>/<technique>/``.

Every job is a subprocess (``python -m ovaug_train train|evaluate``, one torch thread each, ``--jobs``
at a time) writing into ``<out>/<condition>/seed<k>/``; a rerun skips what is done and resumes
what was interrupted, and redoes a job whose inputs (shard index, options) changed.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .data import has_split

# (name, label, shard folder, initialized from) in the order of the table
CONDITIONS = (
    ("recorded", "recorded only (direct training)", "recorded", None),
    ("si_ind", "SI individual", "speech_independent_individual", None),
    ("si_avg", "SI averaged", "speech_independent_averaged", None),
    ("sd_ind", "SD individual", "speech_dependent_individual", None),
    ("sd_avg", "SD averaged", "speech_dependent_averaged", None),
    ("random_phoneme", "random phoneme (individual)", "random_phoneme", None),
    ("lowpass", "lowpass baseline", "lowpass", None),
    ("sd_ind_ft", "SD individual + fine-tuning on recorded", "recorded", "sd_ind"),
)
# The paper's findings as pairs (better, worse), Sec. VI-A/B
PAPER_CLAIMS = (
    ("sd_ind", "si_ind", "speech-dependent > speech-independent (individual)"),
    ("sd_avg", "si_avg", "speech-dependent > speech-independent (averaged)"),
    ("sd_ind", "sd_avg", "individual > talker-averaged (SD)"),
    ("si_ind", "si_avg", "individual > talker-averaged (SI)"),
    ("random_phoneme", "si_ind", "random phoneme > SI individual"),
    ("sd_ind", "random_phoneme", "SD individual > random phoneme"),
    ("sd_ind", "recorded", "SD individual > recorded only"),
    ("sd_ind_ft", "sd_ind", "fine-tuning on recorded > SD individual alone"),
    ("sd_ind_ft", "recorded", "SD individual + fine-tuning > recorded only"),
)
METRICS = ("pesq", "stoi", "estoi")


def shard_root_from_config(path: str | Path) -> Path:
    """``[shards] out_dir`` of an ovaug pipeline file, or ``shards/<name>`` (name: [pipeline] name
    or the file's stem), the rule ovaug applies (README, Configuration)."""
    cfg = tomllib.loads(Path(path).read_text())
    out = cfg.get("shards", {}).get("out_dir", "")
    if out:
        return Path(out)
    return Path("shards") / (cfg.get("pipeline", {}).get("name", "") or Path(path).stem)


def add_compare_parser(sub) -> None:
    c = sub.add_parser("compare", help="train and evaluate every condition (make compare)",
                       description=__doc__.split("\n\n")[0])
    c.add_argument("--config", default="pipelines/compare.toml", help="ovaug pipeline file whose shards are used")
    c.add_argument("--shards", default="", help="shard root [from --config: shards/<name>]")
    c.add_argument("--out", default="runs/compare", help="output folder [runs/compare]")
    c.add_argument("--preset", default="small")
    c.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    c.add_argument("--max-steps", type=int, default=500, help="optimizer steps per training run [500]")
    c.add_argument("--ft-steps", type=int, default=200, help="optimizer steps of the fine-tuning [200]")
    c.add_argument("--epochs", type=int, default=1000,
                   help="epoch cap of every run [1000: the step budget and early stopping end the runs]")
    c.add_argument("--ft-part", choices=("all", "dense", "t_lstm", "f_lstm"), default="all")
    c.add_argument("--conditions", nargs="+", default=[c[0] for c in CONDITIONS],
                   choices=[c[0] for c in CONDITIONS], metavar="NAME", help="a subset of: %(choices)s")
    c.add_argument("--jobs", type=int, default=2, help="parallel jobs, one torch thread each [2]")
    c.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    c.add_argument("--max-test-samples", type=int, default=0, help="evaluate on the first N test samples only")
    c.add_argument("--table-only", action="store_true", help="only (re)write the table from finished runs")


@dataclass
class Job:
    name: str
    cmd: list
    log: Path
    deps: list = field(default_factory=list)
    done: callable = None  # () -> bool: skip when true
    proc: subprocess.Popen | None = None
    fh: object = None
    status: str = "pending"  # pending | running | ok | failed | skipped
    t0: float = 0.0
    seconds: float = 0.0


def _index_hash(folder: Path, split: str) -> str:
    from .data import index_hash

    return index_hash(folder, split)


def _stamp_ok(run: Path, stamp: dict) -> bool:
    """The run folder was made for these inputs; a folder made for others is cleared."""
    f = run / "job.json"
    if f.is_file() and json.loads(f.read_text()) == stamp:
        return True
    if run.exists():
        shutil.rmtree(run)
    run.mkdir(parents=True)
    f.write_text(json.dumps(stamp, indent=1, sort_keys=True) + "\n")
    return False


def _finished(run: Path) -> bool:
    return (run / "done.json").is_file() and (run / "best.pt").is_file()


def _evaluated(run: Path, test_hash: str) -> bool:
    f = run / "eval.json"
    if not f.is_file() or not (run / "best.pt").is_file() or f.stat().st_mtime < (run / "best.pt").stat().st_mtime:
        return False
    try:
        return json.loads(f.read_text()).get("index_hash") == test_hash
    except ValueError:
        return False


def _schedule(jobs: list[Job], parallel: int, log) -> None:
    by_name = {j.name: j for j in jobs}
    for j in jobs:
        if j.done is not None and j.done():
            j.status = "ok"
            log(f"  {j.name}: up to date")
    while True:
        running = [j for j in jobs if j.status == "running"]
        for j in running:
            rc = j.proc.poll()
            if rc is None:
                continue
            j.seconds = time.perf_counter() - j.t0
            j.fh.close()
            j.status = "ok" if rc == 0 else "failed"
            log(f"  {j.name}: {'done' if rc == 0 else f'FAILED (exit {rc}, see {j.log})'} in {j.seconds:.0f} s")
        for j in jobs:
            if j.status == "pending" and any(by_name[d].status in ("failed", "skipped") for d in j.deps):
                j.status = "skipped"
                log(f"  {j.name}: skipped (a job it needs failed)")
        pending = [j for j in jobs if j.status == "pending" and all(by_name[d].status == "ok" for d in j.deps)]
        free = parallel - sum(j.status == "running" for j in jobs)
        for j in pending[:max(free, 0)]:
            j.log.parent.mkdir(parents=True, exist_ok=True)
            j.fh = open(j.log, "a")
            j.proc = subprocess.Popen(j.cmd, stdout=j.fh, stderr=subprocess.STDOUT)
            j.status, j.t0 = "running", time.perf_counter()
            log(f"  {j.name}: started")
        if not any(j.status in ("pending", "running") for j in jobs):
            return
        time.sleep(0.5)


def run_compare(args) -> int:
    log = lambda s: print(s, flush=True)  # noqa: E731
    root = Path(args.shards) if args.shards else shard_root_from_config(args.config)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    conds = [c for c in CONDITIONS if c[0] in args.conditions]
    if any(c[3] for c in conds):  # fine-tuning needs its source condition
        need = {c[3] for c in conds if c[3]}
        conds = [c for c in CONDITIONS if c[0] in set(args.conditions) | need]
    test = root / "test"
    missing = [str(root / c[2]) for c in conds if not has_split(root / c[2], "train")]
    if not has_split(test, "test"):
        missing.append(str(test))
    if missing:
        log("compare: shards missing (make compare builds them): " + ", ".join(missing))
        return 2
    py = [sys.executable, "-m", "ovaug_train"]
    test_hash = _index_hash(test, "test")
    t_start = time.perf_counter()
    jobs: list[Job] = []
    if not args.table_only:
        unproc = out / "unprocessed.json"
        jobs.append(Job("unprocessed", py[:1] + ["-c", "import sys; from ovaug_train.evaluate import unprocessed_rows; "
                                                 "unprocessed_rows(sys.argv[1], 'test', sys.argv[2], int(sys.argv[3]))",
                                                 str(test), str(unproc), str(args.max_test_samples)],
                        out / "unprocessed.log", done=lambda: _unprocessed_ok(unproc, test_hash, args.max_test_samples)))
        for name, _, folder, init in conds:
            for seed in args.seeds:
                run = out / name / f"seed{seed}"
                steps = args.ft_steps if init else args.max_steps
                stamp = {"train": str(root / folder), "train_index": _index_hash(root / folder, "train"),
                         "val_index": _index_hash(root / folder, "val"), "preset": args.preset, "seed": seed,
                         "max_steps": steps, "epochs": args.epochs, "init": init, "ft_part": args.ft_part if init else None,
                         "device": args.device}
                fresh = not _stamp_ok(run, stamp)
                cmd = py + ["train", str(root / folder), "--out", str(run), "--preset", args.preset, "--seed", str(seed),
                            "--max-steps", str(steps), "--epochs", str(args.epochs), "--threads", "1", "--device", args.device,
                            "--no-progress", "--resume"]
                deps = []
                if init:
                    src = out / init / f"seed{seed}"
                    cmd += ["--init", str(src / "best.pt"), "--finetune", args.ft_part]
                    deps.append(f"train {init} seed{seed}")
                    if fresh is False and (src / "best.pt").is_file() and (run / "config.json").is_file() and \
                            (src / "best.pt").stat().st_mtime > (run / "config.json").stat().st_mtime:
                        shutil.rmtree(run)  # its source model was retrained since
                        _stamp_ok(run, stamp)
                jobs.append(Job(f"train {name} seed{seed}", cmd, run / "train.log", deps, done=lambda r=run: _finished(r)))
                jobs.append(Job(f"eval {name} seed{seed}",
                                py + ["evaluate", str(run / "best.pt"), str(test), "--out", str(run), "--threads", "1",
                                      "--device", args.device, "--unprocessed-cache", str(unproc), "--no-plot",
                                      "--max-samples", str(args.max_test_samples)],
                                run / "eval.log", [f"train {name} seed{seed}", "unprocessed"],
                                done=lambda r=run: _evaluated(r, test_hash)))
        # fine-tuning can only start after its source: put the sources first
        jobs.sort(key=lambda j: (0 if j.name == "unprocessed" else 1 if "sd_ind seed" in j.name else 2))
        log(f"compare: {len([j for j in jobs if j.name.startswith('train')])} training runs, preset {args.preset}, "
            f"seeds {args.seeds}, {args.max_steps} steps ({args.ft_steps} fine-tuning), {args.jobs} parallel jobs; "
            f"shards {root}, output {out}")
        _schedule(jobs, args.jobs, log)
    wall = time.perf_counter() - t_start
    failed = [j.name for j in jobs if j.status in ("failed", "skipped")]
    table = collect(out, conds, args.seeds)
    table["wall_seconds_this_invocation"] = round(wall, 1)
    table["settings"] = {"preset": args.preset, "seeds": args.seeds, "max_steps": args.max_steps, "epochs": args.epochs,
                         "ft_steps": args.ft_steps, "ft_part": args.ft_part, "shards": str(root),
                         "device": args.device, "jobs": args.jobs}
    table["job_seconds"] = {j.name: round(j.seconds, 1) for j in jobs if j.seconds}
    table["machine"] = _machine()
    (out / "compare.json").write_text(json.dumps(table, indent=1) + "\n")
    md = table_markdown(table)
    (out / "compare.md").write_text(md)
    try:
        plot_compare(table, out / "compare.png")
    except Exception as e:  # matplotlib missing: table only
        log(f"compare: no plot ({e})")
    log(md)
    log(f"compare: {out}/compare.md, compare.json, compare.png; {wall / 60:.1f} min")
    if failed:
        log("compare: failed or skipped: " + ", ".join(failed))
        return 1
    return 0


def _machine() -> dict:
    import os
    import platform

    import torch

    cpu = ""
    try:
        cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), "")
    except OSError:
        pass
    return {"cpus": os.cpu_count(), "cpu": cpu or platform.processor(), "python": platform.python_version(),
            "torch": torch.__version__, "threads_per_job": 1}


def _unprocessed_ok(path: Path, test_hash: str, max_samples: int) -> bool:
    if not path.is_file():
        return False
    try:
        c = json.loads(path.read_text())
    except ValueError:
        return False
    return c.get("index_hash") == test_hash and c.get("max_samples") == max_samples


def collect(out: Path, conds, seeds) -> dict:
    """Per condition and seed the overall scores and deltas; mean, std and range over seeds."""
    res = {"conditions": {}, "unprocessed": None}
    for name, label, folder, init in conds:
        per_seed = {}
        curves = {}
        for seed in seeds:
            f = out / name / f"seed{seed}" / "eval.json"
            if not f.is_file():
                continue
            ev = json.loads(f.read_text())
            s = ev["summary"]
            per_seed[seed] = {"delta": {m: s["overall"]["delta"][m]["mean"] for m in METRICS},
                              "enhanced": {m: s["overall"]["enhanced"][m]["mean"] for m in METRICS}}
            curves[seed] = {snr: {m: b["delta"][m]["mean"] for m in METRICS} for snr, b in s["per_snr"].items()}
            done = out / name / f"seed{seed}" / "done.json"
            if done.is_file():
                per_seed[seed]["train"] = json.loads(done.read_text())
            if res["unprocessed"] is None:
                res["unprocessed"] = {sig: {m: s["overall"][sig][m]["mean"] for m in METRICS} for sig in ("outer", "inear")}
                res["unprocessed_per_snr"] = {snr: {sig: {m: b[sig][m]["mean"] for m in METRICS} for sig in ("outer", "inear")}
                                              for snr, b in s["per_snr"].items()}
                res["n_test"] = s["n"]
        agg = {}
        for kind in ("delta", "enhanced"):
            agg[kind] = {}
            for m in METRICS:
                v = np.array([per_seed[k][kind][m] for k in per_seed], np.float64)
                agg[kind][m] = {"mean": float(v.mean()) if v.size else math.nan,
                                "std": float(v.std(ddof=1)) if v.size > 1 else math.nan,
                                "min": float(v.min()) if v.size else math.nan,
                                "max": float(v.max()) if v.size else math.nan, "n": int(v.size)}
        per_snr = {}
        if curves:
            for snr in next(iter(curves.values())):
                per_snr[snr] = {m: float(np.mean([curves[k][snr][m] for k in curves])) for m in METRICS}
        res["conditions"][name] = {"label": label, "shards": folder, "init": init, "seeds": per_seed, **agg,
                                   "delta_per_snr": per_snr}
    res["claims"] = claims(res["conditions"])
    return res


def claims(conds: dict) -> list[dict]:
    """Each paper finding: does it hold here, and is the difference beyond the seed spread
    (the two conditions' seed ranges [min, max] do not overlap)?"""
    out = []
    for a, b, text in PAPER_CLAIMS:
        if a not in conds or b not in conds:
            continue
        r = {"claim": text, "better": a, "worse": b}
        for m in ("pesq", "stoi"):
            A, B = conds[a]["delta"][m], conds[b]["delta"][m]
            if not A["n"] or not B["n"]:
                continue
            diff = A["mean"] - B["mean"]
            beyond = A["min"] > B["max"] or B["min"] > A["max"]
            r[m] = {"difference": float(diff), "holds": bool(diff > 0), "beyond_spread": bool(beyond)}
        out.append(r)
    return out


def _fmt(v: dict, digits: int = 3) -> str:
    if not v["n"]:
        return "–"
    s = f"{v['mean']:+.{digits}f}"
    if v["n"] > 1:
        s += f" ± {v['std']:.{digits}f} [{v['min']:+.{digits}f}, {v['max']:+.{digits}f}]"
    return s


def table_markdown(t: dict) -> str:
    st = t.get("settings", {})
    n_seeds = max((c["delta"]["pesq"]["n"] for c in t["conditions"].values()), default=0)
    lines = [f"Own-voice reconstruction on the test talker ({t.get('n_test', '?')} test samples), preset "
             f"`{st.get('preset')}`, {n_seeds} seeds; Δ = enhanced − noisy outer (paired, averaged over the test "
             "samples); mean over seeds ± standard deviation over seeds [min, max over seeds].", "",
             "| condition | ΔPESQ | ΔSTOI | ΔESTOI | PESQ | STOI |", "|---|---|---|---|---:|---:|"]
    for name, c in t["conditions"].items():
        lines.append(f"| {c['label']} | {_fmt(c['delta']['pesq'])} | {_fmt(c['delta']['stoi'])} | "
                     f"{_fmt(c['delta']['estoi'])} | {c['enhanced']['pesq']['mean']:.3f} | {c['enhanced']['stoi']['mean']:.3f} |")
    u = t.get("unprocessed")
    if u:
        for sig, lab in (("outer", "noisy outer (unprocessed)"), ("inear", "noisy in-ear (unprocessed)")):
            lines.append(f"| {lab} | | | | {u[sig]['pesq']:.3f} | {u[sig]['stoi']:.3f} |")
    lines += ["", "| paper finding | ΔPESQ difference | beyond seed spread | ΔSTOI difference | beyond seed spread |",
              "|---|---:|---|---:|---|"]
    for r in t.get("claims", []):
        cells = []
        for m in ("pesq", "stoi"):
            if m not in r:
                cells += ["–", "–"]
                continue
            x = r[m]
            cells += [f"{x['difference']:+.3f}" + ("" if x["holds"] else " (reversed)"), "yes" if x["beyond_spread"] else "no"]
        lines.append(f"| {r['claim']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_compare(t: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(t["conditions"])
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8), constrained_layout=True)
    for ax, m in zip(axes[:2], ("pesq", "stoi")):
        for j, name in enumerate(names):
            c = t["conditions"][name]
            vals = [c["seeds"][k]["delta"][m] for k in c["seeds"]]
            ax.scatter([j] * len(vals), vals, s=14, color="C0", zorder=3)
            if vals:
                ax.plot([j - 0.25, j + 0.25], [np.mean(vals)] * 2, color="C3", lw=2)
        ax.set_xticks(range(len(names)))
        ax.set_xticklabels([t["conditions"][n]["label"].replace(" (", "\n(").replace(" + ", "\n+ ") for n in names],
                           rotation=60, ha="right", fontsize=7)
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"Δ{'PESQ' if m == 'pesq' else 'STOI'} over noisy outer")
        ax.grid(alpha=0.3, axis="y")
        ax.set_title("dots: seeds, bar: mean", fontsize=8)
    ax = axes[2]
    for name in names:
        per = t["conditions"][name]["delta_per_snr"]
        if per:
            ax.plot([float(s) for s in per], [per[s]["pesq"] for s in per], marker="o", ms=3, label=t["conditions"][name]["label"])
    ax.set_xlabel("SNR / dB")
    ax.set_ylabel("ΔPESQ (mean over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    fig.savefig(path, dpi=120)
    plt.close(fig)
