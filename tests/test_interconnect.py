"""Interconnection of SPHS (SPEC §3, paper Proposition prop:51)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest

import sphnn
from sphnn.interconnect import mass, spring
from sphnn.structure import as_dense, canonical_J, matvec, rmatvec
from sphnn.systems import agents_ring, agents_ring_initial, mass_spring, stochastic_rotation


def ring(N, alpha=1.0, beta=0.5, sigma=0.1, **kw):
    """The agents ring as N springs (headways Q_n) and N agents (momenta p_n):
    spring n sits between agent n and agent n+1, a damper β beside it."""
    n = np.arange(N)
    nxt = (n + 1) % N
    coupling = (sphnn.gyrator(("spring", n), ("agent", n))
                + sphnn.gyrator(("agent", nxt), ("spring", n))
                + sphnn.damper(("agent", n), ("agent", nxt), beta))
    parts = {"spring": sphnn.replicate(spring(alpha**2), N),
             "agent": sphnn.replicate(mass(1.0, sigma=sigma), N)}
    return sphnn.interconnect(parts, coupling, external="agent", name="ring", **kw)


def _max_abs(a, b):
    return float(jnp.max(jnp.abs(jnp.asarray(a) - jnp.asarray(b))))


@eqx.filter_jit
def _differences(S, R, v, w, x):
    """Largest |S − R| of every structure field applied to random vectors."""
    d = lambda a, b: jnp.max(jnp.abs(a - b))
    return dict(
        J=d(matvec(S.J, v), matvec(R.J, v)), R=d(matvec(S.R, v), matvec(R.R, v)),
        noise=d(matvec(S.noise, w), matvec(R.noise, w)), G=d(matvec(S.G, w), matvec(R.G, w)),
        GT=d(rmatvec(S.G, v), rmatvec(R.G, v)), H=jnp.abs(S.hamiltonian(x) - R.hamiltonian(x)),
        grad=d(S.grad_H(x), R.grad_H(x)), drift=d(S.drift(0.0, x), R.drift(0.0, x)),
    )


@pytest.mark.parametrize("N, dense", [(6, True), (257, False)])
def test_ring_from_components_is_agents_ring(N, dense):
    alpha, beta, sigma = 1.3, 0.7, 0.2
    S = ring(N, alpha, beta, sigma)
    R = agents_ring(N, alpha=alpha, beta=beta, sigma=sigma)
    assert isinstance(S.J, jax.Array) == dense
    assert (S.state_dim, S.input_dim, S.noise_dim) == (R.state_dim, R.input_dim, R.noise_dim)
    rng = np.random.default_rng(0)
    V = jnp.asarray(rng.standard_normal((5, 2 * N)))
    W = jnp.asarray(rng.standard_normal((5, N)))
    X = jnp.asarray(rng.standard_normal((5, 2 * N)))
    diffs = jax.vmap(lambda v, w, x: _differences(S, R, v, w, x))(V, W, X)
    worst = {k: float(jnp.max(v)) for k, v in diffs.items()}
    assert max(worst.values()) < 1e-12 * N, worst
    # the dampers are resistive couplings: R = β DᵀD is not block-diagonal
    v = jnp.zeros(2 * N).at[N + 1].set(1.0)
    assert float(matvec(S.R, v)[N]) == pytest.approx(-beta)


def test_gyrator_mass_springs_midpoint_conserves_energy():
    a, b = mass_spring(m=1.0, k=1.0), mass_spring(m=2.0, k=3.0)
    sys = sphnn.interconnect({"a": a, "b": b}, sphnn.gyrator(("a", 0), ("b", 0), 0.7))
    J = np.asarray(as_dense(sys.J))
    assert np.max(np.abs(J + J.T)) == 0.0
    # u_a = −0.7 y_b = −0.7 p_b/2: the (p_a, p_b) entry of J_c is −0.7
    assert J[1, 3] == pytest.approx(-0.7) and J[3, 1] == pytest.approx(0.7)
    assert sys.R is not None and float(np.max(np.abs(as_dense(sys.R)))) == 0.0
    traj = sphnn.simulate(sys, jnp.array([1.0, 0.0, 0.0, 0.5]), 100.0, 0.01, scheme="midpoint")
    assert traj.n_times == 10_001
    H = jax.vmap(jax.vmap(sys.hamiltonian))(traj.x)
    assert float(jnp.max(jnp.abs(H - H[:, :1]))) < 1e-12
    # energy really flows between the parts
    Ha = jax.vmap(jax.vmap(a.hamiltonian))(traj.part("a").x)
    assert float(Ha.max() - Ha.min()) > 0.3
    assert traj.part("b").x.shape == (1, 10_001, 2)
    np.testing.assert_array_equal(traj.part("b").x, traj.x[:, :, 2:4])


def _coisotropic_oscillator(c=0.3, s=0.4):
    """Damped oscillator with Stratonovich noise S∇H (S skew): coisotropic."""
    J2 = canonical_J(1)
    H = lambda x: 0.5 * x[0] ** 2 + 0.25 * x[1] ** 2
    grad = jax.grad(H)
    return sphnn.PHS(H, J2, R=jnp.diag(jnp.array([0.0, c])), G=jnp.array([[0.0], [1.0]]),
                     noise=lambda x: s * (J2 @ grad(x))[:, None], convention="stratonovich",
                     state_dim=2, name="osc")


def test_msp_closed_under_gyrator_interconnection():
    rot, osc = stochastic_rotation(0.5), _coisotropic_oscillator()
    sys = sphnn.interconnect({"rot": rot, "osc": osc}, sphnn.gyrator(("rot", 0), ("osc", 0), 1.3),
                             external=())
    assert sys.convention == "stratonovich" and sys.input_dim == 0 and sys.noise_dim == 2
    # structural MSP conditions of the composite
    J, R = np.asarray(as_dense(sys.J)), np.asarray(as_dense(sys.R))
    assert np.max(np.abs(J + J.T)) == 0.0
    assert np.min(np.linalg.eigvalsh(R)) >= -1e-14
    X = jnp.asarray(np.random.default_rng(0).standard_normal((50, 4)))
    resid = jax.vmap(lambda x: sphnn.coisotropy_residual(sys, x))(X)
    assert float(jnp.max(jnp.abs(resid))) < 1e-14
    traj = sphnn.simulate(sys, jnp.array([1.0, 0.0, 0.5, -0.5]), 1.0, 0.01,
                          key=jax.random.key(1), n_paths=32, scheme="midpoint")
    H = jax.vmap(jax.vmap(sys.hamiltonian))(traj.x)
    # Stratonovich + coisotropic: dH = −∇HᵀR∇H dt on every path (midpoint: exactly)
    assert float(jnp.max(jnp.diff(H, axis=1))) < 1e-12
    assert float(jnp.mean(H[:, -1] - H[:, 0])) < -0.03
    report = sphnn.check_passivity(sys, traj, kind="msp")
    assert report.holds, report.verdict


def test_msp_lost_when_a_part_reads_its_noise_in_ito_sense():
    # Mixed conventions are converted to Itô; the Itô-read rotation injects energy.
    rot, osc = stochastic_rotation(0.5, convention="ito"), _coisotropic_oscillator()
    sys = sphnn.interconnect({"rot": rot, "osc": osc}, sphnn.gyrator(("rot", 0), ("osc", 0), 1.3),
                             external=())
    assert sys.convention == "ito"
    traj = sphnn.simulate(sys, jnp.array([1.0, 0.0, 0.5, -0.5]), 1.0, 0.01,
                          key=jax.random.key(1), n_paths=32, scheme="euler_maruyama")
    assert not sphnn.check_passivity(sys, traj, kind="msp").holds


def test_mixed_conventions_are_converted_to_ito():
    c = 0.8
    ito = mass_spring(m=1.0, k=2.0, sigma=0.3)
    strat = stochastic_rotation(c)  # Stratonovich, Σ = cJx: Itô correction −½c²x
    sys = sphnn.interconnect([ito, strat], sphnn.gyrator(("mass_spring", 0),
                                                         ("stochastic_rotation", 0)))
    assert sys.convention == "ito"
    assert [p for p, _ in sys.parts] == ["mass_spring", "stochastic_rotation"]
    x = jnp.asarray(np.random.default_rng(3).standard_normal(4))
    J, R = as_dense(sys.J), as_dense(sys.R)
    expected = (J - R) @ sys.grad_H(x) + jnp.concatenate([jnp.zeros(2), -0.5 * c**2 * x[2:]])
    assert _max_abs(sys.drift(0.0, x), expected) < 1e-12
    # and the same composite read as Stratonovich throughout has no correction for part 1
    assert _max_abs(sys.stratonovich_drift(0.0, x), (J - R) @ sys.grad_H(x)) < 1e-12


def _pendulum_like(a):
    """A 2-state part with state-dependent J, R and G."""
    H = lambda x: 0.5 * x[0] ** 2 + 0.5 * a * x[1] ** 2
    J = lambda x: (1.0 + x[0] ** 2) * canonical_J(1)
    R = lambda x: jnp.diag(jnp.array([0.0, 0.1 + x[1] ** 2]))
    G = lambda x: jnp.array([[0.0], [1.0 + 0.5 * jnp.sin(x[0])]])
    return sphnn.PHS(H, J, R=R, G=G, state_dim=2, name="pend")


def test_state_dependent_parts_and_replicated_groups_match_dense_assembly():
    p = _pendulum_like(2.0)
    single = mass_spring(m=1.5, k=0.5, c=0.2)
    coupling = (sphnn.gyrator(("pend", [0, 1, 2]), ("pend", [1, 2, 0]), [0.3, -0.8, 1.1])
                + sphnn.feedback("ms", ("pend", 1), 0.6)
                + sphnn.damper("pend1", "ms", 0.25))
    sys = sphnn.interconnect({"pend": sphnn.replicate(p, 3), "ms": single}, coupling)
    assert callable(sys.J) and not isinstance(sys.J, lx.AbstractLinearOperator)
    assert dict(sys.parts)["pend2"] == (4, 6) and dict(sys.parts)["ms"] == (6, 8)
    # dense reference: u = −(K + D) y + v over the ports (pend0, pend1, pend2, ms)
    K = np.zeros((4, 4))
    # gyrators K[a, b] = r, K[b, a] = −r; feedback: u_ms = −0.6 y_pend1, u_pend1 = 0.6 y_ms
    for i, j, r in ((0, 1, 0.3), (1, 2, -0.8), (2, 0, 1.1), (3, 1, 0.6)):
        K[i, j] += r
        K[j, i] -= r
    D = 0.25 * np.array([[0, 0, 0, 0], [0, 1, 0, -1], [0, 0, 0, 0], [0, -1, 0, 1]])
    x = jnp.asarray(np.random.default_rng(5).standard_normal(8))
    v = jnp.array([0.1, -0.2, 0.3, 0.4])
    blocks = [p] * 3 + [single]

    @eqx.filter_jit
    def evaluate(sys, x):
        parts = [x[2 * i : 2 * i + 2] for i in range(4)]
        pairs = list(zip(blocks, parts, strict=True))
        dense = lambda f: jax.scipy.linalg.block_diag(*[as_dense(f(s, xi)) for s, xi in pairs])
        Jb, Rb, Gb = dense(PHS_J), dense(PHS_R), dense(PHS_G)
        Jc, Rc = Jb - Gb @ K @ Gb.T, Rb + Gb @ D @ Gb.T
        e = sys.grad_H(x)
        Hsum = sum(s.hamiltonian(xi) for s, xi in pairs)
        d = lambda a, b: jnp.max(jnp.abs(a - b))
        return dict(J=d(as_dense(sys.J_at(x)), Jc), R=d(as_dense(sys.R_at(x)), Rc),
                    G=d(as_dense(sys.G_at(x)), Gb),
                    drift=d(sys.drift(0.0, x, v), (Jc - Rc) @ e + Gb @ v),
                    y=d(sys.output(0.0, x), Gb.T @ e), H=jnp.abs(sys.hamiltonian(x) - Hsum),
                    power=jnp.abs(e @ as_dense(sys.J_at(x)) @ e))  # skew: creates no energy

    worst = {k: float(v) for k, v in evaluate(sys, x).items()}
    assert max(worst.values()) < 1e-12, worst


PHS_J = lambda s, x: s.J_at(x)
PHS_R = lambda s, x: s.R_at(x)
PHS_G = lambda s, x: s.G_at(x)


def test_non_skew_coupling_is_rejected():
    a, b = mass_spring(), mass_spring(k=2.0)
    message = r"skew.*K\[a\[0\], b\[0\]\] = 1 but K\[b\[0\], a\[0\]\] = 1"
    with pytest.raises(ValueError, match=message):
        sphnn.interconnect({"a": a, "b": b}, np.array([[0.0, 1.0], [1.0, 0.0]]))
    with pytest.raises(ValueError, match="skew"):  # an edge without its reciprocal
        sphnn.interconnect({"a": a, "b": b}, sphnn.Coupling.edges(("a", 0), ("b", 0), 1.0))
    with pytest.raises(ValueError, match="negative damper"):
        sphnn.damper("a", "b", -0.1)
    with pytest.raises(ValueError, match="symmetric PSD"):
        sphnn.interconnect({"a": a, "b": b}, sphnn.Coupling.resistive([[1.0, 2.0], [2.0, 1.0]]))
    # reciprocal edges are the graph form of the gyrator
    via_edges = sphnn.interconnect({"a": a, "b": b}, sphnn.Coupling.edges(
        [("a", 0), ("b", 0)], [("b", 0), ("a", 0)], [0.7, -0.7]))
    via_gyrator = sphnn.interconnect({"a": a, "b": b}, sphnn.gyrator("a", "b", 0.7))
    assert _max_abs(as_dense(via_edges.J), as_dense(via_gyrator.J)) == 0.0


def test_parts_names_ports_and_errors():
    ms = mass_spring()
    sys = sphnn.interconnect([ms, ms, mass(2.0)], sphnn.gyrator("mass_spring0", "mass"))
    assert [p for p, _ in sys.parts] == ["mass_spring0", "mass_spring1", "mass"]
    traj = sphnn.simulate(sys, jnp.arange(5.0), 0.1, 0.01)
    assert traj.meta["parts"] == {"mass_spring0": [0, 2], "mass_spring1": [2, 4], "mass": [4, 5]}
    np.testing.assert_array_equal(traj.part("mass").x, traj.x[:, :, 4:])
    with pytest.raises(KeyError, match="unknown part 'spring'"):
        sphnn.interconnect([ms, mass()], sphnn.gyrator("spring", "mass"))
    with pytest.raises(ValueError, match="input"):
        sphnn.interconnect([ms, mass()], sphnn.gyrator(("mass_spring", 1), "mass"))
    # a part's structure driver becomes a (Stratonovich) noise column of the composite
    noisy = sphnn.PHS(ms.hamiltonian, ms.J, G=ms.G, structure_noise=0.1)
    assert sphnn.interconnect([noisy, mass()]).noise_dim == 1
    forced = mass_spring(forcing="sin(3*t)")
    with pytest.raises(ValueError, match="default control"):
        sphnn.interconnect({"f": forced, "m": mass()}, sphnn.gyrator("f", "m"), external="m")
    # a forcing on an external port stays the composite's default input
    sys = sphnn.interconnect({"f": forced, "m": mass()}, sphnn.gyrator("f", "m"))
    x = jnp.array([0.1, 0.2, 0.3])
    assert _max_abs(sys.default_input(0.5, x), jnp.array([jnp.sin(1.5), 0.0])) < 1e-15


def test_chain_conserves_momentum_and_energy_without_damping():
    N = 20
    n = np.arange(N - 1)
    chain = sphnn.interconnect(
        {"mass": sphnn.replicate(mass(1.0), N), "spring": sphnn.replicate(spring(4.0), N - 1)},
        sphnn.gyrator(("spring", n), ("mass", n)) + sphnn.gyrator(("mass", n + 1), ("spring", n)),
        external=(), dense=False)
    x0 = jnp.concatenate([jnp.zeros(N).at[0].set(1.0), jnp.zeros(N - 1)])
    traj = sphnn.simulate(chain, x0, 3.0, 0.01, scheme="midpoint", save_every=50)
    p = traj.x[0, :, :N]
    assert float(jnp.max(jnp.abs(p.sum(1) - 1.0))) < 1e-12  # free ends: Σp conserved
    H = jax.vmap(chain.hamiltonian)(traj.x[0])
    assert float(jnp.max(jnp.abs(H - H[0]))) < 1e-12
    assert float(jnp.abs(p[-1, 1:]).max()) > 0.05  # the pulse travelled


def _leaf_sizes(tree):
    leaves = jax.tree_util.tree_leaves(eqx.filter(tree, eqx.is_array))
    return [int(np.size(leaf)) for leaf in leaves]


def test_large_ring_is_matrix_free_and_simulates():
    N = 10_000
    sys = ring(N)
    n = 2 * N
    for op in (sys.J, sys.R, sys.G, sys.noise):
        assert isinstance(op, lx.FunctionLinearOperator)
    sizes = _leaf_sizes(sys)
    assert max(sizes) <= 8 * n and sum(sizes) <= 40 * n  # linear in N: no n×n array
    x0 = agents_ring_initial(N)
    traj = sphnn.simulate(sys, x0, 1.0, 0.01, key=jax.random.key(0), n_paths=64, save_every=100)
    assert traj.x.shape == (64, 2, n) and bool(jnp.all(jnp.isfinite(traj.x)))
    Q = traj.x[:, -1, :N]
    assert float(jnp.max(jnp.abs(Q.sum(1) - N))) < 1e-8  # Σ Q_n is conserved on every path
    assert traj.part("agent3").x.shape == (64, 2, 1)
    np.testing.assert_array_equal(traj.part("spring").x, traj.x[:, :, :N])


def test_ring_paths_equal_agents_ring_paths():
    N = 100
    x0 = agents_ring_initial(N)
    kw = dict(key=jax.random.key(7), n_paths=8, save_every=50)
    a = sphnn.simulate(ring(N), x0, 1.0, 0.01, **kw)
    b = sphnn.simulate(agents_ring(N), x0, 1.0, 0.01, **kw)
    assert _max_abs(a.x, b.x) < 1e-12
