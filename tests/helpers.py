"""Shared pieces of the tests: convergence-order fits and Monte Carlo bounds.

Every order test fits the slope of ``log err`` against ``log h``; every Monte Carlo
test compares a sample mean with an exact value inside a stated number of
standard errors. One definition of each keeps the tolerances comparable.
"""

from __future__ import annotations

import numpy as np


def fitted_order(hs, errs) -> float:
    """Least-squares slope of ``log errs`` against ``log hs`` (the observed order)."""
    hs, errs = np.asarray(hs, dtype=float), np.asarray(errs, dtype=float)
    if hs.shape != errs.shape or hs.size < 2:
        raise ValueError(f"hs and errs: equal lengths ≥ 2 expected, got {hs.shape}, {errs.shape}")
    if np.any(errs <= 0) or np.any(hs <= 0):
        raise ValueError(f"positive step sizes and errors expected, got {hs}, {errs}")
    return float(np.polyfit(np.log(hs), np.log(errs), 1)[0])


def assert_order(hs, errs, expected: float, tol: float) -> float:
    """Assert the fitted order is within ``tol`` of ``expected``; returns it."""
    order = fitted_order(hs, errs)
    assert abs(order - expected) < tol, (
        f"order {order:.3f}, expected {expected} ± {tol}; errors {list(np.asarray(errs))}")
    return order


def assert_order_at_least(hs, errs, minimum: float) -> float:
    """Assert the fitted order exceeds ``minimum``; returns it."""
    order = fitted_order(hs, errs)
    assert order > minimum, f"order {order:.3f} ≤ {minimum}; errors {list(np.asarray(errs))}"
    return order


def standard_error(samples, axis=None):
    """Standard error of the mean of ``samples`` (``ddof=1``) along ``axis`` (all by default)."""
    s = np.asarray(samples, dtype=float)
    n = s.size if axis is None else s.shape[axis]
    return s.std(axis=axis, ddof=1) / np.sqrt(n)


def assert_mc_close(samples, exact, z: float = 4.0, bias=0.0, axis=None):
    """Assert ``|mean(samples) − exact| < z · SE + bias`` (elementwise along ``axis``).

    ``z`` standard errors: at ``z = 4`` a correct estimator fails with probability
    about 6e-5 per comparison; ``bias`` admits a known deterministic error (a
    scheme's weak error). Returns ``(mean, standard error)``."""
    s = np.asarray(samples, dtype=float)
    mean, se = s.mean(axis=axis), standard_error(s, axis=axis)
    gap = np.abs(mean - np.asarray(exact))
    assert np.all(gap < z * se + bias), (
        f"mean {mean} vs exact {exact}: gap {gap} ≥ {z}·SE ({se}) + bias {bias}")
    return mean, se


def assert_mc_far(samples, value, z: float = 4.0, axis=None):
    """Assert the mean of ``samples`` is more than ``z`` standard errors from ``value``
    (the test can tell a wrong answer apart). Returns ``(mean, standard error)``."""
    s = np.asarray(samples, dtype=float)
    mean, se = s.mean(axis=axis), standard_error(s, axis=axis)
    gap = np.abs(mean - np.asarray(value))
    assert np.all(gap > z * se), f"mean {mean} within {z}·SE ({se}) of {value}"
    return mean, se


def coarsen(dW, k: int):
    """Brownian increments ``(P, N, m)`` summed over blocks of ``k`` steps: ``(P, N/k, m)``,
    the same paths on a ``k`` times coarser grid."""
    P, N, m = dW.shape
    if N % k:
        raise ValueError(f"k must divide the number of steps {N}, got {k}")
    return dW.reshape(P, N // k, k, m).sum(2)
