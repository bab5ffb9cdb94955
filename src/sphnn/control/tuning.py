"""Tuning controller parameters for *expected* performance over a range of noise levels
(arXiv:2509.06674, §6: "evolutionary optimization ... fitness function to reflect
expected performance across a range of noise conditions").

The fitness is a Monte Carlo estimate of an expected cost,

    F(θ) = (1/|S|) Σ_{σ ∈ S} E[ ∫₀ᵀ |X_t − x*|²_Q + |u_t|²_R + ψ(X_t) dt ]   (capped per path),

with *common random numbers*: the initial states and Brownian increments are drawn once
and shared by every candidate, so differences between candidates are not sampling noise.
Two tuners minimise the same ``F``:

- [`tune_cmaes`][sphnn.control.tuning.tune_cmaes]: CMA-ES (Hansen) from evosax, the population
  evaluated in one ``vmap`` of [`sphnn.solve`][sphnn.solve.solve];
- [`tune_gradient`][sphnn.control.tuning.tune_gradient]: Adam on ``∇F`` by reverse mode through
  [`sphnn.solve`][sphnn.solve.solve] (checkpointed adjoint).

Both return the tuned controller and a history of fitness against wall time. What they
tune is named by ``where``: the gains of [`ScaledGain`][sphnn.control.tuning.ScaledGain] (``lambda
c: c.theta``) or the weights of a small network added to a design,
[`NetworkFeedback`][sphnn.control.tuning.NetworkFeedback] (``where=network_weights``).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Float

from ..solve import solve
from .feedback import Controller


class ScaledGain(Controller):
    """``u = u* − (K₀ ⊙ e^θ)(x − x*)``: a linear gain tuned multiplicatively around a
    design ``K₀`` (e.g. an LQR), so that every entry keeps its sign and scale."""

    K0: Float[Array, "m n"]
    theta: Float[Array, "m n"]
    x_star: Float[Array, " n"]
    u_star: Float[Array, " m"]

    @property
    def K(self):
        return self.K0 * jnp.exp(self.theta)

    def __call__(self, t, x):
        return self.u_star - self.K @ (x - self.x_star)


def scaled_gain(design) -> ScaledGain:
    """A [`ScaledGain`][sphnn.control.tuning.ScaledGain] at ``θ = 0`` around a
    [`LinearFeedback`][sphnn.control.LinearFeedback] design."""
    K0 = jnp.asarray(design.K)
    return ScaledGain(K0, jnp.zeros_like(K0), design.x_star, design.u_star)


class NetworkFeedback(Controller):
    """``u = β(t, x) + u_scale · [N_θ(z) − N_θ(0)]``, ``z = (x − x*) / x_scale``: a small
    tanh network ``N_θ`` added to a design ``β`` (e.g. an LQR). Subtracting ``N_θ(0)``
    keeps the target a rest point of the loop for every ``θ``; with the last layer
    zero the network starts as the design itself. Its weights are what
    [`tune_cmaes`][sphnn.control.tuning.tune_cmaes] /
    [`tune_gradient`][sphnn.control.tuning.tune_gradient] tune with ``where=network_weights``."""

    base: Controller
    net: eqx.nn.MLP
    x_star: Float[Array, " n"]
    x_scale: Float[Array, " n"]
    u_scale: float = eqx.field(static=True)

    def __call__(self, t, x):
        z = (x - self.x_star) / self.x_scale
        return self.base(t, x) + self.u_scale * (self.net(z) - self.net(jnp.zeros_like(z)))


def network_feedback(base: Controller, n: int, m: int, *, key, width: int = 8,
                     depth: int = 1, x_star=None, x_scale=None,
                     u_scale: float = 1.0) -> NetworkFeedback:
    """A `NetworkFeedback` around ``base`` for ``n`` states and ``m`` inputs:
    ``depth`` hidden tanh layers of ``width`` (``(n + 1)·width + (width + 1)·m``
    weights for ``depth = 1``), the output layer zero (so ``u = β`` at the start)."""
    if width < 1 or depth < 1:
        raise ValueError(f"network_feedback: width and depth must be ≥ 1, got {width}, {depth}")
    net = eqx.nn.MLP(n, m, width, depth, activation=jnp.tanh, key=key)
    last = net.layers[-1]
    net = eqx.tree_at(lambda mlp: (mlp.layers[-1].weight, mlp.layers[-1].bias), net,
                      (jnp.zeros_like(last.weight), jnp.zeros_like(last.bias)))
    x_star = jnp.zeros((n,)) if x_star is None else jnp.asarray(x_star, float)
    x_scale = jnp.ones((n,)) if x_scale is None else jnp.asarray(x_scale, float)
    if x_star.shape != (n,) or x_scale.shape != (n,) or not bool(jnp.all(x_scale > 0)):
        raise ValueError(f"network_feedback: x_star and x_scale must be ({n},), x_scale > 0")
    return NetworkFeedback(base, net, x_star, x_scale, float(u_scale))


def network_weights(ctrl: NetworkFeedback) -> tuple:
    """The ``where=`` of the tuners for a `NetworkFeedback`: every weight and bias
    of its network (not the design, ``x*`` or the scales), as one flat tuple (the form
    ``eqx.tree_at`` takes)."""
    return tuple(a for layer in ctrl.net.layers for a in (layer.weight, layer.bias))


class ExpectedCost(eqx.Module):
    """``F(ctrl)`` of the module docstring on fixed paths (common random numbers).

    ``systems``: one system per noise level; ``x0`` ``(P, n)`` initial states;
    ``increments``: one ``(P, steps, M_i)`` array per system (drawn once);
    ``Q`` ``(n, n)``, ``R`` ``(m, m)``; ``penalty``: ``ψ(x)`` (e.g. leaving the beam);
    ``cap``: per-path cost cap (a diverged path costs ``cap``, not ``inf``)."""

    systems: tuple
    x0: Array
    increments: tuple
    Q: Array
    R: Array
    x_star: Array
    t1: float = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    save_every: int = eqx.field(static=True)
    cap: float = eqx.field(static=True)
    penalty: Callable | None = None

    def per_level(self, ctrl) -> Array:
        out = []
        h = self.dt * self.save_every
        for system, inc in zip(self.systems, self.increments, strict=True):
            sol = solve(system, self.x0, self.t1, self.dt, control=ctrl, increments=inc,
                        save_every=self.save_every, keep_increments=False)
            z = sol.x - self.x_star[None, None]  # (P, T, n) about the target
            run = jnp.einsum("ptn,nk,ptk->pt", z, self.Q, z)
            run = run + jnp.einsum("ptm,mk,ptk->pt", sol.u, self.R, sol.u)
            if self.penalty is not None:
                run = run + jax.vmap(jax.vmap(self.penalty))(sol.x)
            cost = h * (jnp.sum(run[:, 1:-1], 1) + 0.5 * (run[:, 0] + run[:, -1]))
            cost = jnp.where(jnp.isfinite(cost) & sol.ok, jnp.minimum(cost, self.cap), self.cap)
            out.append(jnp.mean(cost))
        return jnp.stack(out)

    def __call__(self, ctrl) -> Array:
        return jnp.mean(self.per_level(ctrl))


def expected_cost(systems, x0, t1: float, dt: float, *, key, Q=None, R=None, x_star=None,
                  save_every: int = 10, cap: float = 1e3, penalty=None) -> ExpectedCost:
    """Build [`ExpectedCost`][sphnn.control.tuning.ExpectedCost], drawing the common increments from
    ``key``."""
    systems = tuple(systems)
    if not systems:
        raise ValueError("expected_cost: give at least one system (one per noise level)")
    n, m = systems[0].state_dim, systems[0].input_dim
    x0 = jnp.atleast_2d(jnp.asarray(x0, float))
    if x0.shape[-1] != n:
        raise ValueError(f"expected_cost: x0 must be (P, {n}), got {x0.shape}")
    steps = round(t1 / dt)
    if abs(steps * dt - t1) > 1e-9 * max(1.0, t1) or steps % save_every:
        raise ValueError(f"expected_cost: t1/dt must be an integer multiple of save_every, "
                         f"got t1={t1}, dt={dt}, save_every={save_every}")
    incs = tuple(jnp.sqrt(dt) * jax.random.normal(jax.random.fold_in(key, i),
                                                   (x0.shape[0], steps, s.noise_dim))
                 for i, s in enumerate(systems))
    Q = jnp.eye(n) if Q is None else jnp.asarray(Q, float)
    R = jnp.eye(m) if R is None else jnp.atleast_2d(jnp.asarray(R, float))
    x_star = jnp.zeros((n,)) if x_star is None else jnp.asarray(x_star, float)
    return ExpectedCost(systems, x0, incs, Q, R, x_star, float(t1), float(dt), int(save_every),
                        float(cap), penalty)


def _split(ctrl, where):
    leaves = where(ctrl)
    flat, unravel = ravel_pytree(leaves)

    def build(theta):
        return eqx.tree_at(where, ctrl, unravel(theta))

    return flat, build


def tune_cmaes(cost: Callable, ctrl, where: Callable, *, key, generations: int = 30,
               population: int = 16, std_init: float = 0.3, log=None):
    """Minimise ``cost(ctrl)`` over the leaves ``where(ctrl)`` by CMA-ES (evosax).

    Returns ``(best controller, history)`` with ``history`` ``{"wall_s", "best",
    "mean", "evaluations"}`` per generation (wall time includes compilation, which
    is also reported separately as ``compile_s``: the first evaluation plus the first
    generation's excess over a steady one)."""
    from evosax.algorithms import CMA_ES

    theta0, build = _split(ctrl, where)
    strategy = CMA_ES(population_size=int(population), solution=theta0)
    params = strategy.default_params.replace(std_init=float(std_init))
    state = strategy.init(jax.random.fold_in(key, 0), theta0, params)

    @jax.jit
    def evaluate(pop):
        return jax.vmap(lambda th: cost(build(th)))(pop)

    hist = {"wall_s": [], "best": [], "mean": [], "evaluations": []}
    start = time.perf_counter()
    f0 = float(jax.jit(lambda th: cost(build(th)))(theta0))
    compile_s = time.perf_counter() - start
    best_f, best_theta = f0, theta0
    hist["wall_s"].append(time.perf_counter() - start)
    hist["best"].append(f0)
    hist["mean"].append(f0)
    hist["evaluations"].append(1)
    for g in range(int(generations)):
        k_ask, k_tell = jax.random.split(jax.random.fold_in(key, g + 1))
        with jax.numpy_rank_promotion("allow"):  # evosax broadcasts (n,) against (pop, n)
            pop, state = strategy.ask(k_ask, state, params)
        fit = evaluate(pop)
        with jax.numpy_rank_promotion("allow"):
            state, _ = strategy.tell(k_tell, pop, fit, state, params)
        fit_np = np.asarray(fit)
        i = int(np.argmin(fit_np))
        if fit_np[i] < best_f:
            best_f, best_theta = float(fit_np[i]), pop[i]
        hist["wall_s"].append(time.perf_counter() - start)
        hist["best"].append(best_f)
        hist["mean"].append(float(np.mean(fit_np)))
        hist["evaluations"].append(hist["evaluations"][-1] + int(population))
        if log is not None:
            log(f"cma-es generation {g + 1}/{generations}: best {best_f:.5g}")
    w = hist["wall_s"]
    # compilation: the first single evaluation plus the first generation's excess over a
    # steady one (the population's vmap is compiled there)
    hist["compile_s"] = compile_s + (max(0.0, (w[1] - w[0]) - (w[2] - w[1])) if len(w) > 2
                                     else 0.0)
    return build(best_theta), hist


def tune_gradient(cost: Callable, ctrl, where: Callable, *, steps: int = 60,
                  learning_rate: float = 0.05, log=None):
    """Minimise ``cost(ctrl)`` over ``where(ctrl)`` by Adam on gradients through
    [`sphnn.solve`][sphnn.solve.solve]. Returns ``(best controller, history)`` as
    [`tune_cmaes`][sphnn.control.tuning.tune_cmaes] (``evaluations`` counts cost-and-gradient
    evaluations)."""
    import optax

    theta, build = _split(ctrl, where)
    opt = optax.adam(float(learning_rate))
    opt_state = opt.init(theta)
    value_and_grad = jax.jit(jax.value_and_grad(lambda th: cost(build(th))))

    @jax.jit
    def update(theta, opt_state, g):
        upd, opt_state = opt.update(g, opt_state, theta)
        return optax.apply_updates(theta, upd), opt_state

    hist = {"wall_s": [], "best": [], "value": [], "evaluations": []}
    start = time.perf_counter()
    best_f, best_theta = np.inf, theta
    compile_s = None
    for k in range(int(steps) + 1):
        f, g = value_and_grad(theta)
        f = float(f)
        if compile_s is None:
            compile_s = time.perf_counter() - start
        if np.isfinite(f) and f < best_f:
            best_f, best_theta = f, theta
        hist["wall_s"].append(time.perf_counter() - start)
        hist["best"].append(best_f)
        hist["value"].append(f)
        hist["evaluations"].append(k + 1)
        if k == steps:
            break
        g = jnp.where(jnp.isfinite(g), g, 0.0)
        theta, opt_state = update(theta, opt_state, g)
        if log is not None:
            log(f"gradient step {k + 1}/{steps}: {f:.5g}")
    hist["compile_s"] = compile_s
    return build(best_theta), hist
