"""normalization_stats: numpy's own mean and std, bit for bit, from one pass over the sum (issue 23)."""

import numpy as np
import pytest

from augment.dsp.mix import normalization_stats


@pytest.mark.parametrize("n", [2, 7, 127, 128, 129, 1000, 48000, 48001])
def test_normalization_stats_equal_numpy_mean_and_std(n):
    rng = np.random.default_rng(n)
    for scale, offset in ((1.0, 0.0), (1e-4, 0.3), (0.5, -0.01)):
        y = offset + scale * rng.standard_normal(n)
        mean, std = normalization_stats(y)
        assert mean == float(np.mean(y)) and std == float(np.std(y))  # exact, not approximate
        assert isinstance(mean, float) and isinstance(std, float)


def test_normalization_stats_float32_input_as_float64():
    y = np.random.default_rng(0).standard_normal(4800).astype(np.float32)
    assert normalization_stats(y) == (float(np.mean(y.astype(np.float64))), float(np.std(y.astype(np.float64))))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_normalization_stats_rejects_non_finite(bad):
    y = np.random.default_rng(1).standard_normal(1000)
    y[517] = bad
    with pytest.raises(ValueError, match="NaN/inf"):
        normalization_stats(y)


def test_normalization_stats_rejects_constant_and_empty():
    with pytest.raises(ValueError, match="constant"):
        normalization_stats(np.full(100, 0.25))
    with pytest.raises(ValueError, match="empty"):
        normalization_stats(np.zeros(0))
    with pytest.raises(ValueError, match="1-D"):
        normalization_stats(np.zeros((2, 3)))
