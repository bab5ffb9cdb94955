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
([`newton_solve`][sphnn.schemes.stage_solve.newton_solve]): by default (``"auto"``) the simplified
Newton method whose matrix ``I − A ⊗ ∂k/∂x(x)`` is built from one ``n × n`` Jacobian and inverted
once per step (for s = 2 through its commuting ``n × n`` blocks), for up to
`DENSE_LIMIT` unknowns, and the matrix-free Newton–Krylov method (GMRES on
Jacobian-vector products) above; ``"picard"`` (fixed point with a contraction
bound) is the cheapest for large non-stiff networks, ``"newton"`` the full
Newton of Optimistix. On a separable system
([`sphnn.structured.SeparablePHS`][sphnn.structured.SeparablePHS]) ``"picard"`` sweeps the
halves Gauss–Seidel fashion from ``Z = 0`` (the position increments ``h D∇T(p)``
first, then the momenta against them), which squares the contraction rate for the
cost of one residual. The iteration runs on the momentum increments ``Z^p`` alone
(the position increments are explicit in them, ``Z^q = A (h D∇T(p + Z^p))``), and
the stage increments of the converged solve are ``K = A⁻¹Z`` (``X = x + A K``): no
field evaluation after the solve. Under ``vmap`` (paths) the iterations of all
paths run as one loop until the last path has converged (a custom batching rule: no
per-path selects); ``shared_jacobian=True`` builds one simplified-Newton matrix per
step for all paths (exact for a linear drift with additive noise). Failure to converge
within ``max_steps`` is reported as ``aux["converged"] = False``, which
[`sphnn.simulate`][sphnn.simulate.simulate] turns into an error naming the step, time and
path (``sphnn.solve`` returns it as the path's status).
"""

from __future__ import annotations

from typing import ClassVar, final

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np

from ..base import ZeroInput
from ..operators import inner, matmul, matvec, rmatvec
from ..structured import SeparablePHS
from .base import AbstractScheme
from .stage_solve import (
    ITERATIONS,
    dense_inverse,
    newton_solve,
    resolve_iteration,
)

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


def separable_halves(system) -> bool:
    """Whether ``system`` is a [`SeparablePHS`][sphnn.structured.SeparablePHS] on its
    fused path (additive noise on the momenta, no extra drift): its position
    increment ``h D∇T(p)`` depends on the momenta only, and its drift is
    ``(J − R)∇H + G u`` exactly (no injected energy)."""
    return (isinstance(system, SeparablePHS) and not system.structure_noise
            and not system.control_noise and system.extra_drift is None)


class AbstractImplicitScheme(AbstractScheme):
    """Shared fields of the implicit schemes: the stage solver and its tolerance.

    ``rtol``, ``atol``: Cauchy tolerances of the iteration (``None``: 1e-12 in
    float64, 1e-5 in float32). ``max_steps``: iterations before the step is
    declared non-convergent. ``linear_solver``: the lineax solver of the
    ``"newton"`` systems (dense LU by default; ``lineax.GMRES`` for a
    matrix-free solve; ``"krylov"`` uses GMRES). ``iteration``: one of
    `ITERATIONS` (see [`newton_solve`][sphnn.schemes.stage_solve.newton_solve]); ``"auto"`` is the
    simplified Newton up to `DENSE_LIMIT` unknowns and Newton–Krylov above.
    ``shared_jacobian``: the simplified Newton builds one matrix per step for all
    paths instead of one per path (exact for a linear drift with additive noise:
    quadratic ``H``, constant ``J``, ``R``, ``G``, ``Σ``; see
    [`newton_solve`][sphnn.schemes.stage_solve.newton_solve])."""

    rtol: float | None = None
    atol: float | None = None
    max_steps: int = eqx.field(default=40, static=True)
    shared_jacobian: bool = eqx.field(default=False, static=True)
    linear_solver: lx.AbstractLinearSolver = lx.LU()
    iteration: str = eqx.field(default="newton", static=True)

    def __check_init__(self):
        if self.iteration not in ITERATIONS:
            raise ValueError(
                f"iteration must be one of {ITERATIONS}, got {self.iteration!r}")

    calculus: ClassVar[str] = "stratonovich"
    implicit: ClassVar[bool] = True
    nonfinite_persists: ClassVar[bool] = True  # x_next = x + Σ b_i K_i


_GAUSS_PRESERVES = (
    "quadratic invariants on every path; the discrete energy balance of "
    "Definition 8 of arXiv:2509.06674 (exact for quadratic H, O(h^{2s+1}) per step otherwise)"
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
                return dense_inverse(eye - A[0, 0] * Jk)
            if s == 2:
                # blocks of M are polynomials in Jk and commute: M⁻¹ = adj(M) S⁻¹ with
                # S = I − tr(A) Jk + det(A) Jk², one n × n inverse instead of 2n × 2n
                J2 = matmul(Jk, Jk)
                S_inv = dense_inverse(eye - (A[0, 0] + A[1, 1]) * Jk
                                       + (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) * J2)
                adj = [[eye - A[1, 1] * Jk, A[0, 1] * Jk], [A[1, 0] * Jk, eye - A[0, 0] * Jk]]
                return jnp.block([[matmul(blk, S_inv) for blk in row] for row in adj])
            return dense_inverse(jnp.eye(s * n, dtype=dtype) - jnp.kron(A, Jk))

        update = None
        halves = resolve_iteration(self, s * n) == "picard" and separable_halves(system)
        if halves:
            dq = system.d_q

            def position(Zp):
                # Z^q_i = Σ_j a_ij h D∇T(p + Z^p_j): explicit in the momentum increments.
                # The halves are sliced here, not outside: a slice taken outside the
                # stage solve is copied into a buffer of its own (two passes a step)
                Pp = x[None, dq:] + Zp
                return _combine(A, jnp.stack([h * system.D_mv(system.gradT(Pp[i]))
                                              for i in range(s)]))

            def sweep(parts, _):
                # Gauss–Seidel over the halves, iterated on the momentum increments
                # alone: the position increments are computed from them first and the
                # momenta see those (rate ~ the Jacobi rate squared for the cost of one
                # residual); only Z^p is carried (half the state of the loop)
                Zp = parts[0].reshape(s, n - dq)
                Zq, Pp = position(Zp), x[None, dq:] + Zp
                Kp = jnp.stack([_momentum_increment(system, ts[i], x[:dq] + Zq[i], Pp[i], h,
                                                    dW, control) for i in range(s)])
                return (_combine(A, Kp).reshape(-1),)

            def split(zflat):
                return (zflat.reshape(s, n)[:, dq:].reshape(-1),)

            def join(parts):
                Zp = parts[0].reshape(s, n - dq)
                return jnp.concatenate([position(Zp), Zp], axis=1).reshape(-1)

            update = (sweep, split, join)
            z0 = jnp.zeros((s * n,), dtype)  # one sweep from 0 is the Euler predictor
        else:
            K0, _ = stage(t, x)
            z0 = (c[:, None] * K0[None, :]).reshape(-1)
        z, converged = newton_solve(self, residual, z0, None, jacobian, inverse=True,
                                    update=update)
        Z = z.reshape(s, n)
        X = x[None, :] + Z
        if halves:
            # K = A⁻¹Z from the converged increments (X = x + A K), no further field
            # evaluation; the stage inputs and noise from the stages directly
            K = _combine(jnp.asarray(np.linalg.inv(A_np), dtype), Z)
            G = system.noise_increment(t, x, dW)  # additive: the same at every stage
            U = jnp.stack([control(ts[i], X[i]) for i in range(s)])
            stage_values = (U, (K - G[None]) / h, jnp.broadcast_to(G, (s, n)))
        else:
            K, stage_values = stages(X)
        return X, K, stage_values, converged

    def step(self, system, t, h, x, dW, control):
        c_np, _, b_np = TABLEAUX[self.stages]
        c, b = (jnp.asarray(v, x.dtype) for v in (c_np, b_np))
        ts = t + c * h
        s = self.stages
        X, K, (U, Fs, Gs), converged = self.collocate(system, t, h, x, dW, control)
        x_next = x + _combine(b[None], K)[0]
        balance = _separable_balance if separable_halves(system) else _stage_balance
        forced = not isinstance(control, ZeroInput)
        terms = [balance(system, ts[i], X[i], U[i], Fs[i], Gs[i], dW, forced)
                 for i in range(s)]
        aux = {k: (h if k in _RATES else 1.0) * sum(b[i] * terms[i][k] for i in range(s))
               for k in terms[0]}
        aux["converged"] = converged
        return x_next, aux


def _momentum_increment(system, ti, Q, Pm, h, dW, control):
    """The momentum increment of one stage of a separable system on its halves (see
    `separable_halves`), ``h(−Dᵀ∇V(q) − R_p∇T(p) + G_p u) + Σ_p ΔW``; the position
    increment ``h D∇T(p)`` depends on the momenta only."""
    fp = -system.DT_mv(system.gradV(Q))
    if system.Rp_mv is not None:
        fp = fp - system.Rp_mv(system.gradT(Pm))
    if system.input_dim and not isinstance(control, ZeroInput):
        fp = fp + system.Gp_mv(control(ti, jnp.concatenate([Q, Pm])))
    return h * fp + (system.noisep_mv(dW) if system.noisep_mv is not None else 0.0)


def _combine(A, K):
    """``A @ K`` as ``Σ_j a_ij K_j`` (scalar × vector sums: no small batched dot)."""
    return jnp.stack([sum(A[i, j] * K[j] for j in range(K.shape[0]))
                      for i in range(A.shape[0])])


_RATES = ("dissipated", "supplied", "injected")


def _separable_balance(system, t, X, u, f, g, dW, forced=True):
    """The stage balance terms (``_stage_balance``) of a separable system
    (`separable_halves`) on the momenta half, where ``R``, ``G`` and ``Σ`` act: one
    pass over the state for the terms present (each separate reduction over a
    network's state costs about as much as its residual); no injected energy."""
    dq = system.d_q
    zero = jnp.zeros((), X.dtype)
    ep = system.gradT(X[dq:])
    terms = {}
    if system.Rp_mv is not None:
        terms["dissipated"] = -ep * system.Rp_mv(ep)
    if system.input_dim and forced:
        terms["supplied"] = ep * system.Gp_mv(system.input_value(t, X, u))
    if system.noisep_mv is not None:
        terms["noise"] = ep * g[dq:]
    sums = {}
    if terms:
        sums = dict(zip(terms, jnp.sum(jnp.stack(list(terms.values())), axis=-1), strict=True))
    return {k: sums.get(k, zero) for k in ("dissipated", "supplied", "injected", "noise")}


def _stage_balance(system, t, X, u, f, g, dW, forced=True):
    """Energy rates at one stage (per unit time for the drift terms, per step
    for the noise terms); ``forced=False``: the input is zero by construction
    ([`ZeroInput`][sphnn.base.ZeroInput]) and the supplied power is not evaluated."""
    e = system.grad_H(X)
    Rx = system.R_at(X)
    out = {"dissipated": -inner(e, matvec(Rx, e)) if Rx is not None else jnp.zeros((), X.dtype)}
    Gu = jnp.zeros_like(X)
    if system.input_dim and forced:
        Gu = matvec(system.G_at(X), u)
        out["supplied"] = inner(rmatvec(system.G_at(X), e), u)
    else:
        out["supplied"] = jnp.zeros((), X.dtype)
    if separable_halves(system):  # f = (J − R)∇H + G u by construction
        out["injected"] = jnp.zeros((), X.dtype)
    else:
        out["injected"] = inner(e, f - system.structure_field(X) - Gu)
    noise = inner(e, g)
    _, dWc, _ = split_increment(system, dW)
    if dWc is not None:
        port = inner(e, control_port_noise(system, X, u, dWc))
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
