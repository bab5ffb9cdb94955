"""simulate() and Trajectory: what a run stores and how it is stored.

- save/load round trip (arrays and meta identical, readable without pickle),
  refusing to overwrite, corrupt files refused with a ValueError;
- save_every keeps every k-th state of the same run, with increments summed;
- the control u(t, x) and a system's default forcing enter the dynamics
  (checked against closed-form solutions of the forced oscillator);
- same key, same paths; another key, other paths;
- every invalid argument of simulate() raises a ValueError naming it, and a
  blow-up raises SimulationError naming the step, time and path.
"""

import json
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sphnn
from sphnn import SimulationError, Trajectory
from sphnn.systems import mass_spring


@pytest.fixture(scope="module")
def noisy():
    return mass_spring(c=0.3, sigma=0.2, forcing="sin(3*t)")


@pytest.fixture(scope="module")
def run(noisy):
    return sphnn.simulate(noisy, jnp.array([1.0, 0.0]), 1.0, 0.025, key=jax.random.key(7),
                          n_paths=3, save_every=5, meta={"seed": 7})


# ------------------------------------------------------------- storage
def test_save_load_round_trip(run, tmp_path):
    path = run.save(tmp_path / "run.npz")
    back = Trajectory.load(path)
    for field in ("t", "x", "u", "y", "dW"):
        np.testing.assert_array_equal(getattr(back, field), getattr(run, field))
    expected_meta = json.loads(json.dumps(run.meta)) | {"format_version": 1}
    assert back.meta == expected_meta
    assert back.balance is None


def test_saved_file_is_plain_npz_with_json_meta(run, tmp_path):
    path = run.save(tmp_path / "run.npz")
    with np.load(path, allow_pickle=False) as data:
        assert set(data.files) == {"t", "x", "u", "y", "dW", "meta"}
        assert data["x"].shape == (3, 9, 2)
        meta = json.loads(str(data["meta"]))
    assert meta["system"] == "mass_spring"
    assert meta["params"]["forcing"] == "sin(3*t)" and meta["params"]["sigma"] == 0.2
    assert (meta["scheme"], meta["dt"], meta["convention"]) == ("euler_maruyama", 0.025, "ito")
    assert meta["seed"] == 7 and meta["sphnn_version"] == sphnn.__version__


def test_balance_round_trip(tmp_path):
    tr = Trajectory(t=np.arange(3.0), x=np.zeros((2, 3, 1)),
                    balance={"dissipated": np.ones((2, 2)), "noise": np.full((2, 2), 0.5)})
    back = Trajectory.load(tr.save(tmp_path / "b.npz"))
    assert set(back.balance) == {"dissipated", "noise"}
    np.testing.assert_array_equal(back.balance["noise"], tr.balance["noise"])


def test_save_refuses_to_overwrite(run, tmp_path):
    path = run.save(tmp_path / "run.npz")
    with pytest.raises(FileExistsError, match="exists; pass overwrite=True"):
        run.save(path)
    run.save(path, overwrite=True)  # allowed when asked


def test_save_needs_npz_suffix(run, tmp_path):
    with pytest.raises(ValueError, match="path must end in .npz"):
        run.save(tmp_path / "run.npy")


def test_load_truncated_file(run, tmp_path):
    path = run.save(tmp_path / "run.npz")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="is not a readable sphnn trajectory"):
        Trajectory.load(path)


def test_load_corrupt_bytes(run, tmp_path):
    path = run.save(tmp_path / "run.npz")
    data = bytearray(path.read_bytes())
    data[200:260] = b"\x00" * 60  # inside the first member: CRC or header breaks
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="is not a readable sphnn trajectory"):
        Trajectory.load(path)


def test_load_not_a_zip(tmp_path):
    path = tmp_path / "junk.npz"
    path.write_text("definitely not a NumPy archive")
    with pytest.raises(ValueError, match="is not a readable sphnn trajectory"):
        Trajectory.load(path)


def test_load_bare_npy_under_npz_name(tmp_path):
    path = tmp_path / "array.npz"
    with open(path, "wb") as f:
        np.save(f, np.zeros(3))
    with pytest.raises(ValueError, match="a single array, not an .npz archive"):
        Trajectory.load(path)


def test_load_meta_not_json(tmp_path):
    path = tmp_path / "badmeta.npz"
    np.savez(path, t=np.arange(2.0), x=np.zeros((1, 2, 1)), meta=np.asarray("{not json"))
    with pytest.raises(ValueError, match="meta is not JSON"):
        Trajectory.load(path)


def test_load_missing_arrays(tmp_path):
    path = tmp_path / "partial.npz"
    np.savez(path, x=np.zeros((1, 2, 1)))
    with pytest.raises(ValueError, match="missing array 't'"):
        Trajectory.load(path)


def test_load_refuses_pickle(tmp_path):
    path = tmp_path / "pickled.npz"
    np.savez(path, t=np.arange(2.0), x=np.zeros((1, 2, 1)),
             meta=np.array([{"evil": True}], dtype=object))
    with pytest.raises(ValueError, match="is not a readable sphnn trajectory"):
        Trajectory.load(path)
    assert zipfile.is_zipfile(path)


def test_load_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="no trajectory file"):
        Trajectory.load(tmp_path / "nothing.npz")


def test_trajectory_shape_checks():
    with pytest.raises(ValueError, match=r"x must have shape \(paths, times, n\)"):
        Trajectory(t=np.arange(3.0), x=np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"t must have shape \(3,\)"):
        Trajectory(t=np.arange(4.0), x=np.zeros((1, 3, 2)))


# ------------------------------------------------------- what is stored
def test_save_every_shapes_and_consistency(noisy):
    x0 = jnp.array([1.0, 0.0])
    every = sphnn.simulate(noisy, x0, 1.0, 0.025, key=jax.random.key(1), n_paths=4)
    fifth = sphnn.simulate(noisy, x0, 1.0, 0.025, key=jax.random.key(1), n_paths=4,
                           save_every=5)
    assert every.x.shape == (4, 41, 2) and every.dW.shape == (4, 40, 1)
    assert fifth.x.shape == (4, 9, 2) and fifth.t.shape == (9,)
    assert fifth.dW.shape == (4, 8, 1) and fifth.u.shape == fifth.y.shape == (4, 9, 1)
    # The same run, thinned: states every 5th step, increments summed over 5 steps.
    np.testing.assert_allclose(fifth.x, every.x[:, ::5], rtol=1e-13)
    np.testing.assert_allclose(fifth.t, every.t[::5], rtol=1e-13)
    np.testing.assert_allclose(fifth.dW, every.dW.reshape(4, 8, 5, 1).sum(2), rtol=1e-12)
    # The increments have the variance of a Brownian motion over dt.
    assert abs(float(jnp.var(every.dW)) / 0.025 - 1) < 0.4
    # Ports at the saved times: y = Gᵀ∇H = p, u = the forcing.
    np.testing.assert_allclose(fifth.y[..., 0], fifth.x[..., 1], rtol=1e-14)
    np.testing.assert_allclose(fifth.u[..., 0], np.broadcast_to(np.sin(3 * fifth.t), (4, 9)),
                               rtol=1e-13, atol=1e-15)


def test_per_path_initial_states():
    x0 = jnp.array([[1.0, 0.0], [0.0, 2.0]])
    tr = sphnn.simulate(mass_spring(), x0, 0.1, 0.05)
    np.testing.assert_array_equal(tr.x[:, 0], x0)
    assert tr.n_paths == 2 and tr.n_times == 3 and tr.state_dim == 2


def test_control_enters_the_dynamics():
    # q̈ + q = 1, q(0) = 1, p(0) = 0.5: q = 1 + 0.5 sin t, p = 0.5 cos t.
    sys = mass_spring()
    x0 = jnp.array([1.0, 0.5])
    tr = sphnn.simulate(sys, x0, 2.0, 1e-3, scheme="heun", control=lambda t, x: 1.0,
                        save_every=500)
    t = np.asarray(tr.t)
    np.testing.assert_allclose(tr.x[0, :, 0], 1 + 0.5 * np.sin(t), atol=1e-6)
    np.testing.assert_allclose(tr.x[0, :, 1], 0.5 * np.cos(t), atol=1e-6)
    np.testing.assert_array_equal(tr.u, np.ones((1, 5, 1)))
    free = sphnn.simulate(sys, x0, 2.0, 1e-3, scheme="heun", save_every=500)
    assert float(jnp.max(jnp.abs(free.x - tr.x))) > 0.3


def test_default_forcing_is_used_and_control_overrides_it():
    # q̈ + q = sin 3t, q(0) = 1, q̇(0) = 0: q = cos t + (3/8) sin t − (1/8) sin 3t.
    sys = mass_spring(forcing="sin(3*t)")
    x0 = jnp.array([1.0, 0.0])
    tr = sphnn.simulate(sys, x0, 2.0, 1e-3, scheme="heun", save_every=500)
    t = np.asarray(tr.t)
    np.testing.assert_allclose(tr.x[0, :, 0], np.cos(t) + 3 / 8 * np.sin(t) - np.sin(3 * t) / 8,
                               atol=1e-6)
    np.testing.assert_allclose(tr.u[0, :, 0], np.sin(3 * t), atol=1e-14)
    off = sphnn.simulate(sys, x0, 2.0, 1e-3, scheme="heun", save_every=500,
                         control=lambda t, x: 0.0)
    np.testing.assert_allclose(off.x[0, :, 0], np.cos(t), atol=1e-6)


def test_reproducible_by_key(noisy):
    x0 = jnp.array([1.0, 0.0])
    go = lambda seed: sphnn.simulate(noisy, x0, 0.5, 0.025, key=jax.random.key(seed), n_paths=2)
    a, b, c = go(3), go(3), go(4)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.dW, b.dW)
    assert float(jnp.min(jnp.abs(a.x[:, -1] - c.x[:, -1]))) > 1e-6
    assert a.meta["key"] == b.meta["key"] != c.meta["key"]


def test_given_increments_are_used(noisy):
    inc = 0.1 * np.ones((2, 20, 1))
    tr = sphnn.simulate(noisy, jnp.array([1.0, 0.0]), 0.5, 0.025, n_paths=2, increments=inc)
    np.testing.assert_allclose(tr.dW, inc, rtol=1e-15)
    np.testing.assert_allclose(tr.x[0], tr.x[1], rtol=1e-15)  # same increments, same path


# ------------------------------------------------------ invalid arguments
def test_unknown_scheme():
    with pytest.raises(ValueError, match="unknown scheme 'rk5'; expected one of"):
        sphnn.simulate(mass_spring(), jnp.array([1.0, 0.0]), 1.0, 0.1, scheme="rk5")


def test_x0_wrong_length():
    with pytest.raises(ValueError, match=r"x0 must have 2 components \(state_dim\)"):
        sphnn.simulate(mass_spring(), jnp.array([1.0, 0.0, 0.0]), 1.0, 0.1)


def test_x0_wrong_paths():
    with pytest.raises(ValueError, match=r"x0 must have shape \(n_paths, 2\)"):
        sphnn.simulate(mass_spring(), jnp.zeros((3, 2)), 1.0, 0.1, n_paths=4)


def test_x0_wrong_rank():
    with pytest.raises(ValueError, match=r"x0 must have shape \(2,\) or \(n_paths, 2\)"):
        sphnn.simulate(mass_spring(), jnp.zeros((1, 3, 2)), 1.0, 0.1)


def test_x0_not_finite():
    with pytest.raises(ValueError, match="x0 contains NaN"):
        sphnn.simulate(mass_spring(), jnp.array([jnp.nan, 0.0]), 1.0, 0.1)


def test_dt_does_not_divide_horizon():
    with pytest.raises(ValueError,
                       match=r"\(t1 − t0\)/dt must be a positive whole number of steps, got 3.3"):
        sphnn.simulate(mass_spring(), jnp.array([1.0, 0.0]), 1.0, 0.3)


def test_dt_not_positive():
    with pytest.raises(ValueError, match="dt must be a positive number"):
        sphnn.simulate(mass_spring(), jnp.array([1.0, 0.0]), 1.0, -0.1)


def test_save_every_does_not_divide_steps():
    with pytest.raises(ValueError, match="save_every must divide the number of steps 10, got 3"):
        sphnn.simulate(mass_spring(), jnp.array([1.0, 0.0]), 1.0, 0.1, save_every=3)


def test_missing_key_for_noisy_system(noisy):
    with pytest.raises(ValueError, match="key is required: the system is stochastic"):
        sphnn.simulate(noisy, jnp.array([1.0, 0.0]), 1.0, 0.1, n_paths=2)


def test_increments_wrong_shape(noisy):
    with pytest.raises(ValueError, match=r"increments must have shape \(paths, steps, M\)"):
        sphnn.simulate(noisy, jnp.array([1.0, 0.0]), 1.0, 0.1, n_paths=2,
                       increments=np.zeros((2, 5, 1)))


def test_control_without_input_port():
    sys = sphnn.PHS(lambda x: 0.5 * x @ x, sphnn.canonical_J(1))
    with pytest.raises(ValueError, match="control given, but the system has no input port G"):
        sphnn.simulate(sys, jnp.array([1.0, 0.0]), 1.0, 0.1, control=lambda t, x: 1.0)


def test_blow_up_names_step_time_and_path():
    # dx = −4x³ dt (H = x⁴, R = 1): EM with dt = 0.5 is stable from 0.1 but
    # from 2 gives −14, 5474, −3e11, 7e34, −7e104, then overflows in step 5.
    sys = sphnn.PHS(lambda x: x[0] ** 4, jnp.zeros((1, 1)), R=jnp.ones((1, 1)))
    x0 = jnp.array([[0.1], [0.1], [2.0]])
    with pytest.raises(SimulationError,
                       match=r"at step 5 \(t = 2.5\) on path 2 \(1 of 3 paths affected\)"):
        sphnn.simulate(sys, x0, 5.0, 0.5)
