"""The determinism contract on the toy corpus's shards (tests/golden_shards.py says what it is).

- level 1, bytes: the md5 of every tar, where the machine's environment (versions, SIMD targets,
  BLAS kernel) equals the recording one; elsewhere skipped with the differences named;
- level 2, values: run wherever numpy and scipy are the recorded versions (constraints.txt), in
  this process and in a fresh interpreter forced onto other kernels (numpy's baseline SIMD loops,
  OpenBLAS's Nehalem kernel), which round differently from the recording machine's;
- the checker itself: it must flag a one-sample shift, a 0.01 dB gain change and a changed draw,
  and must pass deviations within the tolerance.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from golden_shards import (AUDIO_TOLERANCE, FINGERPRINT, GOLDEN, audio_fingerprint, build_all, environment,
                           fingerprint_problems, shard_md5s, split_meta, value_environment, value_problems)


@pytest.fixture(scope="module")
def golden_sets(toy_root, tmp_path_factory):
    for f in (GOLDEN, FINGERPRINT):
        if not f.exists():
            pytest.fail(f"{f} is missing; run `make golden`")
    return build_all(tmp_path_factory.mktemp("golden"), toy_dir=toy_root / "toy")


def _value_env_or_skip(doc):
    env = value_environment(environment())
    if env != doc["environment"]:
        pytest.skip(f"golden values recorded with {doc['environment']}, this is {env} "
                    f"(make install pins them: constraints.txt)")


def test_toy_shards_byte_identical_where_the_environment_is_the_recorded_one(golden_sets):
    doc = json.loads(GOLDEN.read_text())
    env = environment()
    diff = {k: (doc["environment"].get(k), env.get(k)) for k in set(env) | set(doc["environment"])
            if env.get(k) != doc["environment"].get(k)}
    if diff:
        pytest.skip(f"bytes are promised only where these equal the recording machine's: {diff} "
                    f"(recorded, here); the values are checked by the next test")
    got = shard_md5s(golden_sets)
    assert sorted(got) == sorted(doc["shards"]), "the set of shards changed"
    changed = [k for k in got if got[k] != doc["shards"][k]]
    assert not changed, f"{len(changed)} of {len(got)} shards changed bytes: {changed}"


def test_toy_shard_values_within_the_cross_machine_contract(golden_sets):
    doc = json.loads(FINGERPRINT.read_text())
    _value_env_or_skip(doc)
    problems = value_problems(doc["shards"], golden_sets)
    assert not problems, f"{len(problems)} problems, first: {problems[:5]}"


def test_values_hold_under_other_simd_and_blas_kernels(toy_root):
    """A fresh interpreter on numpy's baseline loops and OpenBLAS's SSE kernel (they round otherwise)."""
    doc = json.loads(FINGERPRINT.read_text())
    _value_env_or_skip(doc)
    from numpy._core._multiarray_umath import __cpu_dispatch__
    env = dict(os.environ, NPY_DISABLE_CPU_FEATURES=" ".join(__cpu_dispatch__), OPENBLAS_CORETYPE="Nehalem")
    env.pop("OPENBLAS_L2_SIZE", None)
    script = os.path.join(os.path.dirname(__file__), "golden_shards.py")
    r = subprocess.run([sys.executable, script, "--check", "--technique", "speech_dependent_individual",
                        "--technique", "random_phoneme", "--no-test-set", "--toy-dir", str(toy_root / "toy")],
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "4 shards: 0 problems" in r.stdout, r.stdout


# -- the checker can fail ------------------------------------------------------------------------

def _speechlike(n=48000, seed=1):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 16000
    x = 0.2 * np.sin(2 * np.pi * 180 * t) * (1 + np.sin(2 * np.pi * 3 * t)) + 0.02 * rng.standard_normal(n)
    return np.round(x * 2 ** 23) / 2 ** 23  # on the 24-bit grid, as decoded FLAC


def test_fingerprint_passes_deviations_within_the_tolerance():
    x = _speechlike()
    ref = json.loads(json.dumps(audio_fingerprint(x)))  # as stored
    rng = np.random.default_rng(2)
    worst = x + AUDIO_TOLERANCE * rng.choice([-1.0, 1.0], len(x))  # every sample off by the bound
    steps = x + rng.integers(-2, 3, len(x)) / 2 ** 23  # what other kernels did: up to 2 codes
    assert fingerprint_problems(ref, x) == []
    assert fingerprint_problems(ref, worst) == []
    assert fingerprint_problems(ref, steps) == []


@pytest.mark.parametrize("change", ["shift by one sample", "0.01 dB louder", "one block 1e-3 noise",
                                    "one sample shorter"])
def test_fingerprint_flags_real_changes(change):
    x = _speechlike()
    ref = audio_fingerprint(x)
    y = {"shift by one sample": np.roll(x, 1), "0.01 dB louder": x * 10 ** (0.01 / 20),
         "one block 1e-3 noise": x + np.r_[np.zeros(8000), 1e-3 * np.random.default_rng(3).standard_normal(4000),
                                           np.zeros(len(x) - 12000)],
         "one sample shorter": x[:-1]}[change]
    assert fingerprint_problems(ref, y), change


def test_metadata_split_flags_a_changed_draw_and_tolerates_measured_rounding():
    meta = {"key": "c01_s00", "snr_db": 10.561501221445425, "segment": {"start": 307},
            "measured_snr_db": 10.561501221445424, "gains": {"noise": 0.5131204191149615}}
    d0, m0 = split_meta(meta)
    assert set(m0) == {"measured_snr_db", "gains.noise"}
    d1, _ = split_meta({**meta, "segment": {"start": 308}})
    d2, _ = split_meta({**meta, "snr_db": 10.56150122144544})
    d3, m3 = split_meta({**meta, "measured_snr_db": 10.561501221445432})
    assert d1 != d0 and d2 != d0, "a changed draw must change the drawn fields' hash"
    assert d3 == d0 and m3["measured_snr_db"] != m0["measured_snr_db"]


def test_value_problems_names_the_changed_member(golden_sets, tmp_path):
    """Against a recorded fingerprint with one value edited, the check names that member."""
    doc = json.loads(FINGERPRINT.read_text())
    _value_env_or_skip(doc)
    shards = json.loads(json.dumps(doc["shards"]))
    name = "random_phoneme/train-000000.tar"
    member = sorted(m for m in shards[name] if m.endswith(".inear.flac"))[0]
    shards[name][member]["energy"][3] *= 1.001
    problems = value_problems(shards, golden_sets, only=[name])
    assert len(problems) == 1 and member in problems[0] and "block 3: energy" in problems[0], problems
