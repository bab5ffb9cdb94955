"""Explicit schemes (schemes/explicit.py): measured convergence orders.

Strong orders are fitted by least squares of log E|X_T^h − X_T| against log h
over five step sizes, every step size driven by the same Brownian paths
(fine increments summed), against a solution computed from those paths:
- Euler–Maruyama ½ and Milstein 1 on geometric Brownian motion (exact solution);
- Heun 1 on GBM read in Stratonovich form (scalar noise commutes) and on the
  damped mass-spring with additive noise (exact linear recursion on a fine grid);
- Euler–Maruyama 1 on additive noise;
- Milstein 1 on the 2-d stochastic rotation (Stratonovich, multiplicative),
  exact solution X_T = e^{J(T + c W_T)} X_0.
References and increments are computed in NumPy/SciPy, independently of JAX.
The weak order of Euler–Maruyama is fitted on E[X_T] of an Ornstein–Uhlenbeck
process, with the exact solution on the same paths as a control variate so
that the O(h) bias stands far above the Monte Carlo error.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import expm

import sphnn
from helpers import coarsen, fitted_order
from sphnn.schemes import SCHEMES, EulerMaruyama, Heun, Milstein
from sphnn.schemes.brownian import increments, truncation_bound
from sphnn.systems import mass_spring, stochastic_rotation

T = 1.0
PATHS = 1000


def brownian(seed, paths, steps):
    """Fine increments ``(paths, steps, 1)`` on [0, T]."""
    return np.random.default_rng(seed).standard_normal((paths, steps, 1)) * np.sqrt(T / steps)


def final_states(sys, x0, scheme, dW, steps):
    nf = dW.shape[1]
    tr = sphnn.simulate(sys, x0, T, T / steps, n_paths=dW.shape[0], scheme=scheme,
                        increments=coarsen(dW, nf // steps), save_every=steps,
                        keep_increments=False)
    assert tr.x.shape == (dW.shape[0], 2, sys.state_dim)
    return np.asarray(tr.x[:, -1])


def strong_order(sys, x0, scheme, dW, exact, steps):
    errs = [float(np.mean(np.linalg.norm(final_states(sys, x0, scheme, dW, N) - exact, axis=-1)))
            for N in steps]
    return fitted_order([T / N for N in steps], errs), errs


# ------------------------------------------------------------------ GBM
R_GBM, S_GBM = 0.5, 0.6


def gbm(convention="ito"):
    """dX = −rX dt + sX dW as a PHS: H = x²/2, J = 0, R = r, Σ(x) = s x."""
    sys = sphnn.PHS(lambda x: 0.5 * x[0] ** 2, jnp.zeros((1, 1)), R=jnp.array([[R_GBM]]),
                    noise=lambda x: S_GBM * x[:, None], state_dim=1)
    return sys if convention == "ito" else sys.to_stratonovich()


@pytest.fixture(scope="module")
def gbm_paths():
    dW = brownian(0, PATHS, 2**9)
    exact = np.exp((-R_GBM - 0.5 * S_GBM**2) * T + S_GBM * dW.sum(1))
    return dW, exact


GBM_STEPS = [8, 16, 32, 64, 128]


def test_euler_maruyama_strong_order_half(gbm_paths):
    order, errs = strong_order(gbm(), jnp.ones(1), "euler_maruyama", *gbm_paths, GBM_STEPS)
    assert abs(order - 0.5) < 0.15, (order, errs)  # measured 0.56


def test_milstein_strong_order_one(gbm_paths):
    sys = gbm()
    order, errs = strong_order(sys, jnp.ones(1), "milstein", *gbm_paths, GBM_STEPS)
    assert abs(order - 1.0) < 0.15, (order, errs)  # measured 1.02
    # And Milstein is far more accurate than EM at the same step.
    em = float(np.mean(np.abs(final_states(sys, jnp.ones(1), "euler_maruyama", gbm_paths[0],
                                           128) - gbm_paths[1])))
    assert errs[-1] < 0.2 * em  # measured 0.11


def test_heun_converges_to_stratonovich_solution(gbm_paths):
    # Same SDE written in Stratonovich form; scalar noise is commutative: order 1.
    order, errs = strong_order(gbm("stratonovich"), jnp.ones(1), "heun", *gbm_paths, GBM_STEPS)
    assert abs(order - 1.0) < 0.15, (order, errs)  # measured 1.01


def test_milstein_strong_order_one_on_rotation():
    c, x0 = 0.8, np.array([1.0, 0.0])
    dW = brownian(4, PATHS, 2**9)
    theta = T + c * dW.sum((1, 2))
    exact = np.stack([np.cos(theta), -np.sin(theta)], axis=1)  # e^{Jθ}(1, 0)
    order, errs = strong_order(stochastic_rotation(c), x0, "milstein", dW, exact, GBM_STEPS)
    assert abs(order - 1.0) < 0.15, (order, errs)  # measured 1.00


# ------------------------------------------------------ additive noise
C_MS, SIGMA_MS = 0.5, 0.5


@pytest.fixture(scope="module")
def spring_paths():
    """Damped mass-spring with noise σ on p: X_T from the exact linear recursion on
    a fine grid, ``X ← Φ X + Ψ S ΔW`` with ``Φ = e^{Ah}``, ``Ψ = (1/h)∫₀ʰ e^{As} ds``
    (the conditional mean of the stochastic integral given ΔW; its error is O(h_fine))."""
    nf = 2**11
    hf = T / nf
    dW = brownian(1, PATHS, nf)
    A = np.array([[0.0, 1.0], [-1.0, -C_MS]])
    Phi = expm(A * hf)
    b = np.linalg.solve(A, Phi - np.eye(2)) @ np.array([0.0, SIGMA_MS]) / hf
    # X_T = Φ^N x0 + Σ_j Φ^{N−1−j} b ΔW_j: the weights once, then one contraction.
    # Φ^{N−1−j} = e^{A(T − t_{j+1})}.
    weights = np.stack([expm(A * (T - (j + 1) * hf)) @ b for j in range(nf)])
    x0 = np.array([1.0, 0.0])
    exact = expm(A * T) @ x0 + dW[:, :, 0] @ weights
    return x0, dW, exact


SPRING_STEPS = [8, 16, 32, 64, 128]


@pytest.mark.parametrize("scheme", ["heun", "euler_maruyama"])
def test_strong_order_one_for_additive_noise(spring_paths, scheme):
    x0, dW, exact = spring_paths
    sys = mass_spring(c=C_MS, sigma=SIGMA_MS)
    order, errs = strong_order(sys, x0, scheme, dW, exact, SPRING_STEPS)
    assert abs(order - 1.0) < 0.15, (order, errs)  # measured 1.01 (Heun), 1.02 (EM)


# ----------------------------------------------------------- weak order
def test_euler_maruyama_weak_order_one_on_ou():
    theta, sigma, x0 = 2.0, 0.5, 1.0
    ou = sphnn.PHS(lambda x: 0.5 * x[0] ** 2, jnp.zeros((1, 1)), R=jnp.array([[theta]]),
                   noise=jnp.array([[sigma]]))
    P, nf = 4000, 2**8
    hf = T / nf
    dW = brownian(2, P, nf)
    # Exact OU on the same paths (conditional mean of ∫e^{−θ(T−s)}dW per fine
    # interval); its expectation is exactly e^{−θT} x0.
    tj = hf * np.arange(nf)
    w = (np.exp(-theta * (T - tj - hf)) - np.exp(-theta * (T - tj))) / (theta * hf)
    exact = np.exp(-theta * T) * x0 + sigma * dW[:, :, 0] @ w
    steps = [8, 16, 32, 64, 128]
    hs, errs = [], []
    for N in steps:
        h = T / N
        xT = final_states(ou, jnp.array([x0]), "euler_maruyama", dW, N)[:, 0]
        # EM's mean is exactly (1 − θh)^N x0: the raw Monte Carlo mean agrees.
        em_mean = (1 - theta * h) ** N * x0
        assert abs(xT.mean() - em_mean) < 4 * xT.std() / np.sqrt(P)
        # Weak error with the exact solution as control variate.
        d = xT - exact
        err, se = d.mean(), d.std() / np.sqrt(P)
        assert abs(err - (em_mean - np.exp(-theta * T) * x0)) < 4 * se
        hs.append(h)
        errs.append(abs(err))
    order = fitted_order(hs, errs)
    assert abs(order - 1.0) < 0.2, (order, errs)  # measured 1.02


# ------------------------------------------------------ increments
def test_correlated_increments():
    # ΔW = √h L ξ with L Lᵀ = C: sample covariance ≈ C h.
    C = jnp.array([[1.0, 0.7], [0.7, 1.0]])
    sys = sphnn.PHS(lambda x: 0.5 * x @ x, sphnn.canonical_J(1), noise=jnp.eye(2) * 0.1,
                    correlation=C)
    tr = sphnn.simulate(sys, jnp.zeros(2), 1.0, 0.05, key=jax.random.key(0), n_paths=500)
    dW = np.asarray(tr.dW).reshape(-1, 2)  # 10 000 increments
    cov = np.cov(dW.T) / 0.05
    np.testing.assert_allclose(cov, C, atol=0.05)  # standard error ≈ 0.014
    assert abs(dW.mean()) < 4 * np.sqrt(0.05 / dW.size)


def test_truncated_increments():
    h = 0.01
    bound = float(truncation_bound(h))
    np.testing.assert_allclose(bound, np.sqrt(4 * abs(np.log(h))) * np.sqrt(h), rtol=1e-14)
    dW = np.asarray(increments(jax.random.key(0), 0, (20000, 1), jnp.asarray(h), truncate=2.0))
    assert np.abs(dW).max() <= bound + 1e-15
    # 4.3σ: the clip hardly changes the variance.
    assert abs(dW.var() / h - 1) < 0.05


# ------------------------------------------------------- declarations
def test_schemes_declare_orders_and_calculus():
    assert set(SCHEMES) >= {"euler_maruyama", "heun", "milstein"}
    assert (EulerMaruyama.strong_order, EulerMaruyama.weak_order) == (0.5, 1.0)
    assert (Milstein.strong_order, Heun.strong_order) == (1.0, 0.5)
    assert EulerMaruyama.calculus == Milstein.calculus == "ito"
    assert Heun.calculus == "stratonovich"
    for cls in (EulerMaruyama, Heun, Milstein):
        assert not cls.implicit


def test_deterministic_step_is_explicit_formula():
    # One step of each scheme on dx = (J − R)x dt (no noise), checked by hand.
    sys = mass_spring(c=0.5)
    x, h = jnp.array([1.0, 2.0]), 0.1
    A = jnp.array([[0.0, 1.0], [-1.0, -0.5]])
    no_u = lambda t, z: jnp.zeros(1)
    dW = jnp.zeros(0)
    em, _ = EulerMaruyama().step(sys, 0.0, h, x, dW, no_u)
    heun, _ = Heun().step(sys, 0.0, h, x, dW, no_u)
    np.testing.assert_allclose(em, x + h * A @ x, rtol=1e-14)
    np.testing.assert_allclose(heun, x + h * A @ x + 0.5 * h**2 * A @ A @ x, rtol=1e-14)
