"""Learning stochastic pHNNs at coarse sampling, and the paper's remaining guidelines:
transition likelihoods (local linearisation, Strang splitting), the filter for
partial noisy observations, the adaptive coisotropy constraint, the monotone
MSP check and SE-SNN stochastic layers."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sphnn
from sphnn import nn
from sphnn.nn.likelihood import predict
from sphnn.nn.splitting import expm, linear_transition
from sphnn.systems import mass_spring, stochastic_rotation


class Oscillator(eqx.Module):
    """The damped spring ``dq = p dt, dp = (−q − c p) dt + σ dW`` with unknown
    damping c and noise σ (log-parametrised)."""

    log_c: jax.Array
    log_s: jax.Array
    is_stochastic = True
    state_dim = 2

    def hamiltonian(self, x):
        return 0.5 * jnp.sum(x**2)

    def drift(self, t, x):
        return jnp.stack([x[1], -x[0] - jnp.exp(self.log_c) * x[1]])

    def diffusion(self, t, x):
        return jnp.stack([0.0 * self.log_s, jnp.exp(self.log_s)])[:, None]

    def as_system(self):
        return sphnn.PHS(self.hamiltonian, sphnn.canonical_J(1),
                         R=jnp.diag(jnp.stack([0.0 * self.log_c, jnp.exp(self.log_c)])),
                         noise=self.diffusion(0.0, None), validate=False)


def _start():
    return Oscillator(jnp.log(jnp.array(0.1)), jnp.log(jnp.array(0.1)))


@pytest.fixture(scope="module")
def coarse_data():
    """c = 0.3, σ = 0.1 sampled at Δt = 0.1 (Heun, 10 inner steps), 16 paths of 20 s
    from x0 ~ U[−3, 3]²: about 3200 transitions, so the sampling error of ĉ is
    ≈ σ/√∫p² dt ≈ 0.007 and that of σ̂ ≈ 1 %."""
    return nn.generate(mass_spring(c=0.3, sigma=0.1), 16, 20.0, 0.1, key=jax.random.key(4),
                       substeps=10, scheme="heun", x0=nn.uniform(-3.0, 3.0))


def test_moments_are_exact_for_the_linear_oscillator():
    """The moment equations through solve (RK4) against the closed form by Van
    Loan's matrix exponential, at Δt = 0.5."""
    model = Oscillator(jnp.log(jnp.array(0.3)), jnp.log(jnp.array(0.4)))
    x = jnp.array([1.0, -0.5])
    m, P = predict(model, 0.0, x, 0.5, substeps=8)
    A = jnp.array([[0.0, 1.0], [-1.0, -0.3]])
    eA, c, Om = linear_transition(A, jnp.zeros(2), jnp.diag(jnp.array([0.0, 0.16])), 0.5)
    np.testing.assert_allclose(m, eA @ x + c, atol=1e-6)
    np.testing.assert_allclose(P, Om, atol=1e-6)
    np.testing.assert_allclose(expm(A * 3.0), jax.scipy.linalg.expm(A * 3.0), atol=1e-12)


@pytest.mark.parametrize("name", ["ekf", "split"])
def test_transition_likelihoods_recover_c_and_sigma_at_coarse_sampling(coarse_data, name):
    """Δt = 0.1: c within 8 % and σ within 4 % (about 3 sampling standard
    errors; the one-step Euler losses are biased by ≈ 15 % in c here, see
    docs/coarse_sampling.md)."""
    loss = nn.LOSSES[name]()
    res = nn.fit(_start(), coarse_data, loss, steps=100, lr=0.1, batch_size=4096,
                 progress=False)
    c, s = float(jnp.exp(res.model.log_c)), float(jnp.exp(res.model.log_s))
    assert abs(c - 0.3) < 0.024 and abs(s - 0.1) < 0.004, (name, c, s)


def test_filter_recovers_c_and_sigma_from_noisy_positions_alone():
    """Only q observed, with measurement noise 0.02, at Δt = 0.1 (c = 0.3, σ = 0.1,
    32 paths of 20 s): the extended-Kalman-filter likelihood over whole paths
    recovers c and σ within 10 %. The Cramér–Rao standard errors of this design
    (the inverse Hessian of the exact q-only likelihood) are 2.2 % for c and
    2.8 % for σ, so 10 % is ≈ 4 standard errors. Measured with the (data,
    measurement) keys (5, 6), (7, 8), (9, 10): c +1.7, −2.6, +0.1 %;
    σ −0.5, +5.1, +1.4 %. (With σ = 0.3 the
    standard error of c is 6 %: 10 % would be 1.7 of them, a test passed by luck;
    see docs/coarse_sampling.md.)"""
    data = nn.generate(mass_spring(c=0.3, sigma=0.1), 32, 20.0, 0.1, key=jax.random.key(5),
                       substeps=10, scheme="heun", x0=nn.uniform(-3.0, 3.0))
    q_only = nn.observed_only(data, [0], 0.02, key=jax.random.key(6))
    assert float(jnp.max(jnp.abs(q_only.x[..., 1]))) == 0.0
    # windows of (almost) whole paths: every restart of the filter from its broad
    # prior throws away what the path told about p
    loss = nn.kalman_filter_loss([0], 0.02, period=19.9, n_windows=32, substeps=1)
    start = Oscillator(jnp.log(jnp.array(0.15)), jnp.log(jnp.array(0.2)))
    res = nn.fit(start, q_only, loss, steps=100, lr=0.1, batch_size=64, progress=False)
    c, s = float(jnp.exp(res.model.log_c)), float(jnp.exp(res.model.log_s))
    assert abs(c - 0.3) < 0.03 and abs(s - 0.1) < 0.01, (c, s)


def test_adaptive_coisotropy_drives_the_residual_below_tolerance():
    """A StochasticPHNN with a state-dependent Σ on the stochastic rotation: its
    initial Σ is far from coisotropic (relative residual 0.71); one round of
    the augmented Lagrangian (λ = 0) leaves it at 0.080, above the tolerance
    0.03; after the multiplier update the second round brings it to 0.026
    (a longer run with tol = 0.02 goes on: μ ← 10μ, then 0.014)."""
    true = stochastic_rotation(c=0.5)
    data = nn.generate(true, 4, 2.0, 0.05, key=jax.random.key(7), substeps=5, scheme="heun")
    model = nn.StochasticPHNN(2, width=8, depth=1, state_dependent_noise=True, damping=None,
                              init_noise=0.3, key=jax.random.key(8))
    loss = nn.drift_diffusion_loss(1.0, centred=True)
    states = data.x.reshape(-1, 2)
    before = nn.coisotropy_residual(model, states)
    out = nn.fit_coisotropic(model, data, loss, tol=0.03, outer=4, inner_steps=30,
                             mu0=10.0, lr=3e-2, batch_size=1024, progress=False)
    assert before > 0.3, before
    assert out.converged and out.residual[-1] < 0.03, out.residual
    assert len(out.residual) >= 2 and out.residual[0] > 0.03, out.residual  # λ had to adapt
    assert out.lam[-1] > 0.0
    assert out.residual[-1] == pytest.approx(nn.coisotropy_residual(out.model, states))


def test_generator_penalty_is_the_ito_generator_minus_supply():
    """For the damped spring, L H − uᵀy = −c p² + σ²/2 (no input)."""
    model = Oscillator(jnp.log(jnp.array(0.3)), jnp.log(jnp.array(0.4)))
    x = jnp.array([[1.0, 0.4], [0.5, -2.0]])
    d = nn.guidelines.generator_discrepancy(model, jnp.zeros(2), x)
    np.testing.assert_allclose(d, -0.3 * x[:, 1] ** 2 + 0.08, atol=1e-12)
    batch = nn.Batch(t=jnp.zeros(2), x=x, x_next=x, dt=jnp.ones(2))
    assert float(nn.generator_penalty(2.0)(model, batch)) == pytest.approx(
        2.0 * float(jnp.mean(d**2)))
    # one-sided: only the state where the noise out-injects the damping (p = 0.4)
    assert d[0] > 0 > d[1]
    assert float(nn.generator_penalty(1.0, one_sided=True)(model, batch)) == pytest.approx(
        float(jnp.mean(jnp.maximum(d, 0) ** 2)))


def test_monotone_msp_flags_ito_rotation_and_passes_a_dissipative_model():
    """The coisotropic rotation read in Itô injects c²|x|²/2: E V_t rises, flagged
    (on all 20 blocks). A dissipative coisotropic learned model (Stratonovich):
    E V_t falls on every block, passes."""
    x0 = jnp.array([1.0, 0.0])
    ito = stochastic_rotation(c=0.8, convention="ito")
    tr = sphnn.simulate(ito, x0, 2.0, 0.02, key=jax.random.key(0), n_paths=64)
    bad = sphnn.check_passivity(ito, tr, kind="msp-monotone")
    assert bad.holds is False and bad.details["n_rising_blocks"] >= 10, bad.verdict
    model = nn.StochasticPHNN(2, width=8, depth=1, coisotropic=True, init_damping=0.2,
                              init_noise=0.3, key=jax.random.key(1))
    sys = model.as_system()
    tr2 = sphnn.simulate(sys, jnp.array([1.5, 0.0]), 3.0, 0.02, key=jax.random.key(2),
                         n_paths=32, scheme="heun")
    good = sphnn.check_passivity(sys, tr2, kind="msp-monotone")
    assert good.holds is True, good.verdict


def test_stochastic_layers_are_reproducible_from_their_key():
    model = nn.StochasticPHNN(2, width=8, depth=2, state_dependent_noise=True,
                              stochastic_layers=True, key=jax.random.key(3))
    from sphnn.nn.stochastic_layers import resample

    x = jnp.array([0.3, -0.7])
    a = resample(model, jax.random.key(11))
    b = resample(model, jax.random.key(11))
    c = resample(model, jax.random.key(12))
    Ha, Hb, Hc = (float(m.hamiltonian(x)) for m in (a, b, c))
    assert Ha == Hb and Ha != Hc
    np.testing.assert_array_equal(a.diffusion(0.0, x), b.diffusion(0.0, x))
    assert not np.allclose(a.diffusion(0.0, x), c.diffusion(0.0, x), rtol=0, atol=1e-12)
    mean = float(model.hamiltonian(x))  # no key: the mean network
    assert mean == float(resample(a, None).hamiltonian(x))
    assert model.config()["stochastic_layers"] is True
