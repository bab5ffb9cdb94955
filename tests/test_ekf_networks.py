"""The EKF transition likelihood for network models (issue 18, item 1): the
batched moments of sphnn.nn.moments against the solve-based prediction and the
exact Ornstein–Uhlenbeck law, and the default loss of stochastic models
learning the noisy pendulum."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.scipy.linalg import expm

import sphnn
from sphnn import nn
from sphnn.nn.likelihood import predict
from sphnn.nn.moments import transition_moments


class LinearSDE(eqx.Module):
    """dX = A X dt + S dW (additive noise): the exact law is known."""

    A: jax.Array
    S: jax.Array
    is_stochastic = True

    def drift(self, t, x):
        return self.A @ x

    def diffusion(self, t, x):
        return self.S


def exact_ou(A, S, x, h):
    n = A.shape[0]
    Q = S @ S.T
    # Van Loan: exp([[-A, Q], [0, Aᵀ]] h) gives P = F₂₂ᵀ F₁₂
    M = jnp.block([[-A, Q], [jnp.zeros((n, n)), A.T]]) * h
    F = expm(M)
    Phi = F[n:, n:].T
    return Phi @ x, Phi @ F[:n, n:]


def test_batched_moments_match_predict_and_the_exact_law():
    model = nn.StochasticPHNN(2, width=8, key=jax.random.key(0), R_mask=[[0, 0], [0, 1]],
                              state_dependent_noise=True)
    x = jnp.array([[0.4, -0.7], [1.2, 0.3], [-0.5, 0.9]])
    t = jnp.array([0.0, 0.3, 1.0])
    h = jnp.array([0.05, 0.2, 0.5])
    m, P = transition_moments(model, t, x, h, substeps=4, jacobian="stages")
    m_ref, P_ref = eqx.filter_jit(jax.vmap(lambda a, b, c: predict(model, a, b, c, substeps=4)))(
        t, x, h)
    np.testing.assert_allclose(m, m_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(P, P_ref, rtol=1e-9, atol=1e-14)
    # the frozen-Jacobian covariance is O(Δt²)-relative close to the stage one
    m1, P1 = transition_moments(model, t, x, h, substeps=4, jacobian="start")
    np.testing.assert_allclose(m1, m, rtol=1e-12)
    rel = np.abs(np.asarray(P1 - P)).max((1, 2)) / np.abs(np.asarray(P)).max((1, 2))
    assert rel[0] < 0.01 and rel[2] > rel[0]
    # a linear drift with additive (degenerate) noise: both are the exact law
    lin = LinearSDE(jnp.array([[0.0, 1.0], [-1.0, -0.5]]), jnp.array([[0.0], [0.3]]))
    for jac in ("start", "stages"):
        m, P = transition_moments(lin, t, x, h, substeps=8, jacobian=jac)
        for i in range(3):
            m_ex, P_ex = exact_ou(lin.A, lin.S, x[i], h[i])
            np.testing.assert_allclose(m[i], m_ex, rtol=1e-6)
            np.testing.assert_allclose(P[i], P_ex, rtol=1e-5, atol=1e-14)
    assert float(P[0, 0, 0]) == pytest.approx(0.09 * 0.05**3 / 3, rel=0.05)  # q read via p
    with pytest.raises(ValueError, match="frozen=True needs jacobian='start'"):
        transition_moments(model, t, x, h, jacobian="stages", frozen=True)
    with pytest.raises(ValueError, match="needs a model with a diffusion"):
        transition_moments(nn.PHNN(2, width=4), t, x, h)


@pytest.mark.slow
def test_default_loss_learns_the_noisy_pendulum_unbiased():
    """The default of stochastic models (EKF likelihood) against the centred
    drift-diffusion loss on the same budget, at Δt = 0.1 where the Euler
    residual's bias shows."""
    pend = sphnn.systems.pendulum(c=0.5, sigma=0.3)
    x0 = jax.random.uniform(jax.random.key(0), (60, 2), minval=-1.5, maxval=1.5)
    traj = sphnn.simulate(pend, x0, 12.0, 0.01, key=jax.random.key(1), save_every=10,
                          progress=False)
    data = nn.Dataset(jnp.broadcast_to(traj.t, traj.x.shape[:2]), traj.x)
    states = np.asarray(traj.x).reshape(-1, 2)[::7]
    res = {}
    for name, loss in (("ekf", nn.default_loss(nn.StochasticPHNN(2, width=4))),
                       ("dd", nn.drift_diffusion_loss(1.0, 1e-5, centred=True))):
        model = nn.StochasticPHNN(2, width=16, R_mask=[[0, 0], [0, 1]], key=jax.random.key(2),
                                  hamiltonian=nn.Separable(kinetic="quadratic"))
        fit = nn.fit(model, data, loss, steps=500, batch_size=2048, lr=1e-2, progress=False)
        sig = nn.diffusion_error(fit.model, pend, states)["std_learned"]
        res[name] = (sig[1], nn.drift_error(fit.model, pend, states)["rel_error"],
                     float(fit.model.R_matrix()[1, 1]))
    s, drift, c = res["ekf"]
    print(res)
    assert abs(s / 0.3 - 1) < 0.05 and abs(c / 0.5 - 1) < 0.1 and drift < 0.08, res
    assert drift < res["dd"][1], res  # the Euler residual's bias
