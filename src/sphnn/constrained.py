"""Constrained (implicit) stochastic port-Hamiltonian systems: port-Hamiltonian DAEs.

An implicit SPHS (arXiv 2509.06674, §1.1 and §3, the implicit generalized
stochastic PHS of Definition 3.2: ``(−δX, dH, f_R, e_R, f_C, e_C, f_N, e_N) ∈ D``)
whose Dirac structure puts algebraic constraints on the efforts is a
differential-algebraic equation. We write it in the semi-explicit
port-Hamiltonian descriptor form (Beattie, Mehrmann, Xu & Zwart 2018), with
differential states ``x ∈ Rⁿ`` and algebraic variables (multipliers) ``λ ∈ Rᵏ``
joined into the *extended effort* ``z = (∇H(x), λ) ∈ R^{n+k}``::

    [ẋ]                                    ξ = noise of the noise port
    [0] = (J(x) − R(x)) z + G(x) u + Σ(x) ξ,        y = G(x)ᵀ z

with ``J = −Jᵀ`` and ``R = Rᵀ ⪰ 0`` of size ``(n+k) × (n+k)``. The first
``n`` rows are the dynamics, the last ``k`` the algebraic equations; ``H``
depends on ``x`` only. Two cases cover circuits and mechanisms:

- **index 1**: the algebraic block ``M_λλ = (J − R)_λλ`` is invertible, so
  ``λ = −M_λλ⁻¹(M_λx ∇H + G_λ u + Σ_λ ξ)`` can be eliminated; the result is an
  explicit SPHS ([`ConstrainedPHS.reduce`][sphnn.constrained.ConstrainedPHS.reduce]). Nodal circuit
  equations (node potentials and source currents as ``λ``) are of this kind.
- **multipliers** ``ẋ = (J − R)∇H + G u + B λ``, ``0 = Bᵀ∇H``
  ([`ConstrainedPHS.with_multipliers`][sphnn.constrained.ConstrainedPHS.with_multipliers]): storage
  elements tied by a Kirchhoff law, a rigid link (``B = [0; ∇c(q)]`` for a holonomic constraint
  ``c(q) = 0``); ``M_λλ = 0`` and ``λ`` is fixed only by the hidden constraint
  (index 2).

Power balance: along solutions ``dH = ∇Hᵀ δx = zᵀ(J − R)z dt + zᵀG u dt +
zᵀΣ ∘dW = (−zᵀRz + yᵀu) dt + zᵀΣ ∘dW`` (the algebraic rows contribute
``λᵀ·0``): the multipliers do no work, and the Stratonovich energy balance of
Proposition 3.1 holds with the extended effort. The structure-preserving
schemes of [`sphnn.schemes.constrained`][sphnn.schemes.constrained] keep it exact per step for
quadratic ``H``.

The noise is read in ``convention`` (additive noise: Itô and Stratonovich
agree); state-dependent noise must be Stratonovich (the schemes are
Stratonovich).

One idea: the constrained (DAE) system and what its structure gives: multipliers, index,
reduction, consistent states and checks.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, final

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .base import AbstractPHS
from .checks import check_correlation
from .operators import as_dense, evaluate, is_constant, matvec
from .structure import PHS

Matrix = Any

__all__ = ["ConstrainedPHS", "ConstrainedSystemError"]


class ConstrainedSystemError(TypeError, ValueError):
    """An operation that needs an explicit SPHS was asked of a constrained one."""


def _field(M):
    if M is None or callable(M):
        return M
    return jnp.asarray(M, dtype=float)


def _probe(n: int) -> Array:
    return 0.3 * jnp.asarray(np.random.default_rng(0).standard_normal(n))


@final
class ConstrainedPHS(AbstractPHS):
    """A port-Hamiltonian DAE ``[ẋ; 0] = (J − R) z + G u + Σ ξ``, ``z = (∇H(x), λ)``
    (see the module docstring; arXiv 2509.06674, Definition 3.2).

    **Arguments**

    - ``hamiltonian``: ``H: Rⁿ → R`` of the differential states.
    - ``J``, ``R``: ``(n+k, n+k)`` arrays or callables ``x ↦`` array (skew, and
      symmetric PSD).
    - ``G``: ``(n+k, m)`` input matrix (``None``: no input port); ``noise``:
      ``(n+k, M)`` noise matrix ``Σ`` (``None``: deterministic).
    - ``multiplier_dim``: ``k``, the number of algebraic variables.
    - ``convention``: how ``Σ ξ`` is read (``"ito"`` or ``"stratonovich"``).
    - ``correlation``: ``C`` with ``d⟨W^k, W^l⟩ = C_kl dt`` over the noise columns.
    - ``control``: default input ``u(t, x)``.

    It offers what [`sphnn.simulate`][sphnn.simulate.simulate] and
    [`sphnn.energy_ledger`][sphnn.energy_ledger] read of a system (``state_dim``, ``noise_dim``,
    ``input_dim``, ``default_input``, ``output``, ``grad_H``, …) and is integrated by the
    constrained collocation schemes (``"constrained_midpoint"``, ``"constrained_gauss2"``,
    ``"constrained_gauss3"``). Asking it for an explicit drift raises
    [`ConstrainedSystemError`][sphnn.constrained.ConstrainedSystemError].
    """

    hamiltonian: Callable
    J: Matrix
    R: Matrix
    G: Matrix
    noise: Matrix
    correlation: Array | None
    control: Callable | None
    convention: str = eqx.field(static=True)
    state_dim: int = eqx.field(static=True)
    multiplier_dim: int = eqx.field(static=True)
    input_dim: int = eqx.field(static=True)
    base_noise_dim: int = eqx.field(static=True)
    name: str = eqx.field(static=True)
    params: tuple = eqx.field(static=True)
    parts: tuple = eqx.field(static=True)
    labels: tuple = eqx.field(static=True)  # names of the differential states and multipliers
    algebraic: str = eqx.field(static=True)  # M_λλ at a probe state: regular, zero or singular

    def __init__(self, hamiltonian: Callable, J: Matrix, R: Matrix = None, G: Matrix = None,
                 noise: Matrix = None, *, multiplier_dim: int, state_dim: int | None = None,
                 convention: str = "ito", correlation=None, control: Callable | None = None,
                 name: str = "constrained", params: dict | None = None,
                 parts: Mapping[str, Sequence[int]] | tuple = (),
                 labels: tuple = (), validate: bool = True):
        if convention not in ("ito", "stratonovich"):
            raise ValueError(f"convention must be 'ito' or 'stratonovich', got {convention!r}")
        if not callable(hamiltonian):
            raise ValueError("hamiltonian must be a callable x -> scalar")
        k = int(multiplier_dim)
        if k < 0:
            raise ValueError(f"multiplier_dim must be ≥ 0, got {multiplier_dim}")
        self.hamiltonian = hamiltonian
        self.J, self.R, self.G, self.noise = _field(J), _field(R), _field(G), _field(noise)
        self.convention = convention
        self.control = control
        self.name = name
        self.params = tuple(sorted((params or {}).items()))
        self.parts = tuple((str(a), (int(b), int(c))) for a, (b, c) in dict(parts).items())
        self.labels = tuple(labels)
        if callable(self.J):
            if state_dim is None:
                raise ValueError("J is a callable: pass state_dim")
            n = int(state_dim)
        else:
            N = self.J.shape
            if len(N) != 2 or N[0] != N[1] or N[0] < k:
                raise ValueError(f"J must be square (n + k, n + k) with k = {k}, got shape {N}")
            n = N[0] - k
            if state_dim is not None and int(state_dim) != n:
                raise ValueError(f"state_dim={state_dim} but J has shape {N} and k = {k}")
        self.state_dim, self.multiplier_dim = n, k
        x = _probe(n)
        Gx, Sx = evaluate(self.G, x), evaluate(self.noise, x)
        self.input_dim = 0 if Gx is None else int(jnp.shape(Gx)[1])
        self.base_noise_dim = 0 if Sx is None else int(jnp.shape(Sx)[1])
        if correlation is None:
            self.correlation = None
        else:
            C = jnp.asarray(correlation, dtype=float)
            M = self.base_noise_dim
            if C.shape != (M, M):
                raise ValueError(f"correlation must be ({M}, {M}) over the noise columns, "
                                 f"got shape {C.shape}")
            check_correlation(C)
            self.correlation = C
        self.algebraic = "none"
        if k:
            Mll = np.asarray(as_dense(evaluate(self.J, x)))[n:, n:]
            if self.R is not None:
                Mll = Mll - np.asarray(as_dense(evaluate(self.R, x)))[n:, n:]
            sv = np.linalg.svd(Mll, compute_uv=False)
            self.algebraic = ("zero" if not np.any(Mll) else
                              "regular" if sv.min() > 1e-10 * max(1.0, sv.max()) else "singular")
        if validate:
            self.validate(x)

    # ------------------------------------------------------------ builders
    @classmethod
    def with_multipliers(cls, hamiltonian: Callable, J: Matrix, B: Matrix, R: Matrix = None,
                         G: Matrix = None, noise: Matrix = None, *, state_dim: int | None = None,
                         **kwargs) -> ConstrainedPHS:
        """``ẋ = (J − R)∇H + G u + Σ ξ + B λ``, ``0 = Bᵀ∇H`` (``B`` ``(n, k)``,
        an array or a callable ``x ↦`` array): storage elements tied by an
        effort constraint or a holonomic constraint ``c(q) = 0`` with
        ``B = [0; ∇c(q)]`` and ``0 = ∇cᵀ q̇``. The extended form has
        ``J_ext = [[J, B], [−Bᵀ, 0]]``, ``R_ext = diag(R, 0)``."""
        fields = dict(J=J, B=B, R=R, G=G, noise=noise)
        if all(is_constant(v) for v in fields.values()):
            Bm = jnp.asarray(B, float)
            n, k = Bm.shape
            return cls(hamiltonian, _extend_J(jnp.asarray(J, float), Bm),
                       None if R is None else _pad(jnp.asarray(R, float), k, square=True),
                       None if G is None else _pad(jnp.asarray(G, float), k),
                       None if noise is None else _pad(jnp.asarray(noise, float), k),
                       multiplier_dim=k, **kwargs)
        if state_dim is None:
            raise ValueError("a state-dependent field: pass state_dim")
        k = int(jnp.shape(evaluate(_field(B), _probe(int(state_dim))))[1])
        return cls(hamiltonian, _Extended("J", _field(J), _field(B), k),
                   None if R is None else _Extended("R", _field(R), None, k),
                   None if G is None else _Extended("G", _field(G), None, k),
                   None if noise is None else _Extended("noise", _field(noise), None, k),
                   multiplier_dim=k, state_dim=state_dim, **kwargs)

    # -------------------------------------------------------------- sizes
    @property
    def noise_dim(self) -> int:
        return self.base_noise_dim

    @property
    def is_stochastic(self) -> bool:
        return self.base_noise_dim > 0

    structure_noise = 0.0  # no drivers: the constrained form has ports only
    control_noise = 0.0
    extra_drift = None

    @property
    def stratonovich_mask(self) -> np.ndarray:
        return np.full(self.base_noise_dim, self.convention == "stratonovich", bool)

    @property
    def has_state_dependent_noise(self) -> bool:
        return not is_constant(self.noise)

    # --------------------------------------------------------- evaluations
    # J_at, R_at, G_at, noise_at, grad_H, default_input: see AbstractPHS

    def operator(self, x) -> Float[Array, "N N"]:
        """``(J − R)(x)`` as a dense ``(n + k, n + k)`` matrix."""
        M = as_dense(self.J_at(x))
        Rx = self.R_at(x)
        return M if Rx is None else M - as_dense(Rx)

    def rows(self, t, x, w, u, dW) -> Float[Array, " N"]:
        """``(J − R)(x) w + h-free terms``: ``(J − R) w + G u + Σ dW`` at ``x``
        (the schemes pass ``w = (h∇H, hλ)``, ``u`` scaled by ``h``)."""
        r = matvec(self.J_at(x), w)
        Rx = self.R_at(x)
        if Rx is not None:
            r = r - matvec(Rx, w)
        if self.input_dim:
            r = r + matvec(self.G_at(x), u)
        if self.base_noise_dim and dW is not None:
            r = r + matvec(self.noise_at(x), dW)
        return r

    def multipliers(self, t, x, u=None) -> Float[Array, " k"]:
        """The noise-free multipliers ``λ`` at ``x``: the least-squares solution
        of the algebraic rows ``M_λx ∇H + M_λλ λ + G_λ u = 0`` (unique in the
        index-1 case; in the multiplier form ``M_λλ = 0`` it is 0 and ``λ`` is
        fixed only by the dynamics)."""
        n, k = self.state_dim, self.multiplier_dim
        if k == 0:
            return jnp.zeros((0,), jnp.result_type(x))
        M = self.operator(x)
        rhs = M[n:, :n] @ self.grad_H(x)
        if self.input_dim:
            u = self.default_input(t, x) if u is None else u
            rhs = rhs + as_dense(self.G_at(x))[n:] @ u
        return -self._solve_algebraic(M[n:, n:], rhs)

    def _solve_algebraic(self, Mll, rhs):
        # least squares M_λλ⁺ rhs, cheap in the two common cases
        if self.algebraic == "zero":
            return jnp.zeros(Mll.shape[1:] + rhs.shape[1:], rhs.dtype)
        if self.algebraic == "regular":
            return jnp.linalg.solve(Mll, rhs)
        return jnp.linalg.lstsq(Mll, rhs)[0]

    def constraint_residual(self, t, x, u=None) -> Float[Array, ""]:
        """``|M_λx ∇H + M_λλ λ* + G_λ u|`` at the least-squares multipliers:
        zero iff the algebraic equations are solvable at ``x`` (``|Bᵀ∇H|`` in
        the multiplier form)."""
        n = self.state_dim
        if self.multiplier_dim == 0:
            return jnp.zeros((), jnp.result_type(x))
        u = self.default_input(t, x) if (u is None and self.input_dim) else u
        z = jnp.concatenate([self.grad_H(x), self.multipliers(t, x, u)])
        r = (self.operator(x) @ z)[n:]
        if self.input_dim:
            r = r + as_dense(self.G_at(x))[n:] @ u
        return jnp.linalg.norm(r)

    def efforts(self, t, x, u=None) -> Float[Array, " N"]:
        """The extended effort ``z = (∇H(x), λ)`` with the noise-free multipliers."""
        return jnp.concatenate([self.grad_H(x), self.multipliers(t, x, u)])

    def output(self, t, x) -> Float[Array, " m"]:
        """``y = Gᵀz``; where the inputs reach the algebraic rows (``G_λ ≠ 0``)
        ``λ`` is the noise-free multiplier at the default input."""
        if not self.input_dim:
            return jnp.zeros((0,), jnp.result_type(x))
        Gx = as_dense(self.G_at(x))
        n = self.state_dim
        y = Gx[:n].T @ self.grad_H(x)
        if self.multiplier_dim:
            y = y + Gx[n:].T @ self.multipliers(t, x)
        return y

    def noise_increment(self, t, x, dW, u=None) -> Float[Array, " n"]:
        """The noise that reaches the differential states, ``(Σ_x − M_xλ M_λλ⁺ Σ_λ) dW``:
        the algebraic rows' share passes through ``λ`` (index 1: the reduced
        system's ``Σ_red dW``; multiplier form: ``Σ_x dW``)."""
        if not self.base_noise_dim:
            return jnp.zeros_like(x)
        n = self.state_dim
        g = as_dense(self.noise_at(x)) @ dW
        if not self.multiplier_dim:
            return g
        M = self.operator(x)
        return g[:n] - M[:n, n:] @ self._solve_algebraic(M[n:, n:], g[n:])

    def noise_output(self, t, x) -> Float[Array, " M"]:
        if not self.base_noise_dim:
            return jnp.zeros((0,), jnp.result_type(x))
        return as_dense(self.noise_at(x)).T @ self.efforts(t, x)

    def drift(self, *args, **kwargs):
        raise ConstrainedSystemError(
            f"{self.name!r} is a constrained (DAE) system: it has no explicit drift. Integrate "
            "it with a constrained scheme ('constrained_midpoint', 'constrained_gauss2', "
            "'constrained_gauss3'), or eliminate the multipliers with .reduce() (index 1)")

    stratonovich_drift = drift
    declared_drift = drift
    diffusion = drift
    euler_step = drift

    def noise_free(self) -> ConstrainedPHS:
        """The same DAE without its noise port."""
        return ConstrainedPHS(self.hamiltonian, self.J, self.R, self.G, None,
                              multiplier_dim=self.multiplier_dim, state_dim=self.state_dim,
                              convention=self.convention, control=self.control,
                              name=self.name, params=dict(self.params), parts=dict(self.parts),
                              labels=self.labels, validate=False)

    # ------------------------------------------------------------ analysis
    def index(self, x=None, tol: float = 1e-10) -> int:
        """1 when the algebraic block ``M_λλ`` is invertible at ``x`` (the
        multipliers are functions of the state), else 2 (0 without multipliers)."""
        if self.multiplier_dim == 0:
            return 0
        x = _probe(self.state_dim) if x is None else jnp.asarray(x, float)
        n = self.state_dim
        s = np.linalg.svd(np.asarray(self.operator(x))[n:, n:], compute_uv=False)
        return 1 if s.size and s.min() > tol * max(1.0, s.max()) else 2

    def reduce(self, tol: float = 1e-9) -> PHS:
        """The explicit SPHS with ``λ`` eliminated (index 1 only)::

            S = M_xx − M_xλ M_λλ⁻¹ M_λx,   J_red = (S − Sᵀ)/2,   R_red = −(S + Sᵀ)/2 ⪰ 0
            G_red = G_x − M_xλ M_λλ⁻¹ G_λ,  Σ_red = Σ_x − M_xλ M_λλ⁻¹ Σ_λ

        ``R_red ⪰ 0`` because ``eᵀS e = zᵀ(J − R)z ≤ 0`` at ``z = (e, λ*(e))``.
        Raises ``ValueError`` when ``M_λλ`` is singular (index 2: use the
        constrained schemes) or when the reduction has a direct feedthrough
        ``y = G_outᵀ∇H + D u`` (``G_out ≠ G_red`` or ``D ≠ 0``), which an
        input-state-output SPHS cannot express."""
        n, k = self.state_dim, self.multiplier_dim
        if k == 0:
            return PHS(self.hamiltonian, self.J, R=self.R, G=self.G, noise=self.noise,
                       convention=self.convention, correlation=self.correlation,
                       control=self.control, name=self.name, params=dict(self.params),
                       parts=dict(self.parts))
        x = _probe(n)
        if self.index(x) != 1:
            raise ValueError(
                f"{self.name!r}: the algebraic block M_λλ is singular (index 2: the multipliers "
                "are fixed only by a hidden constraint), so λ cannot be eliminated; simulate "
                "the constrained form with a constrained scheme")
        constant = all(is_constant(F) for F in (self.J, self.R, self.G, self.noise))
        if self.input_dim:
            Gin, Gout, D = _reduced_ports(np.asarray(self.operator(x)),
                                          np.asarray(as_dense(self.G_at(x))), n)
            scale = max(1.0, float(np.max(np.abs(Gin))))
            if float(np.max(np.abs(Gin - Gout))) > tol * scale or \
                    float(np.max(np.abs(D), initial=0.0)) > tol * scale:
                raise ValueError(
                    f"{self.name!r}: eliminating λ gives a direct feedthrough (an input reaches "
                    "the output through the algebraic equations, e.g. a resistor across a "
                    "source); an input-state-output SPHS has none: simulate the constrained form")
        present = ("J", "R") + (("G",) if self.input_dim else ()) + \
            (("noise",) if self.base_noise_dim else ())
        fields = {k_: _Reduced(self, k_) for k_ in present}
        if constant:  # in NumPy: a few small dense products, no tracing
            fields = {k_: jnp.asarray(f(x, np)) for k_, f in fields.items()}
            if float(jnp.max(jnp.abs(fields["R"]), initial=0.0)) <= tol:
                fields["R"] = None
        fields.setdefault("G", None)
        fields.setdefault("noise", None)
        return PHS(self.hamiltonian, fields["J"], R=fields["R"], G=fields["G"],
                   noise=fields["noise"], convention=self.convention,
                   correlation=self.correlation, control=self.control, state_dim=n,
                   name=f"{self.name}_reduced", params=dict(self.params), parts=dict(self.parts))

    def consistent_state(self, x0, t: float = 0.0, u=None, *, iterations: int = 20,
                         tol: float = 1e-13) -> Float[Array, " n"]:
        """The state nearest to ``x0`` (Gauss–Newton, minimum-norm steps) at
        which the algebraic equations are solvable: the hidden constraint
        ``Bᵀ∇H(x) = 0`` of the multiplier form, e.g. a velocity along a rigid
        link. Index-1 systems return ``x0`` unchanged."""
        x = jnp.asarray(x0, float)
        n, k = self.state_dim, self.multiplier_dim
        if k == 0 or self.index(x) == 1:
            return x

        def hidden(x, Nl):
            # the algebraic rows that λ cannot reach: Nl spans the left null space of M_λλ
            M = self.operator(x)
            r = M[n:, :n] @ self.grad_H(x)
            if self.input_dim:
                uu = self.default_input(t, x) if u is None else u
                r = r + as_dense(self.G_at(x))[n:] @ uu
            return Nl.T @ r

        value_and_jac = jax.jit(lambda x, Nl: (hidden(x, Nl), jax.jacfwd(hidden)(x, Nl)))
        for _ in range(iterations):
            U, s, _ = np.linalg.svd(np.asarray(self.operator(x))[n:, n:])
            rank = int(np.sum(s > 1e-10 * max(1.0, float(s.max(initial=0.0)))))
            c, Dc = (np.asarray(v) for v in value_and_jac(x, jnp.asarray(U[:, rank:])))
            if float(np.linalg.norm(c)) <= tol:
                break
            x = x - jnp.asarray(np.linalg.pinv(Dc) @ c)
        return x

    # ----------------------------------------------------------- validation
    def validate(self, x=None, tol: float = 1e-8) -> ConstrainedPHS:
        """Check shapes, ``J = −Jᵀ`` and ``R = Rᵀ ⪰ 0`` (extended, ``(n+k)²``) at ``x``."""
        n, k = self.state_dim, self.multiplier_dim
        N = n + k
        x = _probe(n) if x is None else jnp.asarray(x, float)
        H = self.hamiltonian(x)
        if jnp.shape(H) != ():
            raise ValueError(f"hamiltonian must return a scalar, got shape {jnp.shape(H)}")
        J = np.asarray(as_dense(self.J_at(x)))
        if J.shape != (N, N):
            raise ValueError(f"J must have shape ({N}, {N}) (n + k), got {J.shape}")
        scale = max(1.0, float(np.abs(J).max(initial=0.0)))
        if np.abs(J + J.T).max(initial=0.0) > tol * scale:
            raise ValueError(f"J must be skew-symmetric: max|J + Jᵀ| = "
                             f"{np.abs(J + J.T).max():.3g}")
        if self.R is not None:
            R = np.asarray(as_dense(self.R_at(x)))
            if R.shape != (N, N):
                raise ValueError(f"R must have shape ({N}, {N}) (n + k), got {R.shape}")
            scale = max(1.0, float(np.abs(R).max(initial=0.0)))
            if np.abs(R - R.T).max(initial=0.0) > tol * scale:
                raise ValueError("R must be symmetric")
            low = float(np.linalg.eigvalsh(0.5 * (R + R.T)).min())
            if low < -tol * scale:
                raise ValueError(f"R must be positive semi-definite: min eigenvalue {low:.3g}")
        for label, F in (("G", self.G), ("noise", self.noise)):
            if F is not None:
                shape = jnp.shape(as_dense(evaluate(F, x)))
                if len(shape) != 2 or shape[0] != N:
                    raise ValueError(f"{label} must have {N} rows (n + k), got shape {shape}")
        if self.convention == "ito" and self.has_state_dependent_noise:
            raise ValueError("state-dependent noise of a constrained system must be read in the "
                             "Stratonovich sense (convention='stratonovich')")
        return self


# ----------------------------------------------------------------- helpers
def _extend_J(J, B):
    n, k = B.shape
    return jnp.block([[J, B], [-B.T, jnp.zeros((k, k))]])


def _pad(M, k, square=False):
    n = M.shape[0]
    if square:
        return jnp.block([[M, jnp.zeros((n, k))], [jnp.zeros((k, n)), jnp.zeros((k, k))]])
    return jnp.concatenate([M, jnp.zeros((k, M.shape[1]))], axis=0)


class _Extended(eqx.Module):
    """A state-dependent field of the multiplier form, extended to ``n + k`` rows."""

    which: str = eqx.field(static=True)
    F: Any
    B: Any
    k: int = eqx.field(static=True)

    def __call__(self, x):
        F = None if self.F is None else jnp.asarray(as_dense(evaluate(self.F, x)))
        if self.which == "J":
            B = jnp.asarray(as_dense(evaluate(self.B, x)))
            F = jnp.zeros((B.shape[0], B.shape[0])) if F is None else F
            return _extend_J(F, B)
        return _pad(F, self.k, square=self.which == "R")


def _reduced_ports(M, G, n):
    """Input and output matrices and feedthrough after eliminating ``λ`` (NumPy)."""
    Mll_inv = np.linalg.inv(M[n:, n:])
    Gin = G[:n] - M[:n, n:] @ Mll_inv @ G[n:]
    Gout = G[:n] - (Mll_inv @ M[n:, :n]).T @ G[n:]
    D = -G[n:].T @ Mll_inv @ G[n:]
    return Gin, Gout, D


class _Reduced(eqx.Module):
    """A field of the reduced explicit system (index 1), as a function of ``x``."""

    system: ConstrainedPHS
    which: str = eqx.field(static=True)

    def __call__(self, x, xp=jnp):
        system, n = self.system, self.system.state_dim
        M = xp.asarray(system.operator(x))
        E = xp.linalg.solve(M[n:, n:].T, M[:n, n:].T).T  # M_xλ M_λλ⁻¹
        if self.which in ("J", "R"):
            S = M[:n, :n] - E @ M[n:, :n]
            return 0.5 * (S - S.T) if self.which == "J" else -0.5 * (S + S.T)
        F = xp.asarray(as_dense(system.G_at(x) if self.which == "G" else system.noise_at(x)))
        return F[:n] - E @ F[n:]
