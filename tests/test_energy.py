"""The energy ledger (SPEC §1): its terms against hand computation, its
residual shrinking with h, and the exact ledgers of implicit schemes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sphnn
from helpers import assert_order_at_least, coarsen
from sphnn import Ledger, energy_ledger
from sphnn.energy import port_supply
from sphnn.systems import mass_spring, stochastic_rotation

C, SIGMA = 0.3, 0.5
SPRING = mass_spring(c=C, sigma=SIGMA, forcing="sin(3*t)")
X0 = jnp.array([1.0, -0.5])


def H_spring(x):
    return 0.5 * (x[..., 0] ** 2 + x[..., 1] ** 2)


def test_ledger_terms_by_hand_euler_maruyama():
    """m = k = 1: dissipated = −c Σ p_k² h, supplied = Σ p_k sin(3t_k) h,
    injected = σ²/2 t, martingale = Σ σ p_k ΔW_k; the terms sum to ΔH."""
    h = 0.01
    traj = sphnn.simulate(SPRING, X0, 2.0, h, key=jax.random.key(0), n_paths=64)
    L = energy_ledger(SPRING, traj)
    assert isinstance(L, Ledger) and L.method == "left-point" and L.stored.shape == (64, 201)
    x, t = np.asarray(traj.x), np.asarray(traj.t)
    p = x[:, :-1, 1]
    cum = lambda v: np.concatenate([np.zeros((v.shape[0], 1)), np.cumsum(v, 1)], 1)
    np.testing.assert_allclose(L.stored, H_spring(x) - H_spring(x[:, :1]), atol=1e-13)
    np.testing.assert_allclose(L.dissipated, cum(-C * p**2 * h), atol=1e-12)
    np.testing.assert_allclose(L.supplied, cum(p * np.sin(3 * t[:-1]) * h), atol=1e-12)
    np.testing.assert_allclose(L.injected, np.broadcast_to(SIGMA**2 / 2 * (t - t[0]), (64, 201)),
                               atol=1e-12)
    np.testing.assert_allclose(L.martingale, cum(SIGMA * p * np.asarray(traj.dW)[..., 0]),
                               atol=1e-12)
    total = L.dissipated + L.supplied + L.injected + L.martingale + L.residual
    np.testing.assert_allclose(total, L.stored, atol=1e-12)
    # the martingale term has mean ≈ 0 while the injected term is the Itô σ²/2 t
    m_T = np.asarray(L.martingale[:, -1])
    assert abs(m_T.mean()) < 4 * m_T.std(ddof=1) / np.sqrt(m_T.size)
    inc = L.increments()
    assert inc["stored"].shape == (64, 200)


N_STEPS, T_STAR = 400, 2.0
HS = np.array([0.04, 0.02, 0.01, 0.005])  # N_STEPS steps of h each: one compilation


def _em_residuals(sys, x0, increments=None, P=1):
    """Euler–Maruyama ledger residual at t* = 2 for each h in HS."""
    out = []
    for i, h in enumerate(HS):
        traj = sphnn.simulate(sys, x0, N_STEPS * h, h, n_paths=P, key=jax.random.key(0),
                              increments=None if increments is None else increments[i])
        k = round(T_STAR / h)
        np.testing.assert_allclose(traj.t[k], T_STAR)
        out.append(np.asarray(energy_ledger(sys, traj).residual[:, k]))
    return np.array(out)


def test_ledger_residual_shrinks_linearly_deterministic():
    sys = mass_spring(c=C, forcing="sin(3*t)")
    res = np.abs(_em_residuals(sys, X0)[:, 0])
    assert_order_at_least(HS, res, 0.9)


def test_ledger_residual_shrinks_linearly_in_mean_stochastic():
    """With noise the pathwise residual is O(√h) (½σ²(ΔW² − h) terms); its mean,
    the scheme's weak energy error, is O(h). Same Brownian path on [0, t*] at every h."""
    P, fine = 1000, 400
    key1, key2 = jax.random.split(jax.random.key(5))
    dW = jax.random.normal(key1, (P, fine, 1)) * jnp.sqrt(T_STAR / fine)
    incs = []
    for h in HS:
        m = round(T_STAR / h)
        head = coarsen(dW, fine // m)  # the same path on [0, t*]
        tail = jax.random.normal(key2, (P, N_STEPS - m, 1)) * jnp.sqrt(h)
        incs.append(jnp.concatenate([head, tail], axis=1))
    means = _em_residuals(SPRING, X0, increments=incs, P=P).mean(axis=1)
    assert_order_at_least(HS, np.abs(means), 0.8)


@pytest.mark.parametrize("scheme", ["midpoint", "discrete_gradient"])
def test_implicit_ledger_is_exact(scheme):
    """An implicit run carries its discrete balance: the residual is the scheme's
    defect (round-off here), the martingale term is mean-zero and the injected
    term has the Itô mean σ²/2 t."""
    traj = sphnn.simulate(SPRING, X0, 2.0, 0.02, key=jax.random.key(1), n_paths=400,
                          scheme=scheme, save_every=2)
    L = energy_ledger(SPRING, traj)
    assert L.method == "scheme" and L.stored.shape == (400, 51)
    assert np.abs(np.asarray(L.residual)).max() < 1e-10
    m_T, i_T = np.asarray(L.martingale[:, -1]), np.asarray(L.injected[:, -1])
    assert abs(m_T.mean()) < 4 * m_T.std(ddof=1) / np.sqrt(400)
    se = i_T.std(ddof=1) / np.sqrt(400)
    assert abs(i_T.mean() - SIGMA**2 / 2 * 2.0) < 4 * se + 0.01
    assert np.asarray(L.dissipated[:, -1]).max() < 0


def test_ledger_without_increments_and_bad_input():
    sys = stochastic_rotation(c=0.8, convention="ito")
    traj = sphnn.simulate(sys, jnp.array([1.0, 0.0]), 0.5, 0.01, key=jax.random.key(0),
                          n_paths=8, keep_increments=False)
    L = energy_ledger(sys, traj)
    assert L.notes and "martingale" in L.notes[0]
    np.testing.assert_allclose(L.martingale, 0.0)
    np.testing.assert_allclose(L.dissipated + L.supplied + L.injected + L.residual, L.stored,
                               atol=1e-12)
    with pytest.raises(ValueError, match="state components"):
        energy_ledger(SPRING, traj.__class__(t=traj.t, x=traj.x[..., :1]))


def test_control_driver_supply_stratonovich():
    """ε_C > 0: the supply ∫uᵀy δZ^C includes ε_C∫(u⊙y)ᵀ∘dW^C; the trapezoidal
    estimate from the saved states agrees with the scheme's exact term."""
    sys = sphnn.PHS(lambda x: 0.5 * jnp.sum(x**2), sphnn.canonical_J(1),
                    R=jnp.diag(jnp.array([0.0, 0.2])), G=jnp.array([[0.0], [1.0]]),
                    control_noise=0.5, control=lambda t, x: jnp.array([jnp.cos(t)]))
    traj = sphnn.simulate(sys, X0, 2.0, 0.005, key=jax.random.key(3), n_paths=16,
                          scheme="midpoint")
    exact = port_supply(sys, traj)
    estimate = port_supply(sys, traj.__class__(t=traj.t, x=traj.x, u=traj.u, y=traj.y,
                                               dW=traj.dW, meta=traj.meta))
    L = energy_ledger(sys, traj)
    assert np.abs(np.asarray(exact - L.supplied)).max() > 1e-2  # the driver part is there
    np.testing.assert_allclose(estimate, exact, atol=5e-3)
