"""The fused network path of sphnn.interconnect (sphnn.structured_network) gives
the numbers of the generic operator path."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sphnn
from sphnn.interconnect import mass, spring
from sphnn.structured_network import NetworkPHS
from sphnn.systems import mass_spring


def ring(N, beta=0.5, sigma=0.1):
    n = np.arange(N)
    nxt = (n + 1) % N
    coupling = (sphnn.gyrator(("spring", n), ("agent", n))
                + sphnn.gyrator(("agent", nxt), ("spring", n))
                + sphnn.damper(("agent", n), ("agent", nxt), beta))
    parts = {"spring": sphnn.replicate(spring(1.0), N),
             "agent": sphnn.replicate(mass(1.0, sigma=sigma), N)}
    return sphnn.interconnect(parts, coupling, external="agent", dense=False)


def oscillators(N):
    # Two-state parts (n = 2 per copy) in a chain of dampers, plus one spring
    # joining the ends (a block between groups of different sizes: segment sum).
    i = np.arange(N - 1)
    parts = {"osc": sphnn.replicate(mass_spring(k=2.0, c=0.1, sigma=0.2), N),
             "link": spring(3.0)}
    coupling = (sphnn.damper(("osc", i), ("osc", i + 1), 0.3)
                + sphnn.gyrator(("link", 0), ("osc", 0)) + sphnn.gyrator(("osc", N - 1),
                                                                      ("link", 0)))
    return sphnn.interconnect(parts, coupling, external=("osc", np.arange(N)), dense=False)


@pytest.mark.parametrize("build", [lambda: ring(40), lambda: oscillators(30)])
def test_fast_methods_equal_the_generic_operators(build):
    fast = build()
    assert isinstance(fast, NetworkPHS)
    generic = fast._replace()  # the same fields on sphnn.PHS's generic methods
    assert type(generic) is sphnn.PHS
    k = jax.random.split(jax.random.key(0), 3)
    x = jax.random.normal(k[0], (fast.state_dim,))
    u = jax.random.normal(k[1], (fast.input_dim,))
    dW = jax.random.normal(k[2], (fast.noise_dim,))
    ctrl = lambda t, x: jnp.sin(x[: fast.input_dim])  # noqa: E731 (a feedback)

    @jax.jit
    def evaluate(x, u, dW):  # one compile instead of eager op-by-op dispatch
        return [(s.grad_H(x), s.structure_field(x), s.declared_drift(0.3, x, u),
                 s.drift(0.3, x, ctrl), s.noise_increment(0.0, x, dW),
                 s.euler_step(0.0, x, 0.01, dW, ctrl), s.noise_free().drift(0.0, x))
                for s in (fast, generic)]

    got, want = evaluate(x, u, dW)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-13)
    # energy is exchanged, not created: ∇Hᵀ(J_c − R_c)∇H = −yᵀDy ≤ 0
    assert float(got[0] @ got[1]) <= 0.0


@pytest.mark.slow
def test_simulation_matches_agents_ring():
    fast = ring(30)
    x0 = sphnn.systems.agents_ring_initial(30)
    key = jax.random.key(3)
    a = sphnn.solve(fast, x0, 0.5, 0.01, key=key, n_paths=4, save_every=10).x
    c = sphnn.solve(sphnn.systems.agents_ring(30), x0, 0.5, 0.01, key=key, n_paths=4,
                    save_every=10).x
    assert float(jnp.max(jnp.abs(a - c))) < 1e-13


def test_cyclic_shifts_match_roll():
    # every offset of a band, d ≡ ±1 (one pad and a select) and any other (two pads),
    # on copies with and without per-copy components
    from sphnn.operators import cyclic_shift as _shift
    for N in (2, 3, 7):
        for shape in ((N,), (N, 3)):
            y = jax.random.normal(jax.random.key(N), shape)
            for d in range(-N - 1, 2 * N + 1):
                np.testing.assert_array_equal(_shift(y, d), jnp.roll(y, -d, axis=0))
