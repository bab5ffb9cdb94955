"""Reference systems (systems/): their equations, parameters and laws.

- mass_spring: Monte Carlo E[H(X_t)] against the closed form from the
  second-moment ODE (Van Loan), at several times;
- agents_ring: Σ Q_n conserved on every path, the mean velocity a Brownian
  motion, mean and covariance at T against the law of the Euler–Maruyama
  recursion (and that law against the exact OU law), N = 10⁴ runs matrix-free;
- robot_arm: M(0) of unit rods, M(q) symmetric positive definite, H equal to
  the kinetic energy of rigid rods integrated along their length plus V;
- duffing (and its chaotic variant), stochastic_rotation, the registry.
All references are NumPy/SciPy computations written out in the test.
"""

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest
from scipy.linalg import expm, solve_continuous_lyapunov

import sphnn
from sphnn import systems
from sphnn.systems import (
    agents_ring,
    agents_ring_initial,
    arm_geometry,
    duffing,
    mass_spring,
    robot_arm,
    stochastic_rotation,
)


def van_loan(A, SS, t):
    """``∫₀ᵗ e^{As} SSᵀ e^{Aᵀs} ds`` from one matrix exponential (Van Loan, 1978)."""
    n = A.shape[0]
    F = expm(np.block([[-A, SS], [np.zeros((n, n)), A.T]]) * t)
    return F[n:, n:].T @ F[:n, n:]


# ----------------------------------------------------------- mass-spring
def test_mass_spring_energy_mean_matches_closed_form():
    # m = k = 1, damping c, noise σ on p: dX = A X dt + S dW, H = ½|X|².
    # E H(X_t) = ½ tr(P_t + m_t m_tᵀ), m_t = e^{At} x0, P_t by Van Loan.
    c, sigma, dt, P = 0.3, 0.5, 0.002, 2000
    A = np.array([[0.0, 1.0], [-1.0, -c]])
    SS = np.diag([0.0, sigma**2])
    x0 = np.array([1.0, 0.0])
    sys = mass_spring(c=c, sigma=sigma)
    tr = sphnn.simulate(sys, x0, 4.0, dt, key=jax.random.key(3), n_paths=P, save_every=250)
    H = 0.5 * np.sum(np.asarray(tr.x) ** 2, axis=-1)
    np.testing.assert_allclose(tr.t, np.arange(9) * 0.5, atol=1e-12)
    for i in (1, 2, 4, 8):  # t = 0.5, 1, 2, 4
        t = float(tr.t[i])
        m = expm(A * t) @ x0
        exact = 0.5 * np.trace(van_loan(A, SS, t) + np.outer(m, m))
        # The law of the EM recursion, to show that the scheme's O(dt) bias is
        # well below the Monte Carlo error at this dt.
        Phi, mk, Pk = np.eye(2) + A * dt, x0, np.zeros((2, 2))
        for _ in range(round(t / dt)):
            mk, Pk = Phi @ mk, Phi @ Pk @ Phi.T + SS * dt
        em = 0.5 * np.trace(Pk + np.outer(mk, mk))
        se = H[:, i].std() / np.sqrt(P)
        assert abs(em - exact) < 0.3 * se, (t, em, exact, se)
        assert abs(H[:, i].mean() - exact) < 4 * se, (t, H[:, i].mean(), exact, se)
    # The Van Loan integral tends to the stationary covariance, AP + PAᵀ + SSᵀ = 0.
    np.testing.assert_allclose(van_loan(A, SS, 100.0), solve_continuous_lyapunov(A, -SS),
                               atol=1e-10)


def test_mass_spring_equations():
    sys = mass_spring(m=2.0, k=3.0, c=0.4, sigma=0.2)
    x, u = jnp.array([0.5, -1.0]), jnp.array([0.7])
    q, p = x
    np.testing.assert_allclose(sys.hamiltonian(x), p**2 / 4 + 1.5 * q**2, rtol=1e-15)
    np.testing.assert_allclose(sys.drift(0.0, x, u), [p / 2, -3 * q - 0.4 * p / 2 + 0.7],
                               rtol=1e-14)
    np.testing.assert_allclose(sys.diffusion(0.0, x), [[0.0], [0.2]])
    np.testing.assert_allclose(sys.output(0.0, x), [p / 2], rtol=1e-15)


def test_mass_spring_rejects_bad_parameters():
    with pytest.raises(ValueError, match="mass_spring needs m > 0"):
        mass_spring(m=0.0)


# ----------------------------------------------------------- agents ring
def ring_matrices(N, alpha, beta, sigma):
    """Dense A = (J − R)∇²H and S of the ring, from the paper's equations."""
    D = np.roll(np.eye(N), 1, axis=1) - np.eye(N)  # (Dp)_n = p_{n+1} − p_n
    Z = np.zeros((N, N))
    J = np.block([[Z, D], [-D.T, Z]])
    R = np.block([[Z, Z], [Z, beta * D.T @ D]])
    Q = np.diag(np.r_[np.full(N, alpha**2), np.ones(N)])
    return (J - R) @ Q, np.vstack([Z, sigma * np.eye(N)])


def test_agents_ring_operators_match_equations():
    N = 6
    sys = agents_ring(N=N, alpha=1.3, beta=0.5, sigma=0.1)
    A, S = ring_matrices(N, 1.3, 0.5, 0.1)
    z = jnp.asarray(np.random.default_rng(0).standard_normal(2 * N))
    np.testing.assert_allclose(sys.drift(0.0, z), A @ np.asarray(z), atol=1e-14)
    np.testing.assert_allclose(sys.diffusion(0.0, z).as_matrix(), S)
    for field in (sys.J, sys.R, sys.G, sys.noise):
        assert isinstance(field, lx.AbstractLinearOperator)


def test_agents_ring_law_and_conservation():
    N, alpha, beta, sigma = 6, 1.0, 0.5, 0.1
    T, h, P = 1.0, 0.01, 4000
    n = round(T / h)
    sys = agents_ring(N=N, alpha=alpha, beta=beta, sigma=sigma)
    x0 = np.asarray(agents_ring_initial(N)) + 0.05 * np.random.default_rng(0).standard_normal(2 * N)
    tr = sphnn.simulate(sys, x0, T, h, key=jax.random.key(0), n_paths=P, save_every=10)
    X, dW = np.asarray(tr.x), np.asarray(tr.dW)

    # Σ Q_n is conserved on every path, at every saved time.
    assert np.abs(X[:, :, :N].sum(-1) - x0[:N].sum()).max() < 1e-10
    # The mean velocity is σ/N Σ_n W_n: a Brownian motion with variance σ²t/N, pathwise.
    vbar = X[:, :, N:].mean(-1)
    np.testing.assert_allclose(vbar[:, -1] - vbar[:, 0], sigma / N * dW.sum((1, 2)), atol=1e-12)
    assert abs(vbar[:, -1].var() / (sigma**2 * T / N) - 1) < 4 * np.sqrt(2 / P)

    # Law of the EM recursion: m ← Φ m, C ← Φ C Φᵀ + SSᵀh with Φ = I + Ah.
    A, S = ring_matrices(N, alpha, beta, sigma)
    Phi, m, C = np.eye(2 * N) + A * h, x0, np.zeros((2 * N, 2 * N))
    for _ in range(n):
        m, C = Phi @ m, Phi @ C @ Phi.T + S @ S.T * h
    xT = X[:, -1]
    se_m = np.sqrt(np.diag(C) / P)
    assert np.all(np.abs(xT.mean(0) - m) < 4 * se_m + 1e-14)
    # Standard error of a sample covariance entry: √((C_ii C_jj + C_ij²)/P).
    se_C = np.sqrt((np.outer(np.diag(C), np.diag(C)) + C**2) / P)
    z = np.abs(np.cov(xT.T) - C) / se_C
    assert z.max() < 5, z.max()  # max over 78 entries; measured 2.8

    # That law differs from the exact OU law (Φ = e^{Ah}, Q_d by Van Loan) by O(h).
    def laws(h):
        Phi_em, Phi_ex, Qd = np.eye(2 * N) + A * h, expm(A * h), van_loan(A, S @ S.T, h)
        m_em = m_ex = x0
        C_em = C_ex = np.zeros((2 * N, 2 * N))
        for _ in range(round(T / h)):
            m_em, C_em = Phi_em @ m_em, Phi_em @ C_em @ Phi_em.T + S @ S.T * h
            m_ex, C_ex = Phi_ex @ m_ex, Phi_ex @ C_ex @ Phi_ex.T + Qd
        return np.abs(m_em - m_ex).max(), np.abs(C_em - C_ex).max(), m_ex, C_ex

    dm1, dC1, m_ex, C_ex = laws(h)
    dm2, dC2, _, _ = laws(h / 2)
    assert 1.8 < dm1 / dm2 < 2.2 and 1.8 < dC1 / dC2 < 2.2  # first order in h
    # The exact law by Φ = e^{AT} and one Van Loan integral over [0, T].
    np.testing.assert_allclose(m_ex, expm(A * T) @ x0, atol=1e-12)
    np.testing.assert_allclose(C_ex, van_loan(A, S @ S.T, T), atol=1e-12)


def test_agents_ring_ten_thousand_agents():
    N = 10**4
    sys = agents_ring(N=N)
    for field in (sys.J, sys.R, sys.G, sys.noise):
        assert isinstance(field, lx.AbstractLinearOperator)  # no dense 2N × 2N matrix
    x0 = agents_ring_initial(N)
    tr = sphnn.simulate(sys, x0, 1.0, 0.01, key=jax.random.key(0), n_paths=64, save_every=20,
                        keep_increments=False)
    X = np.asarray(tr.x)
    assert X.shape == (64, 6, 2 * N)
    assert np.isfinite(X).all()
    total = float(np.sum(x0[:N]))
    assert np.abs(X[:, :, :N].sum(-1) - total).max() < 1e-10 * N
    assert X[:, -1, N:].std() > 0  # the noise acted


def test_agents_ring_rejects_bad_parameters():
    with pytest.raises(ValueError, match="agents_ring needs N ≥ 2"):
        agents_ring(N=1)


# -------------------------------------------------------------- robot arm
def test_robot_arm_mass_matrix_at_zero():
    _, mass_matrix, _ = arm_geometry(3)
    expected = np.array([[9, 14 / 3, 4 / 3], [14 / 3, 8 / 3, 5 / 6], [4 / 3, 5 / 6, 1 / 3]])
    np.testing.assert_allclose(mass_matrix(jnp.zeros(3)), expected, rtol=1e-14)


def test_robot_arm_mass_matrix_symmetric_positive_definite():
    _, mass_matrix, _ = arm_geometry(3, masses=(1.0, 2.0, 0.5), lengths=(1.0, 0.7, 1.3))
    Ms = np.asarray(jax.jit(jax.vmap(mass_matrix))(
        np.random.default_rng(0).uniform(-np.pi, np.pi, (5, 3))))
    for M in Ms:
        np.testing.assert_allclose(M, M.T, atol=1e-14)
        assert np.linalg.eigvalsh(M).min() > 1e-3


def test_robot_arm_hamiltonian_is_rigid_rod_energy():
    # Kinetic energy ½ Σ_i (m_i/l_i) ∫₀^{l_i} |v(s)|² ds of the points of each rod,
    # by 3-point Gauss–Legendre (exact: the integrand is quadratic in s), and
    # the gravity and spring potential, in NumPy, against H(q, p = M(q) q̇).
    masses, lengths, g = np.array([1.0, 2.0, 0.5]), np.array([1.0, 0.7, 1.3]), 9.81
    stiffness = np.array([4.0, 2.0, 1.0])  # the default
    sys = robot_arm(masses=masses, lengths=lengths, gravity=g)
    _, mass_matrix, _ = arm_geometry(3, masses, lengths)
    nodes, weights = np.polynomial.legendre.leggauss(3)

    def energy(q, qdot):
        theta, omega = np.cumsum(q), np.cumsum(qdot)  # absolute angles and their rates
        e = np.stack([np.cos(theta), np.sin(theta)], axis=1)
        e_perp = np.stack([-np.sin(theta), np.cos(theta)], axis=1)
        kinetic = potential = 0.0
        for i in range(3):
            joint = np.sum(lengths[:i, None] * e[:i], axis=0)
            joint_v = np.sum((lengths[:i] * omega[:i])[:, None] * e_perp[:i], axis=0)
            for node, w in zip(nodes, weights, strict=True):
                s = 0.5 * lengths[i] * (node + 1)
                dm = masses[i] / lengths[i] * 0.5 * lengths[i] * w  # mass of the node's share
                v = joint_v + s * omega[i] * e_perp[i]
                kinetic += 0.5 * dm * v @ v
                potential += g * dm * (joint + s * e[i])[1]
        return kinetic + potential + 0.5 * np.sum(stiffness * q**2)

    rng = np.random.default_rng(1)
    for _ in range(3):
        q, qdot = rng.uniform(-2, 2, 3), rng.standard_normal(3)
        x = jnp.concatenate([jnp.asarray(q), mass_matrix(jnp.asarray(q)) @ qdot])
        np.testing.assert_allclose(sys.hamiltonian(x), energy(q, qdot), rtol=1e-12)
        # q̇ = ∂H/∂p recovers the joint velocities.
        np.testing.assert_allclose(sys.grad_H(x)[3:], qdot, rtol=1e-10)


def test_robot_arm_ports_and_damping():
    sys = robot_arm(damping=(0.1, 0.2, 0.3), sigma=0.05)
    assert (sys.state_dim, sys.input_dim, sys.noise_dim) == (6, 3, 3)
    np.testing.assert_allclose(sys.R_at(None), np.diag([0, 0, 0, 0.1, 0.2, 0.3]))
    np.testing.assert_allclose(sys.G_at(None), np.vstack([np.zeros((3, 3)), np.eye(3)]))
    np.testing.assert_allclose(sys.noise_at(None), 0.05 * np.vstack([np.zeros((3, 3)), np.eye(3)]))
    with pytest.raises(ValueError, match="lengths must be a number or 3 numbers"):
        robot_arm(lengths=(1.0, 2.0))


# ---------------------------------------------------------------- duffing
def test_duffing_equations_and_default_forcing():
    sys = duffing(sigma=0.1)
    x, t = jnp.array([0.8, -0.4]), 0.7
    q, p = x
    params = dict(sys.params)
    assert params["alpha"] == -1.0 and params["delta"] == 0.3
    np.testing.assert_allclose(sys.hamiltonian(x), p**2 / 2 - q**2 / 2 + q**4 / 4, rtol=1e-15)
    np.testing.assert_allclose(sys.default_input(t, x), [0.2 * np.sin(1.2 * t)], rtol=1e-15)
    np.testing.assert_allclose(sys.drift(t, x),
                               [p, -0.3 * p + q - q**3 + 0.2 * np.sin(1.2 * t)], rtol=1e-14)
    np.testing.assert_allclose(sys.diffusion(t, x), [[0.0], [0.1]])


def test_duffing_chaotic_variant():
    sys = duffing(chaotic=True)
    params = dict(sys.params)
    for name, value in dict(alpha=-1.0, beta=1.0, delta=0.1, gamma=0.39, omega=1.4).items():
        assert params[name] == value, name
    np.testing.assert_allclose(sys.R_at(None), np.diag([0.0, 0.1]))
    x = jnp.array([0.5, 0.2])
    for t in (0.0, 1.0, 2.5):
        np.testing.assert_allclose(sys.default_input(t, x), [0.39 * np.cos(1.4 * t)], rtol=1e-15)
        np.testing.assert_allclose(
            sys.drift(t, x), [0.2, -0.1 * 0.2 + 0.5 - 0.5**3 + 0.39 * np.cos(1.4 * t)], rtol=1e-14)


# ------------------------------------------------------- stochastic rotation
def test_stochastic_rotation_mean_decays():
    # E X_t = e^{−c²t/2} e^{Jt} X_0 (Stratonovich reading), by Heun.
    c, T, P = 0.8, 1.0, 4000
    sys = stochastic_rotation(c)
    x0 = np.array([1.0, 0.0])
    tr = sphnn.simulate(sys, x0, T, 0.01, key=jax.random.key(5), n_paths=P, scheme="heun",
                        save_every=100)
    xT = np.asarray(tr.x[:, -1])
    expected = np.exp(-0.5 * c**2 * T) * expm(np.asarray(sphnn.canonical_J(1)) * T) @ x0
    assert np.all(np.abs(xT.mean(0) - expected) < 4 * xT.std(0) / np.sqrt(P))
    assert float(jnp.max(jnp.abs(sphnn.coisotropy_residual(sys, jnp.asarray(x0))))) < 1e-15


# --------------------------------------------------------------- registry
@pytest.mark.parametrize("name", sorted(systems.REGISTRY))
def test_registry_builds_every_system(name):
    from sphnn.base import AbstractPHS
    from sphnn.constrained import ConstrainedPHS
    from sphnn.structure import AbstractExplicitPHS

    sys = systems.get(name)
    assert isinstance(sys, AbstractPHS)
    assert isinstance(sys, AbstractExplicitPHS | ConstrainedPHS)
    assert sys.name == name
    x0 = jnp.asarray(systems.initial_state(name))
    assert x0.shape == (sys.state_dim,)
    assert sys.input_dim >= 1  # every reference system has an input port
    if isinstance(sys, ConstrainedPHS):  # a DAE: a consistent initial state, no drift
        assert float(sys.constraint_residual(0.0, x0)) < 1e-12
    else:
        assert np.isfinite(np.asarray(sys.drift(0.0, x0))).all()
    assert set(dict(sys.params)) <= set(systems.parameters(name))
    assert systems.REGISTRY[name].summary


def test_registry_passes_parameters():
    sys = systems.get("mass_spring", c=0.7, sigma=0.2)
    assert dict(sys.params)["c"] == 0.7 and sys.noise_dim == 1
    assert systems.initial_state("agents_ring", N=4).shape == (8,)


def test_unknown_system():
    with pytest.raises(ValueError, match="unknown system 'tesseract'; expected one of"):
        systems.get("tesseract")


def test_unknown_parameter():
    with pytest.raises(ValueError,
                       match=r"unknown parameter\(s\) \['mass'\] for system 'mass_spring'"):
        systems.get("mass_spring", mass=2.0)
