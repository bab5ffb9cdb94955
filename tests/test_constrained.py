"""Constrained (implicit, DAE) SPHS: circuits from netlists, the Cartesian
pendulum, implicit Dirac closures and the constrained collocation schemes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_lyapunov

import sphnn
from helpers import assert_mc_close
from sphnn import DiracStructure
from sphnn.constrained import ConstrainedPHS, ConstrainedSystemError
from sphnn.schemes.constrained import constrained_scheme
from sphnn.structure import as_dense
from sphnn.systems import (
    Circuit,
    cartesian_pendulum,
    cartesian_pendulum_initial,
    rc_ladder,
    series_rlc,
    series_rlc_explicit,
)


def _step_residual(sys, traj):
    L = sphnn.energy_ledger(sys, traj)
    return float(jnp.max(jnp.abs(jnp.diff(L.residual, axis=1)))), L


def _balance_defect(sys, traj):
    """max per step |ΔH − (dissipated + supplied + injected + noise)| from the scheme's
    own discrete balance (every step saved)."""
    H = jax.vmap(jax.vmap(sys.hamiltonian))(traj.x)
    b = traj.balance
    terms = b["dissipated"] + b["supplied"] + b["injected"] + b["noise"]
    return float(jnp.max(jnp.abs(jnp.diff(H, axis=1) - terms)))


def test_series_rlc_netlist_equals_explicit_two_state_phs():
    params = dict(R=0.5, L=2.0, C=0.3, temperature=0.2)
    dae, ref = series_rlc(**params), series_rlc_explicit(**params)
    assert dae.index() == 1 and (dae.state_dim, dae.multiplier_dim) == (2, 7)
    red = dae.reduce()  # eliminating the node potentials and branch currents
    for f in ("J", "R", "G", "noise"):
        assert float(jnp.max(jnp.abs(as_dense(getattr(red, f)) - as_dense(getattr(ref, f))))) \
            < 1e-12, f
    u = lambda t, x: jnp.array([jnp.sin(2.0 * t)])
    x0 = jnp.array([0.3, -0.2])
    kw = dict(key=jax.random.key(1), n_paths=4, control=u)
    tr = sphnn.simulate(dae, x0, 4.0, 0.01, scheme="constrained_midpoint", **kw)
    te = sphnn.simulate(ref, x0, 4.0, 0.01, scheme="midpoint", **kw)
    assert float(jnp.max(jnp.abs(tr.x - te.x))) < 1e-10  # same paths (solver tolerance)
    assert float(jnp.max(jnp.abs(tr.y - te.y))) < 1e-10  # output: the loop current
    res, L = _step_residual(dae, tr)
    assert res < 1e-13  # discrete energy balance at round-off per step
    _, Le = _step_residual(ref, te)
    for term in ("dissipated", "supplied", "injected", "martingale"):  # the same ledger
        assert float(jnp.max(jnp.abs(getattr(L, term) - getattr(Le, term)))) < 1e-10, term
    assert float(jnp.max(tr.balance["constraint"])) < 1e-12
    assert float(jnp.max(jnp.abs(tr.balance["constraint_work"]))) < 1e-12


def test_cartesian_pendulum_keeps_its_rod_and_its_energy_balance():
    sys = cartesian_pendulum(damping=0.2, sigma=0.5)
    assert sys.index() == 2  # the tension is fixed only by the hidden constraint
    x0 = cartesian_pendulum_initial(angle=2.5, angular_velocity=0.5)
    tr = sphnn.simulate(sys, x0, 10.0, 0.01, key=jax.random.key(0), n_paths=8,
                        scheme="constrained_midpoint")
    q = tr.x[..., :2]
    assert float(jnp.max(jnp.abs(jnp.linalg.norm(q, axis=-1) - 1.0))) < 1e-10
    assert _balance_defect(sys, tr) < 1e-12  # energy balance exact per step
    H = jax.vmap(jax.vmap(sys.hamiltonian))(tr.x)
    assert float(jnp.max(jnp.abs(H - H[:, :1]))) > 1.0  # while the energy moves
    assert float(jnp.max(tr.balance["dissipated"])) <= 0.0
    assert float(jnp.max(tr.balance["constraint"])) < 1e-12
    y = sys.consistent_state(jnp.array([0.6, -0.8, 0.5, 0.7]))  # velocity off the tangent
    assert abs(float(y[:2] @ y[2:])) < 1e-12 and float(sys.constraint_residual(0.0, y)) < 1e-12


def test_cartesian_pendulum_moves_like_the_angle_pendulum():
    # deterministic Gauss-2: θ from atan2 follows θ'' = −(g/ℓ) sin θ; rod and energy exact
    g, ell = 9.81, 1.5
    sys = cartesian_pendulum(length=ell, gravity=g)
    x0 = cartesian_pendulum_initial(length=ell, angle=2.0, angular_velocity=0.3)
    tr = sphnn.simulate(sys, x0, 3.0, 0.01, scheme="constrained_gauss2")
    theta = np.unwrap(np.arctan2(np.asarray(tr.x[0, :, 0]), -np.asarray(tr.x[0, :, 1])))
    ref = solve_ivp(lambda t, y: [y[1], -g / ell * np.sin(y[0])], (0.0, 3.0), [2.0, 0.3],
                    t_eval=np.asarray(tr.t), rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(theta - ref.y[0])) < 1e-6
    assert float(jnp.max(jnp.abs(jnp.linalg.norm(tr.x[0, :, :2], axis=-1) - ell))) < 1e-10
    H = jax.vmap(sys.hamiltonian)(tr.x[0])
    assert float(jnp.max(jnp.abs(H - H[0]))) < 1e-11  # lossless: H conserved


@pytest.mark.slow  # Monte Carlo study; run by hand
def test_rc_ladder_equipartition():
    N, T, kB = 10, 2.0, 1.0
    sys = rc_ladder(N, R=0.1, C=1.0, temperature=T, k_B=kB)
    red = sys.reduce()
    A = np.asarray(as_dense(red.J) - as_dense(red.R))  # ∇H = x (C = 1)
    S = np.asarray(as_dense(red.noise))
    R = np.asarray(as_dense(red.R))
    assert np.max(np.abs(S @ S.T - 2 * kB * T * R)) < 1e-12  # fluctuation–dissipation
    P_inf = solve_continuous_lyapunov(A, -S @ S.T)
    assert np.max(np.abs(P_inf - kB * T * np.eye(N))) < 1e-10  # Gibbs law is stationary
    P = 400
    tr = sphnn.simulate(sys, jnp.zeros(N), 20.0, 0.2, key=jax.random.key(3), n_paths=P,
                        scheme="constrained_midpoint", save_every=100)
    E = 0.5 * np.asarray(tr.x[:, -1]) ** 2  # energy per capacitor, relaxed from x = 0
    assert_mc_close(E, kB * T / 2, z=4.5, axis=0)  # each capacitor
    assert_mc_close(E, kB * T / 2)  # all of them


def test_implicit_dirac_closure_is_simulated_with_its_constraint():
    # two capacitors (C₁ = 1, C₂ = 2) in parallel with a resistor and a current source:
    # a 0-junction, e₁ = e₂ is a constraint; the pair is one capacitor C₁ + C₂
    D = DiracStructure.zero_junction(4, [("s1", 1), ("s2", 1), ("r", 1), ("c", 1)])
    H = lambda x: 0.5 * (x[0] ** 2 / 1.0 + x[1] ** 2 / 2.0)
    sys = D.to_phs(H, ["s1", "s2"], resistive={"r": 0.5}, control="c")
    assert isinstance(sys, ConstrainedPHS) and sys.multiplier_dim == 1 and sys.index() == 2
    x0 = sys.consistent_state(jnp.array([1.0, 0.5]))
    assert abs(float(x0[0] / 1.0 - x0[1] / 2.0)) < 1e-13
    u = lambda t, x: jnp.array([jnp.cos(t)])
    tr = sphnn.simulate(sys, x0, 3.0, 0.01, scheme="constrained_midpoint", control=u)
    x = tr.x[0]
    assert float(jnp.max(jnp.abs(x[:, 0] / 1.0 - x[:, 1] / 2.0))) < 1e-12  # linear: exact
    assert _balance_defect(sys, tr) < 1e-13
    # the total charge Q follows the midpoint rule of the merged capacitor C = 3:
    # Q' = Q + h (−0.5 (Q + Q')/(2·3) + cos(t + h/2))
    h, Q = 0.01, [float(x0[0] + x0[1])]
    for k in range(300):
        a = 0.5 * h / 6.0
        Q.append(((1 - a) * Q[-1] + h * np.cos(k * h + h / 2)) / (1 + a))
    assert np.max(np.abs(np.asarray(x[:, 0] + x[:, 1]) - np.array(Q))) < 1e-10


def test_constrained_errors_are_clear():
    sys = series_rlc()
    with pytest.raises(ValueError, match="cannot integrate a constrained"):
        sphnn.simulate(sys, jnp.zeros(2), 0.1, 0.01, scheme="euler_maruyama")
    with pytest.raises(ConstrainedSystemError, match="constrained_midpoint"):
        sys.drift(0.0, jnp.zeros(2))
    with pytest.raises(ValueError, match="cannot integrate a constrained"):
        constrained_scheme("heun")
    assert constrained_scheme("gauss2").name == "constrained_gauss2"
    with pytest.raises(ValueError, match="singular"):
        cartesian_pendulum().reduce()
    rc = (Circuit().voltage_source("V", "1", "0").resistor("R", "1", "2", 1.0)
          .capacitor("C", "2", "0", 1.0).build())
    with pytest.raises(ValueError, match="feedthrough"):
        rc.reduce()  # the source current (u − v_C)/R reaches the output
    with pytest.raises(ValueError, match="positive"):
        Circuit().capacitor("C", "1", "0", -1.0)
    with pytest.raises(ValueError, match="itself"):
        Circuit().resistor("R", "1", "1", 1.0)
    with pytest.raises(ValueError, match="no storage"):
        Circuit().resistor("R", "1", "0", 1.0).build()
    with pytest.raises(ValueError, match="skew"):
        ConstrainedPHS(lambda x: 0.5 * jnp.sum(x**2), jnp.ones((3, 3)), multiplier_dim=1)


