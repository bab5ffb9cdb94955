"""sphnn.control: controllers, closed loops, the stochastic compensation, Lyapunov
verification in expectation, tuning, sampled-data energy, the ball-and-beam and the CLI."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import solve_continuous_are, solve_continuous_lyapunov, solve_discrete_lyapunov
from typer.testing import CliRunner

import sphnn
from helpers import assert_mc_close
from sphnn import control, systems
from sphnn.cli import app
from sphnn.control.sampled import sampling_energy
from sphnn.control.tuning import expected_cost, scaled_gain, tune_cmaes, tune_gradient

C0, K_INJ, SIG = 0.1, 0.4, 0.3
GAMMA = C0 + K_INJ


def _noisy_spring():
    sys = systems.mass_spring(c=C0, sigma=SIG)
    return sys, control.damping_injection(sys, K_INJ)


def _states(n, k=32, scale=1.0, seed=0):
    return scale * jax.random.normal(jax.random.key(seed), (k, n))


def _same_drift(closed, sys, ctrl, xs, atol=1e-12):
    """The closed loop's drift is the plant's drift under the feedback."""
    a = jax.vmap(lambda x: closed.drift(0.0, x))(xs)
    b = jax.vmap(lambda x: sys.drift(0.0, x, ctrl(0.0, x)))(xs)
    np.testing.assert_allclose(a, b, atol=atol)


# ------------------------------------------------------------ damping injection
def test_damping_injection_closed_loop_is_the_sphs_with_added_damping():
    sys, ctrl = _noisy_spring()
    closed = control.closed_loop(sys, ctrl)
    np.testing.assert_allclose(closed.R, np.diag([0.0, GAMMA]), atol=1e-15)
    _same_drift(closed, sys, ctrl, _states(2), atol=1e-13)
    # a matrix gain with a skew part: the skew part goes into J
    two = sphnn.PHS(lambda x: 0.5 * x @ x, sphnn.canonical_J(2),
                    G=jnp.concatenate([jnp.zeros((2, 2)), jnp.eye(2)]))
    K = jnp.array([[1.0, 0.5], [-0.5, 2.0]])
    c2 = control.closed_loop(two, control.damping_injection(two, K))
    _same_drift(c2, two, lambda t, x: -K @ two.output(t, x), _states(4, 4))


def test_damping_injection_refuses_a_gain_that_is_not_psd():
    sys, _ = _noisy_spring()
    with pytest.raises(ValueError, match="positive semi-definite"):
        control.damping_injection(sys, -0.1)
    with pytest.raises(ValueError, match="gain must be"):
        control.damping_injection(sys, np.eye(3))


def test_damping_injection_stationary_energy_matches_the_lyapunov_equation():
    sys, ctrl = _noisy_spring()
    dt, P = 0.0025, 1000
    A = np.array([[0.0, 1.0], [-1.0, -GAMMA]])
    S = np.array([[0.0], [SIG]])
    EH_exact = 0.5 * np.trace(solve_continuous_lyapunov(A, -S @ S.T))  # σ²/(2γ)
    assert EH_exact == pytest.approx(SIG**2 / (2 * GAMMA), rel=1e-12)
    # Euler–Maruyama's own stationary law, x ← (I + A h) x + S ΔW: its O(h) bias
    Phi = np.eye(2) + A * dt
    EH_em = 0.5 * np.trace(solve_discrete_lyapunov(Phi, S @ S.T * dt))
    bias = abs(EH_em - EH_exact)
    assert bias / EH_exact < 0.01
    sol = sphnn.solve(sys, jnp.zeros(2), 30.0, dt, key=jax.random.key(3), n_paths=P,
                      control=ctrl, save_every=200, keep_increments=False)
    H = np.asarray(jax.vmap(jax.vmap(sys.hamiltonian))(sol.x))[:, np.asarray(sol.t) >= 10]
    _, se = assert_mc_close(H.mean(1), EH_em, z=3.5)  # one sample per path
    assert_mc_close(H.mean(1), EH_exact, z=3.5, bias=bias)
    assert se / EH_exact < 0.02  # the test can tell a 7 % error


def test_lyapunov_check_recovers_a_known_c_and_d():
    sys, ctrl = _noisy_spring()
    closed = control.closed_loop(sys, ctrl)
    # V = H + (γ/2) q p solves AᵀP + PA = −γP: LV = −γ V + σ²/2 exactly
    V = lambda x: closed.hamiltonian(x) + 0.5 * GAMMA * x[0] * x[1]
    region = (jnp.array([-2.0, -2.0]), jnp.array([2.0, 2.0]))
    rep = control.lyapunov_check(closed, V, region=region, key=jax.random.key(0),
                                 n_states=512, x0=jnp.array([1.5, 0.0]), t1=6.0, dt=0.01,
                                 n_paths=300, save_every=20)
    assert rep.c == pytest.approx(GAMMA, rel=1e-6)
    assert rep.d == pytest.approx(SIG**2 / 2, rel=1e-6)
    assert abs(rep.level - SIG**2 / (2 * GAMMA)) / (SIG**2 / (2 * GAMMA)) < 0.10
    assert rep.holds is True and "verified" in rep.verdict
    json.loads(rep.to_json())
    # a fixed c gives the least d for it
    rep2 = control.lyapunov_check(closed, V, region=region, key=jax.random.key(0), c=0.2,
                                  n_states=512)
    xs = control.lyapunov._sample_region(region, 512, jax.random.fold_in(jax.random.key(0), 0),
                                         jnp.float64)
    # LV + 0.2 V = σ²/2 − 0.3 V: largest at the smallest V
    assert rep2.d == pytest.approx(SIG**2 / 2 - 0.3 * float(jnp.min(jax.vmap(V)(xs))), rel=1e-9)


def test_fit_decrease_finds_exponential_stability_without_noise():
    V = np.array([1.0, 2.0, 0.5])
    c, d = control.fit_decrease(-3.0 * V, V)
    assert c == pytest.approx(3.0) and d == 0.0


def test_lyapunov_check_flags_a_violated_bound():
    sys = systems.mass_spring(c=0.0, sigma=0.5)  # undamped: E H grows like σ² t / 2
    closed = control.closed_loop(sys, control.damping_injection(sys, 0.0))
    rep = control.lyapunov_check(closed, None, states=_states(2, 64, 0.2), c=1.0,
                                 key=jax.random.key(1), x0=jnp.zeros(2), t1=5.0, dt=0.02,
                                 n_paths=300, save_every=25)
    # d/c = σ²/2 + max V on the small states; E H(X_t) = σ² t/2 = 0.625 at t = 5 passes it
    assert rep.level < 0.4
    assert rep.holds is False and "NOT verified" in rep.verdict


# ------------------------------------------------------------- energy shaping
def test_potential_shaping_moves_the_rest_point_and_its_closed_loop_has_storage_H_d():
    k, q_star, k_d = 1.0, 0.8, 3.0
    sys = systems.mass_spring(k=k, c=0.0)
    ctrl = control.potential_shaping(sys, lambda q: 0.5 * k_d * (q[0] - q_star) ** 2
                                     - 0.5 * k * q[0] ** 2, damping=1.0)
    closed = control.closed_loop(sys, ctrl)
    assert closed.hamiltonian is ctrl.H_d
    _same_drift(closed, sys, ctrl, _states(2))
    sol = sphnn.solve(sys, jnp.array([0.0, 0.0]), 20.0, 0.01, control=ctrl, save_every=2000)
    np.testing.assert_allclose(sol.x[0, -1], [q_star, 0.0], atol=1e-3)


def test_energy_shaping_refuses_a_failed_matching_condition():
    bb = systems.ball_and_beam()
    with pytest.raises(control.MatchingError, match="largest residual .* at x ="):
        control.potential_shaping(bb, lambda q: 2.0 * q[0] ** 2 + 0.5 * q[1] ** 2, 0.1)
    # shaping only the actuated beam angle matches
    ok = control.potential_shaping(bb, lambda q: 0.5 * q[1] ** 2, 0.1)
    assert float(jnp.max(jax.vmap(ok.matching_residual)(_states(4)))) < 1e-10


# -------------------------------------------------- stochastic compensation μ
def test_stochastic_compensation_is_damping_proportional_to_the_noise_injection():
    sys = systems.mass_spring(c=0.2, sigma=0.5)
    rho = 2.0
    mu = control.stochastic_compensation(sys, sys.hamiltonian, rho)
    s = 0.5**2 / 2  # ½ tr(ΣΣᵀ∇²H) = σ²/(2m)
    xs = _states(2, 8)
    y = jax.vmap(lambda x: sys.output(0.0, x))(xs)
    np.testing.assert_allclose(jax.vmap(lambda x: mu(0.0, x))(xs), -rho * s * y, rtol=1e-12)
    L = jax.vmap(lambda x: sphnn.generator(sys)(0.0, x, mu(0.0, x)))(xs)
    # L H = −∇HᵀR∇H + s (1 − ρ |y|²)
    expected = -0.2 * xs[:, 1] ** 2 + s * (1 - rho * jnp.sum(y**2, 1))
    np.testing.assert_allclose(L, expected, rtol=1e-10, atol=1e-12)
    quiet = control.stochastic_compensation(systems.mass_spring(), sys.hamiltonian, rho)
    assert float(jnp.abs(quiet(0.0, jnp.ones(2))).max()) == 0.0
    with pytest.raises(ValueError, match="rho"):
        control.stochastic_compensation(sys, sys.hamiltonian, -1.0)


def test_ida_plus_mu_closed_loop_has_the_added_damping_in_R():
    sys = systems.mass_spring(c=0.0, sigma=0.4)
    ida = control.potential_shaping(sys, lambda q: 0.5 * q[0] ** 2, 0.5)
    ctrl = ida + control.stochastic_compensation(sys, ida.H_d, 3.0)
    closed = control.closed_loop(sys, ctrl)
    _same_drift(closed, sys, ctrl, _states(2, 8))


# --------------------------------------------------------------------- LQR
def test_lqr_solves_the_riccati_equation_of_the_ball_and_beam_linearisation():
    bb = systems.ball_and_beam()
    K = control.lqr(bb)
    A, B, _, _ = control.linearise(bb)
    P = solve_continuous_are(A, B, np.eye(4), np.eye(1))
    np.testing.assert_allclose(K.P, P, rtol=1e-10)
    np.testing.assert_allclose(K.K, B.T @ P, rtol=1e-10)
    assert np.linalg.eigvals(A - B @ np.asarray(K.K)).real.max() < 0
    # the textbook linearisation: r̈ = −(M g / (M + J_b/R²)) θ, θ̈ = (−M g r + u) / (J + J_b)
    m_r = 0.05 + 2e-6 / 0.01**2
    assert A[2, 1] == pytest.approx(-0.05 * 9.81) and A[0, 2] == pytest.approx(1 / m_r)
    with pytest.raises(ValueError, match="Q must be"):
        control.lqr(bb, Q=np.eye(3))


# --------------------------------------------------------------- the system
def test_ball_and_beam_is_hauser_sastry_kokotovic():
    M, R, J, Jb, g = 0.05, 0.01, 0.02, 2e-6, 9.81
    bb = systems.get("ball_and_beam")
    assert dict(bb.params)["M"] == M and "ball_and_beam" in systems.REGISTRY
    xs = _states(4, 4, 0.5)
    r, th, pr, pth = xs.T
    rd, thd = pr / (M + Jb / R**2), pth / (J + Jb + M * r**2)
    f = jax.vmap(lambda x: bb.drift(0.0, x, jnp.array([0.3])))(xs)
    # (M + J_b/R²) r̈ = M r θ̇² − M g sin θ ;  d/dt[(J + J_b + M r²) θ̇] = −M g r cos θ + u
    np.testing.assert_allclose(f[:, 2], M * r * thd**2 - M * g * jnp.sin(th), rtol=1e-10)
    np.testing.assert_allclose(f[:, 3], -M * g * r * jnp.cos(th) + 0.3, rtol=1e-10)
    np.testing.assert_allclose(f[:, :2], jnp.stack([rd, thd], 1), rtol=1e-12)
    noisy = systems.get("ball_and_beam", sigma=0.1, sigma_r=0.2)
    np.testing.assert_allclose(noisy.noise[2:], np.diag([0.2, 0.1]))
    with pytest.raises(ValueError, match="M must be > 0"):
        systems.get("ball_and_beam", M=0.0)


# ----------------------------------------------------- sampled-data control
def test_sampling_energy_vanishes_for_continuous_control_and_grows_with_the_period():
    sys = systems.mass_spring()
    ctrl = control.damping_injection(sys, 1.0)
    energies = []
    for period in (0.01, 0.1, 0.3):
        sol = sphnn.solve(sys, jnp.array([1.0, 0.0]), 8.0, 0.01, control=ctrl,
                          control_period=period)
        E = np.asarray(sampling_energy(sys, sol, ctrl))
        # identity: supplied(held) = ∫ y β(x) dt + sampling energy (left-point sums)
        y, u, h = np.asarray(sol.y[0, :-1, 0]), np.asarray(sol.u[0, :-1, 0]), 0.01
        beta = -np.asarray(sol.y[0, :-1, 0])
        assert E[0, -1] == pytest.approx(np.sum(y * (u - beta)) * h, rel=1e-10, abs=1e-14)
        energies.append(E[0, -1])
    assert abs(energies[0]) < 1e-14 and 0 < energies[1] < energies[2]


# ------------------------------------------------------------------ tuning
def _small_cost():
    levels = [systems.mass_spring(sigma=0.3)]  # (the experiment tunes over four levels)
    x0 = jnp.stack([jnp.linspace(-1, 1, 4), jnp.zeros(4)], 1)
    return expected_cost(levels, x0, 2.0, 0.1, key=jax.random.key(0), save_every=4)


def _timid_start():
    ctrl = scaled_gain(control.lqr(systems.mass_spring()))
    return eqx.tree_at(lambda c: c.theta, ctrl, ctrl.theta - 2.0)  # a timid start: K·e^(−2)


def test_cmaes_tuning_reduces_the_expected_cost():
    cost, ctrl = _small_cost(), _timid_start()
    f0 = float(cost(ctrl))
    best, hist = tune_cmaes(cost, ctrl, lambda c: c.theta, key=jax.random.key(1),
                            generations=5, population=8, std_init=0.5)
    # the optimum (a long gradient run) is 0.892 f0
    assert hist["best"][-1] < 0.92 * f0 and float(cost(best)) == pytest.approx(hist["best"][-1])
    assert len(hist["wall_s"]) == 6 and all(np.diff(hist["wall_s"]) >= 0)


def test_gradient_tuning_through_solve_reduces_the_expected_cost():
    cost, ctrl = _small_cost(), _timid_start()
    f0 = float(cost(ctrl))
    best_g, hist_g = tune_gradient(cost, ctrl, lambda c: c.theta, steps=5, learning_rate=0.4)
    assert hist_g["best"][-1] < 0.92 * f0  # the optimum is 0.892 f0
    assert hist_g["best"][0] == pytest.approx(f0, rel=1e-12)


def test_cmaes_tunes_a_small_networks_weights_with_the_target_kept_at_rest():
    from sphnn.control.tuning import network_feedback, network_weights

    cost, base = _small_cost(), _timid_start()
    net = network_feedback(base, 2, 1, key=jax.random.key(5), width=4)
    zero, xs = jnp.zeros(2), _states(2, 8)
    # the output layer starts at zero: the network controller is the design itself
    np.testing.assert_array_equal(jax.vmap(lambda x: net(0.0, x))(xs),
                                  jax.vmap(lambda x: base(0.0, x))(xs))
    assert sum(a.size for a in network_weights(net)) == 3 * 4 + 5 * 1
    best, hist = tune_cmaes(cost, net, network_weights, key=jax.random.key(6), generations=6,
                            population=8, std_init=0.3)
    f0 = hist["best"][0]  # = the design's cost (the network starts at zero)
    assert hist["best"][-1] < 0.95 * f0, (hist["best"][-1], f0)
    np.testing.assert_array_equal(best(0.0, zero), base(0.0, zero))  # x* stays a rest point
    with pytest.raises(ValueError, match="x_scale"):
        network_feedback(base, 2, 1, key=jax.random.key(0), x_scale=jnp.array([1.0, 0.0]))


# ------------------------------------------------------- neural controller
def _neural():
    from sphnn.control.neural import gradient_field_controller

    sys = systems.mass_spring(c=0.05, sigma=0.2)
    base = control.lqr(systems.mass_spring(c=0.05))
    return sys, gradient_field_controller(sys, base, base.P, key=jax.random.key(0),
                                          kappa_max=2.0, width=8)


def test_neural_lyapunov_is_positive_definite_by_construction():
    from sphnn.control.neural import NeuralLyapunov

    sys, ctrl = _neural()
    V = ctrl.V
    assert float(V(jnp.zeros(2))) == 0.0
    assert float(jnp.min(jax.vmap(V)(_states(2, 64)))) > 0
    assert float(jnp.abs(ctrl.mu(0.0, jnp.zeros(2))).max()) == 0.0  # the target stays at rest
    kappa = jax.vmap(ctrl.kappa)(_states(2, 16))
    assert float(kappa.min()) >= 0 and float(kappa.max()) <= 2.0
    with pytest.raises(ValueError, match="positive definite"):
        NeuralLyapunov(-jnp.eye(2), key=jax.random.key(0))


def test_neural_compensation_gain_training_cuts_the_decrease_violation():
    # the cheap version: V = zᵀP₀z certifies, only the gain κ_θ of μ_θ learns
    from sphnn.control.neural import train_gradient_field

    sys, ctrl = _neural()
    trained, hist = train_gradient_field(ctrl, [sys], (-jnp.ones(2), jnp.ones(2)),
                                         key=jax.random.key(2), c=3.0, steps=30, batch=128,
                                         learning_rate=3e-2, train_V=False)
    # the history's first entry is the untrained controller's (step 0, before its update);
    # each entry is on a fresh batch of 128 states. Measured: violated at 98 % → 30 %.
    frac, loss = hist["violation_fraction"], hist["loss"]
    assert hist["step"][0] == 0 and frac[0] > 0.9 and frac[-1] < 0.45, frac
    assert loss[-1] < 0.5 * loss[0], loss
    assert eqx.tree_equal(trained.V, ctrl.V)  # V is kept


@pytest.mark.slow
def test_neural_training_lowers_the_decrease_loss():
    from sphnn.control.neural import decrease_loss, train_gradient_field

    sys, ctrl = _neural()
    region = (-jnp.ones(2), jnp.ones(2))
    xs = _states(2, 256, 0.5, seed=4)
    before = float(decrease_loss(ctrl, [sys], xs, c=3.0)[0])
    trained, hist = train_gradient_field(ctrl, [sys], region, key=jax.random.key(2), c=3.0,
                                         steps=30, batch=128, learning_rate=3e-2)
    assert float(decrease_loss(trained, [sys], xs, c=3.0)[0]) < 0.7 * before
    np.testing.assert_array_equal(trained.V.P0, ctrl.V.P0)  # P₀ is not trained


# -------------------------------------------------------------------- CLI
def test_cli_control_writes_config_metrics_and_figures(tmp_path):
    runner = CliRunner()
    out = tmp_path / "run"
    args = ["control", "mass_spring", "--controller", "damping", "--set", "c=0.1",
            "--set", "gain=0.5", "--sigma", "0.2", "--paths", "40", "--t1", "2", "--dt", "0.01",
            "--seed", "1", "--out", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    config = json.loads((out / "config.json").read_text())
    metrics = json.loads((out / "metrics.json").read_text())
    assert "target set" not in config and config["target_set"].startswith("|q − q*|")
    for k in ("success_rate", "expected_V_final", "expected_V_bound", "c", "d",
              "control_effort"):
        assert np.isfinite(metrics[k]), k
    assert metrics["expected_V_final"] <= metrics["expected_V_bound"] * 1.01
    assert sorted(p.name for p in (out / "figures").glob("*.png")) == [
        "control.png", "expected_V.png", "sample_paths.png"]
    again = runner.invoke(app, args)  # never overwrite silently
    assert again.exit_code == 2 and "--force" in again.output
    refused = runner.invoke(app, ["control", "ball_and_beam", "--controller", "ida",
                                  "--out", str(tmp_path / "ida")])
    assert refused.exit_code == 2 and "matching condition" in refused.output


def test_damping_injection_is_refused_where_h_has_no_minimum_at_the_target():
    from sphnn.control.run import build_controller

    # gravity makes the ball-and-beam's H indefinite at the upright target
    with pytest.raises(ValueError, match=r"no strict minimum.*smallest eigenvalue"):
        build_controller("ball_and_beam", "damping", {}, 0.0, {}, key=jax.random.key(0))
    ctrl, V, x_star, _ = build_controller("mass_spring", "damping", {}, 0.1, {},
                                          key=jax.random.key(0))
    assert float(V(x_star)) == pytest.approx(0.0, abs=1e-12)
