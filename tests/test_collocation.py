"""Gauss collocation and the stochastic implicit midpoint rule (SPEC §2, issue 3).

Numbers asserted: the discrete energy balance of Definition ``def:dsphs`` to
1e-10 per step for quadratic H; its defect ``O(h^{2s+1})`` for the quartic H;
pathwise conservation of ``|x|²/2`` by midpoint on ``stochastic_rotation``;
the exact mean of that system; strong order 1 for commutative noise.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sphnn
from helpers import assert_mc_close, assert_mc_far, assert_order, coarsen, standard_error
from sphnn import PHS, SimulationError, canonical_J
from sphnn.calculus import generator
from sphnn.schemes import SCHEMES, Gauss, Gauss2, Gauss3, Midpoint, get_scheme
from sphnn.schemes.brownian import truncation_bound
from sphnn.schemes.collocation import TABLEAUX
from sphnn.systems import duffing, mass_spring, stochastic_rotation

BALANCE = ("dissipated", "supplied", "injected", "noise")


def energies(sys, traj):
    return np.asarray(jax.vmap(jax.vmap(sys.hamiltonian))(traj.x))


def defect(sys, traj):
    """``ΔH − (dissipated + supplied + injected + noise)`` per path and step."""
    dH = np.diff(energies(sys, traj), axis=1)
    return dH - sum(np.asarray(traj.balance[k]) for k in BALANCE)


def test_tableaux_are_gauss_legendre():
    for s, (c, A, b) in TABLEAUX.items():
        np.testing.assert_allclose(A.sum(1), c, atol=1e-15)  # row sums
        # B(2s): Σ b_i c_i^{k−1} = 1/k for k ≤ 2s; C(s): Σ_j a_ij c_j^{k−1} = c_i^k / k
        for k in range(1, 2 * s + 1):
            np.testing.assert_allclose(b @ c ** (k - 1), 1 / k, atol=1e-14)
        for k in range(1, s + 1):
            np.testing.assert_allclose(A @ c ** (k - 1), c**k / k, atol=1e-14)


def test_schemes_declare_what_they_are():
    for name in ("midpoint", "gauss1", "gauss2", "gauss3", "discrete_gradient"):
        cls = SCHEMES[name]
        assert cls.name == name and cls.implicit and cls.calculus == "stratonovich"
        assert cls.strong_order == 0.5 and cls.weak_order == 1.0 and cls.preserves
    assert Midpoint().stages == 1 and Gauss2().stages == 2 and Gauss3().stages == 3
    assert get_scheme("midpoint").atol is None  # resolved by dtype: 1e-12 in float64
    with pytest.raises(ValueError, match="1, 2 or 3 stages"):
        Gauss(stages=4)


QUADRATIC = mass_spring(c=0.3, sigma=0.4, forcing="sin(3*t)")


@pytest.mark.parametrize("scheme", ["midpoint", "gauss2", "gauss3"])
def test_discrete_energy_balance_quadratic(scheme):
    """Quadratic H, R ≠ 0, input sin 3t, additive noise: the balance
    ``H(x') − H(x) = h Σ b_i [y_iᵀu_i − e_iᵀRe_i] + Σ b_i z_iᵀΔW`` to 1e-10 per step."""
    sys = QUADRATIC
    traj = sphnn.simulate(sys, jnp.array([1.0, -0.5]), 3.0, 0.05, key=jax.random.key(1),
                          n_paths=4, scheme=scheme)
    d = defect(sys, traj)
    assert d.shape == (4, 60)
    assert np.abs(d).max() < 1e-10
    # the terms are the real ones, not zeros: damping removes, the input supplies energy
    dis = np.asarray(traj.balance["dissipated"])
    sup = np.asarray(traj.balance["supplied"])
    assert dis.max() <= 0 and dis.sum(1).max() < -0.05
    assert np.abs(sup).sum(1).min() > 0.05
    assert np.abs(np.asarray(traj.balance["noise"])).max() > 1e-3
    np.testing.assert_allclose(np.asarray(traj.balance["injected"]), 0.0, atol=1e-14)


@pytest.mark.parametrize("scheme, s", [("midpoint", 1), ("gauss2", 2), ("gauss3", 3)])
def test_energy_defect_order_quartic(scheme, s):
    """H = q²/2 + q⁴/4 + p²/2 (R ≠ 0, input sin t): per-step defect ~ h^{2s+1}."""
    sys = duffing(alpha=1.0, beta=1.0, delta=0.3, gamma=0.5, omega=1.0)
    xs = jnp.array([[1.2, -0.4], [0.5, 0.8], [-1.0, 0.3]])
    sch = get_scheme(scheme)
    step = jax.jit(jax.vmap(lambda h, x: sch.step(sys, 0.3, h, x, jnp.zeros(0),
                                                  sys.default_input), in_axes=(None, 0)))
    hs = 0.1 * 2.0 ** (-np.arange(5) / 2)
    defects = []
    for h in hs:
        x1, aux = step(h, xs)
        dH = jax.vmap(sys.hamiltonian)(x1) - jax.vmap(sys.hamiltonian)(xs)
        defects.append(float(jnp.max(jnp.abs(dH - sum(aux[k] for k in BALANCE)))))
    defects = np.array(defects)
    assert defects.min() > 1e-14  # above round-off: the fit measures the method
    assert_order(hs, defects, 2 * s + 1, 0.3)


@pytest.fixture(scope="module")
def rotation_midpoint():
    sys = stochastic_rotation(c=0.8)
    x0 = jnp.array([1.0, 0.5])
    traj = sphnn.simulate(sys, x0, 1.0, 0.01, key=jax.random.key(7), n_paths=2000,
                          scheme="midpoint")
    return sys, x0, traj


def test_midpoint_conserves_energy_on_every_path(rotation_midpoint):
    sys, x0, traj = rotation_midpoint
    H = energies(sys, traj)
    assert np.abs(H - H[:, :1]).max() < 1e-12
    # the noise did move the paths (the test would pass trivially otherwise)
    assert np.std(np.asarray(traj.x[:, -1, 0])) > 0.3


def test_midpoint_rotation_mean(rotation_midpoint):
    """``E[q_T] = e^{−c²T/2}(q₀ cos T + p₀ sin T)`` within Monte Carlo error."""
    sys, x0, traj = rotation_midpoint
    c, T = 0.8, 1.0
    q = np.asarray(traj.x[:, -1, 0])
    exact = np.exp(-c**2 * T / 2) * (x0[0] * np.cos(T) + x0[1] * np.sin(T))
    assert_mc_close(q, exact)
    # and not the noise-free rotation: the damping of the mean is resolved
    assert_mc_far(q, x0[0] * np.cos(T) + x0[1] * np.sin(T))


@pytest.mark.parametrize("convention", ["stratonovich", "ito"])
def test_euler_maruyama_rotation_gains_energy_as_generator_predicts(convention):
    """Euler–Maruyama does not conserve H on the paths; its mean energy change
    matches ``E ∫ LH ds`` of the generator along the same paths (LH = 0 for
    the Stratonovich reading, c²|x|²/2 for the Itô reading), within 4 s.e."""
    c = 0.8
    sys = stochastic_rotation(c=c, convention=convention)
    traj = sphnn.simulate(sys, jnp.array([1.0, 0.5]), 1.0, 1e-3, key=jax.random.key(3),
                          n_paths=1000)
    H = energies(sys, traj)
    assert np.abs(H[:, -1] - H[:, 0]).max() > 1e-2  # not conserved on the paths
    L = jax.jit(jax.vmap(jax.vmap(lambda x: generator(sys)(0.0, x))))(traj.x)
    LH = np.asarray(L)
    predicted = LH[:, :-1].sum(1) * 1e-3  # ∫ LH ds, left-point
    if convention == "ito":
        np.testing.assert_allclose(LH, c**2 * H, rtol=1e-12)
    else:
        np.testing.assert_allclose(LH, 0.0, atol=1e-12)
    D = H[:, -1] - H[:, 0] - predicted
    assert_mc_close(D, 0.0)
    growth = H[:, -1] - H[:, 0]
    if convention == "ito":  # the Itô reading injects energy: E H_T = H_0 e^{c²T}
        assert growth.mean() > 20 * standard_error(growth)
        np.testing.assert_allclose(growth.mean(), H[0, 0] * (np.exp(c**2) - 1), rtol=0.02)


def _structure_driven_spring(eps=0.5, c=0.3):
    """``δX = (J − R) X δZ``, ``Z = t + ε W`` (Stratonovich): exact solution
    ``X_t = exp((J − R)(t + ε W_t)) X_0`` (commutative, scalar noise)."""
    A = canonical_J(1) - jnp.diag(jnp.array([0.0, c]))
    sys = PHS(lambda x: 0.5 * jnp.sum(x**2), canonical_J(1), R=jnp.diag(jnp.array([0.0, c])),
              G=jnp.array([[0.0], [1.0]]), structure_noise=eps)
    return sys, A


def test_midpoint_strong_order_one_commutative_noise():
    sys, A = _structure_driven_spring(eps=0.5)
    sch = get_scheme("midpoint")
    step = jax.jit(jax.vmap(lambda x, dw, h: sch.step(sys, 0.0, h, x, dw, sys.default_input)[0],
                            in_axes=(0, 0, None)))
    P, fine = 200, 256
    x0 = jnp.array([1.0, 0.5])
    dW = jax.random.normal(jax.random.key(11), (P, fine, 1)) * jnp.sqrt(1.0 / fine)
    Z = 1.0 + sys.structure_noise * np.asarray(dW.sum(axis=(1, 2)))  # Z_T = T + ε W_T
    lam, V = np.linalg.eig(np.asarray(A))  # exp(A Z) x0 = V e^{λZ} V⁻¹ x0
    exact = np.real((V[None] * np.exp(lam[None, :] * Z[:, None])[:, None, :])
                    @ np.linalg.solve(V, np.asarray(x0)))
    errors, hs = [], []
    for m in (8, 16, 32, 64):
        h = 1.0 / m
        coarse = coarsen(dW, fine // m)
        x = jnp.broadcast_to(x0, (P, 2))
        for k in range(m):
            x = step(x, coarse[:, k], h)
        errors.append(float(jnp.mean(jnp.linalg.norm(x - exact, axis=1))))
        hs.append(h)
    assert_order(hs, errors, 1.0, 0.2)


def test_non_convergence_names_step_time_and_path():
    sys = duffing(gamma=0.0)
    x0 = jnp.array([[0.0, 0.0], [0.0, 0.0], [1.5, 0.3], [0.0, 0.0]])
    with pytest.raises(SimulationError, match=r"step 0 \(t = 0\) on path 2"):
        sphnn.simulate(sys, x0, 1.0, 0.1, scheme=Midpoint(max_steps=2))


def test_truncated_increments_and_tolerance_fields():
    sys = stochastic_rotation(c=0.8)
    h = 0.05
    traj = sphnn.simulate(sys, jnp.array([1.0, 0.0]), 1.0, h, key=jax.random.key(0),
                          n_paths=500, scheme=Midpoint(atol=1e-13, rtol=1e-13),
                          truncate_increments=True)
    assert traj.meta["truncate_increments"] == 2.0 and traj.meta["scheme"] == "midpoint"
    assert np.abs(np.asarray(traj.dW)).max() <= float(truncation_bound(h)) + 1e-15
    H = energies(sys, traj)
    assert np.abs(H - H[:, :1]).max() < 1e-12


@pytest.mark.slow
@pytest.mark.parametrize("scheme, s", [("midpoint", 1), ("gauss2", 2), ("gauss3", 3)])
def test_deterministic_global_order_2s(scheme, s):
    """Slow study: global error at T = 2 on the forced damped Duffing ~ h^{2s}."""
    sys = duffing()
    sch, ref_sch = get_scheme(scheme), get_scheme("gauss3")

    def solve(sc, h):
        step = jax.jit(lambda t, x, h: sc.step(sys, t, h, x, jnp.zeros(0), sys.default_input)[0])
        x = jnp.array([1.0, 0.3])
        for k in range(round(2.0 / h)):
            x = step(k * h, x, h)
        return x

    ref = solve(ref_sch, 1 / 512)
    hs = [1 / 4, 1 / 8, 1 / 16] if s == 3 else [1 / 8, 1 / 16, 1 / 32]
    errs = [float(jnp.linalg.norm(solve(sch, h) - ref)) for h in hs]
    assert_order(hs, errs, 2 * s, 0.4)
