"""bench/pair_work.py and the issue #20 scripts that use it: the per-utterance sums are the
estimate stage's own (its job's signature changed once without the scripts noticing), and
bench/sd_si_gap.py runs end to end on the toy corpus."""

import subprocess
import sys

import numpy as np

from conftest import REPO

sys.path.insert(0, str(REPO / "bench"))
import pair_work  # noqa: E402


def test_sums_per_utterance_equal_the_estimate_stages(toy_models):
    from augment.stages.estimate import utterance_high_band_sums, utterance_sums

    _, cfg, _ = toy_models["gt"]
    work, inv, utts = pair_work.utterances_by_talker(cfg, all_splits=False)
    assert utts and all(utts.values())
    sums, hb = pair_work.sums_per_utterance(work, inv, utts)
    u = next(iter(utts.values()))[0]
    assert set(sums) == {x for us in utts.values() for x in us}
    _assert_same_fields(sums[u], utterance_sums(work, u, inv))
    _assert_same_fields(hb[u], utterance_high_band_sums(work, u, False, inv))


def _assert_same_fields(got, want):
    assert type(got) is type(want) and vars(got).keys() == vars(want).keys()
    for k in vars(want):
        np.testing.assert_array_equal(np.asarray(getattr(got, k)), np.asarray(getattr(want, k)), err_msg=k)


def test_sd_si_gap_script_runs_on_the_toy_corpus(toy_models):
    cfg_path, _, _ = toy_models["gt"]
    r = subprocess.run([sys.executable, str(REPO / "bench" / "sd_si_gap.py"), "--config", str(cfg_path)],
                       capture_output=True, text=True, timeout=600, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "envelope-following b=0.5" in r.stdout, r.stdout[-2000:]
