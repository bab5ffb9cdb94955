"""A newcomer's first hour (issue 18): own system, own data, right answers by default.

Each test is one item of the issue: defaults, the divergence guard, the data
layouts and CSV export, known structure, `sphnn evaluate`, plots and the
small things (flags, repr, file modes, the pendulum, verdict texts).
"""

import inspect
import os
import re
import stat

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from typer.testing import CliRunner

import sphnn
from sphnn import nn, plots
from sphnn.cli import app
from sphnn.nn import defaults
from sphnn.nn.cli_commands import _noise_notes, increment_statistics, structure_options
from sphnn.nn.train import _diverged

runner = CliRunner()


@pytest.fixture(scope="module")
def noisy_pendulum():
    """Noisy damped pendulum paths (c = 0.5, σ = 0.3) sampled every 0.05."""
    pend = sphnn.systems.pendulum(c=0.5, sigma=0.3)
    x0 = jax.random.uniform(jax.random.key(0), (40, 2), minval=-1.5, maxval=1.5)
    traj = sphnn.simulate(pend, x0, 10.0, 0.01, key=jax.random.key(1), save_every=5,
                          progress=False)
    return pend, traj


# ------------------------------------------------------------ item 1: defaults
def test_defaults_are_in_one_place_and_consistent():
    assert inspect.signature(nn.fit).parameters["lr"].default == defaults.LR
    sto = nn.StochasticPHNN(2, width=4)
    loss = nn.default_loss(sto)
    assert loss.name == "ekf(substeps=1, jacobian=start, frozen)"
    assert defaults.STOCHASTIC_LOSS == "ekf" and defaults.STOCHASTIC_STEPS == 4000
    assert nn.default_loss(nn.PHNN(2, width=4)) is nn.qp_loss
    text = " ".join(runner.invoke(app, ["train", "--help"]).output.split())
    assert "lr 3e-3" in text and "--no-centred" in text and "EKF transition likelihood" in text
    assert "--loss dd" in text  # the paper's loss stays available by name


def test_noise_is_named_for_deterministic_models_and_the_bias_in_numbers(noisy_pendulum):
    pend, traj = noisy_pendulum
    data = nn.Dataset(jnp.broadcast_to(traj.t, traj.x.shape[:2]), traj.x)
    stats = increment_statistics(data)
    # p carries the noise: roughness near 1 and σ_p ≈ 0.3 from second differences
    assert stats["roughness"][1] > 0.5 and stats["roughness"][0] < 0.1
    assert abs(stats["sigma"][1] / 0.3 - 1) < 0.1
    lines = []
    _noise_notes(data, nn.PHNN(2, width=4), loss="qp", centred=True, names=["q", "p"],
                 log=lines.append)
    assert len(lines) == 1 and "ignores the noise" in lines[0]
    assert re.search(r"p: σ ≈ 0\.(29|30|31)", lines[0]), lines[0]
    lines = []
    _noise_notes(data, nn.StochasticPHNN(2, width=4), loss="dd", centred=False,
                 names=["q", "p"], log=lines.append)
    # q has no noise of its own: the uncentred loss would give σ_q ≈ |f_q|√Δt, and the
    # warning says so with both numbers (σ_p is biased by < 10 %: not flagged)
    assert len(lines) == 1 and "ffᵀΔt ≈" in lines[0] and "--centred" in lines[0]
    b, s2 = stats["drift_term"][0], stats["sigma2"][0]
    assert f"σ_q ≈ {np.sqrt(s2 + b):.3g} instead of ≈ {np.sqrt(s2):.3g}" in lines[0]
    assert "σ_p" not in lines[0] and stats["drift_term"][1] < 0.1 * stats["sigma2"][1]
    lines = []
    _noise_notes(data, nn.StochasticPHNN(2, width=4), loss="dd", centred=True,
                 names=["q", "p"], log=lines.append)
    assert lines == []


# ------------------------------------------------------- item 2: divergence
def test_divergence_guard_is_right_for_negative_losses():
    assert not _diverged(-6.33, -5.14, 1e4)  # improving log-likelihood: not divergence
    assert not _diverged(-4.0, -5.14, 1e4)  # noise around the best
    assert _diverged(6e4, -5.14, 1e4)
    assert _diverged(2.0e4, 1.0, 1e4) and not _diverged(0.9e4, 1.0, 1e4)  # as before for > 0
    # a loss that is negative throughout (like an NLL) trains to the end
    sys = sphnn.systems.mass_spring(c=0.3)
    data = nn.generate(sys, 4, 3.0, 0.1, key=jax.random.key(0))
    shifted = nn.Loss(lambda m, b: nn.qp_loss(m, b) - 100.0, name="qp - 100",
                      needs=frozenset({"dx"}))
    res = nn.fit(nn.HNN(2, width=8), data, shifted, steps=60, eval_every=10, progress=False)
    assert res.stopped == "completed" and res.steps_done == 60


# ------------------------------------------------------ item 3: data layouts
def _write(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(map(str, r)) for r in rows)
                    + "\n")
    return path


def _rows(n_traj=3, n=20, extra=None):
    rows = []
    for k in range(n_traj):
        for i in range(n):
            t = 0.1 * i
            rows.append([k, t, np.cos(t + k), -np.sin(t + k), *(extra(k, t) if extra else [])])
    return rows


def test_csv_common_names_inputs_and_refusals(tmp_path):
    # `time` and `run`, states in the order p, q: read as x = (q, p)
    f = _write(tmp_path / "a.csv", ["run", "time", "p", "q"],
               [[r[0], r[1], r[3], r[2]] for r in _rows()])
    d = nn.load_trajectories(f)
    assert d.n_traj == 3 and d.meta["columns"]["state"] == ["q", "p"]
    np.testing.assert_allclose(np.asarray(d.x[1, :, 0]), np.cos(0.1 * np.arange(20) + 1),
                               atol=1e-6)
    # an id column and a u column: a trajectory id and an input, not states
    f = _write(tmp_path / "b.csv", ["id", "t", "q", "p", "u"], _rows(extra=lambda k, t: [0.5]))
    d = nn.load_trajectories(f)
    assert d.state_dim == 2 and d.u.shape == (3, 20, 1)
    # an unrecognised column is refused by name, unless named or ignored
    f = _write(tmp_path / "c.csv", ["trajectory", "t", "q", "p", "label"],
               _rows(extra=lambda k, t: [7]))
    with pytest.raises(ValueError, match=r"\['label'\] not recognised"):
        nn.load_trajectories(f)
    assert nn.load_trajectories(f, ignore_columns=["label"]).state_dim == 2
    assert nn.load_trajectories(f, state_columns=["q", "p", "label"]).state_dim == 3
    # explicit names: time, trajectory, state and input columns
    f = _write(tmp_path / "d.csv", ["sample", "clock", "angle", "momentum", "torque"],
               _rows(extra=lambda k, t: [np.sin(t)]))
    d = nn.load_trajectories(f, time_column="clock", trajectory_column="sample",
                             state_columns=["angle", "momentum"], input_columns=["torque"])
    assert d.n_traj == 3 and d.state_dim == 2 and d.u.shape[-1] == 1
    with pytest.raises(ValueError, match="no time column: expected one of"):
        nn.load_trajectories(f)
    # a single trajectory stacked several times: the hint names the id column
    f = _write(tmp_path / "e.csv", ["t", "q", "p"], [r[1:] for r in _rows()])
    with pytest.raises(ValueError, match="--trajectory-column"):
        nn.load_trajectories(f)


def test_derivative_names_and_second_order_estimate(tmp_path):
    t = np.linspace(0.0, 1.0, 11)
    rows = [[0, ti, ti**2, ti**3, 2 * ti, 3 * ti**2] for ti in t]
    rows += [[1, ti, -(ti**2), ti, -2 * ti, 1.0] for ti in t]
    for names in (["dxdt", "dydt"], ["q_dot", "p_dot"]):
        states = ["x", "y"] if names[0] == "dxdt" else ["q", "p"]
        f = _write(tmp_path / f"{names[0]}.csv", ["trajectory", "t", *states, *names], rows)
        if states == ["x", "y"]:  # only x1..xn / x are state names; y must be named
            d = nn.load_trajectories(f, state_columns=states)
        else:
            d = nn.load_trajectories(f)
        assert d.meta["derivatives"] == "given" and d.meta["columns"]["derivatives"] == names
    f = _write(tmp_path / "none.csv", ["trajectory", "t", "q", "p"], [r[:4] for r in rows])
    lines = []
    d = nn.load_trajectories(f, log=lines.append)
    assert "second-order central" in d.meta["derivatives"] and "second-order" in lines[0]
    # exact for the quadratic q = t² (forward differences are off by Δt = 0.1)
    np.testing.assert_allclose(np.asarray(d.dx[0, :, 0]), 2 * t, atol=1e-12)
    assert np.max(np.abs(np.asarray(d.dx[0, :, 1]) - 3 * t**2)) <= 2.01 * 0.1**2  # O(Δt²), t³


def test_to_csv_roundtrip_cli_export_and_repr(tmp_path, noisy_pendulum):
    _, traj = noisy_pendulum
    path = traj.to_csv(tmp_path / "paths.csv")
    assert path.read_text().splitlines()[0] == "trajectory,t,q,p"
    d = nn.load_trajectories(path)
    np.testing.assert_array_equal(np.asarray(d.x), np.asarray(traj.x))
    with pytest.raises(FileExistsError):
        traj.to_csv(tmp_path / "paths.csv")
    text = repr(d)
    assert text.startswith("Dataset(40 trajectories × 201 times × 2 states") and len(text) < 300
    assert "'39'" not in text and str(d) == text
    res = runner.invoke(app, ["simulate", "pendulum", "--set", "sigma=0.3", "--paths", "3",
                              "--t1", "0.5", "--dt", "0.1", "--out", str(tmp_path / "s.csv")])
    assert res.exit_code == 0, res.output
    assert nn.load_trajectories(tmp_path / "s.csv").x.shape == (3, 6, 2)


def test_train_help_documents_the_layout_and_column_options():
    text = " ".join(runner.invoke(app, ["train", "--help"]).output.split())
    for option in ("--time-column", "--trajectory-column", "--state-columns", "--input-columns",
                   "--ignore-columns"):
        assert option in text
    assert "t or time" in text and "run or id" in text and "dqdt" in text


# --------------------------------------------------- item 4: known structure
def test_known_structure_masks_known_parts_and_separable_h(tmp_path):
    n = 2
    opts = structure_options(n, dissipation="momenta", mass=2.0)
    m = nn.StochasticPHNN(n, width=8, key=jax.random.key(0), noise_mask=[[0, 0], [0, 1]],
                          R_known=[[0.0, 0.0], [0.0, 0.1]], **opts)
    m = jax.tree_util.tree_map(lambda a: a * 3.0 if eqx_array(a) else a, m)
    R = np.asarray(m.R_matrix())
    assert R[0, 0] == 0 and R[0, 1] == 0 and R[1, 1] >= 0.1  # friction on p only
    S = np.asarray(m.diffusion(0.0, jnp.array([0.3, -0.2])))
    assert S[0, 0] == 0 and S[1, 1] != 0
    x = jnp.array([0.7, 1.3])
    g = jax.grad(m.hamiltonian)(x)
    assert float(g[1]) == pytest.approx(1.3 / 2.0, rel=1e-6)  # T = p²/2M with M = 2 known
    # the structure survives a checkpoint
    nn.save(tmp_path / "ck", m)
    back = nn.load(tmp_path / "ck")
    np.testing.assert_allclose(np.asarray(back.drift(0.0, x)), np.asarray(m.drift(0.0, x)))
    # a learned quadratic kinetic part, and a learned one
    for kinetic in ("quadratic", "learned"):
        p = nn.PHNN(2, width=8, hamiltonian=nn.Separable(kinetic=kinetic))
        h = jax.hessian(p.hamiltonian)(x)
        assert abs(float(h[0, 1])) < 1e-12  # no q-p coupling: H = T(p) + V(q)
    with pytest.raises(ValueError, match="R_mask must be symmetric and positive semi-definite"):
        nn.StochasticPHNN(2, width=4, R_mask=[[1, 1], [1, 0]])
    with pytest.raises(ValueError, match="mass must be"):
        nn.StochasticPHNN(2, width=4, hamiltonian=nn.Separable(mass=-1.0))


def eqx_array(a):
    return isinstance(a, jax.Array) and jnp.issubdtype(a.dtype, jnp.floating)


# ------------------------------------------------------- item 5: evaluate
# `sphnn evaluate` reproducing train's numbers, --data, --seed and --reference on the
# CLI: tests/test_tutorial.py (it trains once and evaluates three ways).


def test_law_comparison_is_per_initial_state():
    # two initial states far apart: the pooled law would see the spread between them
    sys = sphnn.systems.mass_spring(c=0.5, sigma=0.2)
    x0 = jnp.array([[1.0, 0.0]] * 30 + [[-1.0, 0.0]] * 30)
    data = nn.generate(sys, 60, 1.0, 0.1, key=jax.random.key(2), x0=x0)

    model = nn.StochasticPHNN(2, width=4, damping=None, R_known=[[0, 0], [0, 0.5]],
                              noise_mask=[[0, 0], [0, 1]], init_noise=0.2,
                              key=jax.random.key(0))
    model = eqx.tree_at(lambda m: m.H_net, model, lambda x: 0.5 * jnp.sum(x**2))  # the truth
    law = nn.law_comparison(model, data, key=jax.random.key(4), paths_per_state=100, substeps=5)
    assert law["n_states"] == 2 and law["truth"] == "data" and law["mean_model"].shape[0] == 2
    # the exact model: per-state moments agree to Monte Carlo error (30 data paths per state)
    assert law["mean_rel_error"] < 0.1 and law["var_rel_error"] < 0.5
    assert 0.85 < law["coverage"] <= 1.0 and 0.6 < law["calibration"] < 1.5


def test_diffusion_error_names_a_deterministic_model():
    with pytest.raises(ValueError, match="deterministic"):
        nn.diffusion_error(nn.PHNN(2, width=4), sphnn.systems.mass_spring(sigma=0.1),
                           jnp.zeros((3, 2)))


# ------------------------------------------------------------ item 6: plots
def test_plots_ledger_bands_learned_and_part_titles(tmp_path, noisy_pendulum):
    pend, traj = noisy_pendulum
    x0 = jnp.array([1.0, 0.0])
    paths = sphnn.simulate(pend, x0, 2.0, 0.01, key=jax.random.key(5), n_paths=64,
                           progress=False)
    ledger = sphnn.energy_ledger(pend, paths)
    files = [plots.ledger_plot(ledger, tmp_path / "ledger.png")]
    for kind in ("weak", "strong", "discrete"):
        report = sphnn.check_passivity(pend, paths, kind=kind, ledger=ledger)
        files.append(plots.passivity_bands(report, tmp_path / f"{kind}.png"))
    files.append(plots.learned_vs_true(paths.t, paths.x, paths.x[:32], tmp_path / "lvt.png"))
    for f in files:
        assert f.exists() and f.stat().st_size > 10_000
    pair = sphnn.Trajectory(traj.t, jnp.concatenate([traj.x, traj.x], -1),
                            meta={"system": "two pendulums",
                                  "parts": {"pend1": [0, 2], "pend2": [2, 4]}})
    assert plots._name(pair.part("pend1").meta) == "pend1 (part of two pendulums)"
    assert plots._name(pair.meta) == "two pendulums"
    assert "phase_portrait(traj.part" in plots.__doc__


# ------------------------------------------------------- item 7: small things
def test_flags_model_name_and_scheme_list():
    text = " ".join(runner.invoke(app, ["train", "--help"]).output.split())
    assert "--centred --no-centred" in text and "stochastic-phnn" in text
    sim = " ".join(runner.invoke(app, ["simulate", "--help"]).output.split())
    assert "euler_maruyama" in sim and "midpoint" in sim and "heun" in sim
    lines = []
    from sphnn.nn.cli_commands import canonical_model

    assert canonical_model("sphnn", log=lines.append) == "stochastic-phnn"
    assert "deprecated" in lines[0]
    with pytest.raises(ValueError, match="--model must be one of"):
        canonical_model("sphn", log=lines.append)


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_written_files_honour_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        traj = sphnn.Trajectory(jnp.arange(3.0), jnp.zeros((1, 3, 2)))
        files = [traj.save(tmp_path / "a.npz"), traj.to_csv(tmp_path / "a.csv")]
        ck = nn.save(tmp_path / "ck", nn.HNN(2, width=4))
        files += [ck / "model.eqx", ck / "config.json"]
        want = 0o666 & ~umask
        for f in files:
            assert stat.S_IMODE(f.stat().st_mode) == want, f
    finally:
        os.umask(old)


def test_pendulum_reference_system():
    pend = sphnn.systems.get("pendulum", m=2.0, length=0.5, g=9.81, c=0.3, sigma=0.1)
    x = jnp.array([0.4, 0.2])
    I = 2.0 * 0.25
    assert float(pend.hamiltonian(x)) == pytest.approx(0.2**2 / (2 * I)
                                                       + 2.0 * 9.81 * 0.5 * (1 - np.cos(0.4)))
    f = np.asarray(pend.drift(0.0, x))
    np.testing.assert_allclose(f, [0.2 / I, -2.0 * 9.81 * 0.5 * np.sin(0.4) - 0.3 * 0.2 / I],
                               rtol=1e-6)
    assert "pendulum" in runner.invoke(app, ["systems"]).output
    with pytest.raises(ValueError, match="length > 0"):
        sphnn.systems.pendulum(length=0.0)


def test_verdicts_name_flagged_steps_and_when(tmp_path):
    # starting at rest in q = 1 the noise injects σ²/2 at once while the
    # dissipation c p² only builds up: an excess at early times, none later
    sys = sphnn.systems.mass_spring(c=1.0, sigma=1.0)
    traj = sphnn.simulate(sys, jnp.array([1.0, 0.0]), 6.0, 0.01, key=jax.random.key(6),
                          n_paths=800, progress=False)
    weak = sphnn.check_passivity(sys, traj, kind="weak")
    assert weak.holds is False
    assert "on average the system stores more" not in weak.verdict
    m = re.search(r"between t = (\d+(?:\.\d+)?) and t = (\d+(?:\.\d+)?)", weak.verdict)
    assert m and float(m.group(2)) < 3.0, weak.verdict  # only early times
    disc = sphnn.check_passivity(sys, traj, kind="discrete")
    assert disc.holds is False
    s = disc.series
    flagged = np.flatnonzero(np.asarray(s["lo"]) - np.asarray(s["allowance"]) > 0)
    kw = int(re.search(r"the worst of these steps is (\d+)", disc.verdict).group(1))
    assert kw in flagged


def _actuated_oscillator(gain: float = 0.6) -> sphnn.PHS:
    """A damped oscillator whose input acts on p with an unknown gain: G = [0; gain]."""
    return sphnn.PHS(lambda x: 0.5 * x[0] ** 2 + 0.5 * x[1] ** 2, sphnn.canonical_J(1),
                     R=jnp.diag(jnp.array([0.0, 0.3])), G=jnp.array([[0.0], [gain]]),
                     name="actuated")


def test_partly_known_port_learns_the_rest_and_keeps_the_known_part(tmp_path):
    data = nn.generate(_actuated_oscillator(0.6), 16, 10.0, 0.1, key=jax.random.key(2),
                       excitation=nn.FilteredNoise(std=1.0, tau=1.0))
    # known: the input acts on p only (G[0] = 0); learned: its gain, started at 1
    model = nn.PortedPHNN(2, G="default", G_mask=[[0], [1]], stochastic=False, width=16,
                          key=jax.random.key(3))
    grads = eqx.filter_grad(lambda m: nn.qp_loss(m, nn.make_batch(data,
                                                                  *nn.sample_indices(data))))(
        model)
    assert float(grads.G_param[0, 0]) == 0.0 and float(grads.G_param[1, 0]) != 0.0
    res = nn.fit(model, data, nn.qp_loss, steps=600, batch_size=512, lr=1e-2, progress=False)
    G = np.asarray(res.model.G_matrix())[:, 0]
    assert G[0] == 0.0 and abs(G[1] / 0.6 - 1) < 0.05, G
    nn.save(tmp_path / "ck", res.model)
    back = nn.load(tmp_path / "ck")
    np.testing.assert_array_equal(np.asarray(back.G_matrix()), np.asarray(res.model.G_matrix()))
    # a stated sparsity pattern of a learned port: zeros outside the mask
    sparse = nn.PortedPHNN(4, G="learned", input_dim=2, G_mask=[[0, 0], [0, 0], [1, 0], [0, 1]],
                           stochastic=False, width=4)
    np.testing.assert_array_equal(np.asarray(sparse.G_matrix()),
                                  [[0, 0], [0, 0], [1, 0], [0, 1]])
    with pytest.raises(ValueError, match=r"G_mask must be a 0/1 pattern of shape \(2, 1\)"):
        nn.PortedPHNN(2, G_mask=[[0, 1], [1, 1]], stochastic=False, width=4)


def test_partly_known_port_from_the_cli(tmp_path):
    data = nn.generate(_actuated_oscillator(0.6), 4, 3.0, 0.1, key=jax.random.key(4),
                       excitation="steps")
    rows = ["trajectory,t,q,p,u"]
    for j in range(data.n_traj):
        rows += [f"{j},{t:.2f},{x[0]:.8f},{x[1]:.8f},{u[0]:.8f}" for t, x, u in
                 zip(np.asarray(data.t[j]), np.asarray(data.x[j]), np.asarray(data.u[j]),
                     strict=True)]
    (tmp_path / "act.csv").write_text("\n".join(rows) + "\n")
    base = ["train", "--data", str(tmp_path / "act.csv"), "--inputs", "default", "--steps", "5",
            "--width", "8", "--out"]
    res = runner.invoke(app, base + [str(tmp_path / "run"), "--port-mask", "[[0], [1]]"])
    assert res.exit_code == 0, res.output
    model = nn.load(tmp_path / "run")
    assert model.config()["G_mask"] == [[0.0], [1.0]]
    G = np.asarray(model.G_matrix())[:, 0]
    assert G[0] == 0.0 and G[1] != 1.0  # the known zero kept, the gain trained
    res = runner.invoke(app, base + [str(tmp_path / "bad"), "--port-mask", "[[2], [1]]"])
    assert res.exit_code != 0 and "G_mask must be a 0/1 pattern" in " ".join(res.output.split())
    res = runner.invoke(app, ["train", "--data", str(tmp_path / "act.csv"), "--port-mask",
                              "[[0], [1]]", "--out", str(tmp_path / "bad2")])
    assert res.exit_code != 0 and "--port-mask needs --inputs" in res.output
