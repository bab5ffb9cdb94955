"""The stage solvers of the implicit schemes: one nonlinear system per step,
``F(y) = 0`` for the stage increments, solved by the simplified Newton method,
fixed-point (Picard) iteration, Newton–Krylov or Optimistix's Newton, and
differentiated by the implicit function theorem (never by unrolling).

Written here rather than taken whole from Optimistix because a Monte Carlo run
solves one small system per *path* and step: the loop is batched across paths by
hand (one ``while_loop`` for all of them, see
[`implicit_root`][sphnn.schemes.stage_solve.implicit_root]), the Newton matrix is
inverted once per step (optionally shared by all paths) and small inverses are
written in array operations; ``iteration="newton"``/``"krylov"`` are Optimistix's.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx

from ..operators import matvec


def default_tolerance(dtype) -> float:
    """The Newton tolerance used when none is given: 1e-12 (float64), 1e-5 (float32)."""
    return 1e-12 if jnp.dtype(dtype) == jnp.float64 else 1e-5


#: The stage solvers of the implicit schemes (``iteration=``).
ITERATIONS = ("auto", "simplified", "newton", "krylov", "picard", "fixed_point")
#: Unknowns up to which ``iteration="auto"`` factors a dense Newton matrix.
DENSE_LIMIT = 256


def resolve_iteration(scheme, size: int) -> str:
    """The iteration ``"auto"`` stands for: the simplified Newton with a dense
    matrix up to `DENSE_LIMIT` unknowns, the matrix-free Newton–Krylov above."""
    if scheme.iteration != "auto":
        return scheme.iteration
    return "simplified" if size <= DENSE_LIMIT else "krylov"


def newton_solve(scheme, F, y0, args, jacobian=None, inverse=False, update=None):
    """Solve ``F(y, args) = 0`` with the scheme's iteration and tolerance;
    returns ``(y, converged)``.

    - ``"simplified"``: the simplified Newton method ``y ← y − M⁻¹F(y)`` with one
      matrix ``M ≈ ∂F/∂y`` per solve, factored (inverted) once and reused by every
      iteration: ``jacobian()`` when the scheme supplies a cheap one (the Gauss
      schemes: ``I − A ⊗ ∂k/∂x`` from one ``n × n`` Jacobian at the step's start,
      Hairer–Wanner IV.8; ``inverse=True``: it returns ``M⁻¹``), else ``∂F/∂y``
      at the predictor. Linear convergence at a
      rate ``O(h)``; stops on ``|Δy| ≤ atol + rtol |y|``. With the scheme's
      ``shared_jacobian=True`` one matrix serves every path of a step (built at the
      first path): the same Newton matrix for a linear drift with additive noise
      (constant ``∂k/∂x``), an approximate one otherwise (slower convergence, the
      same solution to the tolerance).
    - ``"newton"``: `optimistix.Newton` (a fresh dense Jacobian and LU per
      iteration; the former default).
    - ``"krylov"``: matrix-free Newton–Krylov, `optimistix.Newton` whose
      linear systems are solved by ``lineax.GMRES`` on Jacobian-vector products
      (no matrix is formed: for large or operator-valued systems). The Newton
      matrix of a stage system is ``I − O(h)``, so the identity is the (cheap)
      preconditioner and GMRES converges in a few products.
    - ``"picard"``: fixed-point iteration ``y ← y − F(y)`` stopped by the
      a-posteriori bound of a contraction, ``|y_k − y*| ≤ q/(1 − q) |y_k − y_{k−1}|
      ≤ atol + rtol |y_1|`` with ``q`` the observed contraction ratio (tested from
      the second iterate on, when two corrections are known); the step is reported
      non-convergent when ``q ≥ 1`` (no contraction: the iteration does not
      converge there). One residual a step: the cheapest for non-stiff large
      systems (``h Lip(f) ≪ 1``). ``update = (sweep, split, join)``, when given,
      replaces the map ``y − F(y)`` by ``join(sweep(split(y), args))``, another map
      with the same fixed point iterated on the parts ``split(y)``, which may be
      fewer unknowns than ``y`` when the rest is explicit in them (the Gauss schemes
      pass a Gauss–Seidel sweep over the halves of a separable system, iterated on
      its momentum increments; ``join`` adds the position increments).
    - ``"fixed_point"``: exactly ``max_steps`` Picard iterations differentiated
      through the iterations (kept for training by simulation).

    Every iteration but ``"fixed_point"`` is differentiated by the implicit
    function theorem, ``dy = −(∂F/∂y)⁻¹ ∂F/∂θ dθ`` at the solution (one linear
    solve with the exact Jacobian, dense or GMRES; the iterations are never
    unrolled): ``"newton"`` and ``"krylov"`` through ``optimistix.ImplicitAdjoint``,
    ``"simplified"`` and ``"picard"`` through the same theorem written as a
    custom JVP ([`implicit_root`][sphnn.schemes.stage_solve.implicit_root])."""
    tol_r = scheme.rtol if scheme.rtol is not None else default_tolerance(y0.dtype)
    tol_a = scheme.atol if scheme.atol is not None else default_tolerance(y0.dtype)
    kind = resolve_iteration(scheme, y0.size)
    if kind == "fixed_point":
        y, _ = jax.lax.scan(lambda y, _: (y - F(y, args), None), y0, None,
                            length=scheme.max_steps)
        return y, jnp.max(jnp.abs(F(y, args))) <= tol_a + tol_r * jnp.max(jnp.abs(y))
    if kind in ("simplified", "picard"):
        fn = eqx.filter_closure_convert(F, y0, args)
        jac = None
        if kind == "simplified" and jacobian is not None:
            jac = eqx.filter_closure_convert(jacobian)
        up = None
        if kind == "picard" and update is not None:
            sweep, split, join = update
            up = (eqx.filter_closure_convert(sweep, split(y0), args), split,
                  eqx.filter_closure_convert(join, split(y0)))
        return implicit_root(fn, jac, y0, args, up, kind=kind, rtol=tol_r, atol=tol_a,
                             max_steps=scheme.max_steps, inverse=inverse,
                             shared=scheme.shared_jacobian)
    linear_solver = scheme.linear_solver
    if kind == "krylov" and isinstance(linear_solver, lx.LU):
        linear_solver = _gmres(tol_r, tol_a)
    solver = optx.Newton(rtol=tol_r, atol=tol_a, linear_solver=linear_solver)
    sol = optx.root_find(F, solver, y0, args, max_steps=scheme.max_steps, throw=False)
    return sol.value, sol.result == optx.RESULTS.successful


def _gmres(rtol, atol):
    return lx.GMRES(rtol=rtol, atol=atol, restart=20, stagnation_iters=20, max_steps=200)


_SMALL = 16  # up to this size the inverse is written out (vectorises over paths)


def dense_inverse(M):
    """``M⁻¹``: Gauss–Jordan with partial pivoting written in array operations
    for small ``M`` (under ``vmap`` it runs vectorised across paths, where a
    batched LAPACK call costs ~5× the whole simplified-Newton step), LAPACK above."""
    n = M.shape[0]
    if n > _SMALL:
        return jnp.linalg.inv(M)
    if n == 1:
        return 1.0 / M
    if n == 2:  # the adjugate: four products, no elimination
        a, b, c, d = M[0, 0], M[0, 1], M[1, 0], M[1, 1]
        return jnp.stack([jnp.stack([d, -b]), jnp.stack([-c, a])]) / (a * d - b * c)
    W = jnp.concatenate([M, jnp.eye(n, dtype=M.dtype)], axis=1)
    rows = jnp.arange(n)
    for k in range(n):
        mag = jnp.where(rows >= k, jnp.abs(W[:, k]), -1.0)
        hot = rows == jnp.argmax(mag)  # the pivot row, one-hot
        pivot_row = jnp.sum(jnp.where(hot[:, None], W, 0.0), axis=0)
        row_k = W[k]
        # swap rows k and the pivot row, then eliminate column k from the others
        W = jnp.where(hot[:, None], row_k[None], W).at[k].set(pivot_row)
        W = W.at[k].set(W[k] / W[k, k])
        W = W - jnp.where(rows[:, None] == k, 0.0, W[:, k : k + 1] * W[k][None])
    return W[:, n:]


def _matrix(fn, jac, y0, args, kind, inverse):
    """The simplified Newton matrix ``M⁻¹`` of one path (``None`` for Picard)."""
    if kind != "simplified":
        return None
    if jac is None:
        return dense_inverse(jax.jacfwd(lambda y: fn(y, args))(y0))
    return jac() if inverse else dense_inverse(jac())


def _update(fn, Minv, y, args, kind):
    """One iterate of one path: ``y − M⁻¹F(y)`` or ``y − F(y)``."""
    if kind == "simplified":
        return y - matvec(Minv, fn(y, args))
    return y - fn(y, args)


def _max_abs(parts, batched):
    """``max |·|`` over every part (per path when ``batched``)."""
    axes = lambda v: tuple(range(1 if batched else 0, v.ndim))
    return jnp.max(jnp.stack([jnp.max(jnp.abs(v), axis=axes(v)) for v in parts]), axis=0)


def _picard_test(size, prev, k, tol):
    """``(done, failed)`` of the ``k``-th Picard iterate from the sizes of its
    correction and of the one before (``inf`` when there is none): done when the
    contraction bound is within ``tol``, failed when no contraction is observed
    from the fourth iterate on."""
    q = size / prev  # the observed contraction ratio
    bound = jnp.where(jnp.isfinite(prev) & (q < 1), q / (1 - q) * size, jnp.inf)
    return (bound <= tol) | (size <= 0.01 * tol), (k > 3) & (q >= 1)


def _iterate(fn, jac, y0, args, kind, rtol, atol, max_steps, inverse, update=None,
             shared=False):
    """The forward loop of [`implicit_root`][sphnn.schemes.stage_solve.implicit_root] (never
    differentiated).

    Under ``vmap`` (paths) the loop is batched by hand: every path iterates until
    the last one has converged (or failed), with one convergence flag per path.
    JAX's own batching of a ``while_loop`` with a per-path predicate selects
    every carried array between old and new each iteration, which costs more
    than the residual of a large network itself; a converged iterate that goes on
    iterating stays converged (a contraction, or Newton at its solution)."""
    # custom_vmap takes arrays only: the jaxprs of the closure-converted functions
    # stay outside
    dyn, static = eqx.partition((fn, jac, y0, args, update), eqx.is_array)
    loop = jax.custom_batching.custom_vmap(
        lambda d: _loop(*eqx.combine(d, static), None, kind, rtol, atol, max_steps, inverse,
                        shared))

    @loop.def_vmap
    def _batched(axis_size, in_batched, d):
        parts = eqx.combine(d, static)
        axes = jax.tree.map(lambda b: 0 if b else None, in_batched[0])
        axes = eqx.combine(axes, jax.tree.map(lambda _: None, static))
        out = _loop(*parts, (axis_size, axes), kind, rtol, atol, max_steps, inverse, shared)
        return out, (True, True)

    return loop(dyn)


def _first(tree, axes):
    """The first path's slice of the batched leaves of ``tree``."""
    return jax.tree.map(lambda a, v: v if a is None else v[0], axes, tree,
                        is_leaf=lambda a: a is None)


def _loop(fn, jac, y0, args, update, batch, kind, rtol, atol, max_steps, inverse,
          shared=False):
    if update is None:
        sweep, split, join = None, (lambda y: (y,)), (lambda parts: parts[0])
    else:
        sweep, split, join = update
    if batch is None:
        Minv = _matrix(fn, jac, y0, args, kind, inverse)
        if sweep is None:
            step = lambda parts: (_update(fn, Minv, parts[0], args, kind),)
        else:
            step = lambda parts: sweep(parts, args)
        parts, flags = split(y0), ()
    else:
        size, (a_fn, a_jac, a_y0, a_args, a_up) = batch
        if shared:  # one matrix for every path: factored once, applied as one product
            Minv = _matrix(*_first((fn, jac, y0, args), (a_fn, a_jac, a_y0, a_args)), kind,
                           inverse)
        else:
            Minv = jax.vmap(lambda f, j, y, a: _matrix(f, j, y, a, kind, inverse),
                            in_axes=(a_fn, a_jac, a_y0, a_args))(fn, jac, y0, args)
        m_axis = None if (Minv is None or shared) else 0
        if sweep is None:
            step = lambda parts: (jax.vmap(
                lambda f, m, yy, a: _update(f, m, yy, a, kind),
                in_axes=(a_fn, m_axis, 0, a_args))(fn, Minv, parts[0], args),)
        else:
            step = lambda parts: jax.vmap(lambda sw, pp, a: sw(pp, a),
                                          in_axes=(a_up[0], 0, a_args))(sweep, parts, args)
        y0b = y0 if a_y0 == 0 else jnp.broadcast_to(y0, (size, *y0.shape))
        parts, flags = jax.vmap(split)(y0b), (size,)
        if update is None:
            join = jax.vmap(join)
        else:  # the closure-converted join carries the batched constants of its closure
            join_one = join
            join = lambda pp: jax.vmap(lambda j, q: j(q), in_axes=(a_up[2], 0))(join_one, pp)
    batched = batch is not None
    zero = jnp.zeros((), jnp.int32)

    def correction(new, parts):
        return _max_abs([a - b for a, b in zip(new, parts, strict=True)], batched)

    if kind == "simplified":
        # the relative tolerance is scaled by the predictor (the iterates differ by O(h))
        tol = atol + rtol * _max_abs(parts, batched)

        # Newton needs no history: carry each path's last correction and loop while a
        # finite one exceeds the tolerance (a non-finite path has failed); per-path
        # flags updated every iteration cost more kernels than a small system's update
        def cond(c):
            return (c[1] < max_steps) & jnp.any((c[2] > tol) & (c[2] < jnp.inf))

        def body(c):
            new = step(c[0])
            return new, c[1] + 1, correction(new, c[0])

        parts, _, size_ = jax.lax.while_loop(
            cond, body, (parts, zero, jnp.full(flags, jnp.finfo(y0.dtype).max, y0.dtype)))
        return join(parts), size_ <= tol

    # Picard carries each path's last two correction sizes (the contraction bound needs
    # both) and loops while a path is neither converged nor failed (per-path flags
    # updated every iteration cost more kernels than the sizes). The size of the first
    # iterate scales the relative tolerance, once (a reduction in every trip is a pass
    # over the state); from a zero start (the Gauss–Seidel sweeps) it is also the first
    # correction, and XLA computes the two as one.
    first = step(parts)
    tol = atol + rtol * _max_abs(first, batched)

    def picard_test(c):
        _, k, size_, prev = c
        return _picard_test(size_, prev, k, tol)

    def picard_cond(c):
        done, failed = picard_test(c)
        return (c[1] <= max_steps) & jnp.any(~done & ~failed)

    def picard_body(c):
        parts, k, size_, _ = c
        new = step(parts)
        return new, k + 1, correction(new, parts), size_

    inf = jnp.full(flags, jnp.inf, y0.dtype)
    c = jax.lax.while_loop(picard_cond, picard_body,
                           (first, jnp.ones((), jnp.int32), correction(first, parts), inf))
    return join(c[0]), picard_test(c)[0]


@eqx.filter_custom_jvp
def implicit_root(fn, jac, y0, args, update=None, *, kind, rtol, atol, max_steps,
                  inverse=False, shared=False):
    """``(y*, converged)`` with ``fn(y*, args) = 0`` by the iteration ``kind``
    (``"simplified"`` or ``"picard"``, see
    [`newton_solve`][sphnn.schemes.stage_solve.newton_solve]), differentiated by the implicit
    function theorem (custom JVP; reverse mode transposes it). ``update(y, args)``:
    the fixed-point map of ``"picard"`` when not ``y − fn(y, args)`` (same fixed
    point; it only steers the iteration, so it is not differentiated)."""
    return _iterate(fn, jac, y0, args, kind, rtol, atol, max_steps, inverse, update, shared)


@implicit_root.def_jvp
def _implicit_root_jvp(primals, tangents, *, kind, rtol, atol, max_steps, inverse=False,
                       shared=False):
    fn, jac, y0, args, update = primals
    t_fn, _, _, t_args, _ = tangents
    y, converged = _iterate(fn, jac, y0, args, kind, rtol, atol, max_steps, inverse, update,
                            shared)
    # dF/dθ · dθ at the solution (y held fixed), then dy = −(∂F/∂y)⁻¹ of it.
    _, rhs = eqx.filter_jvp(lambda f, a: f(y, a), (fn, args), (t_fn, t_args))
    if rhs is None:
        return (y, converged), (jnp.zeros_like(y), None)
    F_y = lambda v: fn(v, args)
    if y.size <= DENSE_LIMIT:
        dy = -jnp.linalg.solve(jax.jacfwd(F_y)(y), rhs)
    else:
        op = lx.JacobianLinearOperator(lambda v, _: F_y(v), y)
        dy = -lx.linear_solve(op, rhs, _gmres(rtol, atol)).value
    return (y, converged), (dy, None)
