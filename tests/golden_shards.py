"""The golden shards of the toy corpus: the determinism contract, recorded and checked.

The default pipeline on the embedded toy corpus (seed 0, one worker) is built for every shard
technique and the test set, and compared with what ``tests/golden/`` recorded, at two levels:

1. **Bytes** (``toy_shards.json``): the md5 of every tar. This holds where everything that decides
   the bytes equals the recording machine's (:func:`environment`: Python, numpy, scipy, libsndfile,
   the architecture and numpy's SIMD level: AVX2 or better, or baseline).
   Elsewhere ``tests/test_golden_shards.py`` says which of them differ and skips this level only.
2. **Values** (``toy_fingerprint.json``), on any machine with the recorded numpy and scipy
   (``constraints.txt``, which ``make install`` uses): every shard holds the same members; every
   sample's drawn metadata (crop, noise file and offset, SNR, direction, labels, ...) is identical;
   the values measured on the arrays (:data:`augment.io.sample_meta.MEASURED`) agree to a relative
   :data:`META_RTOL`; and every decoded audio sample is within :data:`AUDIO_TOLERANCE` of full
   scale of the recorded one. The audio is checked through a fingerprint per block of
   :data:`BLOCK` samples (the energy and a fixed random +-1 projection) whose allowed deviation is
   what the per-sample bound implies (:func:`fingerprint_problems`), so the repository holds
   kilobytes, not the audio.

Why two levels: a machine with other BLAS kernels or SIMD paths rounds the last bits of some sums
differently. Measured here (``make golden-variants``, Intel Xeon with AVX-512): OpenBLAS's Nehalem,
Haswell or SkylakeX kernel, 1 or 2 threads, and numpy's AVX2 instead of AVX-512 loops give
byte-identical shards (the measured metadata values, whose last bits did differ, are stored to ten
digits: augment/io/sample_meta.py); numpy's baseline (SSE4.2) loops change 1.1 % of the 24-bit
codes by at most 2 steps (2.4e-7 of full scale), and 24-bit FLAC bytes follow any changed code. So
bytes are promised where the environment matches, values everywhere.

    python tests/golden_shards.py --write     # = make golden: rewrite both files after an intended DSP change
    python tests/golden_shards.py --check     # level 2 against the recorded files (exit 1 with the problems)
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import math
import os
import platform
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "golden" / "toy_shards.json"
FINGERPRINT = HERE / "golden" / "toy_fingerprint.json"

#: the contract across machines: |decoded sample - recorded sample| <= this, as a fraction of full
#: scale (8.4 steps of 24-bit PCM; the largest deviation measured under other kernels is 2 steps)
AUDIO_TOLERANCE = 1e-6
#: the contract for the measured metadata values (gains, levels, normalization statistics)
META_RTOL = 1e-6
META_ATOL = 1e-9
#: samples per fingerprint block (0.25 s at 16 kHz)
BLOCK = 4000
#: significant digits of the stored fingerprint values (their rounding is part of the slack)
DIGITS = 12
_SLACK = 1e-10  # relative: stored rounding (1e-12) and float64 summation order


def environment() -> dict:
    """What decides the bytes of a shard: versions, architecture and numpy's SIMD level.

    ``numpy_simd`` is "X86_V3+" where numpy runs its AVX2 (or AVX-512) loops and "baseline" where
    it does not: measured (``make golden-variants``), the bytes are the same for AVX2 and AVX-512
    loops and for OpenBLAS's Nehalem, Haswell and SkylakeX kernels and 1 or 2 threads, and differ
    on the baseline loops. The BLAS kernel is reported by :func:`kernels`, not compared.
    """
    import scipy
    import soundfile as sf
    from numpy._core._multiarray_umath import __cpu_features__

    return {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "libsndfile": sf.__libsndfile_version__, "machine": platform.machine(),
            "numpy_simd": "X86_V3+" if __cpu_features__.get("X86_V3") else "baseline"}


def kernels() -> str:
    """numpy's active dispatch targets and the BLAS kernel(s) and threads of this process, in words."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    simd = " ".join(t for t in __cpu_dispatch__ if __cpu_features__.get(t)) or "baseline"
    try:
        import scipy.linalg  # noqa: F401  (loads scipy's OpenBLAS too)
        from threadpoolctl import threadpool_info
        blas = ", ".join(sorted({f"{i.get('internal_api')} {i.get('architecture')} x{i.get('num_threads')}"
                                 for i in threadpool_info() if i.get("user_api") == "blas"}))
    except ImportError:
        blas = "BLAS unknown (threadpoolctl not installed)"
    return f"numpy {simd}; {blas}"


def value_environment(env: dict) -> dict:
    """The part of :func:`environment` the values (level 2) depend on: numpy's and scipy's versions."""
    return {k: env[k] for k in ("numpy", "scipy")}


def build_all(root: Path, toy_dir: Path | None = None, techniques=None, test_set: bool = True) -> Path:
    """Build the golden shard sets below ``root``; returns the folder holding one folder per set."""
    from click.testing import CliRunner

    from augment.cli import main
    from augment.constants import SHARD_TECHNIQUES
    from augment.recipes.toy import generate_toy_corpus
    if toy_dir is None:
        generate_toy_corpus(root / "toy", seed=0)
    else:
        (root / "toy").symlink_to(Path(toy_dir).resolve())
    # paths relative to ``root``, so the recorded configuration (and its hash) is the same anywhere
    (root / "golden.toml").write_text(
        '[pipeline]\nname = "golden"\nseed = 0\nworkers = 1\n[corpus]\ntoy = true\ntoy_dir = "toy"\n')
    runner = CliRunner()
    cwd = os.getcwd()
    os.chdir(root)
    runs = [["--technique", t] for t in (SHARD_TECHNIQUES if techniques is None else techniques)]
    try:
        for args in runs + ([["--set", "test"]] if test_set else []):
            r = runner.invoke(main, ["-q", "shards", "build", "--config", "golden.toml", *args])
            if r.exit_code != 0:
                raise RuntimeError(f"shards build {' '.join(args)} failed:\n{r.output}")
    finally:
        os.chdir(cwd)
    return root / "shards" / "golden"


def shard_md5s(sets: Path) -> dict:
    """{"<technique>/<shard>.tar": md5} of every tar below ``sets``."""
    return {tar.relative_to(sets).as_posix(): hashlib.md5(tar.read_bytes()).hexdigest()
            for tar in sorted(sets.rglob("*.tar"))}


def _flat(obj, prefix=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _flat(v, f"{prefix}{k}.")
    else:
        yield prefix[:-1], obj


def split_meta(meta: dict) -> tuple[str, dict]:
    """(md5 of the drawn fields' canonical JSON, {dotted field: value} of the measured ones)."""
    from augment.io.sample_meta import is_measured
    drawn, measured = {}, {}
    for path, v in _flat(meta):
        (measured if is_measured(path) else drawn)[path] = v
    canon = json.dumps(drawn, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.md5(canon).hexdigest(), measured


_SIGNS: dict[int, np.ndarray] = {}


def _signs(n: int) -> np.ndarray:
    """A fixed +-1 sequence of length ``n`` (PCG64 seeded 0: the same on every machine)."""
    if n not in _SIGNS:
        _SIGNS[n] = np.where(np.random.Generator(np.random.PCG64(0)).integers(0, 2, n) == 1, 1.0, -1.0)
    return _SIGNS[n]


def audio_fingerprint(x: np.ndarray) -> dict:
    """Per block of :data:`BLOCK` samples: the energy sum(x**2) and the projection sum(r * x)."""
    x = np.asarray(x, dtype=np.float64).ravel()
    r = _signs(len(x))
    edges = range(0, len(x), BLOCK)
    return {"n": len(x),
            "energy": [float(f"{np.sum(x[i:i + BLOCK] ** 2):.{DIGITS}g}") for i in edges],
            "projection": [float(f"{np.sum(r[i:i + BLOCK] * x[i:i + BLOCK]):.{DIGITS}g}") for i in edges]}


def fingerprint_problems(ref: dict, y: np.ndarray, eps: float = AUDIO_TOLERANCE) -> list[str]:
    """Where the decoded ``y`` cannot be within ``eps`` (full scale) of the audio ``ref`` fingerprints.

    If |x[n] - y[n]| <= eps for every n of a block of B samples, then
    |sum(r*x) - sum(r*y)| <= B*eps and |sum(x**2) - sum(y**2)| = |sum((x-y)(x+y))| <= eps*(2*sum|y| + B*eps).
    """
    y = np.asarray(y, dtype=np.float64).ravel()
    if len(y) != ref["n"]:
        return [f"{len(y)} samples, recorded {ref['n']}"]
    r = _signs(len(y))
    out = []
    for b, i in enumerate(range(0, len(y), BLOCK)):
        yb, n = y[i:i + BLOCK], len(y[i:i + BLOCK])
        l1 = float(np.sum(np.abs(yb)))
        e, p = float(np.sum(yb ** 2)), float(np.sum(r[i:i + BLOCK] * yb))
        tol_e = eps * (2 * l1 + n * eps) + _SLACK * (abs(ref["energy"][b]) + l1)
        tol_p = n * eps + _SLACK * l1
        if abs(e - ref["energy"][b]) > tol_e:
            out.append(f"block {b}: energy {e:.9g}, recorded {ref['energy'][b]:.9g} (allowed +-{tol_e:.2g})")
        if abs(p - ref["projection"][b]) > tol_p:
            out.append(f"block {b}: projection {p:.9g}, recorded {ref['projection'][b]:.9g} (allowed +-{tol_p:.2g})")
    return out


def read_shard(tar: Path):
    """[(member name, decoded value)] of one tar: JSON as dicts, audio as float64 arrays."""
    import soundfile as sf
    out = []
    with tarfile.open(tar) as t:
        for m in t.getmembers():
            data = t.extractfile(m).read()
            if m.name.endswith(".json"):
                out.append((m.name, json.loads(data)))
            elif m.name.endswith((".flac", ".wav")):
                out.append((m.name, sf.read(io.BytesIO(data), dtype="float64", always_2d=False)[0]))
            elif m.name.endswith(".npy"):
                out.append((m.name, np.load(io.BytesIO(data))))
            else:
                out.append((m.name, hashlib.md5(data).hexdigest()))
    return out


def fingerprint_sets(sets: Path) -> dict:
    """{"<technique>/<shard>.tar": {member: fingerprint}} of every tar below ``sets``."""
    out = {}
    for tar in sorted(sets.rglob("*.tar")):
        members = {}
        for name, v in read_shard(tar):
            if isinstance(v, dict):
                drawn, measured = split_meta(v)
                members[name] = {"drawn_md5": drawn, "measured": measured}
            elif isinstance(v, np.ndarray):
                members[name] = audio_fingerprint(v)
            else:
                members[name] = {"md5": v}
        out[tar.relative_to(sets).as_posix()] = members
    return out


def value_problems(recorded: dict, sets: Path, only=None) -> list[str]:
    """Every way the shards below ``sets`` break level 2 of the contract against ``recorded``.

    ``only``: the shard names to compare (default: all recorded ones).
    """
    names = sorted(recorded) if only is None else sorted(only)
    got = {tar.relative_to(sets).as_posix(): tar for tar in sets.rglob("*.tar")}
    problems = [f"{n}: missing" for n in names if n not in got]
    if only is None:
        problems += [f"{n}: not recorded" for n in sorted(set(got) - set(recorded))]
    for n in names:
        if n not in got:
            continue
        ref = recorded[n]
        members = dict(read_shard(got[n]))
        if sorted(members) != sorted(ref):
            problems.append(f"{n}: members {sorted(set(members) ^ set(ref))} differ")
            continue
        for name, v in members.items():
            where = f"{n}:{name}"
            if isinstance(v, dict):
                drawn, measured = split_meta(v)
                if drawn != ref[name]["drawn_md5"]:
                    problems.append(f"{where}: drawn metadata changed")
                if sorted(measured) != sorted(ref[name]["measured"]):
                    problems.append(f"{where}: measured fields {sorted(set(measured) ^ set(ref[name]['measured']))} differ")
                for k, want in ref[name]["measured"].items():
                    have = measured.get(k)
                    if not (isinstance(have, (int, float)) and math.isclose(have, want, rel_tol=META_RTOL,
                                                                            abs_tol=META_ATOL)):
                        problems.append(f"{where}: {k} = {have}, recorded {want}")
            elif isinstance(v, np.ndarray):
                problems += [f"{where}: {p}" for p in fingerprint_problems(ref[name], v)]
            elif v != ref[name]["md5"]:
                problems.append(f"{where}: bytes changed")
    return problems


#: kernel variants for ``--variants`` (make golden-variants): environment overrides of a fresh
#: interpreter; numpy's dispatch targets are disabled by name (see numpy's NPY_DISABLE_CPU_FEATURES)
VARIANTS = {
    "as installed": {},
    "OpenBLAS Haswell": {"OPENBLAS_CORETYPE": "Haswell"},
    "OpenBLAS SkylakeX": {"OPENBLAS_CORETYPE": "SkylakeX"},
    "OpenBLAS Nehalem": {"OPENBLAS_CORETYPE": "Nehalem"},
    "OpenBLAS 1 thread": {"OPENBLAS_NUM_THREADS": "1"},
    "numpy without AVX-512": {"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"},
    "numpy baseline + OpenBLAS Nehalem": {"NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR",
                                          "OPENBLAS_CORETYPE": "Nehalem"},
    "numpy baseline + OpenBLAS 1 thread": {"NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR",
                                           "OPENBLAS_NUM_THREADS": "1"},
}


#: the CPU flag (/proc/cpuinfo) a variant's kernels need: without it the variant is skipped, with
#: the reason (OpenBLAS's SkylakeX kernels die with SIGILL on a CPU without AVX-512)
VARIANT_NEEDS = {"OpenBLAS SkylakeX": "avx512f"}


def _cpu_flags() -> set[str]:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def run_variants() -> int:
    """Every :data:`VARIANTS` entry in a fresh interpreter: byte-identical shards and level-2
    problems; a variant whose kernels this CPU cannot run (:data:`VARIANT_NEEDS`) is skipped."""
    import signal
    import subprocess
    rec = json.loads(GOLDEN.read_text())["shards"]
    print(f"{'variant':38s} {'bytes identical':>16s}  values (level 2)")
    bad = 0
    flags = _cpu_flags()
    for name, over in VARIANTS.items():
        need = VARIANT_NEEDS.get(name)
        if need and flags and need not in flags:
            print(f"{name:38s} skipped: this CPU has no {need}, which its kernels need")
            continue
        env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")}
        env.update(over)
        r = subprocess.run([sys.executable, __file__, "--report"], env=env, capture_output=True, text=True)
        if r.returncode not in (0, 1):
            why = (f"killed by {signal.Signals(-r.returncode).name}" if r.returncode < 0
                   else f"exit {r.returncode}: {r.stderr.strip().splitlines()[-1:]}")
            print(f"{name:38s} failed: {why}")
            bad += 1
            continue
        doc = json.loads(r.stdout.split("\n", 1)[1])
        same = sum(doc["md5"].get(k) == v for k, v in rec.items())
        print(f"{name:38s} {same:>7d} of {len(rec):<7d}  {r.stdout.splitlines()[0]}  [{doc['kernel']}]")
        bad += r.returncode
    return 1 if bad else 0


def main_(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help="rewrite tests/golden/toy_shards.json and toy_fingerprint.json")
    ap.add_argument("--check", action="store_true", help="check level 2 (values) against the recorded files")
    ap.add_argument("--technique", action="append", help="build only these techniques (with --check; repeatable)")
    ap.add_argument("--no-test-set", action="store_true", help="with --check: do not build the test set")
    ap.add_argument("--toy-dir", type=Path, help="an existing toy corpus (seed 0) to use")
    ap.add_argument("--variants", action="store_true", help="build under every kernel variant (make golden-variants)")
    ap.add_argument("--report", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.variants:
        return run_variants()
    with tempfile.TemporaryDirectory() as d:
        sets = build_all(Path(d), toy_dir=a.toy_dir, techniques=a.technique if a.check else None,
                         test_set=not (a.check and a.no_test_set))
        md5, fp = shard_md5s(sets), fingerprint_sets(sets)
        if a.report:  # one line of level-2 result, then JSON with the md5s (for run_variants)
            problems = value_problems(json.loads(FINGERPRINT.read_text())["shards"], sets)
            print(f"{len(problems)} problems{': ' + problems[0] if problems else ''}")
            print(json.dumps({"md5": md5, "kernel": kernels()}))
            return 1 if problems else 0
        if a.check:
            rec = json.loads(FINGERPRINT.read_text())
            problems = value_problems(rec["shards"], sets, only=sorted(md5))
            for p in problems:
                print(p)
            print(f"{len(md5)} shards: {len(problems)} problems (tolerance {AUDIO_TOLERANCE:g} of full scale)")
            return 1 if problems else 0
    env = environment()
    if a.write:
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(json.dumps({"environment": env, "shards": md5}, indent=1, sort_keys=True) + "\n")
        FINGERPRINT.write_text(json.dumps({"environment": value_environment(env), "block": BLOCK,
                                           "audio_tolerance": AUDIO_TOLERANCE, "shards": fp},
                                          sort_keys=True, separators=(",", ":")) + "\n")
        print(f"wrote {GOLDEN} and {FINGERPRINT} ({len(md5)} shards)")
    else:
        print(json.dumps({"environment": env, "shards": md5}, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main_())
