"""The Gonzalez discrete gradient scheme (SPEC §2): exact discrete energy balance
for any H, here the Duffing oscillator's quartic one."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sphnn
from helpers import assert_order
from sphnn.schemes import DiscreteGradient, get_scheme
from sphnn.schemes.discrete_gradient import discrete_gradient
from sphnn.systems import duffing, stochastic_rotation

BALANCE = ("dissipated", "supplied", "injected", "noise")


def duffing_H(x):
    return x[1] ** 2 / 2 - x[0] ** 2 / 2 + x[0] ** 4 / 4


def test_discrete_gradient_identities():
    rng = np.random.default_rng(0)
    x, x1 = (jnp.asarray(rng.standard_normal((50, 2))) for _ in range(2))
    dg = jax.jit(jax.vmap(lambda a, b: discrete_gradient(duffing_H, a, b)))
    g = dg(x, x1)
    # the defining property ∇̄Hᵀ(x' − x) = H(x') − H(x), and symmetry
    np.testing.assert_allclose(jnp.sum(g * (x1 - x), 1),
                               jax.vmap(duffing_H)(x1) - jax.vmap(duffing_H)(x),
                               rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(dg(x1, x), g, rtol=1e-12)
    # consistency: ∇̄H(x, x') → ∇H(x) as x' → x, including x' = x exactly (guarded)
    x = jnp.array([[0.7, -0.2]] * 3)
    eps = jnp.array([1e-3, 1e-6, 0.0])
    g = dg(x, x + eps[:, None] * jnp.array([[1.0, 2.0]]))
    assert np.isfinite(np.asarray(g)).all()
    np.testing.assert_allclose(g, jax.vmap(jax.grad(duffing_H))(x),
                               atol=10 * float(eps[0]) + 1e-14)
    np.testing.assert_allclose(g[1:], jax.vmap(jax.grad(duffing_H))(x)[1:], atol=1e-5)


@pytest.mark.parametrize("sigma", [0.0, 0.3])
def test_energy_balance_duffing(sigma):
    """Duffing H (quartic), R ≠ 0, forcing, noise: the balance holds to 1e-10 per step."""
    sys = duffing(sigma=sigma)
    traj = sphnn.simulate(sys, jnp.array([1.0, 0.3]), 5.0, 0.05, key=jax.random.key(0),
                          n_paths=4, scheme="discrete_gradient")
    H = np.asarray(jax.vmap(jax.vmap(sys.hamiltonian))(traj.x))
    terms = sum(np.asarray(traj.balance[k]) for k in BALANCE)
    defect = np.diff(H, axis=1) - terms
    assert np.abs(defect).max() < 1e-10
    assert np.asarray(traj.balance["dissipated"]).sum(1).max() < -0.01
    assert np.abs(np.asarray(traj.balance["supplied"])).sum(1).min() > 0.01
    if sigma:
        assert np.abs(np.asarray(traj.balance["noise"])).max() > 1e-3


def test_discrete_gradient_converges_with_order_two():
    """Deterministic global error at T = 2 against a fine Gauss-3 reference: order ≈ 2."""
    sys = duffing()

    def stepper(scheme):
        return jax.jit(lambda t, x, h: scheme.step(sys, t, h, x, jnp.zeros(0),
                                                   sys.default_input)[0])

    def solve(step, h):
        x = jnp.array([1.0, 0.3])
        for k in range(round(2.0 / h)):
            x = step(k * h, x, h)
        return x

    ref = solve(stepper(get_scheme("gauss3")), 1 / 64)
    dg = stepper(DiscreteGradient())
    errs, hs = [], [1 / 8, 1 / 16, 1 / 32]
    for h in hs:
        errs.append(float(jnp.linalg.norm(solve(dg, h) - ref)))
    assert_order(hs, errs, 2.0, 0.2)


def test_discrete_gradient_conserves_rotation_energy():
    sys = stochastic_rotation(c=0.8)
    traj = sphnn.simulate(sys, jnp.array([1.0, 0.0]), 1.0, 0.05, key=jax.random.key(2),
                          n_paths=50, scheme=get_scheme("discrete_gradient"))
    H = np.asarray(jax.vmap(jax.vmap(sys.hamiltonian))(traj.x))
    assert np.abs(H - H[:, :1]).max() < 1e-12
    assert np.std(np.asarray(traj.x[:, -1, 0])) > 0.1
