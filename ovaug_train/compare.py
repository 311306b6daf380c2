"""``ovaug-train compare``: the paper's downstream comparison (Sec. V, Figs. 3-4) that can decide.

Trains models of one preset (``medium`` by default, the paper's schedule: halve the lr after 3
epochs without validation improvement, stop after 6) for every condition and replicate, fine-tunes
the SD-individual models on the recorded shards, evaluates every model on the held-out test set and
writes one table: per condition Δ over the noisy outer signal with 95 % bootstrap intervals, the
floors (noisy outer, in-ear passthrough; the lowpass condition), and every predeclared contrast as a
paired per-test-sample difference with its interval (:data:`CONTRASTS`), plus the training curves.

A replicate ``R`` redraws the simulated data and the trainer's initialization and order: its shards
are ``<root>/r<R>/<technique>/`` (``ovaug shards build --seed R``, ``make compare-shards``), its
trainer seed is ``R``, and the on-the-fly condition renders from the pipeline with seed ``R``. The
intervals resample test utterances (all SNRs of one together) and replicates with replacement.

Every job is a subprocess (``python -m ovaug_train train|evaluate``, one torch thread each, ``--jobs``
at a time) writing into ``<out>/<condition>/r<R>/``; a rerun skips what is done and resumes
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
from .presets import DEFAULT_INPUT_NORM, DEFAULT_LOSS, INPUT_NORMS, LOSS_NAMES, PRESETS

# (name, label, shard folder below <root>/r<R>/ (None: on the fly), initialized from) in table order
CONDITIONS = (
    ("recorded", "recorded only (direct training)", "recorded", None),
    ("si_ind", "SI individual", "speech_independent_individual", None),
    ("si_avg", "SI averaged", "speech_independent_averaged", None),
    ("sd_ind", "SD individual", "speech_dependent_individual", None),
    ("sd_avg", "SD averaged", "speech_dependent_averaged", None),
    ("random_phoneme", "random phoneme (individual)", "random_phoneme", None),
    ("lowpass", "lowpass baseline", "lowpass", None),
    ("oracle", "positive control (the world's true channel)", "oracle/recorded", None),
    ("sd_ind_otf", "SD individual, on the fly", None, None),
    ("sd_ind_ft", "SD individual + fine-tuning on recorded", "recorded", "sd_ind"),
)
OTF_TECHNIQUE = "speech_dependent_individual"  # the technique of the on-the-fly condition
# Floors: the unprocessed signals (scores of the test set itself), named like conditions
FLOORS = {"outer": "noisy outer (unprocessed)", "inear": "in-ear passthrough (unprocessed)"}
# Predeclared contrasts (a, b, what a > b means): the paper's findings (Sec. VI-A/B), the floors
# and the positive control. Each is a paired per-test-sample difference a - b with a bootstrap
# interval over test utterances and replicates (:func:`contrast`).
CONTRASTS = (
    ("sd_ind", "recorded", "SD individual > recorded only"),
    ("sd_ind", "si_ind", "speech-dependent > speech-independent (individual)"),
    ("sd_avg", "si_avg", "speech-dependent > speech-independent (averaged)"),
    ("sd_ind", "random_phoneme", "SD individual > random phoneme"),
    ("sd_ind_ft", "sd_ind", "fine-tuning on recorded > SD individual alone"),
    ("sd_ind_otf", "sd_ind", "SD individual on the fly > fixed shards"),
    ("oracle", "recorded", "positive control > recorded only (must hold)"),
    *((c, "oracle", f"{lab} vs positive control") for c, lab, _, _ in CONDITIONS[:7] + CONDITIONS[8:]
      if c not in ("oracle",)),
    *((c, "inear", f"{lab} > in-ear passthrough") for c, lab, _, _ in CONDITIONS),
    *((c, "lowpass", f"{lab} > lowpass baseline") for c, lab, _, _ in CONDITIONS if c != "lowpass"),
)
BOOTSTRAP = 2000  # resamples of the bootstrap intervals
METRICS = ("pesq", "stoi", "estoi")


def shard_root_from_config(path: str | Path) -> Path:
    """``[shards] out_dir`` of an ovaug pipeline file, or ``shards/<name>`` (name: [pipeline] name
    or the file's stem), the rule ovaug applies (docs/commands.md, "Configuration")."""
    cfg = tomllib.loads(Path(path).read_text())
    out = cfg.get("shards", {}).get("out_dir", "")
    if out:
        return Path(out)
    return Path("shards") / (cfg.get("pipeline", {}).get("name", "") or Path(path).stem)


def add_compare_parser(sub) -> None:
    c = sub.add_parser("compare", help="train and evaluate every condition (make compare)",
                       description=__doc__.split("\n\n")[0])
    c.add_argument("--config", default="pipelines/compare.toml",
                   help="ovaug pipeline file whose shards are used (and rendered for the on-the-fly condition)")
    c.add_argument("--shards", default="", help="shard root with r<R>/<technique>/ and test/ [from --config: shards/<name>]")
    c.add_argument("--out", default="runs/compare", help="output folder [runs/compare]")
    c.add_argument("--preset", choices=sorted(PRESETS), default="medium", help="every run's size preset (ovaug-train train --preset) [medium]")
    c.add_argument("--mask-bound", type=float, default=0.0,
                   help="the masks' real and imaginary parts within +-B (B tanh; the paper: 1) [0: the preset's]")
    c.add_argument("--loss", choices=sorted(LOSS_NAMES), default=DEFAULT_LOSS,
                   help="every run's training and validation loss (ovaug-train train --loss) [time_freq_l1, the paper's]")
    c.add_argument("--input-norm", choices=INPUT_NORMS, default=DEFAULT_INPUT_NORM,
                   help="every run's input normalization (ovaug-train train --input-norm) [per_mic, the paper's]")
    c.add_argument("--inear-eq", action="store_true",
                   help="every run with the learned in-ear equalizer (ovaug-train train --inear-eq) [off, the paper's network]")
    c.add_argument("--replicates", "--seeds", dest="replicates", type=int, nargs="+", default=[0, 1, 2],
                   help="replicate R: the shards <root>/r<R>/ (pipeline seed R) and trainer seed R [0 1 2]")
    c.add_argument("--max-steps", type=int, default=0, help="optimizer steps per training run at most [0: no cap]")
    c.add_argument("--ft-steps", type=int, default=0, help="optimizer steps of the fine-tuning at most [0: no cap]")
    c.add_argument("--epochs", type=int, default=0,
                   help="epoch cap of every run [0: the preset's; the paper's schedule ends the runs: halve the lr "
                        "after 3 epochs without improvement, stop after 6]")
    c.add_argument("--ft-part", choices=("all", "dense", "t_lstm", "f_lstm"), default="all",
                   help="the layers the fine-tuning condition trains (ovaug-train train --finetune) [all]")
    c.add_argument("--conditions", nargs="+", default=[c[0] for c in CONDITIONS],
                   choices=[c[0] for c in CONDITIONS], metavar="NAME", help="a subset of: %(choices)s")
    c.add_argument("--jobs", type=int, default=2, help="parallel jobs, one torch thread each [2]")
    c.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="[cpu]")
    c.add_argument("--max-test-samples", type=int, default=0, help="evaluate on the first N test samples only")
    c.add_argument("--bootstrap", type=int, default=BOOTSTRAP, help=f"bootstrap resamples [{BOOTSTRAP}]")
    c.add_argument("--table-only", action="store_true", help="only (re)write the table from finished runs")


def replicate_pipeline(config: str | Path, replicate: int, out: Path) -> Path:
    """A copy of the pipeline file with ``[pipeline] seed = replicate`` (for the on-the-fly
    condition: the draws of replicate R are those of ``ovaug shards build --seed R``)."""
    import re

    text = Path(config).read_text()
    new, n = re.subn(r"(?m)^(\s*seed\s*=\s*)\d+", lambda m: f"{m.group(1)}{int(replicate)}", text, count=1)
    if n == 0:
        new = re.sub(r"(?m)^\[pipeline\]\s*$", f"[pipeline]\nseed = {int(replicate)}", text, count=1)
    if new == text and f"seed = {int(replicate)}" not in text:
        raise ValueError(f"{config}: no [pipeline] table to set the replicate's seed in")
    p = out / "pipelines" / f"{Path(config).stem}_r{int(replicate)}.toml"
    p.parent.mkdir(parents=True, exist_ok=True)
    if not p.is_file() or p.read_text() != new:
        p.write_text(new)
    return p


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
    """The run folder was made for these inputs; a folder made for others is cleared. A run that
    the epoch cap ended is extended, not redone, when only the cap grew (``--epochs 4`` then
    ``--epochs 10``: the trainer resumes it, as an uninterrupted 10-epoch run would have gone)."""
    f = run / "job.json"
    old = json.loads(f.read_text()) if f.is_file() else None
    if old == stamp:
        return True
    if old is not None and {k: v for k, v in old.items() if k != "epochs"} == \
            {k: v for k, v in stamp.items() if k != "epochs"} and 0 < old.get("epochs", 0) < stamp["epochs"]:
        done = run / "done.json"
        status = json.loads(done.read_text()).get("status") if done.is_file() else "max epochs"
        if status == "max epochs":
            done.unlink(missing_ok=True)
            (run / "eval.json").unlink(missing_ok=True)  # of the shorter run: redone after the extension
            f.write_text(json.dumps(stamp, indent=1, sort_keys=True) + "\n")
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
    want = set(args.conditions) | {c[3] for c in CONDITIONS if c[0] in args.conditions and c[3]}
    conds = [c for c in CONDITIONS if c[0] in want]
    test = root / "test"
    reps = list(args.replicates)
    missing = [str(root / f"r{r}" / c[2]) for c in conds if c[2] for r in reps
               if not has_split(root / f"r{r}" / c[2], "train")]
    if any(c[2] is None for c in conds):  # on the fly: validation on the replicate's SD-individual shards
        missing += [str(root / f"r{r}" / OTF_TECHNIQUE) for r in reps
                    if not has_split(root / f"r{r}" / OTF_TECHNIQUE, "val")]
    if not has_split(test, "test"):
        missing.append(str(test))
    if missing:
        log("compare: shards missing (make compare-shards builds them): " + ", ".join(sorted(set(missing))))
        return 2
    py = [sys.executable, "-m", "ovaug_train"]
    test_hash = _index_hash(test, "test")
    t_start = time.perf_counter()
    jobs: list[Job] = []
    unproc = out / "unprocessed.json"
    if not args.table_only:
        jobs.append(Job("unprocessed", py[:1] + ["-c", "import sys; from ovaug_train.evaluate import unprocessed_rows; "
                                                 "unprocessed_rows(sys.argv[1], 'test', sys.argv[2], int(sys.argv[3]))",
                                                 str(test), str(unproc), str(args.max_test_samples)],
                        out / "unprocessed.log", done=lambda: _unprocessed_ok(unproc, test_hash, args.max_test_samples)))
        for name, _, folder, init in conds:
            for rep in reps:
                rroot = root / f"r{rep}"
                run = out / name / f"r{rep}"
                steps = args.ft_steps if init else args.max_steps
                if folder is None:
                    pipe = replicate_pipeline(args.config, rep, out)
                    val = rroot / OTF_TECHNIQUE
                    src = {"on_the_fly": str(pipe), "pipeline_text": pipe.read_text(), "technique": OTF_TECHNIQUE,
                           "val_index": _index_hash(val, "val")}
                    data_args = ["--on-the-fly", str(pipe), "--technique", OTF_TECHNIQUE, "--val", str(val)]
                else:
                    src = {"train": str(rroot / folder), "train_index": _index_hash(rroot / folder, "train"),
                           "val_index": _index_hash(rroot / folder, "val")}
                    data_args = [str(rroot / folder)]
                stamp = {**src, "preset": args.preset, "mask_bound": args.mask_bound, "seed": rep, "max_steps": steps, "epochs": args.epochs,
                         "init": init, "ft_part": args.ft_part if init else None, "device": args.device,
                         # the paper's loss is not named, so runs made before --loss existed stay valid
                         **({"loss": args.loss} if args.loss != DEFAULT_LOSS else {}),
                         **({"input_norm": args.input_norm} if args.input_norm != DEFAULT_INPUT_NORM else {}),
                         **({"inear_eq": True} if args.inear_eq else {})}
                fresh = not _stamp_ok(run, stamp)
                cmd = py + ["train", *data_args, "--out", str(run), "--preset", args.preset, "--seed", str(rep),
                            "--threads", "1", "--device", args.device, "--no-progress", "--resume", "--loss", args.loss]
                if steps:
                    cmd += ["--max-steps", str(steps)]
                if args.mask_bound and not init:  # fine-tuning keeps its source model's bound
                    cmd += ["--mask-bound", f"{args.mask_bound:g}"]
                if not init:  # and its input normalization and in-ear equalizer
                    cmd += ["--input-norm", args.input_norm] + (["--inear-eq"] if args.inear_eq else [])
                if args.epochs:
                    cmd += ["--epochs", str(args.epochs)]
                deps = []
                if init:
                    srun = out / init / f"r{rep}"
                    cmd += ["--init", str(srun / "best.pt"), "--finetune", args.ft_part]
                    deps.append(f"train {init} r{rep}")
                    if fresh is False and (srun / "best.pt").is_file() and (run / "config.json").is_file() and \
                            (srun / "best.pt").stat().st_mtime > (run / "config.json").stat().st_mtime:
                        shutil.rmtree(run)  # its source model was retrained since
                        _stamp_ok(run, stamp)
                jobs.append(Job(f"train {name} r{rep}", cmd, run / "train.log", deps, done=lambda r=run: _finished(r)))
                jobs.append(Job(f"eval {name} r{rep}",
                                py + ["evaluate", str(run / "best.pt"), str(test), "--out", str(run), "--threads", "1",
                                      "--device", args.device, "--unprocessed-cache", str(unproc), "--no-plot",
                                      "--max-samples", str(args.max_test_samples)],
                                run / "eval.log", [f"train {name} r{rep}", "unprocessed"],
                                done=lambda r=run: _evaluated(r, test_hash)))
        # fine-tuning can only start after its source: put the sources first, the long runs next
        # (and the cheap recorded-only runs and the decisive positive control early)
        first = ("train recorded ", "train sd_ind r", "train oracle ")
        jobs.sort(key=lambda j: (0 if j.name == "unprocessed" else 1 if j.name.startswith(first) else
                                 2 if j.name.startswith("eval ") and any(f" {n} " in j.name for n in ("recorded", "sd_ind", "oracle"))
                                 else 3))
        log(f"compare: {len([j for j in jobs if j.name.startswith('train')])} training runs, preset {args.preset}, "
            f"replicates {reps}, epochs {args.epochs or 'preset'}, steps {args.max_steps or 'no cap'} "
            f"(fine-tuning {args.ft_steps or 'no cap'}), loss {args.loss}, input normalization {args.input_norm}{', in-ear equalizer' if args.inear_eq else ''}, {args.jobs} parallel jobs; shards {root}, output {out}")
        _schedule(jobs, args.jobs, log)
    wall = time.perf_counter() - t_start
    failed = [j.name for j in jobs if j.status in ("failed", "skipped")]
    table = collect(out, conds, reps, unproc, n_boot=args.bootstrap)
    table["wall_seconds_this_invocation"] = round(wall, 1)
    table["settings"] = {"preset": args.preset, "mask_bound": args.mask_bound, "loss": args.loss,
                         "input_norm": args.input_norm, "inear_eq": args.inear_eq, "replicates": reps, "max_steps": args.max_steps, "epochs": args.epochs,
                         "ft_steps": args.ft_steps, "ft_part": args.ft_part, "shards": str(root), "config": str(args.config),
                         "device": args.device, "jobs": args.jobs, "bootstrap": args.bootstrap}
    table["job_seconds"] = {j.name: round(j.seconds, 1) for j in jobs if j.seconds}
    table["machine"] = _machine()
    (out / "compare.json").write_text(json.dumps(table, indent=1) + "\n")
    md = table_markdown(table)
    (out / "compare.md").write_text(md)
    try:
        plot_compare(table, out / "compare.png")
        plot_curves_of_runs(table, out / "curves.png")
    except Exception as e:  # matplotlib missing: table only
        log(f"compare: no plot ({e})")
    log(md)
    log(f"compare: {out}/compare.md, compare.json, compare.png, curves.png; {wall / 60:.1f} min")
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
    from .evaluate import cache_matches

    return cache_matches(c, test_hash, max_samples)


def utterance_of(key: str) -> str:
    """The recorded utterance of a test sample key (``x00_u03_snrm5`` -> ``x00_u03``)."""
    i = key.rfind("_snr")
    return key[:i] if i > 0 else key


def score_matrix(rows_by_rep: dict, metric: str, signal: str = "enhanced") -> tuple[np.ndarray, list, list]:
    """Scores ``(R, N)`` of ``signal`` per replicate and test sample (samples in the first
    replicate's order, matched by key), the keys, and each key's utterance."""
    reps = sorted(rows_by_rep)
    keys = [r["key"] for r in rows_by_rep[reps[0]]]
    out = np.full((len(reps), len(keys)), np.nan)
    for i, rep in enumerate(reps):
        by = {r["key"]: r for r in rows_by_rep[rep]}
        if set(by) != set(keys):
            raise ValueError(f"replicate {rep}: other test samples than replicate {reps[0]}")
        out[i] = [by[k][signal][metric] for k in keys]
    return out, keys, [utterance_of(k) for k in keys]


def bootstrap_interval(diff: np.ndarray, groups: list, n_boot: int = BOOTSTRAP, seed: int = 0,
                       level: float = 0.95) -> dict:
    """Mean of the paired differences ``diff`` (R replicates, N test samples) and its percentile
    bootstrap interval, resampling replicates and test utterances (``groups``: the utterance of
    each sample; all SNRs of an utterance move together) with replacement. NaNs (no PESQ) are
    left out of every mean. Draws from ``default_rng(seed)`` only."""
    d = np.asarray(diff, np.float64)
    if d.ndim == 1:
        d = d[None]
    R = d.shape[0]
    uniq = sorted(set(groups))
    gi = np.array([uniq.index(g) for g in groups])
    # per replicate and utterance: sum and count of the finite differences
    ok = np.isfinite(d)
    S = np.zeros((R, len(uniq)))
    C = np.zeros((R, len(uniq)))
    for j in range(len(uniq)):
        m = gi == j
        S[:, j] = np.where(ok[:, m], d[:, m], 0.0).sum(axis=1)
        C[:, j] = ok[:, m].sum(axis=1)
    mean = float(S.sum() / max(C.sum(), 1))
    rng = np.random.default_rng(seed)
    rr = rng.integers(R, size=(n_boot, R))
    uu = rng.integers(len(uniq), size=(n_boot, len(uniq)))
    s = np.array([S[rr[b]][:, uu[b]].sum() for b in range(n_boot)])
    c = np.array([C[rr[b]][:, uu[b]].sum() for b in range(n_boot)])
    boots = s / np.maximum(c, 1)
    lo, hi = np.quantile(boots, [(1 - level) / 2, 1 - (1 - level) / 2])
    return {"mean": mean, "lo": float(lo), "hi": float(hi), "n_replicates": int(R), "n_utterances": len(uniq),
            "n_samples": int(d.shape[1]), "excludes_zero": bool(lo > 0 or hi < 0)}


def _rows(out: Path, name: str, reps) -> dict:
    got = {}
    for rep in reps:
        f = out / name / f"r{rep}" / "eval.json"
        if f.is_file():
            got[rep] = json.loads(f.read_text())["rows"]
    return got


def _history(run: Path) -> list:
    f = run / "history.jsonl"
    return [json.loads(ln) for ln in f.read_text().splitlines() if ln.strip()] if f.is_file() else []


def collect(out: Path, conds, reps, unprocessed: Path | None = None, n_boot: int = BOOTSTRAP) -> dict:
    """Per condition: scores and Δ over the noisy outer signal with bootstrap intervals, the
    training curves and how each run ended; the floors; every predeclared contrast."""
    res = {"conditions": {}, "floors": {}, "unprocessed": None}
    rows = {name: _rows(out, name, reps) for name, *_ in conds}
    base = None
    if unprocessed is not None and Path(unprocessed).is_file():
        base = json.loads(Path(unprocessed).read_text())["rows"]
    elif any(rows.values()):
        base = next(iter(next(r for r in rows.values() if r).values()))
    if base is None:
        res["contrasts"] = []
        return res
    keys = [r["key"] for r in base]
    groups = [utterance_of(k) for k in keys]
    by_key = {r["key"]: r for r in base}
    floor = {sig: {m: np.array([by_key[k][sig][m] for k in keys]) for m in METRICS} for sig in FLOORS}
    res["n_test"] = len(keys)
    res["n_test_utterances"] = len(set(groups))
    res["unprocessed"] = {sig: {m: float(np.nanmean(floor[sig][m])) for m in METRICS} for sig in FLOORS}
    for sig, lab in FLOORS.items():
        res["floors"][sig] = {"label": lab, "score": {m: float(np.nanmean(floor[sig][m])) for m in METRICS},
                              "delta": {m: bootstrap_interval(floor[sig][m] - floor["outer"][m], groups, n_boot)
                                        for m in METRICS}}
    mats = {}
    for name, label, folder, init in conds:
        c = {"label": label, "shards": folder if folder else f"on the fly ({OTF_TECHNIQUE})", "init": init,
             "replicates": sorted(rows[name]), "runs": {}}
        for rep in reps:
            run = out / name / f"r{rep}"
            h = _history(run)
            done = json.loads((run / "done.json").read_text()) if (run / "done.json").is_file() else {}
            c["runs"][str(rep)] = {"history": h, "done": done,
                                   "epochs": len(h), "best_epoch": (min(h, key=lambda e: e["val_loss"])["epoch"] if h else None),
                                   "stopped_early": bool(done.get("early_stopped", done.get("status") == "early stop"))}
        if rows[name]:
            c["score"], c["delta"] = {}, {}
            for m in METRICS:
                M, k2, _ = score_matrix(rows[name], m)
                order = [k2.index(k) for k in keys]
                M = M[:, order]
                mats[(name, m)] = M
                c["score"][m] = float(np.nanmean(M))
                c["delta"][m] = bootstrap_interval(M - floor["outer"][m][None], groups, n_boot)
        res["conditions"][name] = c
    res["per_talker"] = per_talker(base, mats, floor)
    res["contrasts"] = []
    for a, b, text in CONTRASTS:
        r = {"contrast": text, "a": a, "b": b}
        for m in METRICS:
            A = mats.get((a, m))
            B = floor[b][m][None] if b in FLOORS else mats.get((b, m))
            if A is None or B is None:
                continue
            if B.shape[0] != A.shape[0] and B.shape[0] != 1:
                continue
            r[m] = bootstrap_interval(A - B, groups, n_boot)
        if any(m in r for m in METRICS):
            res["contrasts"].append(r)
    return res


def per_talker(base: list, mats: dict, floor: dict, metric: str = "pesq") -> dict:
    """Mean ``metric`` per test talker (the rows' ``talker``; {} when a row has none) of the
    floors and of every condition (over its replicates and the talker's samples)."""
    talkers = [r.get("talker") or "" for r in base]
    if not all(talkers):
        return {}
    out = {}
    for t in sorted(set(talkers)):
        m = np.array([x == t for x in talkers])
        out[t] = {"n": int(m.sum()), **{sig: float(np.nanmean(floor[sig][metric][m])) for sig in FLOORS},
                  "conditions": {name: float(np.nanmean(M[:, m])) for (name, mt), M in mats.items() if mt == metric}}
    return out


def _ci(v: dict | None, digits: int = 3) -> str:
    if not v:
        return "–"
    return f"{v['mean']:+.{digits}f} [{v['lo']:+.{digits}f}, {v['hi']:+.{digits}f}]"


def table_markdown(t: dict) -> str:
    st = t.get("settings", {})
    reps = st.get("replicates", [])
    bound = f", mask bound {st['mask_bound']:g}" if st.get("mask_bound") else ""
    lines = [f"Own-voice reconstruction on the held-out test talkers ({t.get('n_test', '?')} test samples = "
             f"{t.get('n_test_utterances', '?')} utterances x SNRs), preset `{st.get('preset')}`"
             f"{bound}, loss `{st.get('loss', DEFAULT_LOSS)}`, input normalization "
             f"`{st.get('input_norm', DEFAULT_INPUT_NORM)}`{', learned in-ear equalizer' if st.get('inear_eq') else ''}, "
             f"{len(reps)} replicates "
             "(a replicate redraws the simulated data, pipeline seed R, and the trainer seed R). Δ = enhanced − noisy "
             "outer, paired per test sample; mean [95 % bootstrap interval over test utterances and replicates].", "",
             "| condition | ΔPESQ | ΔSTOI | ΔESTOI | PESQ | STOI | epochs (best) per replicate |",
             "|---|---|---|---|---:|---:|---|"]
    for name, c in t["conditions"].items():
        d = c.get("delta", {})
        sc = c.get("score", {})
        ep = ", ".join(f"{r['epochs']} ({r['best_epoch']}){'*' if r['stopped_early'] else ''}" for r in c["runs"].values())
        lines.append(f"| {c['label']} | {_ci(d.get('pesq'))} | {_ci(d.get('stoi'))} | {_ci(d.get('estoi'))} | "
                     f"{sc.get('pesq', math.nan):.3f} | {sc.get('stoi', math.nan):.3f} | {ep} |")
    for sig, f in t.get("floors", {}).items():
        d = f["delta"]
        lines.append(f"| {f['label']} | {_ci(d['pesq']) if sig != 'outer' else '0'} | "
                     f"{_ci(d['stoi']) if sig != 'outer' else '0'} | {_ci(d['estoi']) if sig != 'outer' else '0'} | "
                     f"{f['score']['pesq']:.3f} | {f['score']['stoi']:.3f} | |")
    lines += ["", "\\* stopped early by the paper's schedule (6 epochs without validation improvement); otherwise the "
              "epoch cap ended the run.", "",
              "| predeclared contrast (a > b) | ΔPESQ a − b | ΔSTOI a − b | ΔESTOI a − b | interval excludes 0 (PESQ) |",
              "|---|---|---|---|---|"]
    for r in t.get("contrasts", []):
        p = r.get("pesq")
        verdict = "–" if not p else ("yes, a > b" if p["lo"] > 0 else "yes, a < b" if p["hi"] < 0 else "no")
        lines.append(f"| {r['contrast']} | {_ci(r.get('pesq'))} | {_ci(r.get('stoi'))} | {_ci(r.get('estoi'))} | {verdict} |")
    pt = t.get("per_talker") or {}
    if pt:
        names = [n for n in t["conditions"] if n in next(iter(pt.values()))["conditions"]]
        lines += ["", "PESQ per test talker (mean over its samples and the replicates): the floors, and each "
                  "condition minus in-ear passthrough.", "",
                  "| test talker | samples | noisy outer | in-ear passthrough | "
                  + " | ".join(t["conditions"][n]["label"] for n in names) + " |",
                  "|---|---:|---:|---:|" + "---:|" * len(names)]
        for tk, v in pt.items():
            lines.append(f"| {tk} | {v['n']} | {v['outer']:.3f} | {v['inear']:.3f} | "
                         + " | ".join(f"{v['conditions'][n] - v['inear']:+.3f}" for n in names) + " |")
    return "\n".join(lines) + "\n"


def plot_compare(t: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n, c in t["conditions"].items() if "delta" in c]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for ax, m in zip(axes, ("pesq", "stoi")):
        for j, name in enumerate(names):
            d = t["conditions"][name]["delta"][m]
            ax.errorbar([j], [d["mean"]], yerr=[[d["mean"] - d["lo"]], [d["hi"] - d["mean"]]], fmt="o", capsize=3,
                        color="C3" if name == "oracle" else "C0")
        f = t["floors"]["inear"]["delta"][m]
        ax.axhspan(f["lo"], f["hi"], color="C2", alpha=0.25, label="in-ear passthrough (95 % interval)")
        ax.set_xticks(range(len(names)))
        ax.set_xticklabels([t["conditions"][n]["label"].replace(" (", "\n(").replace(" + ", "\n+ ") for n in names],
                           rotation=60, ha="right", fontsize=7)
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"Δ{'PESQ' if m == 'pesq' else 'STOI'} over noisy outer")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7)
        ax.set_title("mean and 95 % bootstrap interval", fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_curves_of_runs(t: dict, path: Path) -> None:
    """Validation (solid) and training (dashed) loss per epoch of every run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(t["conditions"])
    cols = 4
    rows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.8 * rows), constrained_layout=True, squeeze=False)
    for ax, name in zip(axes.flat, names):
        for k, (rep, r) in enumerate(t["conditions"][name]["runs"].items()):
            h = r["history"]
            if not h:
                continue
            ep = [e["epoch"] for e in h]
            ax.plot(ep, [e["val_loss"] for e in h], color=f"C{k}", label=f"r{rep} val")
            ax.plot(ep, [e["train_loss"] for e in h], color=f"C{k}", ls="--", lw=0.8)
        ax.set_title(t["conditions"][name]["label"], fontsize=7)
        ax.set_xlabel("epoch", fontsize=7)
        ax.set_ylabel("loss", fontsize=7)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    fig.savefig(path, dpi=110)
    plt.close(fig)
