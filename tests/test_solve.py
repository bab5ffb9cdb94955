"""The pure solver core: equality with simulate, gradients, memory, feedback
semantics of control drivers, sampled-data control, training by simulation."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sphnn
from helpers import assert_order
from sphnn import nn
from sphnn.systems import mass_spring


def oscillator(theta):
    """Damped oscillator with noise on p and a force port; θ = (k, c, σ)."""
    k, c, s = theta
    H = lambda x: 0.5 * (x[1] ** 2 + k * x[0] ** 2)
    R = jnp.diag(jnp.stack([0.0 * c, c]))
    noise = jnp.stack([jnp.zeros(()), s])[:, None]
    return sphnn.PHS(H, sphnn.canonical_J(1), R=R, G=jnp.array([[0.0], [1.0]]), noise=noise)


class Gain(eqx.Module):
    """``u = −g p + 0.3 sin 2t``: a feedback with a parameter."""

    g: jax.Array

    def __call__(self, t, x):
        return -self.g * x[1:2] + 0.3 * jnp.sin(2 * t)


@pytest.mark.parametrize("scheme", ["euler_maruyama", "midpoint"])
def test_simulate_equals_solve(scheme):
    sys = mass_spring(c=0.3, sigma=0.2)
    kw = dict(key=jax.random.key(5), n_paths=4, scheme=scheme, save_every=5,
              control=lambda t, x: jnp.sin(t) - 0.5 * x[1:2])
    tr = sphnn.simulate(sys, jnp.array([1.0, 0.0]), 1.0, 0.02, **kw)
    sol = sphnn.solve(sys, jnp.array([1.0, 0.0]), 1.0, 0.02, **kw)
    np.testing.assert_array_equal(np.asarray(tr.x), np.asarray(sol.x))
    np.testing.assert_array_equal(np.asarray(tr.dW), np.asarray(sol.dW))
    np.testing.assert_array_equal(np.asarray(tr.u), np.asarray(sol.u))
    if sol.balance is not None:
        for k, v in sol.balance.items():
            np.testing.assert_array_equal(np.asarray(tr.balance[k]), np.asarray(v))
    assert np.all(np.asarray(sol.status) == 0) and np.all(np.asarray(sol.first_bad_step) == -1)


def test_solve_jit_vmap():
    sys = mass_spring(c=0.3, sigma=0.2)
    f = jax.jit(lambda x0, key: sphnn.solve(sys, x0, 1.0, 0.01, key=key, n_paths=3).x)
    keys = jax.random.split(jax.random.key(0), 2)
    batched = jax.vmap(f, in_axes=(None, 0))(jnp.array([1.0, 0.0]), keys)
    assert batched.shape == (2, 3, 101, 2)
    np.testing.assert_allclose(batched[1], f(jnp.array([1.0, 0.0]), keys[1]), atol=1e-14)


@pytest.mark.parametrize("scheme", ["euler_maruyama", "heun", "midpoint", "gauss2"])
def test_gradients_match_finite_differences(scheme):
    """d/dθ of a Monte Carlo loss w.r.t. system parameters, the controller's gain
    and x0, against central differences on the same Brownian increments."""
    key = jax.random.key(1)
    x0 = jnp.array([1.0, -0.5])

    def loss(theta, gain, x0):
        sol = sphnn.solve(oscillator(theta), x0, 1.0, 0.05, key=key, n_paths=4,
                          scheme=scheme, control=gain, save_every=4)
        return jnp.mean(jnp.sum(sol.x[:, -1] ** 2, -1)) + 0.1 * jnp.mean(sol.x[:, :, 0])

    theta, gain = jnp.array([1.2, 0.3, 0.2]), Gain(jnp.array(0.4))
    g_theta, g_gain, g_x0 = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))(theta, gain, x0)
    f = jax.jit(loss)
    eps = 1e-5

    def central(fun, v):
        return np.array([(fun(v.at[i].add(eps)) - fun(v.at[i].add(-eps))) / (2 * eps)
                         for i in range(v.shape[0])])

    fd_theta = central(lambda v: f(v, gain, x0), theta)
    fd_x0 = central(lambda v: f(theta, gain, v), x0)
    fd_gain = (f(theta, Gain(gain.g + eps), x0) - f(theta, Gain(gain.g - eps), x0)) / (2 * eps)
    for got, want in ((g_theta, fd_theta), (g_x0, fd_x0), (g_gain.g, fd_gain)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("adjoint", ["checkpointed", "direct"])
def test_increments_drawn_in_blocks_are_the_per_step_ones(adjoint, monkeypatch):
    """A small system's increments are drawn several steps at a time: the same numbers
    (each from fold_in(key, k)), so the same paths, increments and gradients as one
    draw a step."""
    import importlib
    core = importlib.import_module("sphnn.solve")
    assert core._block_size(4, 1, 12) == 12 and core._block_size(4, 1, 7) == 7
    assert core._block_size(4, 1, 3) == 1  # too few steps to repay a second loop
    assert core._block_size(64, 10**4, 500) == 1  # a large state: one draw a step
    assert core._block_size(64, 1000, 400) == 16  # the budget's 16 steps divide 400
    assert core._block_size(64, 1000, 500) == 10  # the largest divisor within the budget

    def run(theta):
        return sphnn.solve(oscillator(theta), jnp.array([1.0, -0.5]), 1.2, 0.05,
                           key=jax.random.key(2), n_paths=4, save_every=12,
                           control=Gain(jnp.array(0.4)), adjoint=adjoint)

    loss = lambda theta: jnp.mean(run(theta).x[:, -1] ** 2)
    theta = jnp.array([1.2, 0.3, 0.2])
    blocked, g_blocked = run(theta), jax.grad(loss)(theta)
    monkeypatch.setattr(core, "BLOCK_ELEMENTS", 0)  # one draw a step
    single, g_single = run(theta), jax.grad(loss)(theta)
    np.testing.assert_allclose(blocked.x, single.x, rtol=0, atol=1e-15)
    np.testing.assert_allclose(blocked.dW, single.dW, rtol=0, atol=1e-15)
    np.testing.assert_allclose(g_blocked, g_single, rtol=1e-13, atol=1e-15)
    assert np.abs(np.asarray(blocked.dW)).max() > 0.1  # the noise is there


def test_ou_pathwise_gradient_of_the_mean():
    """dX = −θX dt + σ dW: d E[X_T]/dθ = −T x₀ e^{−θT}; Euler–Maruyama's own mean
    is x₀(1 − θh)^N. The pathwise (forward-mode) derivative averaged over paths
    is checked against both within 4 standard errors."""
    T, h, x0, s, P = 1.0, 2e-3, 1.5, 0.5, 4000

    def mean_xT(theta):
        sys = sphnn.PHS(lambda x: 0.5 * jnp.sum(x**2), jnp.zeros((1, 1)),
                        R=theta * jnp.eye(1), noise=s * jnp.eye(1))
        sol = sphnn.solve(sys, jnp.array([x0]), T, h, key=jax.random.key(2), n_paths=P,
                          save_every=500, adjoint="direct")  # forward mode: no custom VJP
        return sol.x[:, -1, 0]

    theta = 0.7
    per_path = jax.jit(jax.jacfwd(mean_xT))(theta)
    est, se = float(per_path.mean()), float(per_path.std() / np.sqrt(P))
    N = round(T / h)
    em_exact = -N * h * x0 * (1 - theta * h) ** (N - 1)
    exact = -T * x0 * np.exp(-theta * T)
    assert abs(est - em_exact) < 4 * se, (est, em_exact, se)
    assert abs(est - exact) < 4 * se + abs(em_exact - exact) and abs(em_exact - exact) < 1e-3


def test_checkpointed_reverse_pass_memory():
    """10⁴ steps: the recursive adjoint's reverse pass needs ≤ 10× the forward
    pass's memory, the two-level one O(√steps) carries; without checkpointing
    it holds every step (a nonlinear system: its steps' linearisations need the
    states)."""
    sys = sphnn.systems.duffing(sigma=0.2)
    x0 = jnp.ones((64, 2))

    def loss(x0, adjoint):
        sol = sphnn.solve(sys, x0, 100.0, 0.01, key=jax.random.key(0), save_every=10_000,
                          keep_increments=False, adjoint=adjoint)
        return jnp.sum(sol.x[:, -1] ** 2)

    def mem(f):
        m = jax.jit(f).lower(x0).compile().memory_analysis()
        return m.temp_size_in_bytes + m.output_size_in_bytes

    fwd = mem(lambda x: loss(x, "checkpointed"))
    rec = mem(jax.grad(lambda x: loss(x, "recursive")))
    ckpt = mem(jax.grad(lambda x: loss(x, "checkpointed")))
    direct = mem(jax.grad(lambda x: loss(x, "direct")))
    assert rec <= 10 * fwd, (fwd, rec)
    assert ckpt <= 40 * fwd and direct > 20 * ckpt, (fwd, ckpt, direct)
    # the gradients agree
    g = [jax.jit(jax.grad(lambda x, a=a: loss(x, a)))(x0) for a in ("recursive", "direct")]
    np.testing.assert_allclose(np.asarray(g[0]), np.asarray(g[1]), rtol=1e-7)


@pytest.mark.parametrize("scheme", ["euler_maruyama", "milstein", "heun", "midpoint"])
def test_control_driver_with_feedback_closed_form(scheme):
    """dX = −X ∘ dZ^C, Z^C = t + 0.8 W (a Stratonovich control driver with the
    feedback u(x) = −x): X_t = x₀ exp(−t − 0.8 W_t), E[X₁] = x₀ e^{−1 + 0.32}."""
    sys = sphnn.PHS(lambda x: 0.5 * jnp.sum(x**2), jnp.zeros((1, 1)), G=jnp.eye(1),
                    control_noise=0.8)
    P, x0 = 20_000, 1.0
    tr = sphnn.solve(sys, jnp.array([x0]), 1.0, 0.01, key=jax.random.key(3), n_paths=P,
                     scheme=scheme, control=lambda t, x: -x, save_every=100)
    xT = np.asarray(tr.x[:, -1, 0])
    exact = x0 * np.exp(-1.0 + 0.5 * 0.64)
    se = xT.std() / np.sqrt(P)
    # 4 standard errors plus the schemes' weak error O(h) (≈ 0.5 % here)
    assert abs(xT.mean() - exact) < 4 * se + 0.006, (scheme, xT.mean(), exact, se)


def test_zero_order_hold():
    """Sampled-data control: u(t_j, x_j) held over [t_j, t_j + Δ)."""
    sys = mass_spring(c=0.1)
    ctrl = lambda t, x: -2.0 * x[0:1]
    x0 = jnp.array([1.0, 0.0])
    cont = sphnn.solve(sys, x0, 2.0, 0.01, control=ctrl)
    same = sphnn.solve(sys, x0, 2.0, 0.01, control=ctrl, control_period=0.01)
    np.testing.assert_allclose(np.asarray(same.x), np.asarray(cont.x), rtol=0, atol=1e-15)
    held = sphnn.solve(sys, x0, 2.0, 0.01, control=ctrl, control_period=0.1)
    # the same recursion by hand: EM with u frozen at the last sample
    x, xs, us = np.array([1.0, 0.0]), [], []
    for k in range(200):
        if k % 10 == 0:
            u = -2.0 * x[0]
        us.append(u)
        x = x + 0.01 * np.array([x[1], -x[0] - 0.1 * x[1] + u])
        xs.append(x)
    np.testing.assert_allclose(np.asarray(held.x[0, 1:]), np.array(xs), atol=1e-13)
    np.testing.assert_allclose(np.asarray(held.u[0, :-1, 0]), np.array(us), atol=1e-13)
    assert float(jnp.max(jnp.abs(held.x - cont.x))) > 1e-3
    with pytest.raises(ValueError, match="control_period must be a positive multiple of dt"):
        sphnn.solve(sys, x0, 2.0, 0.01, control=ctrl, control_period=0.015)


def test_status_codes():
    blow = sphnn.PHS(lambda x: -0.25 * jnp.sum(x**4), jnp.zeros((1, 1)), R=jnp.eye(1))
    sol = sphnn.solve(blow, jnp.array([[0.1], [3.0]]), 5.0, 0.1)
    assert list(np.asarray(sol.status)) == [0, 1]
    assert int(sol.first_bad_step[0]) == -1 and int(sol.first_bad_step[1]) > 0
    tight = sphnn.schemes.Midpoint(max_steps=1)
    sol = sphnn.solve(mass_spring(c=0.1), jnp.array([3.0, 1.0]), 0.5, 0.1, scheme=tight)
    assert int(sol.status[0]) == 2 and int(sol.first_bad_step[0]) == 0
    with pytest.raises(sphnn.SimulationError, match="did not converge at step 0"):
        sphnn.simulate(mass_spring(c=0.1), jnp.array([3.0, 1.0]), 0.5, 0.1, scheme=tight)


@pytest.mark.parametrize("scheme", ["euler_maruyama", "heun", "midpoint"])
def test_first_bad_step_is_the_same_when_checked_per_interval(scheme):
    # With save_every > 1 the state is checked once per interval and an interval that
    # ends non-finite is replayed: the first bad step must be the per-step one.
    blow = sphnn.PHS(lambda x: -0.25 * jnp.sum(x**4), jnp.zeros((1, 1)), R=jnp.eye(1),
                     noise=0.05 * jnp.eye(1))
    x0 = jnp.array([[0.1], [3.0], [2.0], [1.5], [1.0]])
    kw = dict(key=jax.random.key(1), scheme=scheme)
    each = sphnn.solve(blow, x0, 2.0, 0.01, **kw)
    bad = np.asarray(each.first_bad_step)
    assert bad[0] == -1 and np.all(bad[1:] > 0) and len(set(bad[1:])) == 4
    for every, adjoint in ((25, "checkpointed"), (50, "direct"), (200, "recursive")):
        sol = sphnn.solve(blow, x0, 2.0, 0.01, save_every=every, adjoint=adjoint, **kw)
        np.testing.assert_array_equal(np.asarray(sol.first_bad_step), bad)
        np.testing.assert_array_equal(np.asarray(sol.status), np.asarray(each.status))
    with pytest.raises(sphnn.SimulationError, match=f"at step {bad[1]} .* on path 1"):
        sphnn.simulate(blow, x0, 2.0, 0.01, save_every=25, **kw)


def test_rk4_scheme_order_and_refusal():
    sys = mass_spring(c=0.2)
    errs = []
    for h in (0.2, 0.1, 0.05):
        x = sphnn.solve(sys, jnp.array([1.0, 0.0]), 4.0, h, scheme="rk4").x[0, -1]
        ref = sphnn.solve(sys, jnp.array([1.0, 0.0]), 4.0, h / 8, scheme="rk4").x[0, -1]
        errs.append(float(jnp.linalg.norm(x - ref)))
    assert_order([0.2, 0.1, 0.05], errs, 4.0, 0.3)
    with pytest.raises(ValueError, match="'rk4' is an ODE method"):
        sphnn.solve(mass_spring(sigma=0.1), jnp.array([1.0, 0.0]), 1.0, 0.1, scheme="rk4",
                    key=jax.random.key(0))


class Oscillator(eqx.Module):
    """A two-parameter model of the damped spring: what training by simulation fits."""

    log_c: jax.Array
    log_s: jax.Array

    def as_system(self):
        c, s = jnp.exp(self.log_c), jnp.exp(self.log_s)
        return sphnn.PHS(lambda x: 0.5 * jnp.sum(x**2), sphnn.canonical_J(1),
                         R=jnp.diag(jnp.stack([0.0 * c, c])),
                         noise=jnp.stack([0.0 * s, s])[:, None])

    @property
    def is_stochastic(self):
        return True

    def drift(self, t, x):
        return self.as_system().drift(t, x)

    def diffusion(self, t, x):
        return self.as_system().diffusion(t, x)


def test_rollout_loss_recovers_damping_and_noise_at_coarse_sampling():
    """Δt = 0.5, c = 0.3, σ = 0.3: simulated moment matching through solve
    recovers both within 10 %."""
    true = mass_spring(c=0.3, sigma=0.3)
    data = nn.generate(true, 64, 20.0, 0.5, key=jax.random.key(4), substeps=50,
                       scheme="heun")
    model = Oscillator(jnp.log(jnp.array(0.1)), jnp.log(jnp.array(0.1)))
    loss = nn.rollout_loss(period=1.0, n_windows=64, substeps=10, n_paths=128)
    res = nn.fit(model, data, loss, steps=300, lr=0.05, batch_size=64, progress=False)
    c, s = float(jnp.exp(res.model.log_c)), float(jnp.exp(res.model.log_s))
    assert abs(c - 0.3) < 0.03 and abs(s - 0.3) < 0.03, (c, s)


@pytest.mark.slow  # a whole CLI training run; run by hand
def test_cli_train_with_rollout_loss(tmp_path):
    """`sphnn train --loss rollout`: the PHNN trained by multiple shooting through
    solve; the training loss falls at least 5-fold."""
    import json

    from typer.testing import CliRunner

    from sphnn.cli import app

    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["train", "--system", "mass_spring", "--set", "c=0.3",
                                   "--model", "phnn", "--loss", "rollout", "--steps", "60",
                                   "--n-traj", "4", "--n-test", "2", "--t1", "5", "--x64",
                                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    cfg = json.loads((out / "config.json").read_text())
    assert "rollout" in json.dumps(cfg)
    hist = json.loads((out / "history.json").read_text())
    losses = hist["train_loss"] if isinstance(hist, dict) else [h["train_loss"] for h in hist]
    assert losses[-1] < losses[0] / 5, (losses[0], losses[-1])
