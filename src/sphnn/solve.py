"""``solve``: the one pure, differentiable driver loop of every scheme.

Paths are advanced together (``vmap`` of the scheme's pure ``step`` over paths,
``lax.scan`` over steps); the Brownian increments of step ``k`` are drawn
inside the loop from ``fold_in(key, k)``, so memory grows with the saved states
only (a small system draws those of a few steps at once, the same numbers in one
call: a draw costs ~100 kernels whatever its size).
[`solve`][sphnn.solve.solve] returns arrays (a [`Solution`][sphnn.solve.Solution]), never
raises on what happens inside the loop (a per-path status says it) and runs under ``jit``,
``vmap`` and ``grad``; [`sphnn.simulate`][sphnn.simulate.simulate] is its eager wrapper (errors,
progress bar, [`sphnn.Trajectory`][sphnn.Trajectory]).

Gradients. ``adjoint="checkpointed"`` (the default) is a reverse pass of our
own: the carries at the starts of about ``√steps`` blocks are stored, each
block is recomputed from its first carry on the way back and every step is
differentiated by ``eqx.filter_vjp`` (Griewank's two-level checkpointing; the
idea of Diffrax's ``RecursiveCheckpointAdjoint``), in both loops (over saved
intervals, and over the steps inside one): ``O(√steps)`` carries for one extra
forward evaluation, and faster than JAX's transpose of the whole scan, which
stacks the residuals of every operation of every step (1.7–1.9× on 4096 paths ×
1000 steps of an MLP Hamiltonian, more at small sizes; ``docs/benchmarks.md``).
``adjoint="recursive"`` nests ``jax.checkpoint`` blocks ``⌈log₈ steps⌉`` deep:
``O(log steps)`` carries for one extra forward evaluation per level (for very
long runs).
``adjoint="direct"`` stores every step (JAX's own transpose of the scan).
Forward mode (``jax.jvp``, ``jax.jacfwd``) goes through ``"direct"`` and
``"recursive"``; the default's custom reverse pass is reverse mode only.
The implicit schemes' stage equations are differentiated by the implicit
function theorem (Optimistix's ``ImplicitAdjoint``): one transposed linear
solve per step, the Newton iterations are never unrolled.

Why our own loop and not ``diffrax.diffeqsolve``: Diffrax's fastest fixed-step
configuration runs within a few per cent of this loop, but it returns neither
the increments it drew (the energy ledger's martingale term) nor the implicit
schemes' discrete energy balance nor a per-path report of the first
non-finite or non-converged step, and has no port-Hamiltonian schemes.

One idea: the driver loop; the time grid, the increments, saving and the reverse passes
are parts of that loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, Int, PRNGKeyArray

from .base import ZeroInput
from .calculus import correlation_factor
from .resources import check_time_grid
from .schemes import AbstractScheme, get_scheme
from .schemes.brownian import increments as brownian_increments
from .sharding import along_paths, constrain, fitted, path_mesh, put, replicated
from .streaming import chunk_moments, chunking, empty_like, finalise, merge, observer

#: ``Solution.status`` codes.
OK, NONFINITE, NOT_CONVERGED = 0, 1, 2
ADJOINTS = ("checkpointed", "recursive", "direct")
STREAMS = ("per_step", "per_path")


class Solution(eqx.Module):
    """What [`solve`][sphnn.solve.solve] returns: arrays only (a pytree).

    ``t (T,)`` saved times; ``x (P, T, n)`` saved states; ``u, y (P, T, m)``
    input and output ``y = Gᵀ∇H`` at the saved times (``None`` without a port;
    with ``control_period`` the held input); ``dW (P, T−1, M)`` the Brownian
    increments summed over each saved interval (``None`` when not kept);
    ``balance``: the implicit schemes' discrete energy balance terms summed over
    each saved interval, ``{name: (P, T−1)}`` (``None`` for explicit schemes);
    ``status (P,)``: 0 ok, 1 a state became NaN/Inf, 2 an implicit solve did not
    converge; ``first_bad_step (P,)``: the step where that first happened (−1
    when ok). After a failure the path goes on from the bad state, so only the
    times before ``first_bad_step`` are meaningful.

    With ``observe=`` (streaming statistics) no paths are kept: ``x``, ``u``,
    ``y``, ``dW`` and ``balance`` are ``None``, ``observed`` holds the
    statistics ([`sphnn.streaming`][sphnn.streaming]), and ``status`` and
    ``first_bad_step`` are scalars: the worst code and the earliest bad step
    over all paths."""

    t: Float[Array, " T"]
    x: Float[Array, "P T n"] | None  # None (and scalar status) with observe=
    u: Float[Array, "P T m"] | None
    y: Float[Array, "P T m"] | None
    dW: Float[Array, "P Tm1 M"] | None
    balance: dict | None
    status: Int[Array, " P"] | Int[Array, ""]
    first_bad_step: Int[Array, " P"] | Int[Array, ""]
    observed: dict | None = None

    @property
    def ok(self) -> Array:
        """``(P,)`` booleans: the path finished without a failure."""
        return self.status == OK


def solve(
    system,
    x0: ArrayLike,  # (n,) or (P, n): checked below, with an error naming x0
    t1: float | Array | None,  # None with steps=: the grid is t0 + k dt (t0, dt may be traced)
    dt: float | Array,
    *,
    key: PRNGKeyArray | None = None,
    n_paths: int | None = None,
    scheme: str | AbstractScheme = "euler_maruyama",
    control: Callable | None = None,
    control_period: float | None = None,
    save_every: int = 1,
    t0: float | Array = 0.0,
    increments: ArrayLike | None = None,  # (P, steps, M): checked, with a named error
    keep_increments: bool = True,
    truncate_increments: bool | float = False,
    adjoint: str = "checkpointed",
    steps: int | None = None,
    progress: Callable[[int], None] | None = None,
    observe=None,
    chunk_size: int | None = None,
    streams: str | None = None,
    devices=None,
    mesh=None,
) -> Solution:
    """Integrate ``n_paths`` paths of ``system`` on ``[t0, t1]`` with step ``dt``.

    Pure and differentiable: call it inside ``jax.jit``, ``jax.vmap`` and
    ``jax.grad`` (with respect to the system's parameters, a controller's
    parameters, ``x0`` or a model's weights: they are all pytree leaves).

    **Arguments** (as [`sphnn.simulate`][sphnn.simulate.simulate]):

    - ``system``: a [`sphnn.PHS`][sphnn.PHS] (a learned model: ``model.as_system()``).
    - ``x0``: initial state ``(n,)`` (shared by all paths) or ``(P, n)``.
    - ``key``: ``jax.random`` key of the Brownian increments (required for a
      stochastic system unless ``increments`` are given).
    - ``scheme``: a name of `sphnn.schemes.SCHEMES` or a scheme object.
    - ``control``: input feedback ``u(t, x) -> (m,)`` (an ``eqx.Module`` with
      parameters is differentiated through); the system's default input
      otherwise. With control drivers (``ε_C > 0``) every scheme converges to
      the Stratonovich SDE whose control column is ``G(x) u(t, x)``.
    - ``control_period``: sampled-data (digital) control: ``u`` is evaluated at
      ``t0, t0 + Δ, …`` and held constant in between (zero-order hold); ``Δ``
      must be a multiple of ``dt``.
    - ``save_every``: keep every ``save_every``-th state.
    - ``increments``: given Brownian increments ``(P, steps, M)``.
    - ``keep_increments``: return the increments summed per saved interval.
    - ``truncate_increments``: clip to ``|ΔW| ≤ √(2k|ln h|)√h`` (``True``: k = 2).
    - ``adjoint``: ``"checkpointed"`` (``O(√steps)`` memory in reverse mode),
      ``"recursive"`` (``O(log steps)``) or ``"direct"`` (module docstring).
    - ``steps``: the number of steps, needed only when ``t0``, ``t1`` or ``dt``
      are traced (inside ``jit``); then ``t1`` is ignored.
    - ``progress``: a host function called with the number of steps done
      (about 50 times a run); used by [`sphnn.simulate`][sphnn.simulate.simulate]'s progress bar.
    - ``observe``: return running statistics (mean, var, se at the saved
      times) of observables instead of the paths: a callable ``f(t, x)``, a
      built-in (``"H"``, ``"x"``, ``"moments"``, ``"ledger"``,
      ``"passivity"``), a list or a dict of them ([`sphnn.streaming`][sphnn.streaming]).
      Paths are integrated ``chunk_size`` at a time; memory ``O(chunk)``.
    - ``chunk_size``: at most this many paths per chunk with ``observe``
      (default 65536; chunks of equal size, a multiple of 128, little padding).
    - ``streams``: the Brownian streams. ``"per_step"`` (the default without
      ``observe``): step ``k`` draws all paths' increments at once from
      ``fold_in(key, k)``. ``"per_path"`` (the default and the only choice
      with ``observe``): path ``i`` draws from
      ``fold_in(fold_in(key, i), k)``, so a path's noise depends neither on
      the number of paths nor on the chunking. Both are independent of the
      number of devices.
    - ``devices`` / ``mesh``: the devices the paths are split over
      ([`sphnn.sharding`][sphnn.sharding]): a count, a list of devices or a one-axis
      ``jax.sharding.Mesh``; by default every device of ``jax.devices()``.
      The returned arrays stay sharded along the paths; the numbers do not
      depend on the number of devices (bitwise on CPU).

    **Returns** a [`Solution`][sphnn.solve.Solution].
    """
    scheme = get_scheme(scheme)
    if hasattr(system, "multiplier_dim"):  # a constrained (DAE) system
        from .schemes.constrained import constrained_scheme

        scheme = constrained_scheme(scheme)
    if adjoint not in ADJOINTS:
        raise ValueError(f"adjoint must be one of {ADJOINTS}, got {adjoint!r}")
    n = system.state_dim
    M = system.noise_dim
    if scheme.deterministic_only and M:
        raise ValueError(f"scheme {scheme.name!r} is an ODE method but the system is "
                         f"stochastic ({M} Brownian columns); use system.noise_free() for "
                         "the flow of its drift, or an SDE scheme")
    x0 = jnp.asarray(x0)
    if not jnp.issubdtype(x0.dtype, jnp.floating):
        x0 = x0.astype(float)
    if x0.ndim == 1:
        if x0.shape[0] != n:
            raise ValueError(f"x0 must have {n} components (state_dim), got shape {x0.shape}")
        P = 1 if n_paths is None else _count("n_paths", n_paths)
        if observe is None:
            x0 = jnp.broadcast_to(x0, (P, n))
    elif x0.ndim == 2:
        if x0.shape[1] != n or (n_paths is not None and x0.shape[0] != n_paths):
            raise ValueError(
                f"x0 must have shape (n_paths, {n}), got {x0.shape} with n_paths={n_paths}")
        P = x0.shape[0]
    else:
        raise ValueError(f"x0 must have shape ({n},) or (n_paths, {n}), got {x0.shape}")
    dtype = x0.dtype
    n_steps = _n_steps(t0, t1, dt, steps, dtype)
    save_every = _count("save_every", save_every)
    if n_steps % save_every:
        raise ValueError(f"save_every must divide the number of steps {n_steps}, got {save_every}")
    hold = None
    if control_period is not None:
        hold = _hold_steps(control_period, dt)
    if increments is not None:
        increments = jnp.asarray(increments, dtype=dtype)
        if increments.shape != (P, n_steps, M):
            raise ValueError(
                f"increments must have shape (paths, steps, M) = {(P, n_steps, M)}, "
                f"got {increments.shape}")
    elif M and key is None:
        raise ValueError("key is required: the system is stochastic (pass jax.random.key(seed))")
    if key is None:
        key = jax.random.key(0)
    truncate = None
    if truncate_increments:
        truncate = 2.0 if truncate_increments is True else float(truncate_increments)
    u_fn = input_function(system, control)
    if streams is None:
        streams = "per_step" if observe is None else "per_path"
    if streams not in STREAMS:
        raise ValueError(f"streams must be one of {STREAMS}, got {streams!r}")
    full = path_mesh(devices, mesh)
    t0, dt = jnp.asarray(t0, dtype), jnp.asarray(dt, dtype)
    if observe is not None:
        if streams != "per_path":
            raise ValueError("observe= integrates the paths chunk by chunk, which needs "
                             "streams='per_path' (each path's own random stream)")
        if increments is not None:
            raise ValueError("observe= draws the increments chunk by chunk from key; "
                             "increments= is not supported with it")
        obs = observer(observe)
        chunk, block, n_chunks = chunking(P, chunk_size)
        run_mesh = fitted(full, chunk)
        if x0.ndim == 2 and n_chunks * chunk != P:  # the last chunk is padded (and masked)
            x0 = jnp.concatenate([x0, jnp.broadcast_to(x0[-1:], (n_chunks * chunk - P, n))])
        if run_mesh is not None:
            x0 = put(x0, along_paths(run_mesh) if x0.ndim == 2 else replicated(run_mesh))
        return _solve_observed(scheme, system, u_fn, x0, t0, dt, key, correlation_factor(system),
                               n_steps // save_every, save_every, hold, truncate, adjoint,
                               progress, obs, P, chunk, block, n_chunks, run_mesh)
    run_mesh = fitted(full, P)
    if run_mesh is not None:
        x0 = put(x0, along_paths(run_mesh))
        if increments is not None:
            increments = put(increments, along_paths(run_mesh))
    return _solve(scheme, system, u_fn, x0, t0, dt, key,
                  correlation_factor(system), increments, n_steps // save_every, save_every,
                  hold, truncate, keep_increments and M > 0, adjoint, progress, streams, 0,
                  run_mesh)


def input_function(system, control: Callable | None) -> Callable:
    """The input ``u(t, x) -> (m,)`` a run uses: ``control`` reshaped to the
    port, or the system's default input."""
    if control is None:
        return ZeroInput(system.input_dim) if system.control is None else system.default_input
    m = system.input_dim
    if m == 0:
        raise ValueError("control given, but the system has no input port G")
    if not callable(control):
        raise ValueError(f"control must be a callable u(t, x), got {type(control).__name__}")
    return _Feedback(control, m)


class _Feedback(eqx.Module):
    # A module (not a closure) so that a controller's parameters stay leaves.
    control: Callable
    m: int = eqx.field(static=True)

    def __call__(self, t, x):
        return jnp.reshape(jnp.asarray(self.control(t, x), dtype=jnp.result_type(x)), (self.m,))


class _Held(eqx.Module):
    # The zero-order-hold input of one path: constant over the control period.
    u: Array

    def __call__(self, t, x):
        return self.u


def _count(name: str, value) -> int:
    if isinstance(value, bool) or not float(value).is_integer() or int(value) < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _concrete(v) -> bool:
    return not isinstance(v, jax.core.Tracer)


def _n_steps(t0, t1, dt, steps, dtype) -> int:
    if steps is not None:
        return _count("steps", steps)
    if not all(_concrete(v) for v in (t0, t1, dt)):
        raise ValueError("t0, t1 or dt is traced (inside jit): pass steps= as a Python int")
    return check_time_grid(t0, t1, dt, dtype=dtype)


def _hold_steps(period, dt) -> int:
    if not (_concrete(period) and _concrete(dt)):
        raise ValueError("control_period and dt must be Python numbers")
    r = float(period) / float(dt)
    k = round(r)
    if k < 1 or abs(r - k) > 1e-6 * max(1.0, r):
        raise ValueError(f"control_period must be a positive multiple of dt = {float(dt):g}, "
                         f"got {period!r}")
    return k


def _levels(n: int, adjoint: str) -> int:
    """Checkpointing depth of a loop of ``n`` steps: 0 stores every step, 2 is
    ``√n`` blocks of ``√n``, more levels a branching of about 8 per level."""
    if adjoint == "direct" or n < 4:
        return 0
    if adjoint == "checkpointed":
        return 2
    return max(2, math.ceil(math.log(n) / math.log(8)))


def _outer(n: int, levels: int) -> int:
    """Number of outer blocks ``≈ n^{1/levels}``, a divisor of ``n`` if one is near."""
    r = n ** (1.0 / levels)
    for d in sorted(range(max(2, int(r / 2)), int(2 * r) + 2), key=lambda d: abs(d - r)):
        if n % d == 0 and d < n:
            return d
    return max(2, round(r))


def _scan(f, init, n: int, levels: int, offset=0):
    """``lax.scan(f, init, offset + arange(n))`` with multi-level checkpointing.

    ``levels = 0``: a plain scan (every carry is stored for the reverse pass).
    ``levels = L ≥ 2``: ``nb ≈ n^{1/L}`` blocks, each a ``jax.checkpoint`` of the
    same construction at depth ``L − 1`` over the block's steps, so the reverse
    pass stores about ``L · n^{1/L}`` carries for ``L − 1`` extra forward
    evaluations (Griewank's multi-level checkpointing). Blocks that do not
    divide ``n`` are padded with masked steps that keep the carry."""
    if levels < 2 or n < 4:
        return jax.lax.scan(f, init, offset + jnp.arange(n))
    nb = _outer(n, levels)
    B = -(-n // nb)
    pad = nb * B != n

    def g(c, k):
        if not pad:
            return f(c, k)
        c2, y = f(c, jnp.minimum(k, offset + n - 1))
        return jax.tree.map(lambda a, b: jnp.where(k < offset + n, a, b), c2, c), y

    def block(c, b):
        return _scan(g, c, B, levels - 1, offset + b * B)

    c, ys = jax.lax.scan(jax.checkpoint(block), init, jnp.arange(nb))
    return c, jax.tree.map(lambda y: y.reshape((nb * B,) + y.shape[2:])[:n], ys)


def _add(a, b):
    return jax.tree.map(lambda u, v: u + v, a, b)


def _ascan_blocks(n: int) -> tuple[int, int]:
    nb = _outer(n, 2)
    return nb, -(-n // nb)


@eqx.filter_custom_vjp
def _ascan(primals, f, n):
    """``lax.scan`` of ``f(params, carry, k)`` over ``k = offset + arange(n)``,
    ``primals = (params, init, offset)``, with its own reverse pass: the
    carries at the starts of ``≈ √n`` blocks are stored; on the way back each
    block is recomputed from its first carry and every step is differentiated
    by ``eqx.filter_vjp``, its parameter cotangents summed. Reverse memory
    ``O(√n)`` carries; cost one extra forward pass. Faster than JAX's own
    transpose of the scan, which stacks the residuals of every operation of every
    step (``docs/benchmarks.md``)."""
    params, init, offset = primals
    # Not differentiated: a plain scan (the blocks only serve the reverse pass).
    return jax.lax.scan(lambda c, i: f(params, c, offset + i), init, jnp.arange(n))


def _ascan_forward(f, params, init, offset, n):
    nb, B = _ascan_blocks(n)
    g = _masked(f, offset, n, nb * B)

    def block(c, b):
        c2, ys = jax.lax.scan(lambda cc, i: g(params, cc, offset + b * B + i), c,
                              jnp.arange(B))
        return c2, (c, ys)

    c, (starts, ys) = jax.lax.scan(block, init, jnp.arange(nb))
    return c, jax.tree.map(lambda y: y.reshape((nb * B,) + y.shape[2:])[:n], ys), starts


def _masked(f, offset, n, total):
    if total == n:
        return f

    def g(p, c, k):
        c2, y = f(p, c, jnp.minimum(k, offset + n - 1))
        return jax.tree.map(lambda a, b: jnp.where(k < offset + n, a, b), c2, c), y

    return g


@_ascan.def_fwd
def _ascan_fwd(perturbed, primals, f, n):
    params, init, offset = primals
    c, ys, starts = _ascan_forward(f, params, init, offset, n)
    return (c, ys), starts


@_ascan.def_bwd
def _ascan_bwd(starts, grads, perturbed, primals, f, n):
    params, init, offset = primals
    nb, B = _ascan_blocks(n)
    g = _masked(f, offset, n, nb * B)
    # Symbolic-zero cotangents (None) of floating outputs become zeros, so that
    # the reverse loop's carry keeps one structure.
    c_shape, y_shape = eqx.filter_eval_shape(g, params, init, offset)
    g_c = _materialise(grads[0], c_shape)
    g_ys = _materialise(grads[1], jax.tree.map(
        lambda y: jax.ShapeDtypeStruct((n,) + y.shape, y.dtype), y_shape))
    pad = nb * B - n
    g_ys = jax.tree.map(lambda y: jnp.concatenate(
        [y, jnp.zeros((pad,) + y.shape[1:], y.dtype)]).reshape((nb, B) + y.shape[1:]), g_ys)
    g_p0 = jax.tree.map(jnp.zeros_like, eqx.filter(params, eqx.is_inexact_array))

    def back_block(carry, inp):
        g_c, g_p = carry
        c0, g_yb, b = inp
        ks = offset + b * B + jnp.arange(B)
        _, cs = jax.lax.scan(lambda c, k: (g(params, c, k)[0], c), c0, ks)

        def back_step(carry, inp):
            g_c, g_p = carry
            c, g_y, k = inp
            _, vjp = eqx.filter_vjp(lambda pc: g(pc[0], pc[1], k), (params, c))
            ((dp, dc),) = vjp((g_c, g_y))
            return (dc, _add(g_p, dp)), None

        (g_c, g_p), _ = jax.lax.scan(back_step, (g_c, g_p), (cs, g_yb, ks), reverse=True)
        return (g_c, g_p), None

    (g_init, g_p), _ = jax.lax.scan(back_block, (g_c, g_p0), (starts, g_ys, jnp.arange(nb)),
                                    reverse=True)
    return g_p, g_init, None


def _no_tangent(v):
    # Integer and boolean leaves (status codes, step counters) never carry a
    # tangent; say so, so that the custom reverse pass sees them unperturbed.
    if eqx.is_array(v) and jnp.issubdtype(v.dtype, jnp.integer) or (
            eqx.is_array(v) and v.dtype == jnp.bool_):
        return jax.lax.stop_gradient(v)
    return v


def _materialise(ct, shapes):
    def one(shape, c):
        if c is None and shape is not None and jnp.issubdtype(shape.dtype, jnp.inexact):
            return jnp.zeros(shape.shape, shape.dtype)
        return c

    return jax.tree.map(one, shapes, ct, is_leaf=lambda v: v is None)


def _loop(adjoint: str):
    """The scan over ``n`` steps that ``adjoint`` asks for:
    ``loop(f, params, init, n, offset)``."""
    def loop(f, params, init, n, offset=0):
        if adjoint == "checkpointed" and n >= 4:
            # A custom reverse pass differentiates its explicit inputs only: hoist
            # what the step closes over (e.g. a Hamiltonian written as a lambda
            # over traced parameters) into an explicit argument.
            dyn, static = eqx.partition(params, eqx.is_array)
            offset = jnp.asarray(offset)
            k0 = offset + 0
            flat = lambda d, c, k: f(eqx.combine(d, static), c, k)
            conv, consts = jax.closure_convert(flat, dyn, init, k0)
            step = lambda pc, c, k: conv(pc[0], c, k, *pc[1])
            primals = jax.tree.map(_no_tangent, ((dyn, consts), init, offset))
            return _ascan(primals, step, n)
        return _scan(lambda c, k: f(params, c, k), init, n, _levels(n, adjoint), offset)

    return loop


def _integrate(scheme, system, u_fn, x0, t0, dt, key, factor, incs, n_save, save_every, hold,
               truncate, keep, adjoint, progress, streams="per_step", offset=0, mesh=None):
    """The loop itself (traced): ``offset`` is the global index of the first
    path (its per-path stream), ``mesh`` the devices the paths are split over."""
    x0 = constrain(x0, mesh)
    P, n = x0.shape
    M = system.noise_dim
    m = system.input_dim
    dtype = x0.dtype
    loop = _loop(adjoint)
    # Everything traced travels in `params`, so that the custom reverse pass
    # sees (and differentiates) it instead of closing over it.
    params = dict(scheme=scheme, system=system, u_fn=u_fn, t0=t0, dt=dt, key=key,
                  factor=factor, incs=incs)
    if streams == "per_path" and incs is None and M:
        ids = jnp.asarray(offset) + jnp.arange(P)
        params["keys"] = constrain(jax.vmap(lambda i: jax.random.fold_in(key, i))(ids), mesh)

    def step_all(p, t, x, dW, uh):
        def one(xi, dwi, uhi):
            ctrl = p["u_fn"] if hold is None else _Held(uhi)
            return p["scheme"].step(p["system"], t, p["dt"], xi, dwi, ctrl)

        return jax.vmap(one)(x, dW, uh)

    def u_all(p, t, x):
        return jax.vmap(p["u_fn"], in_axes=(None, 0))(t, x)

    def draw(p, k):
        if p["incs"] is not None:
            return jax.lax.dynamic_index_in_dim(p["incs"], k, axis=1, keepdims=False)
        if M and "keys" in p:
            return constrain(jax.vmap(lambda kp: brownian_increments(
                kp, k, (1, M), p["dt"], p["factor"], truncate)[0])(p["keys"]), mesh)
        if M:
            return constrain(brownian_increments(p["key"], k, (P, M), p["dt"], p["factor"],
                                                 truncate), mesh)
        return jnp.zeros((P, 0), dtype)

    def in_effect(p, k, x, uh):
        # The held input in effect at step k (a new sample at a sample time).
        return jnp.where(k % hold == 0, u_all(p, p["t0"] + k * p["dt"], x), uh)

    uh0 = u_all(params, t0, x0) if (hold is not None and m) else jnp.zeros((P, m), dtype)
    dW_shape = jax.ShapeDtypeStruct((P, M), dtype)
    aux_shapes = dict(eqx.filter_eval_shape(step_all, params, t0, x0, dW_shape, uh0)[1])
    implicit = aux_shapes.pop("converged", None) is not None
    # a non-finite state persists under the scheme: look once per saved interval
    lazy = save_every > 1 and scheme.nonfinite_persists

    def advance(p, k, x, uh, dW=None):
        # step k of every path: (x_next, aux, the input in effect, the increments)
        if hold is not None and m:
            uh = in_effect(p, k, x, uh)
        dW = draw(p, k) if dW is None else dW
        x_next, aux = step_all(p, p["t0"] + k * p["dt"], x, dW, uh)
        return constrain(x_next, mesh), dict(aux), uh, dW

    def one_step(p, carry, k, dW=None):
        # Increments and balance terms of an interval are summed in the carry:
        # memory O(P·M), not O(save_every·P·M).
        x, bad, code, uh, dw_sum, aux_sum = carry
        x_next, aux, uh, dW = advance(p, k, x, uh, dW)
        ok = None if lazy else _finite(x_next)
        if "converged" in aux:
            converged = aux.pop("converged")
            ok = converged if ok is None else ok & converged
            new = (bad < 0) & ~ok
            code = jnp.where(new, jnp.where(converged, NONFINITE, NOT_CONVERGED), code)
            bad = jnp.where(new, k.astype(bad.dtype), bad)
        elif ok is not None:  # explicit schemes: the code follows from bad after the loop
            bad = jnp.where((bad < 0) & ~ok, k.astype(bad.dtype), bad)
        if keep:
            dw_sum = dw_sum + dW
        aux_sum = {name: aux_sum[name] + v for name, v in aux.items()}
        return (x_next, bad, code, uh, dw_sum, aux_sum), None

    # The increments of `block` steps are drawn by one vmapped call (the same numbers:
    # each still from fold_in(key, k)): a step of a small system costs about as much
    # as the ~100 kernels of one draw, whatever its size
    block = _block_size(P, M, save_every) if (M and incs is None and mesh is None) else 1

    def steps(p, carry, b):
        ks = b * block + jnp.arange(block)
        dWs = jax.vmap(lambda k: draw(p, k))(ks)
        return jax.lax.scan(lambda c, kd: one_step(p, c, *kd), carry, (ks, dWs))[0], None

    def interval(p, carry, j):
        x, bad, code, uh = carry
        dw0 = jnp.zeros((P, M), dtype) if keep else None
        zeros = {k: jnp.zeros(v.shape, jnp.int32 if v.dtype == bool else v.dtype)
                 for k, v in aux_shapes.items()}
        u_saved = in_effect(p, j * save_every, x, uh) if (hold is not None and m) else uh
        start = (x, uh)
        c0 = (x, bad, code, uh, dw0, zeros)
        if block > 1:
            n_b = save_every // block
            (x, bad, code, uh, dw, aux), _ = loop(steps, p, c0, n_b, j * n_b)
        else:
            (x, bad, code, uh, dw, aux), _ = loop(one_step, p, c0, save_every, j * save_every)
        if lazy:
            bad, code = locate(p, j, start, x, bad, code)
        if progress is not None:
            every = max(1, n_save // 50)
            jax.lax.cond((j + 1) % every == 0,
                         lambda: jax.debug.callback(progress, (j + 1) * save_every),
                         lambda: None)
        return (x, bad, code, uh), (x, u_saved, dw, aux)

    def first_nonfinite(p, j, x, uh):
        # the interval replayed from its first state on the same increments, step by step
        def body(c, k):
            x, uh, first = c
            x, _, uh, _ = advance(p, k, x, uh)
            return (x, uh, jnp.where((first < 0) & ~_finite(x), k.astype(first.dtype), first)), None

        ks = j * save_every + jnp.arange(save_every)
        return jax.lax.scan(body, (x, uh, jnp.full((P,), -1, jnp.int32)), ks)[0][2]

    def locate(p, j, start, x_end, bad, code):
        # a path's first non-finite step, searched only when an interval ends non-finite
        # (the replay is never differentiated: its inputs are held constant)
        found = ~_finite(x_end) & ((bad < 0) | (bad >= j * save_every))

        def replay():
            first = first_nonfinite(*_held_constant((p, j, *start)))
            take = (first >= 0) & ((bad < 0) | (first < bad))
            return jnp.where(take, first, bad), jnp.where(take, NONFINITE, code)

        return jax.lax.cond(jnp.any(found), replay, lambda: (bad, code))

    init = (x0, jnp.full((P,), -1, jnp.int32), jnp.zeros((P,), jnp.int32), uh0)
    (x_end, bad, code, uh_end), (xs, us, dws, bals) = loop(interval, params, init, n_save)
    if not implicit:
        code = jnp.where(bad >= 0, NONFINITE, code)
    xs = constrain(jnp.concatenate([x0[None], xs], axis=0).swapaxes(0, 1), mesh)  # (P, T, n)
    ts = t0 + dt * save_every * jnp.arange(n_save + 1, dtype=dtype)
    u = y = None
    if m:
        if hold is None:
            u = jax.vmap(jax.vmap(u_fn), in_axes=(None, 0))(ts, xs)
        else:
            last = in_effect(params, n_save * save_every, x_end, uh_end)
            u = jnp.concatenate([us, last[None]], axis=0).swapaxes(0, 1)
        y = jax.vmap(jax.vmap(system.output), in_axes=(None, 0))(ts, xs)
    dW = dws.swapaxes(0, 1) if keep else None
    balance = {k: v.T for k, v in bals.items()} if bals else None
    return Solution(t=ts, x=xs, u=u, y=y, dW=dW, balance=balance, status=code,
                    first_bad_step=bad)


#: Increments (floats) up to which the steps' draws are made in blocks.
BLOCK_ELEMENTS = 2**20
#: The fewest and the most steps drawn at once.
MIN_BLOCK, MAX_BLOCK = 4, 64


def _block_size(P: int, M: int, save_every: int) -> int:
    """Steps whose ``(P, M)`` increments are drawn at once: the largest divisor of
    ``save_every`` with at most `BLOCK_ELEMENTS` floats and `MAX_BLOCK` steps (a
    block of a large system would be a pass over memory of its own), or 1 below
    `MIN_BLOCK` (a few steps do not repay the second loop's compilation)."""
    cap = min(MAX_BLOCK, BLOCK_ELEMENTS // max(1, P * M), save_every)
    size = max([d for d in range(1, cap + 1) if save_every % d == 0], default=1)
    return size if size >= MIN_BLOCK else 1


def _finite(x):
    # max |x| < ∞ is False for an Inf or a NaN (max propagates NaN): one reduction
    # that XLA:CPU fuses, where isfinite + all are several kernels
    return jnp.max(jnp.abs(x), axis=-1) < jnp.inf


def _held_constant(tree):
    return jax.tree.map(lambda v: jax.lax.stop_gradient(v) if eqx.is_array(v) else v, tree)


_solve = eqx.filter_jit(_integrate)


@eqx.filter_jit
def _solve_observed(scheme, system, u_fn, x0, t0, dt, key, factor, n_save, save_every, hold,
                    truncate, adjoint, progress, obs, P, chunk, block, n_chunks, mesh):
    """``lax.scan`` over chunks of ``chunk`` paths, each integrated by
    `_integrate` with per-path streams and summarised into running
    moments ([`sphnn.streaming`][sphnn.streaming]): memory ``O(chunk)``."""
    n = x0.shape[-1]
    keep = obs.needs_increments and system.noise_dim > 0
    n_steps = n_save * save_every
    inner = progress if n_chunks == 1 else None
    split_blocks = mesh is not None and (chunk // block) % mesh.devices.size == 0

    def place(v):
        # Each block is reduced on one device, whatever the split: same bits.
        if mesh is None:
            return v
        s = along_paths(mesh) if split_blocks else replicated(mesh)
        return jax.lax.with_sharding_constraint(v, s)

    def run(c):
        start = c * chunk
        xc = (jnp.broadcast_to(x0, (chunk, n)) if x0.ndim == 1
              else jax.lax.dynamic_slice_in_dim(x0, start, chunk))
        sol = _integrate(scheme, system, u_fn, xc, t0, dt, key, factor, None, n_save,
                         save_every, hold, truncate, keep, adjoint, inner, "per_path", start,
                         mesh)
        mask = constrain(start + jnp.arange(chunk) < P, mesh)
        # The barrier keeps XLA from fusing the observables into the sums
        # (a fusion that depends on the split would change the rounding).
        values = jax.lax.optimization_barrier(obs(system, sol))
        gather = ((lambda v: jax.lax.with_sharding_constraint(v, replicated(mesh)))
                  if mesh is not None else (lambda v: v))
        mom = chunk_moments(values, mask, block, place, gather)
        failed = mask & (sol.first_bad_step >= 0)
        code = jnp.max(jnp.where(mask, sol.status, OK))
        first = jnp.min(jnp.where(failed, sol.first_bad_step, n_steps))
        return sol.t, mom, code, first

    values_shape = jax.eval_shape(
        lambda: obs(system, _integrate(scheme, system, u_fn, jnp.zeros((block, n), x0.dtype),
                                       t0, dt, key, factor, None, n_save, save_every, hold,
                                       truncate, keep, "direct", None, "per_path")))
    init = (empty_like(values_shape), jnp.asarray(OK, jnp.int32), jnp.asarray(n_steps, jnp.int32))
    every = max(1, n_chunks // 50)

    def body(carry, c):
        mom, code, first = carry
        _, m, cc, ff = run(c)
        if progress is not None and n_chunks > 1:
            jax.lax.cond((c + 1) % every == 0,
                         lambda: jax.debug.callback(progress, (c + 1) * n_steps),
                         lambda: None)
        return (merge(mom, m), jnp.maximum(code, cc), jnp.minimum(first, ff)), None

    (mom, code, first), _ = jax.lax.scan(body, init, jnp.arange(n_chunks))
    ts = t0 + dt * save_every * jnp.arange(n_save + 1, dtype=x0.dtype)
    return Solution(t=ts, x=None, u=None, y=None, dW=None, balance=None, status=code,
                    first_bad_step=jnp.where(first < n_steps, first, -1),
                    observed=finalise(mom, obs.flat))


def solve_adaptive(
    system,
    x0: Float[Array, "P n"],
    ts: Float[Array, " T"],
    *,
    rtol: float | None = None,
    atol: float | None = None,
    throw: bool = True,
) -> Float[Array, "P T n"]:
    """The noise-free flow ``ẋ = b(t, x)`` of ``system`` (its Itô drift with the
    default input) from each row of ``x0``, saved at the times ``ts`` (any
    grid), by Diffrax's adaptive ``Tsit5`` with a PID step-size controller.

    For reference solutions and rollouts on irregular grids; tolerances
    default to 1e-10 (float64) or 1e-6 (float32). Fixed-step and stochastic
    integration is [`solve`][sphnn.solve.solve]'s (``scheme="rk4"`` for the same ODE)."""
    x0 = jnp.atleast_2d(jnp.asarray(x0, float))
    tol = 1e-10 if x0.dtype == jnp.float64 else 1e-6
    return _adaptive(system.noise_free(), x0, jnp.asarray(ts, x0.dtype), rtol or tol,
                     atol or tol, throw)


@eqx.filter_jit
def _adaptive(system, x0, ts, rtol, atol, throw):
    import diffrax

    term = diffrax.ODETerm(lambda t, x, args: system.drift(t, x))
    ctrl = diffrax.PIDController(rtol=rtol, atol=atol)

    def one(x):
        sol = diffrax.diffeqsolve(term, diffrax.Tsit5(), ts[0], ts[-1], (ts[1] - ts[0]) / 4, x,
                                  saveat=diffrax.SaveAt(ts=ts), stepsize_controller=ctrl,
                                  max_steps=None, throw=throw)
        return sol.ys

    return jax.vmap(one)(x0)
