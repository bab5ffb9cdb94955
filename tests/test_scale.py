"""Scale-out: streaming statistics (O(chunk) memory), paths sharded over
devices and processes with the same numbers, fan-out of independent jobs."""

import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sphnn
from sphnn import streaming
from sphnn.fanout import map_jobs, ray_available
from sphnn.moments import gaussian_moments, quadratic_expectation
from sphnn.systems import mass_spring

WORKER = str(Path(__file__).with_name("scale_worker.py"))
X0 = jnp.array([1.0, 0.0])


def test_streamed_statistics_equal_the_stored_paths():
    sys_ = mass_spring(c=0.3, sigma=0.5)
    kw = dict(key=jax.random.key(3), n_paths=1000, save_every=10)
    sol = sphnn.solve(sys_, X0, 0.5, 0.01, streams="per_path", **kw)
    H = np.asarray(jax.vmap(jax.vmap(sys_.hamiltonian))(sol.x))
    for chunk in (384, 4096):  # the last chunk padded and masked
        o = sphnn.solve(sys_, X0, 0.5, 0.01, observe="H", chunk_size=chunk, **kw).observed
        np.testing.assert_allclose(o["mean"], H.mean(0), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(o["var"], H.var(0, ddof=1), rtol=1e-11, atol=1e-15)
        np.testing.assert_allclose(o["se"], H.std(0, ddof=1) / np.sqrt(1000), rtol=1e-11,
                                   atol=1e-15)
        assert float(o["n"]) == 1000
    # a user observable and the moments of x, at the saved times
    o = sphnn.solve(sys_, X0, 0.5, 0.01, observe={"q2": lambda t, x: x[0] ** 2,
                                                   "m": "moments"}, chunk_size=256,
                    **kw).observed
    x = np.asarray(sol.x)
    np.testing.assert_allclose(o["q2"]["mean"], (x[..., 0] ** 2).mean(0), rtol=1e-12)
    np.testing.assert_allclose(o["m"]["xx"]["mean"][:, 0, 1], (x[..., 0] * x[..., 1]).mean(0),
                               rtol=1e-12, atol=1e-15)


def test_chan_merge_is_stable_far_from_zero():
    # values 1e9 + N(0, 1): the naive E[v²] − E[v]² loses every digit
    v = 1e9 + np.random.default_rng(0).standard_normal((1000, 3))
    m = streaming.empty_like({"v": jax.ShapeDtypeStruct(v.shape, v.dtype)})
    for part in np.array_split(v, [100, 356, 640]):
        mask = np.ones(512, bool)
        mask[len(part):] = False
        pad = np.concatenate([part, np.zeros((512 - len(part), 3))])
        m = streaming.merge(m, streaming.chunk_moments({"v": jnp.asarray(pad)}, mask, 128))
    s = streaming.finalise(m, flat=False)["v"]
    np.testing.assert_allclose(s["mean"], v.mean(0), rtol=1e-15)
    # the data carry ~1e-7 of var's digits (ulp(1e9) ≈ 1.2e-7); the naive formula none
    np.testing.assert_allclose(s["var"], v.var(0, ddof=1), rtol=1e-7)
    naive = (v**2).mean(0) - v.mean(0) ** 2
    assert np.all(np.abs(naive / v.var(0) - 1) > 1)


def test_streamed_energy_matches_the_exact_second_moment_and_passivity():
    sys_ = mass_spring(c=0.5, sigma=0.4)
    s = sphnn.simulate(sys_, X0, 1.0, 0.005, key=jax.random.key(0), n_paths=8192,
                       save_every=50, observe=["H", "passivity"], chunk_size=4096)
    ms, Ps = gaussian_moments(sys_, X0, s.t)
    exact = np.asarray(quadratic_expectation(jnp.eye(2), ms, Ps))
    H = s.observed["H"]
    z = np.abs(np.asarray(H["mean"]) - exact)[1:] / np.asarray(H["se"])[1:]
    assert z.max() < 4, z
    # weak passivity from moments only: the noise injects energy → not passive;
    # the noise-free damped system is passive
    assert sphnn.check_passivity(sys_, s, "weak").holds is False
    quiet = sphnn.simulate(sys_.noise_free(), X0, 1.0, 0.005, n_paths=256, save_every=50,
                           observe=["H", "passivity"])
    report = sphnn.check_passivity(sys_.noise_free(), quiet, "weak")
    assert report.holds is True and "streamed" in report.verdict
    with pytest.raises(ValueError, match="kind='weak' only"):
        sphnn.check_passivity(sys_, s, "strong")


def test_bad_streaming_input_is_named():
    sys_ = mass_spring(sigma=0.2)
    kw = dict(key=jax.random.key(0), n_paths=8)
    with pytest.raises(ValueError, match="unknown built-in observable 'E'"):
        sphnn.solve(sys_, X0, 0.1, 0.01, observe="E", **kw)
    with pytest.raises(ValueError, match="streams='per_path'"):
        sphnn.solve(sys_, X0, 0.1, 0.01, observe="H", streams="per_step", **kw)
    with pytest.raises(ValueError, match="streams must be one of"):
        sphnn.solve(sys_, X0, 0.1, 0.01, streams="global", **kw)
    with pytest.raises(ValueError, match="devices must be between 1 and"):
        sphnn.solve(sys_, X0, 0.1, 0.01, devices=0, **kw)


def test_default_stream_is_unchanged_and_per_path_streams_ignore_the_path_count():
    sys_ = mass_spring(sigma=0.3)
    a = sphnn.solve(sys_, X0, 0.2, 0.01, key=jax.random.key(2), n_paths=8)
    b = sphnn.solve(sys_, X0, 0.2, 0.01, key=jax.random.key(2), n_paths=8, streams="per_step",
                    devices=1)
    np.testing.assert_array_equal(a.x, b.x)
    c = sphnn.solve(sys_, X0, 0.2, 0.01, key=jax.random.key(2), n_paths=8, streams="per_path")
    d = sphnn.solve(sys_, X0, 0.2, 0.01, key=jax.random.key(2), n_paths=20, streams="per_path")
    np.testing.assert_array_equal(c.x, d.x[:8])


def _run(args, env, timeout=400):
    return subprocess.run([sys.executable, WORKER, *args], env={**os.environ, **env},
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow  # subprocesses with 8 devices and two hosts; run by hand
def test_same_numbers_on_1_2_and_8_devices_and_two_processes(tmp_path):
    devs = tmp_path / "devices.npz"
    r = _run([str(devs), "1,2,8"],
             {"XLA_FLAGS": "--xla_force_host_platform_device_count=8"})
    assert r.returncode == 0, r.stderr[-3000:]
    from sphnn.distributed import launch

    two = tmp_path / "two.npz"
    procs = launch([sys.executable, WORKER, str(two)], 2, timeout=400,
                   env={"XLA_FLAGS": ""})
    assert all(p.returncode == 0 for p in procs), procs[0].stderr[-3000:]
    a, b = np.load(devs), np.load(two)
    assert "'paths'" in str(a["spec_8"]) and int(b["ndev_all"]) == 2
    for tag, res in (("2", a), ("8", a), ("all", b)):
        np.testing.assert_array_equal(res[f"x_{tag}"], a["x_1"])  # bitwise
        np.testing.assert_array_equal(res[f"Hmean_{tag}"], a["Hmean_1"])
        np.testing.assert_array_equal(res[f"xxmean_{tag}"], a["xxmean_1"])
        np.testing.assert_allclose(res[f"Hvar_{tag}"], a["Hvar_1"], rtol=1e-14, atol=1e-30)


def _job(seed):
    sys_ = mass_spring(sigma=0.3)
    o = sphnn.solve(sys_, jnp.array([1.0, 0.0]), 0.2, 0.01, key=jax.random.key(seed), n_paths=64,
                    observe="H")
    return np.asarray(o.observed["mean"])


@pytest.mark.slow  # ray.init alone takes 20+ s on the shared 2-core machine
@pytest.mark.skipif(not ray_available(), reason="Ray is not installed (extra sphnn[ray])")
def test_ray_fan_out_gives_the_serial_results():
    import ray
    import ray.cloudpickle

    # the workers cannot import this test module: ship _job by value
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    serial = map_jobs(_job, [0, 1, 2], backend="serial")
    try:
        parallel = map_jobs(_job, [0, 1, 2], backend="ray", num_cpus=2)
    finally:
        ray.shutdown()
    for s, p in zip(serial, parallel, strict=True):
        np.testing.assert_array_equal(s, p)
