"""The shards of the toy corpus are byte-identical to the recorded ones (tests/golden_shards.py).

Guards refactors: moving code must not change one byte of a shard. Where the versions that
decide the bytes differ from the recorded ones (another numpy, scipy or libsndfile), the test is
skipped with that reason, since the FFT rounding or the FLAC encoder may differ.
"""

import json

import pytest

from golden_shards import GOLDEN, build_all, environment


def test_toy_shards_byte_identical_to_golden(toy_root, tmp_path):
    if not GOLDEN.exists():
        pytest.fail(f"{GOLDEN} is missing; run `make golden`")
    doc = json.loads(GOLDEN.read_text())
    env = environment()
    if env != doc["environment"]:
        pytest.skip(f"golden md5s recorded with {doc['environment']}, this is {env}")
    got = build_all(tmp_path, toy_dir=toy_root / "toy")
    assert sorted(got) == sorted(doc["shards"]), "the set of shards changed"
    changed = [k for k in got if got[k] != doc["shards"][k]]
    assert not changed, f"{len(changed)} of {len(got)} shards changed bytes: {changed}"
