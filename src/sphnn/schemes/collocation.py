"""Gauss–Legendre collocation: the stochastic implicit midpoint rule and the
discrete-time port-Hamiltonian systems of Kotyczka & Lefèvre (SPEC §2).

The s-stage Gauss method is applied to the *frozen-noise* field
``f(x) + B(x) ΔW/h`` over one step (Definition ``def:dsphs``, paper eq.
``dsphs``, with the same tableau for drift and noise)::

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
are solved by Newton's method (:class:`optimistix.Newton`) from the explicit
Euler predictor ``Z_i = c_i (h f(x) + B(x) ΔW)``, with the Cauchy criterion
``|ΔZ| ≤ atol + rtol |Z|`` and ``|F(Z)| ≤ atol`` (defaults ``1e-12`` in float64,
``1e-5`` in float32). Failure to converge within ``max_steps`` is reported as
``aux["converged"] = False``, which :func:`sphnn.simulate` turns into an error
naming the step, time and path (``sphnn.solve`` returns it as the path's
status). The Newton matrix is dense (``s n × s n``, built
by forward-mode autodiff), which is right for ``n`` up to a few hundred; for
larger systems pass a matrix-free ``linear_solver`` (e.g. ``lineax.GMRES``).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from ..structure import matvec, rmatvec
from .base import AbstractScheme

_S3 = np.sqrt(3.0)
_S15 = np.sqrt(15.0)

#: Gauss–Legendre tableaux ``(c, A, b)`` (SPEC §2).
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


def newton_solve(scheme, F, y0, args):
    """Solve ``F(y, args) = 0`` with the scheme's iteration and tolerance;
    returns ``(y, converged)``.

    ``iteration="newton"``: :class:`optimistix.Newton`, differentiated by the
    implicit function theorem (``optimistix.ImplicitAdjoint``: one linear solve
    with the transposed Newton matrix per step of the reverse pass, never an
    unrolled iteration). ``"fixed_point"``: ``max_steps`` Picard iterations
    ``y ← y − F(y)`` (the stage map ``Z ← A K(Z)``), differentiated through the
    iterations; it converges when ``h·Lip(f)`` is small (a contraction), and
    ``converged`` reports whether ``|F(y)| ≤ atol`` at the end."""
    tol_r = scheme.rtol if scheme.rtol is not None else default_tolerance(y0.dtype)
    tol_a = scheme.atol if scheme.atol is not None else default_tolerance(y0.dtype)
    if scheme.iteration == "fixed_point":
        y, _ = jax.lax.scan(lambda y, _: (y - F(y, args), None), y0, None,
                            length=scheme.max_steps)
        return y, jnp.max(jnp.abs(F(y, args))) <= tol_a + tol_r * jnp.max(jnp.abs(y))
    solver = optx.Newton(rtol=tol_r, atol=tol_a, linear_solver=scheme.linear_solver)
    sol = optx.root_find(F, solver, y0, args, max_steps=scheme.max_steps, throw=False)
    return sol.value, sol.result == optx.RESULTS.successful


class AbstractImplicitScheme(AbstractScheme):
    """Shared fields of the implicit schemes: the Newton tolerance and budget.

    ``rtol``, ``atol``: Cauchy tolerances of the Newton iteration (``None``: 1e-12
    in float64, 1e-5 in float32). ``max_steps``: Newton iterations before the
    step is declared non-convergent. ``linear_solver``: the lineax solver of the
    Newton systems (dense LU by default; e.g. ``lineax.GMRES(rtol, atol)`` for a
    matrix-free solve of large systems). ``iteration``: ``"newton"`` (default)
    or ``"fixed_point"`` (see :func:`newton_solve`)."""

    rtol: float | None = None
    atol: float | None = None
    max_steps: int = eqx.field(default=40, static=True)
    linear_solver: lx.AbstractLinearSolver = lx.LU()
    iteration: str = eqx.field(default="newton", static=True)

    def __check_init__(self):
        if self.iteration not in ("newton", "fixed_point"):
            raise ValueError(
                f"iteration must be 'newton' or 'fixed_point', got {self.iteration!r}")

    calculus: ClassVar[str] = "stratonovich"
    implicit: ClassVar[bool] = True


class Gauss(AbstractImplicitScheme):
    """The s-stage Gauss–Legendre collocation method (see the module docstring).

    ``Gauss(stages=s)`` for s = 1, 2, 3; :class:`Midpoint`, :class:`Gauss2` and
    :class:`Gauss3` are the named instances registered in
    :data:`sphnn.schemes.SCHEMES`.
    """

    stages: int = eqx.field(default=2, static=True)

    name: ClassVar[str] = "gauss"
    strong_order: ClassVar[float] = 0.5
    weak_order: ClassVar[float] = 1.0
    preserves: ClassVar[str] = (
        "quadratic invariants on every path; the discrete energy balance of "
        "Definition def:dsphs (exact for quadratic H, O(h^{2s+1}) per step otherwise)"
    )

    def __check_init__(self):
        super().__check_init__()
        if self.stages not in TABLEAUX:
            raise ValueError(f"Gauss collocation has 1, 2 or 3 stages, got {self.stages}")

    def step(self, system, t, h, x, dW, control):
        c_np, A_np, b_np = TABLEAUX[self.stages]
        dtype = x.dtype
        c, A, b = (jnp.asarray(v, dtype) for v in (c_np, A_np, b_np))
        s, n = self.stages, x.shape[0]
        ts = t + c * h

        def stage(ti, Xi):
            ui = control(ti, Xi)
            fi = system.stratonovich_drift(ti, Xi, ui)
            gi = system.noise_increment(ti, Xi, dW, ui)
            return h * fi + gi, (ui, fi, gi)

        def residual(zflat, _):
            Z = zflat.reshape(s, n)
            K, _ = jax.vmap(stage)(ts, x + Z)
            return (Z - A @ K).reshape(-1)

        K0, _ = stage(t, x)
        z0 = (c[:, None] * K0[None, :]).reshape(-1)
        z, converged = newton_solve(self, residual, z0, None)
        X = x + z.reshape(s, n)
        K, (U, Fs, Gs) = jax.vmap(stage)(ts, X)
        x_next = x + b @ K
        terms = jax.vmap(lambda ti, Xi, ui, fi, gi: _stage_balance(system, ti, Xi, ui, fi, gi,
                                                                   dW))(ts, X, U, Fs, Gs)
        aux = {k: (h if k in _RATES else 1.0) * (b @ v) for k, v in terms.items()}
        aux["converged"] = converged
        return x_next, aux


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


class Midpoint(Gauss):
    """Stochastic implicit midpoint rule, the 1-stage Gauss method::

        x' = x + h f(t + h/2, m) + B(m) ΔW,   m = (x + x')/2.

    Stratonovich; strong order 1 for commutative noise (½ in general), weak
    order 1; conserves quadratic invariants on every path, e.g. ``H = |x|²/2``
    of :func:`sphnn.systems.stochastic_rotation` under noise ``S(x)∇H`` with
    ``S`` skew. Newton tolerance: see :class:`AbstractImplicitScheme`.
    """

    stages: int = eqx.field(default=1, static=True)
    name: ClassVar[str] = "midpoint"
    strong_order: ClassVar[float] = 0.5
    weak_order: ClassVar[float] = 1.0
    preserves: ClassVar[str] = (
        "quadratic invariants on every path; exact discrete energy balance for quadratic H"
    )


class Gauss1(Midpoint):
    """Alias of :class:`Midpoint` under the collocation name ``gauss1``."""

    name: ClassVar[str] = "gauss1"


class Gauss2(Gauss):
    """2-stage Gauss–Legendre collocation (deterministic order 4; Stratonovich;
    strong ½ in general, weak 1). Discrete energy balance defect ``O(h⁵)``."""

    stages: int = eqx.field(default=2, static=True)
    name: ClassVar[str] = "gauss2"


class Gauss3(Gauss):
    """3-stage Gauss–Legendre collocation (deterministic order 6; Stratonovich;
    strong ½ in general, weak 1). Discrete energy balance defect ``O(h⁷)``."""

    stages: int = eqx.field(default=3, static=True)
    name: ClassVar[str] = "gauss3"
