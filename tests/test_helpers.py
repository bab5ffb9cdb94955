"""The shared test helpers measure what they claim (tests/helpers.py)."""

import numpy as np
import pytest

from helpers import (
    assert_mc_close,
    assert_mc_far,
    assert_order,
    assert_order_at_least,
    coarsen,
    fitted_order,
    standard_error,
)


def test_fitted_order_recovers_a_power_law():
    hs = np.array([0.1, 0.05, 0.025, 0.0125])
    assert fitted_order(hs, 3.0 * hs**2) == pytest.approx(2.0, abs=1e-12)
    assert assert_order(hs, 0.5 * hs**1.5 * (1 + 0.01 * np.sin(hs)), 1.5, 0.05) == pytest.approx(
        1.5, abs=0.01)
    with pytest.raises(AssertionError, match="order 1.000"):
        assert_order(hs, hs, 2.0, 0.3)
    with pytest.raises(AssertionError):
        assert_order_at_least(hs, hs**0.5, 0.9)
    with pytest.raises(ValueError, match="positive"):
        fitted_order(hs, np.zeros(4))


def test_monte_carlo_bounds():
    rng = np.random.default_rng(0)
    x = rng.normal(1.0, 2.0, 40_000)
    np.testing.assert_allclose(standard_error(x), 2.0 / 200, rtol=0.02)
    mean, se = assert_mc_close(x, 1.0)
    assert abs(mean - 1.0) < 4 * se
    assert_mc_far(x, 1.1)  # 10 standard errors away
    with pytest.raises(AssertionError, match="gap"):
        assert_mc_close(x, 1.1)
    assert_mc_close(x, 1.1, bias=0.1)  # a stated bias admits it
    cols = rng.normal([0.0, 5.0], 1.0, (10_000, 2))
    assert_mc_close(cols, [0.0, 5.0], axis=0)


def test_coarsen_sums_blocks():
    dW = np.arange(24.0).reshape(2, 6, 2)
    c = coarsen(dW, 3)
    assert c.shape == (2, 2, 2)
    np.testing.assert_array_equal(c[0, 0], dW[0, :3].sum(0))
    with pytest.raises(ValueError, match="divide"):
        coarsen(dW, 4)
