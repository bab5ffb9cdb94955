"""Parts with ports: inputs in data, excitation, learned parts composed into networks."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.scipy.linalg import expm

import sphnn
from sphnn import nn
from sphnn.experiments.compositional import network_initial, oscillator


def _A_B(k=1.0, m=1.0, c=0.3):
    return np.array([[0.0, 1 / m], [-k, -c / m]]), np.array([0.0, 1.0])


def test_excited_data_records_inputs_and_matches_the_exact_zoh_response():
    sys = oscillator(sigma=0.0)
    exc = nn.Steps(amplitude=1.0, hold=0.5)
    data = nn.generate(sys, 3, 5.0, 0.1, key=jax.random.key(0), excitation=exc)
    assert data.u.shape == (3, 51, 1)
    assert data.meta["excitation"]["kind"] == "steps"
    # piecewise constant: 5 samples per level
    u = np.asarray(data.u[..., 0])
    assert np.all(u[:, 0:5] == u[:, :1]) and not np.allclose(u[:, 4], u[:, 5])
    # exact zero-order-hold discretisation of the linear oscillator
    A, B = _A_B()
    Phi = np.asarray(expm(jnp.asarray(A * 0.1)))
    Gam = np.linalg.solve(A, (Phi - np.eye(2)) @ B)
    x = np.asarray(data.x)
    pred = x[:, :-1] @ Phi.T + u[:, :-1, None] * Gam
    assert np.max(np.abs(pred - x[:, 1:])) < 1e-8
    # exact derivatives with the recorded input
    f = x @ A.T + u[..., None] * B
    assert np.max(np.abs(np.asarray(data.dx) - f)) < 1e-12


def test_batches_and_npz_carry_inputs(tmp_path):
    data = nn.generate(oscillator(), 4, 2.0, 0.1, key=jax.random.key(1),
                       excitation=nn.Multisine(rms=0.5, n_freq=4))
    rms = float(jnp.sqrt(jnp.mean(data.u**2)))
    assert 0.3 < rms < 0.7
    i, k = jnp.array([0, 3]), jnp.array([2, 7])
    b = nn.make_batch(data, i, k)
    np.testing.assert_array_equal(b.u, data.u[i, k])
    path = data.save(tmp_path / "d.npz")
    back = nn.load_trajectories(path)
    np.testing.assert_array_equal(back.u, data.u)
    assert back.subset([1]).u.shape == (1, 21, 1)


def test_csv_inputs_through_the_public_loader(tmp_path):
    t = np.arange(6) * 0.1
    rows = ["trajectory,t,q,p,force"]
    for j in range(2):
        rows += [f"{j},{a:.1f},{np.sin(a + j):.6f},{np.cos(a):.6f},{(-1) ** j * a:.3f}" for a in t]
    path = tmp_path / "in.csv"
    path.write_text("\n".join(rows) + "\n")
    data = nn.load_trajectories(path, input_columns=["force"])
    assert data.u.shape == (2, 6, 1)
    np.testing.assert_allclose(np.asarray(data.u[1, :, 0]), -t, atol=1e-12)
    (tmp_path / "u.csv").write_text(path.read_text().replace("force", "u"))
    auto = nn.load_trajectories(tmp_path / "u.csv")   # u* columns are recognised
    np.testing.assert_array_equal(auto.u, data.u)


def test_ported_model_learns_a_learned_port_from_inputs():
    sys = oscillator(sigma=0.0)
    data = nn.generate(sys, 16, 10.0, 0.1, key=jax.random.key(2),
                       excitation=nn.FilteredNoise(std=1.0, tau=1.0))
    model = nn.PortedPHNN(2, G="learned", input_dim=1, stochastic=False, width=16,
                          key=jax.random.key(3))
    model = eqx.tree_at(lambda m: m.G_param, model, jnp.array([[0.3], [0.3]]))
    res = nn.fit(model, data, nn.qp_loss, steps=600, batch_size=512, lr=1e-2, progress=False)
    G = np.asarray(res.model.G_matrix())[:, 0]
    assert abs(G[1] - 1.0) < 0.05 and abs(G[0]) < 0.05, G
    # the learned part's output is its velocity y = Gᵀ∇H = p
    y = res.model.output(jnp.array([0.3, -0.4]))
    assert abs(float(y[0]) + 0.4) < 0.06


def test_losses_use_the_inputs():
    sys = oscillator(sigma=0.0)
    data = nn.generate(sys, 2, 3.0, 0.1, key=jax.random.key(4), excitation="steps")
    b = nn.make_batch(data, *nn.sample_indices(data))
    model = nn.PortedPHNN(2, stochastic=False, width=8, key=jax.random.key(5))
    zero_u = nn.make_batch(data, *nn.sample_indices(data))
    zero_u = type(zero_u)(**{**zero_u.__dict__, "u": jnp.zeros_like(zero_u.u)})
    assert float(nn.qp_loss(model, b)) != pytest.approx(float(nn.qp_loss(model, zero_u)))
    with pytest.raises(ValueError, match="rk4_loss simulates the model without"):
        nn.rk4_loss(model, b)


def _ring_by_hand(part, x, N, kappa):
    """The ring's drift from the part's own drift: u_n = κQ_n − κQ_{n−1},
    Q̇_n = y_{n+1} − y_n."""
    xs, Q = x[: 2 * N].reshape(N, 2), x[2 * N:]
    ys = jax.vmap(part.output)(xs)[:, 0]
    u = kappa * (Q - jnp.roll(Q, 1))
    f = jax.vmap(lambda z, v: part.drift(0.0, z, v[None]))(xs, u)
    return jnp.concatenate([f.ravel(), jnp.roll(ys, -1) - ys])


def test_learned_parts_compose_into_rings_small_and_large():
    part = nn.PortedPHNN(2, width=8, hamiltonian=nn.Separable("quadratic"),
                         R_mask=[[0, 0], [0, 1]], key=jax.random.key(6))
    x = jax.random.normal(jax.random.key(7), (3 * 5,))
    ring = nn.spring_network(part.as_system(), 5, stiffness=0.7)
    np.testing.assert_allclose(ring.drift(0.0, x), _ring_by_hand(part, x, 5, 0.7), atol=1e-12)
    tied = nn.NetworkModel(part, 5, stiffness=0.7)
    np.testing.assert_allclose(tied.drift(0.0, x), ring.drift(0.0, x), atol=1e-14)
    # gradients reach the single shared part
    g = eqx.filter_grad(lambda m: jnp.sum(m.drift(0.0, x) ** 2))(tied)
    assert float(jnp.abs(g.part.core.L_param).max()) > 0
    # N = 10⁴: matrix-free, and Σ Q_n conserved on every path
    N = 10_000
    big = nn.spring_network(part.as_system(), N, stiffness=0.7)
    assert "FunctionLinearOperator" in type(big.J).__name__
    traj = sphnn.simulate(big, network_initial(N), 0.2, 0.01, key=jax.random.key(8), n_paths=2,
                          scheme="heun", save_every=20)
    Q = np.asarray(traj.x[:, :, 2 * N:]).sum(-1)
    assert np.max(np.abs(Q - Q[:, :1])) < 1e-9 * N


def test_composite_of_coisotropic_learned_parts_is_mean_square_passive():
    def ring(coisotropic):
        opts = (dict(coisotropic=True, diffusion="full", noise_dim=1, init_noise=0.3)
                if coisotropic else dict(init_noise=0.3))
        part = nn.PortedPHNN(2, width=8, key=jax.random.key(9), R_mask=[[0, 0], [0, 1]], **opts)
        return nn.spring_network(part.as_system(), 4, stiffness=0.5, damping=0.1)

    for coisotropic, expected in ((True, True), (False, False)):
        sys = ring(coisotropic)
        traj = sphnn.simulate(sys, network_initial(4), 1.0, 0.01, key=jax.random.key(10),
                              n_paths=64, scheme="heun", save_every=10)
        report = sphnn.check_passivity(sys, traj, kind="msp")
        assert report.holds is expected, report.verdict


def test_ported_checkpoint_round_trip(tmp_path):
    model = nn.PortedPHNN(2, G="learned", input_dim=1, width=8, key=jax.random.key(11))
    nn.save(tmp_path / "ck", model)
    back = nn.load(tmp_path / "ck")
    x, u = jnp.array([0.2, -0.1]), jnp.array([0.5])
    np.testing.assert_allclose(back.drift(0.0, x, u), model.drift(0.0, x, u), atol=1e-12)
    # the mechanical energy ½p²/m + ½kq² + V_θ(q): rebuilt from its checkpoint, and at
    # initialisation (m = k = 1, V_θ small) close to the unit oscillator
    mech = nn.PortedPHNN(2, width=8, energy="mechanical", R_mask=[[0, 0], [0, 1]],
                         key=jax.random.key(12))
    mech = eqx.tree_at(lambda m: m.core.H_net.L_stiff, mech, jnp.array([[2.0]]))
    assert isinstance(mech.core.H_net, nn.MechanicalEnergy)
    nn.save(tmp_path / "mech", mech)
    back = nn.load(tmp_path / "mech")
    np.testing.assert_allclose(back.drift(0.0, x, u), mech.drift(0.0, x, u), atol=1e-12)
    assert float(back.core.H_net.stiffness()[0, 0]) == pytest.approx(4.0)
    with pytest.raises(ValueError, match="energy='mechanical' needs"):
        nn.PortedPHNN(2, energy="mechanical", coisotropic=True)


def test_bad_port_and_excitation_inputs():
    with pytest.raises(ValueError, match="G must be a finite"):
        nn.PortedPHNN(2, G=[[1.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="rms must be a positive"):
        nn.Multisine(rms=-1.0)
    closed = sphnn.PHS(lambda x: 0.5 * x @ x, sphnn.canonical_J(1))
    with pytest.raises(ValueError, match="no input port"):
        nn.generate(closed, 2, 1.0, 0.1, key=jax.random.key(0), excitation="multisine")
    with pytest.raises(ValueError, match="excitation must be one of"):
        nn.generate(oscillator(), 2, 1.0, 0.1, key=jax.random.key(0), excitation="chirp")
    with pytest.raises(ValueError, match="one input"):
        nn.spring_network(closed, 4)


def test_cli_train_with_inputs_from_a_csv(tmp_path):
    from typer.testing import CliRunner

    from sphnn.cli import app

    data = nn.generate(oscillator(), 4, 2.0, 0.1, key=jax.random.key(12), excitation="steps")
    rows = ["trajectory,t,q,p,force"]
    for j in range(data.n_traj):
        for k in range(data.n_times):
            q, p = np.asarray(data.x[j, k])
            rows.append(f"{j},{float(data.t[j, k]):.3f},{q:.9f},{p:.9f},"
                        f"{float(data.u[j, k, 0]):.9f}")
    csv = tmp_path / "part.csv"
    csv.write_text("\n".join(rows) + "\n")
    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["train", "--data", str(csv), "--input-columns", "force",
                                   "--inputs", "default", "--model", "stochastic-phnn",
                                   "--steps", "20", "--width", "8", "--batch-size", "64",
                                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    model = nn.load(out)
    assert isinstance(model, nn.PortedPHNN) and model.as_system().input_dim == 1
    # train's and evaluate's rollouts are driven by the test trajectories' recorded inputs
    import json

    assert json.loads((out / "metrics.json").read_text())["inputs"] == "recorded"
    ev = CliRunner().invoke(app, ["evaluate", str(out)])
    assert ev.exit_code == 0 and "recorded" in ev.output, ev.output
    bad = CliRunner().invoke(app, ["train", "--data", str(csv), "--ignore-columns", "force",
                                   "--inputs", "default", "--steps", "5", "--out",
                                   str(tmp_path / "bad")])
    assert bad.exit_code != 0 and "--inputs needs recorded inputs" in bad.output


class _Known(eqx.Module):
    """A 'learned' model that is the true part: evaluate's numbers must be exact."""

    system: sphnn.PHS

    has_inputs = property(lambda self: True)
    input_dim = property(lambda self: 1)
    is_stochastic = property(lambda self: self.system.is_stochastic)
    state_dim = property(lambda self: 2)

    def as_system(self):
        return self.system

    def drift(self, t, x, u=None):
        return self.system.drift(t, x, jnp.zeros(1) if u is None else u)

    def diffusion(self, t, x):
        return self.system.diffusion(t, x)


def test_evaluate_drives_ported_models_with_the_recorded_inputs():
    test = nn.generate(oscillator(sigma=0.0), 3, 4.0, 0.1, key=jax.random.key(14),
                       excitation=nn.Steps(amplitude=1.0, hold=0.3))
    # the replay holds u_k over [t_k, t_k+1): the data of a ZOH input again
    x = nn.excitation.replay(oscillator(sigma=0.0), test.u, test.x[:, 0], 0.0, 0.1)
    np.testing.assert_allclose(np.asarray(x), np.asarray(test.x), atol=1e-8)
    with pytest.raises(ValueError, match="recorded inputs must have shape"):
        nn.excitation.replay(oscillator(sigma=0.0), test.u[:2], test.x[:, 0], 0.0, 0.1)
    exact = _Known(oscillator(sigma=0.0))
    m = nn.evaluate(exact, test, oscillator(sigma=0.0))
    assert m["inputs"] == "recorded"
    assert m["state_mse"] < 1e-14 and m["drift"]["rel_error"] < 1e-12
    unforced = nn.evaluate(exact, dataclasses.replace(test, u=None))
    assert unforced["inputs"] == "none" and unforced["state_mse"] > 1e-3
    # stochastic: per (initial state, input) group, against the true part driven alike
    noisy = oscillator()
    test = nn.generate(noisy, 2, 2.0, 0.1, key=jax.random.key(15),
                       excitation=nn.Steps(amplitude=2.0, hold=0.5))
    m = nn.evaluate(_Known(noisy), test, noisy, paths_per_state=300)
    assert m["law"]["n_states"] == 2 and m["law"]["mean_rel_error"] < 0.1, m["law"]
    # (a learned PortedPHNN through train and evaluate: test_cli_train_with_inputs_from_a_csv)


def test_mechanical_energy_start_and_corrections():
    x = jnp.array([0.7, -0.3])
    start = nn.MechanicalEnergy(1, mass=0.5, stiffness=2.0, correction="none",
                                key=jax.random.key(20))
    # no correction: exactly ½p²/m + ½kq² at the starting values
    assert float(start(x)) == pytest.approx(0.5 * 0.09 / 0.5 + 0.5 * 2.0 * 0.49, rel=1e-5)
    mlp = nn.MechanicalEnergy(1, stiffness=2.0, key=jax.random.key(21))
    assert mlp.correction == "mlp" and float(mlp.correction_potential(jnp.ones(1))) != 0.0
    q = jnp.array([0.7])
    assert float(mlp.potential(q)) == pytest.approx(
        0.5 * 2.0 * 0.49 + float(mlp.V_net(q)), rel=1e-12)
    with pytest.raises(ValueError, match="correction must be one of"):
        nn.MechanicalEnergy(1, correction="rest", key=jax.random.key(0))
    with pytest.raises(ValueError, match="stiffness .* must be a positive"):
        nn.MechanicalEnergy(1, stiffness=-1.0, key=jax.random.key(0))
    with pytest.raises(ValueError, match="energy_options: unknown key"):
        nn.PortedPHNN(2, energy="mechanical", energy_options={"mas": 1.0})
    with pytest.raises(ValueError, match="energy_options .* needs energy='mechanical'"):
        nn.PortedPHNN(2, energy_options={"mass": 1.0})


def test_ported_mechanical_options_survive_a_checkpoint(tmp_path):
    model = nn.PortedPHNN(2, width=8, energy="mechanical", R_mask=[[0, 0], [0, 1]],
                          energy_options=dict(mass=0.5, stiffness=0.5, correction="none"),
                          key=jax.random.key(22))
    H = model.core.H_net
    assert H.correction == "none"
    assert float(H.stiffness()[0, 0]) == pytest.approx(0.5)
    assert float(1 / H.inverse_mass()[0, 0]) == pytest.approx(0.5, rel=1e-5)
    nn.save(tmp_path / "ck", model)
    back = nn.load(tmp_path / "ck")
    assert back.core.H_net.correction == "none"
    x, u = jnp.array([0.4, 0.1]), jnp.array([0.2])
    np.testing.assert_allclose(back.drift(0.0, x, u), model.drift(0.0, x, u), atol=1e-14)


def test_compositional_settings_declare_a_step_budget():
    from sphnn.experiments import known_settings, settings

    quick, full = settings("compositional"), settings("compositional", "full")
    assert quick.steps_phnn >= 1 and quick.steps_mlp >= 1 and full.steps_mlp > quick.steps_mlp
    assert (quick.start_mass, quick.start_stiffness) != (1.0, 1.0)  # not the truth
    s = settings("compositional", overrides={"steps_mlp": 10.0, "correction": "mlp"})
    assert (s.steps_mlp, s.correction) == (10, "mlp")
    assert {"steps_phnn", "steps_mlp", "n_traj", "correction"} <= known_settings("compositional")
    with pytest.raises(ValueError, match="unknown setting"):
        settings("compositional", overrides={"base_steps": 10})


_TINY = dict(n_traj=8, t1=4.0, steps=30, width=4, batch=64, paths=200, T=1.0, mid_N=10,
             big_N=200, net_traj=2, net_steps=10, steps_phnn=3, steps_mlp=10)


@pytest.mark.slow  # two experiment runs in subprocesses (~1 min); the step budget's point
def test_compositional_metrics_are_reproducible_across_processes(tmp_path):
    """Two runs in separate processes give the same metrics.json apart from the timing
    fields: the baselines train for a declared number of steps, not for a time."""
    import json
    import subprocess
    import sys

    code = ("import jax, sys; jax.config.update('jax_enable_x64', True)\n"
            "from sphnn.experiments import reproduce\n"
            f"reproduce('compositional', sys.argv[1], overrides={_TINY!r}, log=lambda s: None)\n")
    runs = []
    for i in range(2):
        subprocess.run([sys.executable, "-c", code, str(tmp_path / f"r{i}")], check=True)
        m = json.loads((tmp_path / f"r{i}" / "compositional" / "metrics.json").read_text())
        assert m["monolithic_steps"] == {"monolithic pHNN": 3, "monolithic MLP": 10}
        runs.append({k: v for k, v in m.items()
                     if k not in ("timings_s", "cpu_time_s", "wall_time_s")})
    assert runs[0] == runs[1]
