"""sphnn.nn training: the paper's losses recover known parameters; fit's guards;
checkpoints."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sphnn
from sphnn import nn


@pytest.fixture(scope="module")
def damped_data():
    sys = sphnn.systems.mass_spring(c=0.3)
    data = nn.generate(sys, 25, 30.0, 0.1, key=jax.random.key(0))
    return sys, data


def test_phnn_qp_loss_recovers_damping_and_rolls_out(damped_data):
    sys, data = damped_data
    train, val, test = data.split((0.8, 0.1, 0.1), seed=0)
    model = nn.PHNN(2, width=32, t_scale=data.horizon, key=jax.random.key(1))
    res = nn.fit(model, train, nn.qp_loss, val_data=val, steps=3000, batch_size=512, lr=3e-3,
                 eval_every=500, progress=False)
    assert res.stopped == "completed"
    c_hat = -float(res.model.damping()[0, 0])
    assert abs(c_hat / 0.3 - 1) < 0.05, c_hat
    assert res.history["val_loss"][-1] < 1e-4
    metrics = nn.evaluate(res.model, test, sys)
    assert metrics["t1"] == pytest.approx(30.0)
    assert metrics["state_mse"] < 1e-3, metrics["state_mse"]
    assert metrics["energy_mse"] < 1e-4


@pytest.fixture(scope="module")
def noisy_data():
    sys = sphnn.systems.mass_spring(c=0.3, sigma=0.2)
    return sys, nn.generate(sys, 25, 30.0, 0.05, key=jax.random.key(0))


def _sigma_p(model, sys, data):
    return nn.diffusion_error(model, sys, data.x[0])["std_learned"][1]


def _fit_dd(data, centred):
    train, val = data.split((0.8, 0.2))
    model = nn.StochasticPHNN(2, width=32, t_scale=data.horizon, key=jax.random.key(1))
    loss = nn.drift_diffusion_loss(100.0, 1e-5, centred=centred)
    return nn.fit(model, train, loss, val_data=val, steps=2000, batch_size=512, lr=3e-3,
                  eval_every=500, progress=False).model


@pytest.fixture(scope="module")
def centred_model(noisy_data):
    return _fit_dd(noisy_data[1], centred=True)


def test_drift_diffusion_loss_learns_sigma(noisy_data):
    sys, data = noisy_data
    sigma = _sigma_p(_fit_dd(data, centred=False), sys, data)
    # the paper's raw second moment is biased by f fᵀ Δt (≈ 5 % here)
    assert abs(sigma / 0.2 - 1) < 0.10, sigma


def test_centred_drift_diffusion_loss_and_law(noisy_data, centred_model):
    sys, data = noisy_data
    sigma = _sigma_p(centred_model, sys, data)
    assert abs(sigma / 0.2 - 1) < 0.03, sigma  # the centred form removes the bias
    err = nn.diffusion_error(centred_model, sys, data.x[0])
    assert err["std_learned"][0] < 0.05 and err["rel_error"] < 0.1
    # the law of the learned SDE against the data: mean and variance over time
    test = nn.generate(sys, 200, 10.0, 0.05, key=jax.random.key(7),
                       x0=lambda key, n, d: jnp.broadcast_to(jnp.array([1.0, 0.0]), (n, d)))
    law = nn.law_comparison(centred_model, test.subset(slice(0, 1)), key=jax.random.key(8),
                            paths_per_state=400, substeps=5)
    m_true, v_true = jnp.mean(test.x, 0), jnp.var(test.x, 0)
    rel = lambda a, b: float(jnp.sqrt(jnp.mean((a - b) ** 2)) / jnp.sqrt(jnp.mean(b**2)))
    # the one-step moment match is Euler-biased in the drift: its eigenvalues are
    # (e^{λΔt} − 1)/Δt ≈ λ + λ²Δt/2, i.e. ≈ 16 % extra decay rate at Δt = 0.05, which
    # accumulates to ≈ 13 % in the mean over [0, 10]
    # one initial state: the law's first (only) group
    assert rel(law["mean_model"][0], m_true) < 0.2
    assert rel(law["var_model"][0], v_true) < 0.2, rel(law["var_model"][0], v_true)


def test_gaussian_nll_learns_sigma(noisy_data):
    sys, data = noisy_data
    model = nn.StochasticPHNN(2, width=32, t_scale=data.horizon, key=jax.random.key(1))
    res = nn.fit(model, data, nn.gaussian_nll_loss(1e-6), steps=1500, batch_size=512,
                 lr=3e-3, eval_every=500, progress=False)
    assert abs(_sigma_p(res.model, sys, data) / 0.2 - 1) < 0.05


def test_nan_stops_and_keeps_last_good(damped_data):
    _, data = damped_data

    def trap(model, batch):  # NaN once the learned damping passes 0.2
        c = -model.damping()[0, 0]
        return nn.qp_loss(model, batch) + jnp.where(c > 0.2, jnp.nan, 0.0)

    model = nn.PHNN(2, width=16, key=jax.random.key(0))
    res = nn.fit(model, data, nn.Loss(trap, name="trap"), steps=3000, batch_size=256, lr=1e-2,
                 eval_every=200, progress=False)
    assert res.stopped == "nan"
    assert res.steps_done < 3000
    c = -float(res.last_model.damping()[0, 0])
    assert 0.1 < c <= 0.2
    leaves = jax.tree_util.tree_leaves(eqx.filter(res.last_model, eqx.is_inexact_array))
    assert all(bool(jnp.all(jnp.isfinite(a))) for a in leaves)
    assert "NaN" in res.message


def test_early_stopping_and_history(damped_data):
    _, data = damped_data
    train, val = data.split((0.8, 0.2))
    res = nn.fit(nn.HNN(2, width=8), train, nn.qp_loss, val_data=val, steps=5000,
                 batch_size=64, eval_every=50, patience=2, min_delta=0.9, progress=False)
    assert res.stopped == "early_stopping"
    assert res.steps_done < 5000
    h = res.history
    assert len(h["step"]) == len(h["val_loss"]) == len(h["train_loss"]) == len(h["time"])
    assert h["step"] == sorted(h["step"]) and np.all(np.diff(h["time"]) >= 0)
    assert res.best_val_loss == min(h["val_loss"])


def test_checkpoint_roundtrip_and_corruption(tmp_path, damped_data):
    _, data = damped_data
    model = nn.PHNN(2, width=16, force=True, t_scale=30.0, key=jax.random.key(0))
    res = nn.fit(model, data, nn.qp_loss, steps=50, batch_size=128, eval_every=25,
                 progress=False, checkpoint_dir=tmp_path / "run", config={"note": "test"})
    back = nn.load(tmp_path / "run")
    xs, ts = data.x[0], data.t[0]
    f1 = jax.vmap(res.model.drift)(ts, xs)
    f2 = jax.vmap(back.drift)(ts, xs)
    np.testing.assert_array_equal(np.asarray(f1), np.asarray(f2))
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    assert cfg["model"]["class"] == "PHNN" and cfg["run"] == {"note": "test"}
    assert (tmp_path / "run" / "history.json").exists()

    # a stochastic model, saved directly
    sm = nn.StochasticPHNN(2, width=8, coisotropic=True, state_dependent_noise=True,
                           key=jax.random.key(5))
    nn.save(tmp_path / "s", sm)
    sb = nn.load(tmp_path / "s")
    x = jnp.array([0.3, 0.4])
    np.testing.assert_array_equal(np.asarray(sm.diffusion(0.0, x)),
                                  np.asarray(sb.diffusion(0.0, x)))

    blob = tmp_path / "run" / "model.eqx"
    data_bytes = blob.read_bytes()
    blob.write_bytes(data_bytes[: len(data_bytes) // 2])
    with pytest.raises(nn.CheckpointError, match="truncated"):
        nn.load(tmp_path / "run")
    blob.write_bytes(data_bytes[:-8] + b"\x00" * 8)
    with pytest.raises(nn.CheckpointError, match="corrupt"):
        nn.load(tmp_path / "run")
    blob.write_bytes(data_bytes)
    cfg["model"]["kwargs"]["width"] = 32  # skeleton no longer matches the leaves
    (tmp_path / "run" / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(nn.CheckpointError, match="does not match"):
        nn.load(tmp_path / "run")
    (tmp_path / "run" / "config.json").write_text("{not json")
    with pytest.raises(nn.CheckpointError, match="not valid JSON"):
        nn.load(tmp_path / "run")
    with pytest.raises(nn.CheckpointError, match="no config.json"):
        nn.load(tmp_path / "nothing")


def test_midpoint_newton_matches_fixed_point_and_conserves():
    hnn = nn.HNN(2, width=16, key=jax.random.key(0))
    x0 = jnp.array([0.8, -0.1])
    schemes = {"newton": sphnn.schemes.Midpoint(),
               "fixed_point": sphnn.schemes.Midpoint(iteration="fixed_point", max_steps=32)}

    def roll(m, solver, steps=20):
        return sphnn.solve(m.as_system(), x0, 0.1 * steps, 0.1, scheme=schemes[solver]).x[0]

    a = eqx.filter_jit(roll)(hnn, "newton")
    b = eqx.filter_jit(roll)(hnn, "fixed_point")
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-10)

    # the implicit-function adjoint gives the same gradient as unrolling
    ga = eqx.filter_jit(eqx.filter_grad(lambda m: jnp.sum(roll(m, "newton") ** 2)))(hnn)
    gb = eqx.filter_jit(eqx.filter_grad(lambda m: jnp.sum(roll(m, "fixed_point") ** 2)))(hnn)
    la, lb = jax.tree_util.tree_leaves(ga), jax.tree_util.tree_leaves(gb)
    assert max(float(jnp.max(jnp.abs(u - v))) for u, v in zip(la, lb, strict=True)) < 1e-7

    # implicit midpoint conserves a quadratic energy exactly: the true spring
    spring = nn.HNN(2, width=4)
    spring = eqx.tree_at(lambda m: m.H_net, spring, lambda x: 0.5 * jnp.sum(x**2))
    xs = roll(spring, "newton", 200)
    H = 0.5 * jnp.sum(xs**2, -1)
    assert float(jnp.max(jnp.abs(H - H[0]))) < 1e-12


def test_ver_loss_trains_and_uses_energy(damped_data):
    sys = sphnn.systems.mass_spring()
    data = nn.generate(sys, 8, 10.0, 0.1, key=jax.random.key(2))
    model = nn.HNN(2, width=16, key=jax.random.key(0))
    loss = nn.ver_loss(1.0, period=2 * np.pi, n_rollouts=4)
    assert loss.window_steps(0.1) == 63
    res = nn.fit(model, data, loss, steps=400, batch_size=256, lr=1e-2, eval_every=100,
                 progress=False)
    h = res.history["train_loss"]  # the last chunk has the rollout at full weight
    assert np.isfinite(h).all() and h[-1] < 0.02
    # energy shape: the learned H matches the true one up to a constant
    x = data.x[:, ::10].reshape(-1, 2)  # energies differ between trajectories
    Hh = jax.vmap(res.model.hamiltonian)(x)
    Ht = data.energy[:, ::10].reshape(-1)
    assert float(jnp.std((Hh - Hh.mean()) - (Ht - Ht.mean()))) < 0.1 * float(jnp.std(Ht))
    # it needs energies
    no_energy = nn.Dataset(data.t, data.x, data.dx)
    with pytest.raises(ValueError, match="energy"):
        nn.fit(model, no_energy, loss, steps=10, progress=False)


def test_rk4_loss_and_loss_errors(damped_data):
    _, data = damped_data
    model = nn.PHNN(2, width=16, key=jax.random.key(3))
    res = nn.fit(model, data, nn.rk4_loss, steps=1500, batch_size=512, lr=3e-3,
                 eval_every=500, progress=False)
    assert abs(-float(res.model.damping()[0, 0]) / 0.3 - 1) < 0.1
    with pytest.raises(ValueError, match="StochasticPHNN"):
        nn.fit(model, data, nn.drift_diffusion_loss(), steps=10, progress=False)
    combined = nn.drift_diffusion_loss(1.0) + nn.coisotropy_penalty(1.0)
    assert "coisotropy" in combined.name
