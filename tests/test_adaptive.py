"""Adaptive steps around the structure-preserving schemes (sphnn.adaptive)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sphnn.adaptive import adaptive_solve
from sphnn.systems import mass_spring

K, C = 4.0, 0.3
OSC = mass_spring(k=K, c=C)
OSC_NOISY = mass_spring(k=K, c=C, sigma=0.05)
X0 = jnp.array([[1.0, 0.0], [0.2, -1.5], [0.0, 2.0]])
TS = jnp.linspace(0.0, 4.0, 5)


def exact(x0, t):
    """The damped oscillator q'' + C q' + K q = 0 in closed form."""
    g, wd = C / 2, np.sqrt(K - C**2 / 4)
    q0, p0 = x0[:, :1], x0[:, 1:]
    e, c, s = np.exp(-g * t), np.cos(wd * t), np.sin(wd * t)
    q = e * (q0 * c + (p0 + g * q0) / wd * s)
    p = e * (p0 * c - (g * p0 + K * q0) / wd * s)
    return np.stack([q, p], axis=-1)


def test_error_control_meets_tolerance_against_reference():
    # Midpoint (order 2) under step doubling bounds the local error of each accepted
    # step by tol, so the global error at the save times stays below (steps × tol)
    # and falls as tol^{p/(p+1)} = tol^{2/3}; the steps grow as tol^{-1/(p+1)}.
    ref = exact(np.asarray(X0), np.asarray(TS))
    errs, steps = [], []
    for tol in (1e-4, 1e-7):
        sol = adaptive_solve(OSC, X0, TS, scheme="midpoint", rtol=tol, atol=tol)
        assert np.all(np.asarray(sol.status) == 0)
        errs.append(float(np.max(np.abs(np.asarray(sol.x) - ref))))
        steps.append(int(jnp.max(sol.accepted)))
        assert errs[-1] <= 3 * steps[-1] * tol, (tol, errs[-1], steps[-1])
    assert errs[1] < errs[0] / 30  # 1000^{2/3} = 100 expected
    assert 5 < steps[1] / steps[0] < 20  # 1000^{1/3} = 10 expected


@pytest.mark.parametrize("noisy", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_energy_balance_exact_per_accepted_step(noisy):
    # Quadratic H: each midpoint step balances H exactly (round-off); an accepted
    # adaptive step is two of them, so the ledger over each save interval closes to
    # round-off, with damping, without and with weak additive noise (Brownian tree).
    sys, key = (OSC_NOISY, jax.random.key(0)) if noisy else (OSC, None)
    sol = adaptive_solve(sys, X0, TS, scheme="midpoint", rtol=1e-6, atol=1e-6, key=key)
    assert np.all(np.asarray(sol.status) == 0)
    H = jax.vmap(jax.vmap(sys.hamiltonian))(sol.x)
    residual = jnp.diff(H, axis=1) - sum(sol.balance.values())
    assert float(jnp.max(jnp.abs(residual))) < 1e-12
    assert float(jnp.min(-sol.balance["dissipated"])) > 1e-4  # damping did dissipate
    assert int(jnp.min(sol.accepted)) > len(TS)
    if noisy:
        assert float(jnp.max(jnp.abs(sol.balance["noise"]))) > 1e-4  # the noise did work


def test_bad_arguments_name_the_parameter():
    s = mass_spring(sigma=0.1)
    with pytest.raises(ValueError, match="key"):
        adaptive_solve(s, jnp.zeros(2), jnp.linspace(0, 1, 3))
    with pytest.raises(ValueError, match="rtol"):
        adaptive_solve(s.noise_free(), jnp.zeros(2), jnp.linspace(0, 1, 3), rtol=0.0)
    with pytest.raises(ValueError, match="ts"):
        adaptive_solve(s.noise_free(), jnp.zeros(2), jnp.zeros(1))
