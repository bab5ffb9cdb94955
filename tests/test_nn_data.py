"""sphnn.nn.data: generation from SPHS, splits, loading users' trajectories."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sphnn
from sphnn import nn


@pytest.fixture(scope="module")
def damped():
    sys = sphnn.systems.mass_spring(c=0.3)
    return sys, nn.generate(sys, 6, 6.0, 0.1, key=jax.random.key(0))


def test_generate_deterministic_exact(damped):
    sys, data = damped
    assert data.x.shape == (6, 61, 2) and data.t.shape == (6, 61)
    assert data.meta["derivatives"] == "exact"
    # the damped oscillator is linear: compare with the matrix exponential
    A = jnp.array([[0.0, 1.0], [-1.0, -0.3]])
    exact = jax.vmap(lambda x0: jax.vmap(lambda t: jax.scipy.linalg.expm(A * t) @ x0)(data.t[0]))(
        data.x[:, 0])
    assert float(jnp.max(jnp.abs(data.x - exact))) < 1e-8
    assert float(jnp.max(jnp.abs(data.dx - data.x @ A.T))) < 1e-12
    H = 0.5 * jnp.sum(data.x**2, -1)
    assert float(jnp.max(jnp.abs(data.energy - H))) < 1e-12
    x0 = data.x[:, 0]
    assert float(jnp.max(jnp.abs(x0))) <= 1.0


def test_generate_stochastic_finite_differences():
    sys = sphnn.systems.mass_spring(c=0.3, sigma=0.2)
    data = nn.generate(sys, 40, 5.0, 0.05, key=jax.random.key(1))
    assert data.meta["derivatives"] == "forward finite differences"
    fd = (data.x[:, 1:] - data.x[:, :-1]) / 0.05
    assert float(jnp.max(jnp.abs(data.dx[:, :-1] - fd))) < 1e-12
    # increments of p have variance ≈ σ²Δt (plus the small drift part)
    r = data.x[:, 1:, 1] - data.x[:, :-1, 1] - 0.05 * jax.vmap(jax.vmap(
        lambda x: sys.drift(0.0, x)))(data.x[:, :-1])[..., 1]
    assert abs(float(jnp.std(r)) / (0.2 * np.sqrt(0.05)) - 1) < 0.05


def test_measurement_noise_and_sampler():
    sys = sphnn.systems.mass_spring()
    sampler = nn.uniform(-2.5, 2.5)
    a = nn.generate(sys, 20, 2.0, 0.1, key=jax.random.key(2), x0=sampler)
    b = nn.generate(sys, 20, 2.0, 0.1, key=jax.random.key(2), x0=sampler,
                    measurement_noise=0.01)
    assert float(jnp.max(jnp.abs(a.x[:, 0]))) > 1.0
    noise = np.asarray(b.x - a.x)
    assert abs(noise.std() / 0.01 - 1) < 0.1
    assert float(jnp.max(jnp.abs(a.dx - b.dx))) == 0.0  # derivatives stay exact


def test_split_by_trajectory(damped):
    _, data = damped
    parts = data.split((0.5, 0.25, 0.25), seed=3)
    assert [p.n_traj for p in parts] == [3, 2, 1] or sum(p.n_traj for p in parts) == 6
    firsts = np.concatenate([np.asarray(p.x[:, 0]) for p in parts])
    assert len({tuple(r) for r in firsts.round(12)}) == 6  # disjoint and complete
    assert all(p.n_times == 61 for p in parts)


def test_npz_roundtrip(tmp_path, damped):
    _, data = damped
    path = data.save(tmp_path / "d.npz")
    back = nn.Dataset.load(path)
    np.testing.assert_array_equal(np.asarray(back.x), np.asarray(data.x))
    np.testing.assert_array_equal(np.asarray(back.dx), np.asarray(data.dx))
    assert back.meta["system"] == "mass_spring"
    with pytest.raises(FileExistsError):
        data.save(path)


def test_trajectory_file_is_accepted(tmp_path):
    sys = sphnn.systems.mass_spring(sigma=0.1)
    traj = sphnn.simulate(sys, jnp.array([1.0, 0.0]), 1.0, 0.01, key=jax.random.key(0),
                          n_paths=3)
    path = traj.save(tmp_path / "traj.npz")
    data = nn.load_trajectories(path)
    assert data.x.shape == (3, 101, 2) and "second-order" in data.meta["derivatives"]


def _write_csv(path, rows, header="trajectory,t,q,p"):
    path.write_text(header + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return path


def test_csv_named_columns(tmp_path):
    rows = [(k, 0.1 * i, np.cos(0.1 * i) + k, -np.sin(0.1 * i)) for k in range(2)
            for i in range(10)]
    data = nn.load_trajectories(_write_csv(tmp_path / "a.csv", rows))
    assert data.x.shape == (2, 10, 2)
    np.testing.assert_allclose(np.asarray(data.x[1, :, 0]), np.cos(0.1 * np.arange(10)) + 1)
    # derivatives columns are picked up by name
    rows2 = [(0.1 * i, np.cos(0.1 * i), -np.sin(0.1 * i), -np.sin(0.1 * i), -np.cos(0.1 * i))
             for i in range(10)]
    d2 = nn.load_trajectories(_write_csv(tmp_path / "b.csv", rows2, "t,q,p,dq,dp"))
    assert d2.meta["derivatives"] == "given"
    np.testing.assert_allclose(np.asarray(d2.dx[0, :, 1]), -np.cos(0.1 * np.arange(10)))


def test_csv_errors(tmp_path):
    good = [(k, 0.1 * i, 1.0, 2.0) for k in range(2) for i in range(5)]
    nan = [list(r) for r in good]
    nan[3][3] = "nan"
    with pytest.raises(ValueError, match=r"NaN/Inf in column 'p' at row 5"):
        nn.load_trajectories(_write_csv(tmp_path / "nan.csv", nan))
    with pytest.raises(ValueError, match="ragged lengths"):
        nn.load_trajectories(_write_csv(tmp_path / "ragged.csv", good[:-1]))
    back = [list(r) for r in good]
    back[2][1], back[3][1] = back[3][1], back[2][1]
    with pytest.raises(ValueError, match="not strictly increasing in trajectory '0'"):
        nn.load_trajectories(_write_csv(tmp_path / "mono.csv", back))
    with pytest.raises(ValueError, match="no time column 'time'"):
        nn.load_trajectories(_write_csv(tmp_path / "g.csv", good), time_column="time")
    bad = [list(r) for r in good]
    bad[0][2] = "abc"
    with pytest.raises(ValueError, match="is not a number"):
        nn.load_trajectories(_write_csv(tmp_path / "s.csv", bad))


def test_npz_errors(tmp_path):
    np.savez(tmp_path / "nan.npz", t=np.arange(4.0), x=np.array([[[0, 1], [np.nan, 1],
                                                                 [0, 1], [0, 1]]], float))
    with pytest.raises(ValueError, match="NaN/Inf in x at trajectory 0, time index 1"):
        nn.load_trajectories(tmp_path / "nan.npz")
    np.savez(tmp_path / "rag.npz", t=np.arange(5.0), x=np.zeros((2, 4, 2)))
    with pytest.raises(ValueError, match="ragged lengths"):
        nn.load_trajectories(tmp_path / "rag.npz")
    np.savez(tmp_path / "mono.npz", t=np.array([0.0, 0.2, 0.1]), x=np.zeros((1, 3, 2)))
    with pytest.raises(ValueError, match="not strictly increasing"):
        nn.load_trajectories(tmp_path / "mono.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable .npz"):
        nn.load_trajectories(tmp_path / "junk.npz")


def test_batches_and_windows(damped):
    _, data = damped
    i, k = nn.sample_indices(data, window=10)
    assert int(k.max()) == data.n_times - 1 - 10
    b = nn.make_batch(data, i[:5], k[:5], window=10, n_windows=3)
    assert b.window.shape == (3, 11, 2)
    np.testing.assert_array_equal(np.asarray(b.window[:, 0]), np.asarray(b.x[:3]))
    np.testing.assert_allclose(np.asarray(b.dt), 0.1, rtol=1e-10)
