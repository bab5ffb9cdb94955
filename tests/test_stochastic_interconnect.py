"""General stochastic interconnection (shared and correlated noise across parts,
structure and control drivers in parts) and the discrete interconnection of
collocation-discretised parts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sphnn
from sphnn import PHS, damper, gyrator, interconnect, replicate
from sphnn.schemes.partwise import partwise
from sphnn.structure import as_dense
from sphnn.systems import mass_spring

A = mass_spring(m=1.0, k=2.0, c=0.3, sigma=0.4)
B = mass_spring(m=2.0, k=1.0, c=0.1, sigma=0.2)
X = jnp.array([0.3, -0.2, 0.5, 0.1])


def H(x):
    return A.hamiltonian(x[:2]) + B.hamiltonian(x[2:])


def _ledgers_equal(s1, t1, s2, t2, tol=1e-12):
    L1, L2 = sphnn.energy_ledger(s1, t1), sphnn.energy_ledger(s2, t2)
    return max(float(jnp.max(jnp.abs(getattr(L1, k) - getattr(L2, k)))) for k in L1.TERMS) < tol


def test_shared_disturbance_equals_the_hand_built_single_phs():
    # one Brownian column drives both masses (gain ½ on b): a common disturbance
    comp = interconnect({"a": A, "b": B}, gyrator("a", "b", 0.7), external=(),
                        shared_noise=[[("a", 0), ("b", 0, 0.5)]])
    assert comp.noise_dim == 1
    hand = PHS(H, as_dense(comp.J), R=as_dense(comp.R),
               noise=jnp.array([[0.0], [0.4], [0.0], [0.1]]))
    Kg = jnp.array([[0.0, 0.7], [-0.7, 0.0]])  # u = −K y: u_a = −0.7 y_b, u_b = 0.7 y_a
    Jb = jax.scipy.linalg.block_diag(as_dense(A.J), as_dense(B.J))
    Gb = jax.scipy.linalg.block_diag(as_dense(A.G), as_dense(B.G))
    assert float(jnp.max(jnp.abs(as_dense(comp.J) - (Jb - Gb @ Kg @ Gb.T)))) < 1e-14
    assert float(jnp.max(jnp.abs(as_dense(comp.noise) - hand.noise))) == 0.0
    kw = dict(key=jax.random.key(0), n_paths=16)
    t1 = sphnn.simulate(comp, X, 2.0, 0.01, **kw)
    t2 = sphnn.simulate(hand, X, 2.0, 0.01, **kw)
    assert float(jnp.max(jnp.abs(t1.x - t2.x))) < 1e-14  # same paths, hence the same law
    assert _ledgers_equal(comp, t1, hand, t2)  # and the same ledger


def test_shared_column_of_a_replicated_group_and_its_law():
    # a common disturbance on 4 agents equals private columns with correlation 1
    agent = mass_spring(c=0.5, sigma=0.3)
    shared = interconnect({"ag": replicate(agent, 4)}, shared_noise=[[("ag", 0)]])
    private = interconnect({"ag": replicate(agent, 4)}, correlation=np.ones((4, 4)))
    col = np.asarray(as_dense(shared.noise))
    assert col.shape == (8, 1) and np.allclose(col[1::2, 0], 0.3) and not col[0::2].any()
    S = np.asarray(as_dense(private.noise))
    # same drift and the same diffusion B C Bᵀ: the same law (additive noise)
    assert np.allclose(col @ col.T, S @ np.ones((4, 4)) @ S.T, atol=1e-15)
    x = jnp.linspace(-1.0, 1.0, 8)
    assert float(jnp.max(jnp.abs(shared.drift(0.0, x) - private.drift(0.0, x)))) == 0.0
    assert float(jnp.max(jnp.abs(shared.drift(0.0, x) - jnp.concatenate(
        [agent.drift(0.0, x[2 * i : 2 * i + 2]) for i in range(4)])))) < 1e-15


def test_correlation_over_the_composite_columns():
    C = [[1.0, 0.6], [0.6, 1.0]]
    comp = interconnect({"a": A, "b": B}, gyrator("a", "b", 0.7), external=(), correlation=C)
    hand = PHS(H, as_dense(comp.J), R=as_dense(comp.R),
               noise=jnp.array([[0.0, 0], [0.4, 0], [0.0, 0], [0, 0.2]]), correlation=C)
    # the same drift, Brownian columns and correlation: the same SDE (and the same
    # increments from one key, since the correlation factor is the same)
    assert float(jnp.max(jnp.abs(comp.drift(0.0, X) - hand.drift(0.0, X)))) < 1e-15
    assert float(jnp.max(jnp.abs(as_dense(comp.noise) - hand.noise))) == 0.0
    assert float(jnp.max(jnp.abs(comp.correlation - hand.correlation))) == 0.0


def test_drivers_in_parts_give_the_composite_correction_of_theorem_conv():
    eps_s, eps_c = 0.4, 0.3
    a_s = PHS(A.hamiltonian, A.J, R=A.R, G=A.G, structure_noise=eps_s, name="a_s")
    b_c = PHS(B.hamiltonian, B.J, R=B.R, G=B.G, control_noise=eps_c, name="b_c")
    coupling = gyrator("a", "b", 0.7) + damper("b", c=0.5)
    comp = interconnect({"a": a_s, "b": b_c}, coupling, external=())
    assert comp.convention == "stratonovich" and comp.noise_dim == 2
    K = jnp.array([[0.0, 0.7], [-0.7, 0.5]])  # u = −(K + D) y

    def columns(x):  # the hand-built single system: [ε_S V_S,a ⊕ 0, 0 ⊕ ε_C G_b u_b]
        y = jnp.concatenate([A.output(0.0, x[:2]), B.output(0.0, x[2:])])
        u = -K @ y
        c1 = jnp.concatenate([eps_s * a_s.structure_field(x[:2]), jnp.zeros(2)])
        c2 = jnp.concatenate([jnp.zeros(2), eps_c * (B.G @ u[1:])])
        return jnp.stack([c1, c2], 1)

    hand = PHS(H, as_dense(comp.J), R=as_dense(comp.R), noise=columns,
               convention="stratonovich", state_dim=4)
    @jax.jit
    def compare(x):
        # linear columns B_k = L_k x: the Itô correction ½ Σ_k (D B_k) B_k = ½ Σ_k L_k² x
        Ls = [jax.jacfwd(lambda z, k=k: columns(z)[:, k])(x) for k in range(2)]
        exact = 0.5 * sum(L @ L @ x for L in Ls)
        corr = comp.drift(0.0, x) - comp.stratonovich_drift(0.0, x)
        return (jnp.max(jnp.abs(comp.drift(0.0, x) - hand.drift(0.0, x))),
                jnp.max(jnp.abs(corr - exact)), jnp.max(jnp.abs(exact)),
                jnp.max(jnp.abs(as_dense(comp.noise_at(x)) - columns(x))))

    for x in (X, jnp.array([-1.0, 0.4, 0.2, -0.7])):
        drift_gap, corr_gap, size, col_gap = (float(v) for v in compare(x))
        assert drift_gap < 1e-14 and corr_gap < 1e-14 and size > 1e-3 and col_gap < 1e-15
    # a single part with its drivers is itself
    assert float(jnp.max(jnp.abs(interconnect({"a": a_s}).drift(0.0, X[:2])
                                 - a_s.drift(0.0, X[:2])))) < 1e-15
    solo = interconnect({"b": b_c})  # an external port keeps its control driver
    u = jnp.array([0.8])
    assert solo.control_noise == eps_c
    assert float(jnp.max(jnp.abs(solo.drift(0.0, X[2:], u) - b_c.drift(0.0, X[2:], u)))) < 1e-15


def test_general_interconnection_errors():
    with pytest.raises(ValueError, match="shared twice"):
        interconnect({"a": A, "b": B}, shared_noise=[[("a", 0)], [("a", 0), ("b", 0)]])
    with pytest.raises(ValueError, match="noise column"):
        interconnect({"a": A, "b": B}, shared_noise=[[("a", 3)]])
    with pytest.raises(ValueError, match="correlation must be"):
        interconnect({"a": A, "b": B}, correlation=np.eye(3))
    c1 = PHS(A.hamiltonian, A.J, G=A.G, control_noise=0.1)
    c2 = PHS(B.hamiltonian, B.J, G=B.G, control_noise=0.2)
    with pytest.raises(ValueError, match="different control-driver"):
        interconnect({"a": c1, "b": c2})


@pytest.mark.parametrize("stages", [2])  # midpoint (stages=1) is checked in docs/circuits.md
def test_discrete_interconnection_balance_is_the_sum_of_the_parts(stages):
    parts = {"a": A, "b": mass_spring(m=2.0, k=1.0, c=0.0, sigma=0.2)}
    comp = interconnect(parts, gyrator("a", "b", 0.7), external=())
    scheme = partwise(comp, parts, stages=stages)
    tr = sphnn.simulate(comp, X, 2.0, 0.01, key=jax.random.key(0), n_paths=8, scheme=scheme)
    bal = tr.balance
    for p in parts:  # each part's discrete balance holds exactly (quadratic H_p)
        res = bal[f"stored[{p}]"] - bal[f"dissipated[{p}]"] - bal[f"port[{p}]"] \
            - bal[f"noise[{p}]"]
        assert float(jnp.max(jnp.abs(res))) < 1e-14
        assert float(jnp.max(jnp.abs(bal[f"port[{p}]"]))) > 1e-4  # energy is exchanged
    # the discrete coupling is power-preserving: the ports' energies cancel
    assert float(jnp.max(jnp.abs(bal["port[a]"] + bal["port[b]"]))) < 1e-15
    for term in ("dissipated", "noise"):  # the composite's terms are the parts' sums
        total = bal[f"{term}[a]"] + bal[f"{term}[b]"]
        assert float(jnp.max(jnp.abs(bal[term] - total))) < 1e-15
    Hs = jax.vmap(jax.vmap(comp.hamiltonian))(tr.x)
    assert float(jnp.max(jnp.abs(jnp.diff(Hs, axis=1) - bal["stored[a]"] - bal["stored[b]"]))) \
        < 1e-14
