"""bench/fft_floor.py: a chain's own FFT calls are recorded once each (outermost only) with their
shapes and arguments, and replayed alone (issue 23's FFT floor)."""

import sys
from pathlib import Path

import numpy as np
import scipy.fft

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import fft_floor  # noqa: E402


def _chain(x):
    a = np.fft.rfft(x, n=256)
    b = np.fft.irfft(a, n=256)
    c = scipy.fft.rfft(x.astype(np.float32).reshape(4, -1), axis=-1)
    d = np.fft.rfftn(x.reshape(8, -1))  # calls rfft and fft inside: one outermost call
    return b.sum() + abs(c).sum() + abs(d).sum()


def test_record_ffts_counts_outermost_calls_with_their_shapes():
    x = np.random.default_rng(0).standard_normal(512)
    out, calls = fft_floor.record_ffts(_chain, x)
    assert out == _chain(x)  # the function's result, unchanged by the observer
    names = [f"{lib}.{name}" for (lib, name), _ in calls]
    assert names == ["numpy.rfft", "numpy.irfft", "scipy.r2c", "numpy.rfftn"]
    first = calls[0][1]
    assert first["a"] == ("array", (512,), np.dtype(np.float64).str) and first["n"] == ("value", 256)
    assert calls[2][1]["x"][1] == (4, 128) and calls[2][1]["x"][2] == np.dtype(np.float32).str
    assert fft_floor.summary(calls) == {"calls": 4, "by_function": {"numpy.rfft": 1, "numpy.irfft": 1,
                                                                    "scipy.r2c": 1, "numpy.rfftn": 1}}
    assert sys.getprofile() is None  # the observer is removed


def test_replay_calls_the_recorded_functions_with_those_shapes():
    x = np.random.default_rng(1).standard_normal(512)
    _, calls = fft_floor.record_ffts(_chain, x)
    prepared = fft_floor.prepare(calls)
    assert [f for f, _ in prepared][:2] == [np.fft.rfft, np.fft.irfft]
    assert prepared[1][1]["a"].shape == (129,) and prepared[1][1]["a"].dtype == np.complex128
    assert prepared[2][1]["x"].dtype == np.float32 and prepared[2][1]["x"].shape == (4, 128)
    assert fft_floor.replay(prepared) >= 0.0
    shared = fft_floor.prepare(calls + calls)  # arrays of one shape are shared, not made per call
    assert shared[0][1]["a"] is shared[4][1]["a"]
