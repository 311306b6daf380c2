"""The val split of a speech corpus follows [shards] val_fraction for small talker counts (issue #18)."""

from __future__ import annotations

from collections import Counter
from types import SimpleNamespace

import pytest

from augment.io.manifest.splits import speech_val_talkers, val_talker_count
from augment.stages.shard_plan import val_split_note


def _records(n_talkers: int, per_talker: int = 10):
    return [SimpleNamespace(speaker=f"spk{t}", id=f"spk{t}_u{u}", split="train", text=None)
            for t in range(n_talkers) for u in range(per_talker)]


@pytest.mark.parametrize("n, fraction, want", [
    (1, 0.5, 0), (2, 0.1, 0), (2, 0.25, 1), (2, 0.5, 1), (2, 0.9, 1), (3, 0.1, 0), (5, 0.1, 1),
    (10, 0.1, 1), (10, 0.05, 1), (10, 0.04, 0), (10, 0.15, 2), (10, 0.35, 4), (18, 0.1, 2), (20, 0.99, 19),
])
def test_val_talker_count_rounds_half_up_and_keeps_a_train_talker(n, fraction, want):
    assert val_talker_count(n, fraction) == want


def test_choice_is_seeded_and_order_free():
    talkers = [f"spk{i}" for i in range(10)]
    a = speech_val_talkers(talkers, 0.2, seed=3)
    assert a == speech_val_talkers(list(reversed(talkers)), 0.2, seed=3)
    assert len(a) == 2
    assert {frozenset(speech_val_talkers(talkers, 0.2, seed=s)) for s in range(8)} != {frozenset(a)}


def _plan_counts(tmp_path, n_talkers: int, fraction: float) -> Counter:
    from augment.config import load_config
    from augment.stages.shard_plan import plan_samples

    cfg = load_config(None, {"shards": {"val_fraction": fraction}})
    specs = plan_samples(cfg, "speech_dependent_individual", False, _records(n_talkers), [])
    per_talker = {}
    for s in specs:
        per_talker.setdefault(s.source_talker, set()).add(s.split)
    assert all(len(v) == 1 for v in per_talker.values()), per_talker  # no talker straddles
    return Counter(s.split for s in specs)


def test_two_talkers_at_a_tenth_give_no_validation_and_say_so(tmp_path):
    counts = _plan_counts(tmp_path, 2, 0.1)
    assert counts == Counter({"train": 20}), counts  # before: one talker's 10 samples went to val
    note = val_split_note(_records(2), 0.1)
    assert note and "validation is empty" in note and "round(0.1 × 2 talkers) = 0" in note, note
    assert "val_fraction to ≥ 0.25" in note, note
    assert _plan_counts(tmp_path, 2, 0.25) == Counter({"train": 10, "val": 10})
    assert val_split_note(_records(2), 0.25) is None


def test_ten_talkers_follow_the_fraction(tmp_path):
    assert _plan_counts(tmp_path, 10, 0.1) == Counter({"train": 90, "val": 10})
    assert _plan_counts(tmp_path, 10, 0.3) == Counter({"train": 70, "val": 30})
    assert val_split_note(_records(10), 0.1) is None


def test_one_talker_note_and_own_val_split():
    assert "one speech talker cannot be split" in val_split_note(_records(1), 0.5)
    own = _records(2) + [SimpleNamespace(speaker="v", id="v_u0", split="val", text=None)]
    assert val_split_note(own, 0.1) is None
