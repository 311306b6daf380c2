"""Implausible outer/in-ear pairs (issue 18): swapped, copied and lagging in-ear files are rejected
where the build reads the pairs, with the measured evidence in a one-line message naming both
files; real pairs (../shared/data) and the toy pairs pass."""

import json
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from augment.constants import PAIR_MAX_LAG_MS, PAIR_MIN_LAG_PEAK
from augment.dsp.plausibility import aligned_pair, pair_plausibility

from conftest import SHARED_DATA, write_config
from test_bad_input import corpus, expect_error, inear, no_partial_output, outer, run  # noqa: F401, F811

PAIRED = SHARED_DATA / "paired_body"


def _real_pairs():
    if not PAIRED.is_dir():
        return []
    pairs = [(am.name[:7], am, am.with_name(am.name.replace("_am", "_tm"))) for am in sorted((PAIRED / "taps").glob("*_am.wav"))]
    pairs += [(f"eben_{t}", PAIRED / "eben" / f"ref_{t}.wav", PAIRED / "eben" / f"inear_{t}.wav")
              for t in ("silence", "85dB", "long")]
    return pairs


def _read_pair(po, pi):
    xo, fs = sf.read(po)
    xi, fi = sf.read(pi)
    assert fs == fi
    n = min(len(xo), len(xi))
    return xo[:n], xi[:n], fs


def _delayed(x, seconds, fs):
    k = int(round(seconds * fs))
    return np.concatenate([np.zeros(k), x[:-k]])


def _assert_faulty_variants_fail(xo, xi, fs, where):
    sw = pair_plausibility(xi, xo, fs)
    assert any("not band-limited re the outer" in p and "swapped?" in p for p in sw.problems), (where, sw)
    cp = pair_plausibility(xo, xo.copy(), fs)
    assert "the in-ear file is a sample-for-sample copy of the outer file" in cp.problems, (where, cp)
    for d in (0.1, 0.02):
        m = pair_plausibility(xo, _delayed(xi, d, fs), fs)
        assert [p for p in m.problems if p.startswith("in-ear lags outer by ")], (where, d, m)
        assert m.lag_ms > PAIR_MAX_LAG_MS and abs(m.lag_ms - 1e3 * d) < 5.5, (where, d, m.lag_ms)


@pytest.mark.skipif(not PAIRED.is_dir(), reason=f"{PAIRED} not found (the real TAPS / EBEN pairs)")
@pytest.mark.parametrize("name,po,pi", _real_pairs() or [("none", None, None)])
def test_real_pairs_pass_and_their_faulty_variants_fail(name, po, pi):
    xo, xi, fs = _read_pair(po, pi)
    m = pair_plausibility(xo, xi, fs)
    assert m.ok, (name, m.problems)
    assert abs(m.lag_ms) < 5 and m.high_share_drop_db > 8 and m.msc_median < 0.99, (name, m)
    _assert_faulty_variants_fail(xo, xi, fs, name)


def test_toy_pairs_pass_and_their_faulty_variants_fail(toy_root):
    records = [json.loads(line) for line in (toy_root / "toy" / "recordings.jsonl").read_text().splitlines()]
    assert len(records) == 10
    for r in records:
        xo, xi, fs = _read_pair(toy_root / "toy" / r["sources"]["outer"], toy_root / "toy" / r["sources"]["inear"])
        m = pair_plausibility(xo, xi, fs)
        assert m.ok, (r["id"], m.problems)
        _assert_faulty_variants_fail(xo, xi, fs, r["id"])


def test_a_near_copy_is_caught_by_coherence_and_flat_transfer(toy_root):
    xo, _, fs = _read_pair(toy_root / "toy" / "recordings" / "t01" / "t01_u00_outer.flac",
                           toy_root / "toy" / "recordings" / "t01" / "t01_u00_inear.flac")
    near = xo + 1e-5 * np.random.default_rng(0).standard_normal(len(xo))  # a copy with a -100 dB floor
    m = pair_plausibility(xo, near, fs)
    assert not m.identical and m.msc_median > 0.99 and m.h_dev_db < 1.0
    [copy] = [p for p in m.problems if p.startswith("the in-ear is a copy of the outer: coherence")]
    assert "|H| within" in copy and "of 0 dB" in copy


def test_a_lead_is_reported_as_a_lead_and_aligned_pair_undoes_a_lag():
    fs = 16000
    x = np.random.default_rng(1).standard_normal(fs)
    m = pair_plausibility(x[:-800], x[800:], fs)  # the in-ear 50 ms early
    assert any(p.startswith("in-ear leads outer by 50.0 ms") for p in m.problems), m.problems
    late = _delayed(x, 0.03, fs)
    lag = pair_plausibility(x, late, fs).lag_samples
    assert lag == 480
    a, b = aligned_pair(x, late, lag)
    assert len(a) == len(b) == fs - 480 and np.array_equal(a, b)


def _another_takes_inear(xo, xi_other):
    """The in-ear file of another take, cut or zero-padded to the outer's length."""
    y = np.zeros(len(xo))
    y[: min(len(xo), len(xi_other))] = xi_other[: len(xo)]
    return y


def test_another_takes_inear_shares_no_distinct_lag(toy_root):
    """An outer file with the in-ear file of another talker or take: its GCC-PHAT lag is noise
    (here and there within ±10 ms by chance), so the pair is refused for that, not for a lag."""
    rec = toy_root / "toy" / "recordings"
    for a, b in [("t01/t01_u00", "t03/t03_u00"), ("t02/t02_u00", "t04/t04_u01"), ("t05/t05_u00", "t01/t01_u01")]:
        xo, fs = sf.read(rec / f"{a}_outer.flac")
        own = pair_plausibility(xo, sf.read(rec / f"{a}_inear.flac")[0][: len(xo)], fs)
        assert own.ok and own.lag_peak >= PAIR_MIN_LAG_PEAK + 10, (a, own)
        m = pair_plausibility(xo, _another_takes_inear(xo, sf.read(rec / f"{b}_inear.flac")[0]), fs)
        assert m.lag_peak < PAIR_MIN_LAG_PEAK, (a, b, m.lag_peak)
        assert [p for p in m.problems if p.startswith("outer and in-ear share no distinct lag")], (a, b, m.problems)
        assert not [p for p in m.problems if "outer by" in p], m.problems  # a lag of noise is no lag


@pytest.mark.skipif(not PAIRED.is_dir(), reason=f"{PAIRED} not found (the real TAPS / EBEN pairs)")
def test_real_outer_with_another_real_pairs_inear_is_refused():
    pairs = _real_pairs()
    for (n1, po, _), (n2, _, pi) in zip(pairs, pairs[1:] + pairs[:1]):
        xo, fs = sf.read(po)
        xi, fi = sf.read(pi)
        if fi != fs:
            continue
        m = pair_plausibility(xo, _another_takes_inear(xo, xi), fs)
        assert any(p.startswith("outer and in-ear share no distinct lag") for p in m.problems), (n1, n2, m)


# --- the build: where the pairs are read -----------------------------------------------------


def _rewrite(path, x, fs):
    sf.write(path, x, fs, format="FLAC", subtype="PCM_24")


def test_swapped_files_stop_the_build(corpus):
    root, cfg = corpus
    xo, fs = sf.read(outer(root))
    xi, _ = sf.read(inear(root))
    _rewrite(outer(root), xi, fs)
    _rewrite(inear(root), xo, fs)
    r = expect_error(root, cfg, f"{outer(root)} + {inear(root)} (t01_u00): implausible outer/in-ear pair",
                     "the in-ear is not band-limited re the outer", "swapped", 'pair_check = "warn"')
    assert r.output.count("Error:") == 1


def test_copied_inear_stops_the_build(corpus):
    root, cfg = corpus
    inear(root).write_bytes(outer(root).read_bytes())
    expect_error(root, cfg, str(inear(root)), "the in-ear file is a sample-for-sample copy of the outer file")


def test_delayed_inear_stops_the_build_and_align_lag_auto_shifts_it(corpus):
    root, cfg = corpus
    xi, fs = sf.read(inear(root))
    _rewrite(inear(root), _delayed(xi, 0.1, fs), fs)
    expect_error(root, cfg, str(outer(root)), "(t01_u00)", "in-ear lags outer by 100.", "limit ±10 ms",
                 'align_lag = "auto"')
    r = run(["models", "build", "--config", str(cfg), "--align-lag", "auto"])
    assert r.exit_code == 0, r.output
    stamp = json.loads((root / "work" / "bad" / "audio" / "stamps" / "t01_u00.json").read_text())
    assert stamp["inear_shift_samples"] in range(1600, 1610) and abs(stamp["pair"]["lag_ms"]) < 1
    assert stamp["num_samples_in"] == len(xi) - stamp["inear_shift_samples"]


def test_another_talkers_inear_is_refused_with_align_lag_auto_too(corpus):
    """The audit's case: a pair whose in-ear file is another talker's measured a lag of 164 ms, and
    align_lag = "auto" shifted it by that and built the models."""
    root, cfg = corpus
    xo, fs = sf.read(outer(root))
    other, _ = sf.read(root / "toy" / "recordings" / "t02" / "t02_u01_inear.flac")
    _rewrite(inear(root), _another_takes_inear(xo, other), fs)
    for extra in ([], ["--align-lag", "auto"]):
        r = run(["models", "build", "--config", str(cfg), *extra])
        assert r.exit_code == 1, r.output
        assert f"{outer(root)} + {inear(root)} (t01_u00): implausible outer/in-ear pair" in r.output, r.output
        assert "share no distinct lag" in r.output and "another recording" in r.output, r.output
        assert 'align_lag = "auto"' not in r.output, r.output  # no advice to shift by a lag of noise
        no_partial_output(root)


def test_pair_check_warn_uses_the_pair_and_logs_the_evidence(corpus):
    root, _ = corpus
    inear(root).write_bytes(outer(root).read_bytes())
    cfg = write_config(root / "warn.toml", root, "bad", corpus={"pair_check": "warn"})
    r = run(["models", "build", "--config", str(cfg)])
    assert r.exit_code == 0, r.output
    assert (root / "models" / "bad.h5").is_file()
    warned = [line for line in r.output.splitlines() if "implausible outer/in-ear pair" in line]
    assert len(warned) == 1 and str(inear(root)) in warned[0] and "sample-for-sample copy" in warned[0], r.output


def test_pair_check_value_is_checked(corpus):
    root, _ = corpus
    cfg = write_config(root / "typo.toml", root, "bad", corpus={"pair_check": "off"})
    r = run(["models", "build", "--config", str(cfg)])
    assert r.exit_code == 1 and "[corpus] pair_check = 'off' is not allowed: one of 'error', 'warn'" in r.output
    assert not (root / "work").exists()


def test_default_pair_keys_leave_the_shard_config_hash_as_before():
    from augment.config import load_config
    from augment.stages.shards import shard_config_hash

    base = load_config()
    assert shard_config_hash(base) == shard_config_hash(load_config(overrides={"corpus": {"pair_check": "warn"}}))
    assert shard_config_hash(base) != shard_config_hash(load_config(overrides={"corpus": {"align_lag": "auto"}}))
    d = base.to_dict(("mix", "spatial", "simulate", "estimate", "align", "corpus"))
    assert "pair_check" in d["corpus"] and Path  # the keys exist; only the hash leaves them out
