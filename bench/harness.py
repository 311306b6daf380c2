"""The benchmark's harness: child-process runner, timing (wall, /proc CPU of the process tree,
other processes' share), peak RSS, machine description and the benchmark's pipeline config.

Nothing here knows a measurement; tasks.py holds those, report.py the tables.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ENTRY = HERE / "bench.py"  # the children run ``bench.py --child TASK``
HEAVY_MODULES = ("webdataset", "wids", "torch")  # what a shard worker should not import


SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl")  # /proc/cpuinfo names


def machine_info() -> dict:
    import importlib.util

    import numpy
    import scipy
    import soundfile

    model, flags = "", []
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and not model:
                model = line.split(":", 1)[1].strip()
            if line.startswith("flags") and not flags:
                have = set(line.split(":", 1)[1].split())
                flags = [f for f in SIMD_FLAGS if f in have]
    except OSError:
        pass
    try:  # the SIMD level numpy dispatches to (the determinism contract names it)
        from numpy._core._multiarray_umath import __cpu_features__ as feats
    except ImportError:
        try:
            from numpy.core._multiarray_umath import __cpu_features__ as feats
        except ImportError:
            feats = {}
    simd = max((f for f in ("SSE42", "AVX2", "AVX512F", "AVX512_SKX") if feats.get(f)), default="",
               key=("SSE42", "AVX2", "AVX512F", "AVX512_SKX").index)
    return {
        "nproc": os.cpu_count(),
        "sched_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "cpu_model": model,
        "cpu_simd_flags": flags,
        "numpy_simd": simd,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "soundfile": soundfile.__version__,
        "libsndfile": soundfile.__libsndfile_version__,
        "torch_installed": importlib.util.find_spec("torch") is not None,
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


def merge(base: dict, extra: dict | None) -> dict:
    """``base`` with the sections of ``extra`` merged in, one level deep (config overrides)."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    for sec, vals in (extra or {}).items():
        if isinstance(vals, dict):
            out.setdefault(sec, {}).update(vals)
        else:
            out[sec] = vals
    return out


def load_cfg(args: dict, overrides: dict | None = None) -> dict:
    """The benchmark's configuration with ``overrides`` and the task's ``extra`` config keys."""
    from augment.config import load_config

    return load_config(args["config"], merge(overrides or {}, args.get("extra")) or None)


# --- CPU time and memory --------------------------------------------------------------------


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
        self.loadavg = os.getloadavg()[0]  # 1-minute load average at the end (this run included)
        return False


def shutdown_workers() -> None:
    """End the reusable loky executor (its workers' ``ru_maxrss`` then counts in RUSAGE_CHILDREN)."""
    try:
        from joblib.externals.loky import get_reusable_executor

        get_reusable_executor().shutdown(wait=True)
    except Exception:  # noqa: BLE001 - no executor was created (workers == 1)
        pass


def peak_rss_children_mb() -> float:
    """Largest peak RSS of the terminated worker processes, MiB (after :func:`shutdown_workers`)."""
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0


def peak_rss_self_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# --- workers ----------------------------------------------------------------------------------


def warm(preload: tuple[str, ...] = ()) -> int:
    """In a worker: import what a shard job needs (timings exclude interpreter start-up) and
    ``preload`` (modules a variant imports on purpose, e.g. webdataset as the old writer did)."""
    import importlib

    import h5py  # noqa: F401
    import scipy.signal  # noqa: F401

    import augment.io.shards.write
    import augment.dsp.recipe
    import augment.stages.shards  # noqa: F401
    import baselines  # noqa: F401

    for name in preload:
        importlib.import_module(name)
    time.sleep(0.3)
    return os.getpid()


def probe(_=None) -> tuple[int, list[str], float]:
    """In a worker: (pid, heavy modules imported, peak RSS MiB)."""
    heavy = sorted(m for m in sys.modules if m.split(".")[0] in HEAVY_MODULES and "." not in m)
    return os.getpid(), heavy, peak_rss_self_mb()


def warm_workers(workers: int, preload: tuple[str, ...] = ()) -> float:
    """Start the pipeline's workers (its ``progress_map``) and import into them; seconds taken."""
    from functools import partial

    from augment.stages.common import progress_map

    t = time.perf_counter()
    if workers > 1:
        list(progress_map(partial(_warm_item, preload=tuple(preload)), list(range(2 * workers)), workers,
                          show=False))
    else:
        warm(tuple(preload))
    return time.perf_counter() - t


def _warm_item(_, preload=()):
    return warm(preload)


def probe_workers(workers: int) -> list[tuple[int, list[str], float]]:
    """:func:`probe` in the (reused) workers of ``progress_map``, or in this process."""
    from augment.stages.common import progress_map

    if workers <= 1:
        return [probe()]
    return list(progress_map(probe, list(range(4 * workers)), workers, show=False))


# --- children ---------------------------------------------------------------------------------


def run_child(task: str, args: dict, timeout: float = 900, package_root: str | None = None) -> dict:
    """Run one task in a fresh interpreter (``bench.py --child``); returns its JSON result plus
    its total wall time.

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
        [sys.executable, str(ENTRY), "--child", task, "--child-args", json.dumps(args), "--child-result", result],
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


def ratio(a, b):
    return a / b if b else float("nan")
