"""Gauss–Legendre collocation: the stochastic implicit midpoint rule and the
discrete-time port-Hamiltonian systems of Kotyczka & Lefèvre.

The s-stage Gauss method is applied to the *frozen-noise* field
``f(x) + B(x) ΔW/h`` over one step (Definition 8, paper eq.
(35), with the same tableau for drift and noise)::

    X_i  = x + Σ_j a_ij K_j,        K_j = h f(t_j, X_j) + B(X_j) ΔW,   t_j = t + c_j h
    x'   = x + Σ_i b_i K_i

with ``f`` the Stratonovich drift and ``B = [ε_S V_S, ε_C G diag(u), Σ]`` all
Brownian columns; the input is sampled at the stages, ``u_i = u(t_i, X_i)``.
The step is consistent with the Stratonovich SDE. With ``e_i = ∇H(X_i)``,
``y_i = G(X_i)ᵀe_i`` it reports its **discrete energy balance**::

    H(x') − H(x) = h Σ_i b_i [y_iᵀu_i − e_iᵀR(X_i)e_i]          (dissipated, supplied)
                 + h Σ_i b_i e_iᵀ(f_i − (J − R)e_i − G u_i)       (injected)
                 + Σ_i b_i e_iᵀ B(X_i) ΔW                         (noise, supplied_noise)
                 + defect

For quadratic ``H`` and constant ``J, R, G`` the defect vanishes to the
tolerance of the stage solve (Gauss quadrature of order 2s integrates
``∇H(x(τ))ᵀẋ(τ)``, a polynomial of degree 2s − 1, exactly); for other ``H`` it
is ``O(h^{2s+1})`` per step. ``injected`` is the energy of the drift outside the
port-Hamiltonian form (an extra drift, or the Itô-to-Stratonovich shift of an
Itô-read Σ); ``supplied_noise`` is the control port's share ``ε_C Σ_i b_i
(y_i ⊙ u_i)ᵀ ΔW^C`` of the Stratonovich supply ``∫ uᵀy δZ^C`` (present only when
``ε_C > 0``).

Orders: s = 1 (midpoint) has strong order ½ in general and 1 for commutative
noise; weak order 1 (2 for additive noise). Deterministic order 2s.

The stage equations, in the increments ``Z_i = X_i − x`` (well scaled, O(h)),
are solved from the explicit Euler predictor ``Z_i = c_i (h f(x) + B(x) ΔW)``
with the Cauchy criterion ``|ΔZ| ≤ atol + rtol |Z|`` (defaults ``1e-12`` in
float64, ``1e-5`` in float32) by the scheme's ``iteration``
([`newton_solve`][sphnn.schemes.collocation.newton_solve]): by default (``"auto"``) the simplified
Newton method whose matrix ``I − A ⊗ ∂k/∂x(x)`` is built from one ``n × n`` Jacobian and inverted
once per step (for s = 2 through its commuting ``n × n`` blocks), for up to
`DENSE_LIMIT` unknowns, and the matrix-free Newton–Krylov method (GMRES on
Jacobian-vector products) above; ``"picard"`` (fixed point with a contraction
bound) is the cheapest for large non-stiff networks, ``"newton"`` the full
Newton of Optimistix. Failure to converge within ``max_steps`` is reported as
``aux["converged"] = False``, which [`sphnn.simulate`][sphnn.simulate.simulate] turns into an error
naming the step, time and path (``sphnn.solve`` returns it as the path's
status).
"""

from __future__ import annotations

from typing import ClassVar, final

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from ..operators import matvec, rmatvec
from .base import AbstractScheme

_S3 = np.sqrt(3.0)
_S15 = np.sqrt(15.0)

#: Gauss–Legendre tableaux ``(c, A, b)``.
TABLEAUX: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {
    1: (np.array([0.5]), np.array([[0.5]]), np.array([1.0])),
    2: (
        np.array([0.5 - _S3 / 6, 0.5 + _S3 / 6]),
        np.array([[0.25, 0.25 - _S3 / 6], [0.25 + _S3 / 6, 0.25]]),
        np.array([0.5, 0.5]),
    ),
    3: (
        np.array([0.5 - _S15 / 10, 0.5, 0.5 + _S15 / 10]),
        np.array([
            [5 / 36, 2 / 9 - _S15 / 15, 5 / 36 - _S15 / 30],
            [5 / 36 + _S15 / 24, 2 / 9, 5 / 36 - _S15 / 24],
            [5 / 36 + _S15 / 30, 2 / 9 + _S15 / 15, 5 / 36],
        ]),
        np.array([5 / 18, 4 / 9, 5 / 18]),
    ),
}


def default_tolerance(dtype) -> float:
    """The Newton tolerance used when none is given: 1e-12 (float64), 1e-5 (float32)."""
    return 1e-12 if jnp.dtype(dtype) == jnp.float64 else 1e-5


def split_increment(system, dW):
    """``ΔW = (ΔW^S, ΔW^C, ΔW^N)``: structure driver (scalar or ``None``), control
    drivers ``(m_u,)`` or ``None``, base noise ``(m,)`` or ``None``."""
    i = 0
    dWs = dWc = dWn = None
    if system.structure_noise:
        dWs, i = dW[0], 1
    if system.control_noise and system.input_dim:
        dWc = dW[i : i + system.input_dim]
        i += system.input_dim
    if system.base_noise_dim:
        dWn = dW[i:]
    return dWs, dWc, dWn


def control_port_noise(system, x, u, dWc):
    """``ε_C G(x)(u ⊙ ΔW^C)``: the control drivers' share of ``B(x) ΔW``."""
    return system.control_noise * matvec(system.G_at(x), u * dWc)


#: The stage solvers of `AbstractImplicitScheme` (``iteration=``).
ITERATIONS = ("auto", "simplified", "newton", "krylov", "picard", "fixed_point")
#: Unknowns up to which ``iteration="auto"`` factors a dense Newton matrix.
DENSE_LIMIT = 256


def resolve_iteration(scheme, size: int) -> str:
    """The iteration ``"auto"`` stands for: the simplified Newton with a dense
    matrix up to `DENSE_LIMIT` unknowns, the matrix-free Newton–Krylov above."""
    if scheme.iteration != "auto":
        return scheme.iteration
    return "simplified" if size <= DENSE_LIMIT else "krylov"


def newton_solve(scheme, F, y0, args, jacobian=None, inverse=False):
    """Solve ``F(y, args) = 0`` with the scheme's iteration and tolerance;
    returns ``(y, converged)``.

    - ``"simplified"``: the simplified Newton method ``y ← y − M⁻¹F(y)`` with one
      matrix ``M ≈ ∂F/∂y`` per solve, factored (inverted) once and reused by every
      iteration: ``jacobian()`` when the scheme supplies a cheap one (the Gauss
      schemes: ``I − A ⊗ ∂k/∂x`` from one ``n × n`` Jacobian at the step's start,
      Hairer–Wanner IV.8; ``inverse=True``: it returns ``M⁻¹``), else ``∂F/∂y``
      at the predictor. Linear convergence at a
      rate ``O(h)``; stops on ``|Δy| ≤ atol + rtol |y|``.
    - ``"newton"``: `optimistix.Newton` (a fresh dense Jacobian and LU per
      iteration; the former default).
    - ``"krylov"``: matrix-free Newton–Krylov, `optimistix.Newton` whose
      linear systems are solved by ``lineax.GMRES`` on Jacobian-vector products
      (no matrix is formed: for large or operator-valued systems). The Newton
      matrix of a stage system is ``I − O(h)``, so the identity is the (cheap)
      preconditioner and GMRES converges in a few products.
    - ``"picard"``: fixed-point iteration ``y ← y − F(y)`` stopped by the
      a-posteriori bound of a contraction, ``|y_k − y*| ≤ q/(1 − q) |y_k − y_{k−1}|``
      with ``q`` the observed contraction ratio; the step is reported
      non-convergent when ``q ≥ 1`` (no contraction: the iteration does not
      converge there). One residual a step: the cheapest for non-stiff large
      systems (``h Lip(f) ≪ 1``).
    - ``"fixed_point"``: exactly ``max_steps`` Picard iterations differentiated
      through the iterations (kept for training by simulation).

    Every iteration but ``"fixed_point"`` is differentiated by the implicit
    function theorem, ``dy = −(∂F/∂y)⁻¹ ∂F/∂θ dθ`` at the solution (one linear
    solve with the exact Jacobian, dense or GMRES; the iterations are never
    unrolled): ``"newton"`` and ``"krylov"`` through ``optimistix.ImplicitAdjoint``,
    ``"simplified"`` and ``"picard"`` through the same theorem written as a
    custom JVP ([`implicit_root`][sphnn.schemes.collocation.implicit_root])."""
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
        return implicit_root(fn, jac, y0, args, kind=kind, rtol=tol_r, atol=tol_a,
                             max_steps=scheme.max_steps, inverse=inverse)
    linear_solver = scheme.linear_solver
    if kind == "krylov" and isinstance(linear_solver, lx.LU):
        linear_solver = _gmres(tol_r, tol_a)
    solver = optx.Newton(rtol=tol_r, atol=tol_a, linear_solver=linear_solver)
    sol = optx.root_find(F, solver, y0, args, max_steps=scheme.max_steps, throw=False)
    return sol.value, sol.result == optx.RESULTS.successful


def _gmres(rtol, atol):
    return lx.GMRES(rtol=rtol, atol=atol, restart=20, stagnation_iters=20, max_steps=200)


_SMALL = 16  # up to this size the inverse is written out (vectorises over paths)


def _dense_inverse(M):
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


def _iterate(fn, jac, y0, args, kind, rtol, atol, max_steps, inverse):
    """The forward loop of [`implicit_root`][sphnn.schemes.collocation.implicit_root] (never
    differentiated)."""
    if kind == "simplified":
        if jac is None:
            Minv = _dense_inverse(jax.jacfwd(lambda y: fn(y, args))(y0))
        else:
            Minv = jac() if inverse else _dense_inverse(jac())
        correction = lambda y: Minv @ fn(y, args)
    else:
        correction = lambda y: fn(y, args)
    big = jnp.asarray(jnp.inf, y0.dtype)

    def cond(c):
        return (c[1] < max_steps) & ~c[2] & ~c[4]

    def body(c):
        y, k, _, prev, _ = c
        d = correction(y)
        y = y - d
        size = jnp.max(jnp.abs(d))
        tol = atol + rtol * jnp.max(jnp.abs(y))
        if kind == "picard":
            q = size / prev  # the observed contraction ratio (undefined at k = 0)
            bound = jnp.where((k > 0) & (q < 1), q / (1 - q) * size, big)
            done = (bound <= tol) | (size <= 0.01 * tol)
            failed = (k > 1) & (q >= 1)
        else:
            done = size <= tol
            failed = ~jnp.isfinite(size)
        return y, k + 1, done, size, failed

    y, _, done, _, _ = jax.lax.while_loop(
        cond, body, (y0, jnp.zeros((), jnp.int32), jnp.zeros((), bool), big,
                     jnp.zeros((), bool)))
    return y, done


@eqx.filter_custom_jvp
def implicit_root(fn, jac, y0, args, *, kind, rtol, atol, max_steps, inverse=False):
    """``(y*, converged)`` with ``fn(y*, args) = 0`` by the iteration ``kind``
    (``"simplified"`` or ``"picard"``, see
    [`newton_solve`][sphnn.schemes.collocation.newton_solve]), differentiated by the implicit
    function theorem (custom JVP; reverse mode transposes it)."""
    return _iterate(fn, jac, y0, args, kind, rtol, atol, max_steps, inverse)


@implicit_root.def_jvp
def _implicit_root_jvp(primals, tangents, *, kind, rtol, atol, max_steps, inverse=False):
    fn, jac, y0, args = primals
    t_fn, _, _, t_args = tangents
    y, converged = _iterate(fn, jac, y0, args, kind, rtol, atol, max_steps, inverse)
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


class AbstractImplicitScheme(AbstractScheme):
    """Shared fields of the implicit schemes: the stage solver and its tolerance.

    ``rtol``, ``atol``: Cauchy tolerances of the iteration (``None``: 1e-12 in
    float64, 1e-5 in float32). ``max_steps``: iterations before the step is
    declared non-convergent. ``linear_solver``: the lineax solver of the
    ``"newton"`` systems (dense LU by default; ``lineax.GMRES`` for a
    matrix-free solve; ``"krylov"`` uses GMRES). ``iteration``: one of
    `ITERATIONS` (see [`newton_solve`][sphnn.schemes.collocation.newton_solve]); ``"auto"`` is the
    simplified Newton up to `DENSE_LIMIT` unknowns and Newton–Krylov above."""

    rtol: float | None = None
    atol: float | None = None
    max_steps: int = eqx.field(default=40, static=True)
    linear_solver: lx.AbstractLinearSolver = lx.LU()
    iteration: str = eqx.field(default="newton", static=True)

    def __check_init__(self):
        if self.iteration not in ITERATIONS:
            raise ValueError(
                f"iteration must be one of {ITERATIONS}, got {self.iteration!r}")

    calculus: ClassVar[str] = "stratonovich"
    implicit: ClassVar[bool] = True


_GAUSS_PRESERVES = (
    "quadratic invariants on every path; the discrete energy balance of "
    "Definition def:dsphs (exact for quadratic H, O(h^{2s+1}) per step otherwise)"
)
_MIDPOINT_PRESERVES = (
    "quadratic invariants on every path; exact discrete energy balance for quadratic H"
)


class AbstractGauss(AbstractImplicitScheme):
    """The s-stage Gauss–Legendre collocation step (see the module docstring),
    shared by the final schemes [`Gauss`][sphnn.schemes.collocation.Gauss] (any
    ``stages``), [`Midpoint`][sphnn.schemes.collocation.Midpoint],
    [`Gauss1`][sphnn.schemes.collocation.Gauss1], [`Gauss2`][sphnn.schemes.collocation.Gauss2]
    and [`Gauss3`][sphnn.schemes.collocation.Gauss3]; ``stages`` is each one's field.
    """

    # ``stages`` (1, 2 or 3) is a static field of each final scheme (an eqx.AbstractVar
    # would say so, but Equinox refuses abstract markers in string annotations)
    iteration: str = eqx.field(default="auto", static=True)

    strong_order: ClassVar[float] = 0.5
    weak_order: ClassVar[float] = 1.0

    def __check_init__(self):
        super().__check_init__()
        if self.stages not in TABLEAUX:
            raise ValueError(f"Gauss collocation has 1, 2 or 3 stages, got {self.stages}")

    def collocate(self, system, t, h, x, dW, control):
        """Solve the stage equations of one step: returns the stage states
        ``X (s, n)``, the stage increments ``K = h f(t_i, X_i) + B(X_i)ΔW``, the
        stage ``(u_i, f_i, B(X_i)ΔW)`` and whether the solve converged. Shared by
        `step` and every scheme built on the Gauss stages."""
        c_np, A_np, _ = TABLEAUX[self.stages]
        dtype = x.dtype
        c, A = (jnp.asarray(v, dtype) for v in (c_np, A_np))
        s, n = self.stages, x.shape[0]
        ts = t + c * h

        def stage(ti, Xi):
            ui = control(ti, Xi)
            fi = system.stratonovich_drift(ti, Xi, ui)
            gi = system.noise_increment(ti, Xi, dW, ui)
            return h * fi + gi, (ui, fi, gi)

        def stages(X):
            # a Python loop over s ≤ 3 stages, not vmap (a vmapped stage batches
            # small products that XLA:CPU runs far slower)
            out = [stage(ts[i], X[i]) for i in range(s)]
            return jnp.stack([o[0] for o in out]), jax.tree.map(
                lambda *v: jnp.stack(v), *[o[1] for o in out])

        def residual(zflat, _):
            Z = zflat.reshape(s, n)
            K, _ = stages(x[None, :] + Z)  # x (n,) against Z (s, n)
            return (Z - _combine(A, K)).reshape(-1)

        def jacobian():
            # the simplified Newton matrix M = I − A ⊗ ∂k/∂x(x), one n × n Jacobian a
            # step, returned inverted (newton_solve's `inverse=True`)
            Jk = jax.jacfwd(lambda X: stage(t + 0.5 * h, X)[0])(x)
            eye = jnp.eye(n, dtype=dtype)
            if s == 1:
                return _dense_inverse(eye - A[0, 0] * Jk)
            if s == 2:
                # blocks of M are polynomials in Jk and commute: M⁻¹ = adj(M) S⁻¹ with
                # S = I − tr(A) Jk + det(A) Jk², one n × n inverse instead of 2n × 2n
                J2 = Jk @ Jk
                S_inv = _dense_inverse(eye - (A[0, 0] + A[1, 1]) * Jk
                                       + (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) * J2)
                adj = [[eye - A[1, 1] * Jk, A[0, 1] * Jk], [A[1, 0] * Jk, eye - A[0, 0] * Jk]]
                return jnp.block([[blk @ S_inv for blk in row] for row in adj])
            return _dense_inverse(jnp.eye(s * n, dtype=dtype) - jnp.kron(A, Jk))

        K0, _ = stage(t, x)
        z0 = (c[:, None] * K0[None, :]).reshape(-1)
        z, converged = newton_solve(self, residual, z0, None, jacobian, inverse=True)
        X = x[None, :] + z.reshape(s, n)
        K, stage_values = stages(X)
        return X, K, stage_values, converged

    def step(self, system, t, h, x, dW, control):
        c_np, _, b_np = TABLEAUX[self.stages]
        c, b = (jnp.asarray(v, x.dtype) for v in (c_np, b_np))
        ts = t + c * h
        s = self.stages
        X, K, (U, Fs, Gs), converged = self.collocate(system, t, h, x, dW, control)
        x_next = x + _combine(b[None], K)[0]
        terms = [_stage_balance(system, ts[i], X[i], U[i], Fs[i], Gs[i], dW) for i in range(s)]
        aux = {k: (h if k in _RATES else 1.0) * sum(b[i] * terms[i][k] for i in range(s))
               for k in terms[0]}
        aux["converged"] = converged
        return x_next, aux


def _combine(A, K):
    """``A @ K`` as ``Σ_j a_ij K_j`` (scalar × vector sums: no small batched dot)."""
    return jnp.stack([sum(A[i, j] * K[j] for j in range(K.shape[0]))
                      for i in range(A.shape[0])])


_RATES = ("dissipated", "supplied", "injected")


def _stage_balance(system, t, X, u, f, g, dW):
    """Energy rates at one stage (per unit time for the drift terms, per step
    for the noise terms)."""
    e = system.grad_H(X)
    Rx = system.R_at(X)
    out = {"dissipated": -jnp.vdot(e, matvec(Rx, e)) if Rx is not None else jnp.zeros((), X.dtype)}
    Gu = jnp.zeros_like(X)
    if system.input_dim:
        Gu = matvec(system.G_at(X), u)
        out["supplied"] = jnp.vdot(rmatvec(system.G_at(X), e), u)
    else:
        out["supplied"] = jnp.zeros((), X.dtype)
    out["injected"] = jnp.vdot(e, f - system.structure_field(X) - Gu)
    noise = jnp.vdot(e, g)
    _, dWc, _ = split_increment(system, dW)
    if dWc is not None:
        port = jnp.vdot(e, control_port_noise(system, X, u, dWc))
        out["supplied_noise"] = port
        noise = noise - port
    out["noise"] = noise
    return out


@final
class Gauss(AbstractGauss):
    """The s-stage Gauss–Legendre collocation method (see the module docstring).

    ``Gauss(stages=s)`` for s = 1, 2, 3; [`Midpoint`][sphnn.schemes.collocation.Midpoint],
    [`Gauss2`][sphnn.schemes.collocation.Gauss2] and [`Gauss3`][sphnn.schemes.collocation.Gauss3]
    are the named instances registered in `sphnn.schemes.SCHEMES`.
    """

    stages: int = eqx.field(default=2, static=True)
    name: ClassVar[str] = "gauss"
    preserves: ClassVar[str] = _GAUSS_PRESERVES


@final
class Midpoint(AbstractGauss):
    """Stochastic implicit midpoint rule, the 1-stage Gauss method::

        x' = x + h f(t + h/2, m) + B(m) ΔW,   m = (x + x')/2.

    Stratonovich; strong order 1 for commutative noise (½ in general), weak
    order 1; conserves quadratic invariants on every path, e.g. ``H = |x|²/2``
    of [`sphnn.systems.stochastic_rotation`][sphnn.systems.stochastic_rotation] under noise
    ``S(x)∇H`` with ``S`` skew. Newton tolerance: see
    [`AbstractImplicitScheme`][sphnn.schemes.collocation.AbstractImplicitScheme].
    """

    stages: int = eqx.field(default=1, static=True)
    name: ClassVar[str] = "midpoint"
    preserves: ClassVar[str] = _MIDPOINT_PRESERVES


@final
class Gauss1(AbstractGauss):
    """The same scheme as [`Midpoint`][sphnn.schemes.collocation.Midpoint] under the
    collocation name ``gauss1``."""

    stages: int = eqx.field(default=1, static=True)
    name: ClassVar[str] = "gauss1"
    preserves: ClassVar[str] = _MIDPOINT_PRESERVES


@final
class Gauss2(AbstractGauss):
    """2-stage Gauss–Legendre collocation (deterministic order 4; Stratonovich;
    strong ½ in general, weak 1). Discrete energy balance defect ``O(h⁵)``."""

    stages: int = eqx.field(default=2, static=True)
    name: ClassVar[str] = "gauss2"
    preserves: ClassVar[str] = _GAUSS_PRESERVES


@final
class Gauss3(AbstractGauss):
    """3-stage Gauss–Legendre collocation (deterministic order 6; Stratonovich;
    strong ½ in general, weak 1). Discrete energy balance defect ``O(h⁷)``."""

    stages: int = eqx.field(default=3, static=True)
    name: ClassVar[str] = "gauss3"
    preserves: ClassVar[str] = _GAUSS_PRESERVES
