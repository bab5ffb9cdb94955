"""sphnn.nn.models: structure by construction, and every model is an SPHS."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sphnn
from sphnn import nn


def _states(seed, k=64, n=2, scale=1.5):
    return scale * jax.random.normal(jax.random.key(seed), (k, n))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_R_symmetric_psd_and_projected_sigma_coisotropic(seed):
    model = nn.StochasticPHNN(4, width=16, damping="state", diffusion="full", noise_dim=3,
                              state_dependent_noise=True, coisotropic=True, init_noise=0.5,
                              key=jax.random.key(seed))
    xs = _states(seed + 10, n=4)

    @eqx.filter_jit
    def pieces(model, xs):
        R = jax.vmap(model.R_matrix)(xs)
        S = jax.vmap(model.diffusion, in_axes=(None, 0))(0.0, xs)
        g = jax.vmap(jax.grad(model.hamiltonian))(xs)
        return R, S, jnp.einsum("bi,bij->bj", g, S)

    R, S, resid = pieces(model, xs)
    assert float(jnp.max(jnp.abs(R - R.transpose(0, 2, 1)))) == 0.0
    assert float(jnp.min(jnp.linalg.eigvalsh(R))) >= -1e-12
    assert float(jnp.max(jnp.abs(resid))) < 1e-6
    # the projection is not trivial: the noise is still there
    assert float(jnp.min(jnp.linalg.norm(S, axis=(1, 2)))) > 1e-2
    # the system's own coisotropy residual agrees
    sys = model.as_system()
    z = jax.jit(jax.vmap(lambda x: sphnn.coisotropy_residual(sys, x)))(xs)
    assert float(jnp.max(jnp.abs(z))) < 1e-6


def test_phnn_dissipative_structure_and_system():
    model = nn.PHNN(2, width=16, force=True, t_scale=10.0, init_damping=0.4,
                    key=jax.random.key(0))
    N = model.damping()
    assert float(N[0, 0]) == pytest.approx(-0.4)
    sys = model.as_system(validate=True)  # R = [[0, 0], [0, −N]] is PSD
    xs = _states(1)
    ts = jnp.linspace(0, 10, xs.shape[0])
    f_model = jax.vmap(model.drift)(ts, xs)
    f_sys = jax.vmap(lambda t, x: sys.drift(t, x))(ts, xs)
    np.testing.assert_allclose(np.asarray(f_sys), np.asarray(f_model), atol=1e-12)
    # eq. mat by hand
    g = jax.vmap(jax.grad(model.hamiltonian))(xs)
    F = jax.vmap(model.force)(ts)[:, 0]
    np.testing.assert_allclose(np.asarray(f_model[:, 0]), np.asarray(g[:, 1]), atol=1e-12)
    np.testing.assert_allclose(np.asarray(f_model[:, 1]),
                               np.asarray(-g[:, 0] + N[0, 0] * g[:, 1] + F), atol=1e-12)
    # the force is the default input through G = [0; 1]: y = Gᵀ∇H = ∂H/∂p
    np.testing.assert_allclose(float(sys.output(0.0, xs[0])[0]), float(g[0, 1]), atol=1e-12)


def test_free_damping_can_fail_validation():
    model = nn.PHNN(2, width=8, damping="free", key=jax.random.key(0))
    injecting = eqx.tree_at(lambda m: m.N_param, model, jnp.array([[0.5]]))
    with pytest.raises(ValueError, match="positive semi-definite"):
        injecting.as_system(validate=True)


def test_hnn_and_mlp_as_systems():
    xs = _states(3)
    hnn = nn.HNN(2, width=16, key=jax.random.key(1))
    sys = hnn.as_system(validate=True)
    np.testing.assert_allclose(np.asarray(jax.vmap(lambda x: sys.drift(0.0, x))(xs)),
                               np.asarray(jax.vmap(hnn.drift, in_axes=(None, 0))(0.0, xs)),
                               atol=1e-12)
    # an HNN conserves its own energy: ∇Hᵀ J ∇H = 0
    L = sphnn.generator(sys)
    assert float(jnp.max(jnp.abs(jax.vmap(lambda x: L(0.0, x))(xs)))) < 1e-12
    for td in (False, True):
        mlp = nn.MLPField(2, width=16, time_dependent=td, t_scale=5.0, key=jax.random.key(2))
        s = mlp.as_system()
        f1 = jax.vmap(lambda x, s=s: s.drift(1.0, x))(xs)
        f2 = jax.vmap(mlp.drift, in_axes=(None, 0))(1.0, xs)
        np.testing.assert_allclose(np.asarray(f1), np.asarray(f2), atol=1e-12)
        assert float(s.hamiltonian(xs[0])) == 0.0


def test_stochastic_drift_is_ito_with_autodiff_correction():
    model = nn.StochasticPHNN(2, width=16, coisotropic=True, init_noise=0.4,
                              key=jax.random.key(4))
    sys = model.as_system()
    assert sys.convention == "stratonovich"
    x = jnp.array([0.7, -0.2])
    c = sphnn.ito_correction(sys)(x)
    assert float(jnp.linalg.norm(c)) > 1e-4
    np.testing.assert_allclose(np.asarray(model.drift(0.0, x)),
                               np.asarray(sys.declared_drift(0.0, x) + c), atol=1e-12)
    # by hand: ½ Σ_k (DΣ_k) Σ_k
    S = model.noise(x)
    D = jax.jacfwd(model.noise)(x)  # (n, m, n)
    by_hand = 0.5 * jnp.einsum("ikj,jk->i", D, S)
    np.testing.assert_allclose(np.asarray(c), np.asarray(by_hand), atol=1e-12)
    # the Itô reading of the same Σ is offered and has no correction
    ito = nn.StochasticPHNN(2, width=16, coisotropic=True, init_noise=0.4, convention="ito",
                            key=jax.random.key(4))
    np.testing.assert_allclose(np.asarray(ito.drift(0.0, x)),
                               np.asarray(sys.declared_drift(0.0, x)), atol=1e-12)


def test_coisotropic_model_is_weakly_passive_on_its_paths():
    from sphnn.energy import check_passivity

    model = nn.StochasticPHNN(2, width=16, damping="state", state_dependent_noise=True,
                              coisotropic=True, init_noise=0.3, key=jax.random.key(3))
    sys = model.as_system()
    traj = sphnn.simulate(sys, jnp.array([0.7, -0.3]), 2.0, 0.01, key=jax.random.key(0),
                          n_paths=200, scheme="heun")
    report = check_passivity(sys, traj, kind="weak")
    assert report.holds is True, report.verdict
    # and the energy is nearly conserved path by path (Stratonovich chain rule)
    H = jax.vmap(jax.vmap(sys.hamiltonian))(traj.x)
    assert float(jnp.max(H - H[:, :1])) < 1e-3


def test_smooth_activations_only():
    with pytest.raises(ValueError, match="non-smooth"):
        nn.PHNN(2, activation="relu")
    for act in ("tanh", "softplus", "sin", "silu"):
        nn.HNN(2, width=4, activation=act)


def test_config_rebuilds_skeleton():
    for model in (nn.PHNN(2, width=8, force=True, t_scale=3.0), nn.HNN(4, width=8),
                  nn.MLPField(3, width=8, time_dependent=True),
                  nn.StochasticPHNN(2, width=8, J="learned", diffusion="full", noise_dim=1,
                                    force=True)):
        cls = type(model)
        again = cls(**model.config())
        shapes = lambda m: [a.shape for a in jax.tree_util.tree_leaves(m)
                            if isinstance(a, jax.Array)]
        assert shapes(again) == shapes(model)
        assert model.n_params() > 0


def test_coisotropy_penalty_vanishes_only_for_the_projected_model():
    xs = _states(5)
    batch = nn.Batch(t=jnp.zeros(xs.shape[0]), x=xs, x_next=xs, dt=jnp.full(xs.shape[0], 0.1))
    penalty = nn.coisotropy_penalty(2.0)
    kw = dict(width=8, init_noise=0.3, key=jax.random.key(6))
    projected = float(penalty(nn.StochasticPHNN(2, coisotropic=True, **kw), batch))
    plain = nn.StochasticPHNN(2, **kw)
    raw = float(penalty(plain, batch))
    g = jax.vmap(jax.grad(plain.hamiltonian))(xs)
    by_hand = 2.0 * float(jnp.mean(jnp.sum((g @ plain.raw_noise(None)) ** 2, -1)))
    assert projected < 1e-20 and raw == pytest.approx(by_hand, rel=1e-12) and raw > 1e-4
