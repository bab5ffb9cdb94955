"""Dirac structures in kernel form and their composition (paper §1.2, def:oc2)."""

import jax.numpy as jnp
import numpy as np
import pytest

import sphnn
from sphnn import DiracStructure, ImplicitDiracError, compose
from sphnn.structure import as_dense, canonical_J
from sphnn.systems import mass_spring


def _random_dirac(rng, dims: dict) -> DiracStructure:
    """A random Dirac structure on the named ports: the graph of a random skew J,
    some ports read with flow and effort swapped, rows mixed by a random T."""
    m = sum(dims.values())
    A = rng.standard_normal((m, m))
    D = DiracStructure.graph(A - A.T, dims)
    swapped = [p for p in dims if rng.random() < 0.4]
    D = D.swap(*swapped)
    T = rng.standard_normal((m, m)) + 3 * np.eye(m)
    return DiracStructure(T @ D.F, T @ D.E, D.ports)


def test_random_compositions_are_dirac():
    rng = np.random.default_rng(2024)
    worst_iso, ranks_ok = 0.0, 0
    for _ in range(100):
        n1, n2, k = rng.integers(1, 5), rng.integers(1, 5), rng.integers(1, 4)
        DA = _random_dirac(rng, {"a": n1, "s": k})
        DB = _random_dirac(rng, {"s": k, "b": n2})
        assert DA.is_dirac() and DB.is_dirac()
        D = compose(DA, DB, ["s"])
        assert D.port_names == ["a", "b"] and D.dim == n1 + n2
        worst_iso = max(worst_iso, D.isotropy_residual)
        ranks_ok += D.rank == D.dim
        assert D.is_dirac(1e-10)
        # power balance on D: eᵀf = 0 for every member
        B = D.basis()
        z = B @ rng.standard_normal(B.shape[1])
        f, e = z[: D.dim], z[D.dim :]
        assert abs(e @ f) < 1e-10 * (1 + np.linalg.norm(z) ** 2)
        assert D.residual(f, e) < 1e-10
    assert worst_iso < 1e-10 and ranks_ok == 100


def test_is_dirac_detects_non_isotropic_and_non_maximal():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((4, 4))
    assert DiracStructure.graph(A - A.T).is_dirac()
    symmetric = DiracStructure(np.eye(4), A + A.T)
    assert symmetric.isotropy_residual > 0.1 and not symmetric.is_dirac()
    D = DiracStructure.graph(A - A.T)
    too_few = DiracStructure(D.F[:3], D.E[:3])  # isotropic but not maximal
    assert too_few.rank == 3 and too_few.isotropy_residual < 1e-12 and not too_few.is_dirac()
    assert DiracStructure.zero_junction(3).is_dirac() and DiracStructure.one_junction(3).is_dirac()


def test_composition_matches_gyrator_interconnection():
    """compose's sign convention (f, e) ∈ D_A, (−f, e) ∈ D_B over A's control
    port (u₁, y₁) and B's swapped control port (y₂, u₂) gives u₁ = −y₂,
    u₂ = y₁: the gyrator of interconnect."""
    a, b = mass_spring(m=1.0, k=1.0, c=0.3), mass_spring(m=2.0, k=3.0, c=0.1)
    DA = DiracStructure.from_phs(a).rename(storage="s1", resistive="r1")
    DB = DiracStructure.from_phs(b).rename(storage="s2", resistive="r2").swap("control")
    D = compose(DA, DB, ["control"])
    assert D.port_names == ["s1", "r1", "s2", "r2"] and D.is_dirac()
    sys = sphnn.interconnect({"a": a, "b": b}, sphnn.gyrator("a", "b"), external=())
    H = sys.hamiltonian
    closed = D.to_phs(H, ["s1", "s2"], resistive={"r1": a.R, "r2": b.R})
    assert float(jnp.max(jnp.abs(as_dense(closed.J) - as_dense(sys.J)))) < 1e-12
    assert float(jnp.max(jnp.abs(as_dense(closed.R) - as_dense(sys.R)))) < 1e-12
    # the opposite sign convention would give the other gyrator u₁ = y₂, u₂ = −y₁
    flipped = sphnn.interconnect({"a": a, "b": b}, sphnn.gyrator("a", "b", -1.0), external=())
    assert float(jnp.max(jnp.abs(as_dense(closed.J) - as_dense(flipped.J)))) > 1.0
    # without resistive ports the composition is the composite's own Dirac structure
    G = jnp.array([[0.0], [1.0]])
    a0 = sphnn.PHS(lambda x: 0.5 * x[0] ** 2 + 0.5 * x[1] ** 2, canonical_J(1), G=G)
    b0 = sphnn.PHS(lambda x: 1.5 * x[0] ** 2 + 0.25 * x[1] ** 2, canonical_J(1), G=G)
    D0 = compose(DiracStructure.from_phs(a0).rename(storage="s1"),
                 DiracStructure.from_phs(b0).rename(storage="s2").swap("control"), ["control"])
    sys0 = sphnn.interconnect({"a": a0, "b": b0}, sphnn.gyrator("a", "b"), external=())
    own = DiracStructure.from_phs(sys0)
    assert own.ports == (("storage", 4),) and D0.is_dirac()
    assert DiracStructure(D0.F, D0.E, own.ports).equals(own)
    assert not DiracStructure(D0.F, D0.E, own.ports).equals(
        DiracStructure.from_phs(sphnn.interconnect({"a": a0, "b": b0}, external=())))


def test_round_trip_phs_dirac_phs():
    sys = mass_spring(m=2.0, k=3.0, c=0.4, sigma=0.2)
    D = DiracStructure.from_phs(sys, noise="noise")
    assert D.port_names == ["storage", "resistive", "control", "noise"] and D.is_dirac()
    back = D.to_phs(sys.hamiltonian, "storage", resistive={"resistive": sys.R},
                    control="control", noise="noise")
    for field in ("J", "R", "G", "noise"):
        diff = as_dense(getattr(back, field)) - as_dense(getattr(sys, field))
        assert float(jnp.max(jnp.abs(diff))) < 1e-12, field


def test_explicit_and_implicit_junctions():
    # 1-junction: common flow ẋ₁ = ẋ₂ = −u, efforts add up: y = −(e₁ + e₂)
    D = DiracStructure.one_junction(3, [("s1", 1), ("s2", 1), ("c", 1)])
    sys = D.to_phs(lambda x: 0.5 * jnp.sum(x**2), ["s1", "s2"], control="c")
    assert float(jnp.max(jnp.abs(as_dense(sys.G) - jnp.array([[-1.0], [-1.0]])))) < 1e-12
    assert float(jnp.max(jnp.abs(as_dense(sys.J)))) < 1e-12 and sys.R is None
    # two storage elements on a 0-junction: e₁ = e₂ is an algebraic constraint (a DAE),
    # closed as the constrained system ẋ = Bλ, 0 = Bᵀ∇H with B ∝ (1, −1)
    D0 = DiracStructure.zero_junction(2, [("s1", 1), ("s2", 1)])
    closed = D0.to_phs(lambda x: 0.5 * jnp.sum(x**2), ["s1", "s2"])
    B = np.asarray(as_dense(closed.J))[:2, 2]
    assert closed.multiplier_dim == 1
    assert abs(abs(B @ np.array([1.0, -1.0])) / np.sqrt(2) - 1) < 1e-12
    assert "e[s1,0]" in dict(closed.params)["constraints"]
    # a constraint on the inputs (two current sources in series) stays an error
    D1 = DiracStructure.one_junction(3, [("s", 1), ("c1", 1), ("c2", 1)])
    with pytest.raises(ImplicitDiracError, match="algebraic constraint") as err:
        D1.to_phs(lambda x: 0.5 * jnp.sum(x**2), "s", control=["c1", "c2"])
    report = err.value.report
    assert report.constraints.shape == (1, 3) and report.undetermined.shape == (1, 3)
    assert "u[c1,0]" in str(err.value) and "Lagrange" in str(err.value)
    with pytest.raises(ValueError, match="unassigned"):
        D.to_phs(lambda x: 0.0, ["s1", "s2"])


def test_compose_errors():
    D = DiracStructure.graph(np.array([[0.0, 1.0], [-1.0, 0.0]]), {"a": 1, "b": 1})
    with pytest.raises(ValueError, match="repeat port names"):
        compose(D, D, ["a"])
    with pytest.raises(KeyError, match="no port named 'z'"):
        compose(D, D, ["z"])
    E = DiracStructure.graph(np.zeros((3, 3)), {"a": 2, "c": 1})
    with pytest.raises(ValueError, match="pairs"):
        compose(D, E, ["a"])
