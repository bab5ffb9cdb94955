"""The fast paths of issue 14 give the same numbers as the general ones.

- the structured agents ring (SeparablePHS) against the same ring as a plain
  PHS with lineax operators: drift, noise, Euler–Maruyama paths;
- the simplified Newton (default ``iteration="auto"``) against the full Newton
  (``"newton"``) on the Duffing oscillator: same paths to the solve tolerance,
  the discrete gradient's balance at round-off, Gauss-2's defect unchanged;
- Picard with the contraction bound and Newton–Krylov on a ring: converged,
  same paths, |ΔH| per step at round-off for the undamped noise-free ring;
- Gauss–Seidel sweeps of a separable system and one Newton matrix shared by all
  paths give the same steps as the generic solves;
- gradients of the simplified Newton (custom implicit-function JVP) against
  finite differences;
- the fused small products (``matmul``, ``rmatvec``, ``inner``) against dense
  ones, and no matrix-product kernel left in a 2-D implicit step;
- the ring's shifts against ``jnp.roll``, and a run without any input leaving out
  the supplied power (same paths, the ledger closing) while a system's own default
  control is still supplied.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest

import sphnn
from sphnn.operators import SMALL, inner, matmul, matvec, rmatvec
from sphnn.schemes import DiscreteGradient, Gauss2, Midpoint
from sphnn.structured import SeparablePHS
from sphnn.systems import agents_ring, agents_ring_initial, duffing


def generic_ring(N, alpha=1.0, beta=0.5, sigma=0.1):
    """The agents ring as a plain PHS (autodiff ∇H, operators on the flat state)."""
    state = jax.ShapeDtypeStruct((2 * N,), jnp.float64)
    agents = jax.ShapeDtypeStruct((N,), jnp.float64)
    D = lambda v: jnp.roll(v, -1) - v
    DT = lambda v: jnp.roll(v, 1) - v
    J = lx.FunctionLinearOperator(lambda z: jnp.concatenate([D(z[N:]), -DT(z[:N])]), state)
    R = lx.FunctionLinearOperator(
        lambda z: jnp.concatenate([jnp.zeros(N), beta * DT(D(z[N:]))]), state,
        (lx.symmetric_tag, lx.positive_semidefinite_tag))
    lift = lambda w: jnp.concatenate([jnp.zeros_like(w), w])
    G = lx.FunctionLinearOperator(lift, agents)
    S = lx.FunctionLinearOperator(lambda w: sigma * lift(w), agents)
    H = lambda z: 0.5 * alpha**2 * jnp.sum(z[:N] ** 2) + 0.5 * jnp.sum(z[N:] ** 2)
    return sphnn.PHS(H, J, R=R, G=G, noise=S)


def test_structured_ring_matches_generic_phs():
    N = 6
    fast, slow = agents_ring(N, alpha=1.3), generic_ring(N, alpha=1.3)
    assert isinstance(fast, SeparablePHS)
    x = agents_ring_initial(N) + 0.1 * jax.random.normal(jax.random.key(0), (2 * N,))
    w = jax.random.normal(jax.random.key(1), (N,))
    u = jax.random.normal(jax.random.key(2), (N,))
    np.testing.assert_allclose(fast.drift(0.0, x, u), slow.drift(0.0, x, u), atol=1e-14)
    np.testing.assert_allclose(fast.grad_H(x), slow.grad_H(x), atol=1e-14)
    np.testing.assert_allclose(fast.noise_increment(0.0, x, w), slow.noise_increment(0.0, x, w),
                               atol=1e-14)
    np.testing.assert_allclose(fast.euler_step(0.0, x, 0.01, w, lambda t, z: u),
                               slow.euler_step(0.0, x, 0.01, w, lambda t, z: u), atol=1e-14)
    kw = dict(key=jax.random.key(3), n_paths=4, save_every=10)
    a = sphnn.solve(fast, x, 0.2, 0.01, **kw)
    b = sphnn.solve(slow, x, 0.2, 0.01, **kw)
    np.testing.assert_allclose(a.x, b.x, atol=1e-12)
    c = sphnn.solve(fast.noise_free(), x, 0.1, 0.01, scheme="midpoint", save_every=5)
    d = sphnn.solve(slow.noise_free(), x, 0.1, 0.01, scheme="midpoint", save_every=5)
    assert isinstance(fast.noise_free(), SeparablePHS)
    np.testing.assert_allclose(c.x, d.x, atol=1e-12)


@pytest.mark.parametrize("cls, sigma", [(Midpoint, 0.1), (Gauss2, 0.0), (DiscreteGradient, 0.1)])
def test_simplified_newton_same_paths_and_balance(cls, sigma):
    sys = duffing(sigma=sigma)
    x0 = jax.random.uniform(jax.random.key(0), (8, 2), minval=-1.5, maxval=1.5)
    kw = dict(key=jax.random.key(1), save_every=1)
    fast = sphnn.simulate(sys, x0, 1.0, 0.05, scheme=cls(), **kw)
    full = sphnn.simulate(sys, x0, 1.0, 0.05, scheme=cls(iteration="newton"), **kw)
    np.testing.assert_allclose(fast.x, full.x, atol=1e-11)
    ra = np.abs(np.asarray(sphnn.energy_ledger(sys, fast).residual)).max()
    rb = np.abs(np.asarray(sphnn.energy_ledger(sys, full).residual)).max()
    if cls is DiscreteGradient:
        assert ra < 1e-13  # round-off
    else:
        assert ra == pytest.approx(rb, rel=1e-6, abs=1e-13)  # the scheme's own defect


@pytest.mark.parametrize("iteration", ["picard",
                                       pytest.param("auto", marks=pytest.mark.slow)])
def test_large_ring_midpoint_conserves_energy(iteration):
    N = 150  # 300 unknowns: above the dense limit, "auto" is Newton–Krylov
    sys = agents_ring(N, beta=0.0, sigma=0.0)
    x0 = agents_ring_initial(N)[None] + 0.1 * jax.random.normal(jax.random.key(0), (2, 2 * N))
    sol = sphnn.solve(sys, x0, 0.1, 0.01, scheme=Midpoint(iteration=iteration))
    assert bool(sol.ok.all())
    E = jax.vmap(jax.vmap(sys.hamiltonian))(sol.x)
    assert float(jnp.abs(jnp.diff(E, axis=1)).max()) < 1e-12 * float(E.max())
    ref = sphnn.solve(generic_ring(N, beta=0.0, sigma=0.0).noise_free(), x0, 0.1, 0.01,
                      scheme=Midpoint(iteration="picard"))
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-11)


def test_picard_reports_no_contraction():
    # h·Lip(f) ≫ 1: the fixed-point map expands, the step is reported as failed
    sys = sphnn.PHS(lambda x: 0.5 * 400.0 * jnp.sum(x**2), sphnn.structure.canonical_J(1))
    sol = sphnn.solve(sys, jnp.array([1.0, 0.0]), 0.5, 0.1, scheme=Midpoint(iteration="picard"))
    assert int(sol.status[0]) == 2  # NOT_CONVERGED


def test_implicit_root_gradient_matches_finite_differences():
    # (midpoint and gauss2 on the simplified Newton: tests/test_solve.py)
    sys = duffing(gamma=0.0)

    def loss(x0, scheme):
        sol = sphnn.solve(sys, x0, 0.5, 0.05, scheme=scheme)
        return jnp.sum(sol.x[:, -1] ** 2)

    x0, eps = jnp.array([1.0, 0.3]), 1e-6
    for scheme in (DiscreteGradient(), Midpoint(iteration="picard")):
        g = jax.grad(loss)(x0, scheme)
        fd = [(loss(x0.at[i].add(eps), scheme) - loss(x0.at[i].add(-eps), scheme)) / (2 * eps)
              for i in range(2)]
        np.testing.assert_allclose(np.asarray(g), np.asarray(fd), rtol=1e-6, atol=1e-9)



def test_gauss_seidel_sweeps_match_the_generic_stage_solve():
    # the separable ring's Picard iteration sweeps its halves (Gauss–Seidel, here for
    # the 2-stage Gauss method); the same ring as a plain PHS iterates on the full
    # state: same stage solution, with damping, noise and a feedback input
    N = 4
    fast, slow = agents_ring(N, beta=0.3, sigma=0.2), generic_ring(N, beta=0.3, sigma=0.2)
    x0 = agents_ring_initial(N)[None] + 0.1 * jax.random.normal(jax.random.key(5), (3, 2 * N))
    kw = dict(key=jax.random.key(6), save_every=5, control=lambda t, x: 0.1 * x[N:])
    a = sphnn.solve(fast, x0, 0.1, 0.01, scheme=Gauss2(iteration="picard"), **kw)
    b = sphnn.solve(slow, x0, 0.1, 0.01, scheme=Gauss2(iteration="picard"), **kw)
    assert bool(a.ok.all()) and bool(b.ok.all())
    np.testing.assert_allclose(a.x, b.x, atol=1e-11)
    for k in ("dissipated", "supplied", "noise"):
        np.testing.assert_allclose(a.balance[k], b.balance[k], atol=1e-11)


def test_shared_jacobian_gives_the_same_steps():
    # linear drift, additive noise: the Newton matrix is the same on every path
    N = 3
    sys = agents_ring(N)
    x0 = agents_ring_initial(N)[None] + 0.1 * jax.random.normal(jax.random.key(7), (4, 2 * N))
    kw = dict(key=jax.random.key(8), save_every=2)
    a = sphnn.solve(sys, x0, 0.2, 0.02, scheme=Gauss2(shared_jacobian=True), **kw)
    b = sphnn.solve(sys, x0, 0.2, 0.02, scheme=Gauss2(), **kw)
    assert bool(a.ok.all())
    np.testing.assert_allclose(a.x, b.x, atol=1e-12)
    # nonlinear (Duffing): the shared matrix is approximate, the solution the same
    d = duffing()
    y0 = jax.random.uniform(jax.random.key(9), (4, 2), minval=-1.5, maxval=1.5)
    dg = DiscreteGradient
    c = sphnn.solve(d, y0, 0.5, 0.05, scheme=dg(shared_jacobian=True), save_every=5)
    e = sphnn.solve(d, y0, 0.5, 0.05, scheme=dg(), save_every=5)
    assert bool(c.ok.all())
    np.testing.assert_allclose(c.x, e.x, atol=1e-10)


@pytest.mark.parametrize("k", [SMALL, SMALL + 1])
def test_fused_small_products_match_dense(k):
    A, B, v = (jax.random.normal(jax.random.key(i), shape)
               for i, shape in enumerate([(3, k), (k, 5), (k,)]))
    np.testing.assert_allclose(matmul(A, B), np.asarray(A) @ np.asarray(B), rtol=1e-13)
    np.testing.assert_allclose(rmatvec(A.T, v), np.asarray(A) @ np.asarray(v), rtol=1e-13)
    np.testing.assert_allclose(matvec(A, v), np.asarray(A) @ np.asarray(v), rtol=1e-13)
    assert float(inner(v, v)) == pytest.approx(float(np.dot(v, v)), rel=1e-14)


@pytest.mark.parametrize("scheme", [Midpoint(), Gauss2(), DiscreteGradient()])
def test_small_implicit_step_has_no_matrix_product_kernel(scheme):
    """Vmapped over paths, a product of 2 × 2 matrices is a batched dot that XLA:CPU runs
    as a multi-threaded kernel of its own (about twice the step's CPU time)."""
    x0 = jax.random.uniform(jax.random.key(0), (256, 2), minval=-1.5, maxval=1.5)
    run = jax.jit(lambda x: sphnn.solve(duffing(), x, 1.0, 0.0125, scheme=scheme,
                                        save_every=16).x)
    assert " dot(" not in run.lower(x0).compile().as_text()


def test_ring_shifts_match_roll():
    from sphnn.systems.agents_ring import ring_difference, ring_difference_T
    v = jax.random.normal(jax.random.key(10), (3, 7))
    np.testing.assert_array_equal(jax.vmap(ring_difference)(v), jnp.roll(v, -1, -1) - v)
    np.testing.assert_array_equal(jax.vmap(ring_difference_T)(v), jnp.roll(v, 1, -1) - v)
    assert agents_ring(4, beta=0.0).R is None  # no dissipation: no zero operator applied


def test_unforced_run_leaves_out_the_supplied_power():
    # no control and no default control: the input is zero by construction, so the
    # implicit schemes leave out yᵀu, with the same paths and the ledger still closing;
    # a system's own default control is still supplied
    N = 6
    ring = agents_ring(N, beta=0.3, sigma=0.2)
    x0 = agents_ring_initial(N)[None] + 0.1 * jax.random.normal(jax.random.key(11), (3, 2 * N))
    kw = dict(key=jax.random.key(12), save_every=5, scheme=Midpoint(iteration="picard"))
    free = sphnn.solve(ring, x0, 0.1, 0.01, **kw)
    zero = sphnn.solve(ring, x0, 0.1, 0.01, control=lambda t, x: jnp.zeros(N), **kw)
    np.testing.assert_allclose(free.x, zero.x, atol=1e-15)
    assert not np.any(np.asarray(free.balance["supplied"]))
    for k in ("dissipated", "noise"):
        np.testing.assert_allclose(free.balance[k], zero.balance[k], atol=1e-15)
    assert np.abs(np.asarray(sphnn.energy_ledger(ring, free).residual)).max() < 1e-12
    d = duffing()  # its own forcing u = 0.2 sin(1.2 t)
    y0 = jnp.array([[1.0, 0.0]])
    own = sphnn.solve(d, y0, 1.0, 0.05, scheme=Midpoint())
    given = sphnn.solve(d, y0, 1.0, 0.05, scheme=Midpoint(),
                        control=lambda t, x: 0.2 * jnp.sin(1.2 * t))
    assert np.abs(np.asarray(own.balance["supplied"])).max() > 5e-4
    np.testing.assert_allclose(own.balance["supplied"], given.balance["supplied"], rtol=1e-12)
