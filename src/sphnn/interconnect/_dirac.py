"""Dirac structures in kernel form (paper §1.2): isotropy and maximality,
composition over shared ports, the structure of a PHS, and closing the ports
into an explicit SPHS or a constrained (DAE) one."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, SupportsIndex

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..constrained import ConstrainedPHS
from ..operators import as_dense
from ..structure import PHS, AbstractExplicitPHS


def _normalise_ports(ports, m: int) -> tuple:
    if ports is None:
        return (("p", m),)
    items = list(ports.items()) if isinstance(ports, Mapping) else list(ports)
    out = tuple((str(k), int(v)) for k, v in items)
    if sum(v for _, v in out) != m:
        raise ValueError(f"port sizes {out} do not add up to {m}")
    if len({k for k, _ in out}) != len(out):
        raise ValueError(f"port names repeat: {[k for k, _ in out]}")
    return out


def _row_basis(A: np.ndarray, tol: float):
    """Orthonormal basis of the row space of ``A`` and its numerical rank."""
    if A.size == 0:
        return np.zeros((0, A.shape[1])), 0
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    r = int(np.sum(s > tol * max(1.0, s[0]))) if s.size else 0
    return Vt[:r], r


class DiracStructure(eqx.Module):
    """A (constant) Dirac structure in kernel form ``D = {(f, e): F f + E e = 0}``
    (paper §1.2, Definition 3).

    ``F``, ``E`` are ``(r, dim)``; ``D`` is Dirac iff it is isotropic,
    ``F Eᵀ + E Fᵀ = 0`` (then ``eᵀf = 0`` on D: power is conserved), and
    maximal, ``rank [F E] = dim`` (``D = D^⊥`` for the pairing
    ``⟨⟨(f₁, e₁), (f₂, e₂)⟩⟩ = e₁ᵀf₂ + e₂ᵀf₁``). Ports are named groups of
    ``(flow, effort)`` pairs, e.g. ``{"storage": n, "control": m}``.
    Linear algebra runs in NumPy float64, independent of JAX's precision.
    """

    F: np.ndarray
    E: np.ndarray
    ports: tuple = eqx.field(static=True)

    def __init__(self, F, E, ports: Mapping[str, SupportsIndex] | Sequence | None = None):
        F = np.atleast_2d(np.asarray(F, dtype=np.float64))
        E = np.atleast_2d(np.asarray(E, dtype=np.float64))
        if F.shape != E.shape:
            raise ValueError(f"F and E must have the same shape, got {F.shape} and {E.shape}")
        if not (np.all(np.isfinite(F)) and np.all(np.isfinite(E))):
            raise ValueError("DiracStructure: F and E must be finite numbers (found NaN/Inf)")
        self.F, self.E = F, E
        self.ports = _normalise_ports(ports, F.shape[1])

    # ------------------------------------------------------------- basics
    @property
    def dim(self) -> int:
        """Number of port pairs ``(fᵢ, eᵢ)``."""
        return int(self.F.shape[1])

    @property
    def port_names(self) -> list[str]:
        return [k for k, _ in self.ports]

    def port_index(self, name: str) -> np.ndarray:
        """Column indices of the port group ``name``."""
        a = 0
        for k, size in self.ports:
            if k == name:
                return np.arange(a, a + size)
            a += size
        raise KeyError(f"no port named {name!r}; ports: {self.port_names}")

    def _columns(self, names) -> np.ndarray:
        names = [names] if isinstance(names, str) else list(names or [])
        return (np.concatenate([self.port_index(k) for k in names]) if names
                else np.zeros(0, int))

    def _canonical(self, tol: float = 1e-10):
        basis, r = _row_basis(np.hstack([self.F, self.E]), tol)
        return basis[:, : self.dim], basis[:, self.dim :], r

    def rank_at(self, tol: float = 1e-10) -> int:
        """``rank [F E]`` (singular values above ``tol·σ_max``)."""
        return self._canonical(tol)[2]

    @property
    def rank(self) -> int:
        """``rank [F E]``; ``dim`` for a maximal structure."""
        return self.rank_at()

    def isotropy_at(self, tol: float = 1e-10) -> float:
        """``‖F̂Êᵀ + ÊF̂ᵀ‖₂`` on an orthonormal basis of the rows of ``[F E]``:
        zero iff ``D ⊂ D^⊥``, independent of how the kernel form is scaled."""
        F, E, r = self._canonical(tol)
        if r == 0:
            return 0.0
        return float(np.linalg.norm(F @ E.T + E @ F.T, 2))

    @property
    def isotropy_residual(self) -> float:
        return self.isotropy_at()

    def is_dirac(self, tol: float = 1e-10) -> bool:
        """Isotropic (residual ≤ ``tol``) and maximal (``rank = dim``)."""
        return self.isotropy_at(tol) <= tol and self.rank_at(tol) == self.dim

    def basis(self, tol: float = 1e-10) -> np.ndarray:
        """Columns spanning ``D``: ``(2·dim, dim − … )`` stacked ``[f; e]``."""
        _, s, Vt = np.linalg.svd(np.hstack([self.F, self.E]))
        r = int(np.sum(s > tol * max(1.0, s[0]))) if s.size else 0
        return Vt[r:].T

    def residual(self, f, e) -> float:
        """``‖F f + E e‖``: zero iff ``(f, e) ∈ D``."""
        return float(np.linalg.norm(self.F @ np.asarray(f) + self.E @ np.asarray(e)))

    def equals(self, other: DiracStructure, tol: float = 1e-9) -> bool:
        """Same subspace (same ports in the same order)."""
        if self.dim != other.dim:
            return False
        A = np.hstack([self.F, self.E])
        B = np.hstack([other.F, other.E])
        _, ra = _row_basis(A, tol)
        _, rb = _row_basis(B, tol)
        _, rab = _row_basis(np.vstack([A, B]), tol)
        return ra == rb == rab

    # ---------------------------------------------------------- rewriting
    def rename(self, mapping: Mapping[str, str] | None = None, **names: str) -> DiracStructure:
        """The same structure with port groups renamed (``old=new``)."""
        mapping = {**(mapping or {}), **names}
        unknown = set(mapping) - set(self.port_names)
        if unknown:
            raise KeyError(f"no port(s) {sorted(unknown)}; ports: {self.port_names}")
        return DiracStructure(self.F, self.E, [(mapping.get(k, k), v) for k, v in self.ports])

    def swap(self, *names: str) -> DiracStructure:
        """Exchange the roles of flow and effort on the given ports (e.g. read
        a port as (y, u) instead of (u, y)). The pairing ``eᵀf`` is symmetric
        in ``(f, e)``, so the result is Dirac iff ``self`` is."""
        idx = self._columns(names)
        F, E = self.F.copy(), self.E.copy()
        F[:, idx], E[:, idx] = self.E[:, idx], self.F[:, idx]
        return DiracStructure(F, E, self.ports)

    # ------------------------------------------------------- constructors
    @classmethod
    def graph(cls, J, ports=None) -> DiracStructure:
        """``{(f, e): f = J e}`` for a skew ``J`` (kernel form ``F = I``, ``E = −J``)."""
        J = np.asarray(J, dtype=np.float64)
        return cls(np.eye(len(J)), -J, ports)

    @classmethod
    def zero_junction(cls, k: int, ports=None) -> DiracStructure:
        """Common effort, flows sum to zero: ``e₁ = … = e_k``, ``Σ fᵢ = 0``."""
        F = np.zeros((k, k))
        E = np.zeros((k, k))
        F[0] = 1.0
        for i in range(1, k):
            E[i, 0], E[i, i] = 1.0, -1.0
        return cls(F, E, ports or [(f"p{i}", 1) for i in range(k)])

    @classmethod
    def one_junction(cls, k: int, ports=None) -> DiracStructure:
        """Common flow, efforts sum to zero: ``f₁ = … = f_k``, ``Σ eᵢ = 0``."""
        D = cls.zero_junction(k, ports)
        return D.swap(*D.port_names)

    @classmethod
    def from_phs(cls, system: AbstractExplicitPHS, x=None, *, storage: str = "storage",
                 resistive: str = "resistive", control: str = "control",
                 noise: str | None = None) -> DiracStructure:
        """The Dirac structure of ``system`` at the state ``x`` (paper, Dirac
        structure of Cordoni et al., with ``f_S = −ẋ``, ``e_S = ∇H``)::

            f_S = −J e_S − f_R − G f_C (− Σ f_N),  e_R = e_S,  e_C = Gᵀ e_S (, e_N = Σᵀ e_S)

        Control ports carry the input as flow and the output as effort
        (``f_C = u``, ``e_C = y``); the resistive port (one pair per state,
        only when ``R`` is present) is closed by ``f_R = −R e_R`` in
        [`to_phs`][sphnn.interconnect.DiracStructure.to_phs]; ``noise`` adds the noise port (``f_N
        = ξ``)."""
        n = system.state_dim
        x = jnp.zeros((n,)) if x is None else jnp.asarray(x)
        J = np.asarray(as_dense(system.J_at(x)), np.float64)
        blocks_F, blocks_E, ports = [np.eye(n)], [J], [(storage, n)]
        lower: list[tuple[np.ndarray, int]] = []  # rows "e_port = Bᵀ e_S"
        if system.R is not None:
            blocks_F.append(np.eye(n))
            blocks_E.append(np.zeros((n, n)))
            ports.append((resistive, n))
            lower.append((np.eye(n), n))
        for label, M_ in ((control, system.G_at(x) if system.input_dim else None),
                          (noise, system.noise_at(x) if noise and system.base_noise_dim else None)):
            if M_ is None:
                continue
            B = np.asarray(as_dense(M_), np.float64)
            blocks_F.append(B)
            blocks_E.append(np.zeros_like(B))
            ports.append((label, B.shape[1]))
            lower.append((B, B.shape[1]))
        dim = sum(s for _, s in ports)
        F = np.zeros((dim, dim))
        E = np.zeros((dim, dim))
        F[:n] = np.hstack(blocks_F)
        E[:n] = np.hstack(blocks_E)
        row = col = n
        for B, size in lower:
            E[row : row + size, :n] = -B.T
            E[row : row + size, col : col + size] = np.eye(size)
            row += size
            col += size
        return cls(F, E, ports)

    # --------------------------------------------------------- to a PHS
    def to_phs(
        self,
        hamiltonian: Callable,
        storage: str | Sequence[str],
        *,
        resistive: Mapping[str, Any] | None = None,
        control: str | Sequence[str] = (),
        noise: str | Sequence[str] = (),
        convention: str = "ito",
        name: str = "dirac",
        tol: float = 1e-9,
    ) -> PHS | ConstrainedPHS:
        """Close the ports into an SPHS: storage ``(f_S, e_S) = (−ẋ, ∇H(x))``,
        resistive ``f_R = −R̃ e_R`` (``resistive = {port: R̃}``, ``R̃ ⪰ 0``),
        control ``(f_C, e_C) = (u, y)`` and noise ``f_N = ξ`` (``Σ dW``).

        The kernel equations are solved for ``(f_S, e_R, e_C)`` given
        ``(e_S, u)``; in the explicit case this yields
        ``ẋ = (J − R)∇H + G u + Σ ξ``, ``y = Gᵀ∇H``. When the equations put
        algebraic constraints on ``(∇H, u)`` or leave a flow undetermined (a
        Lagrange multiplier), the system is implicit (a DAE): when the
        constraints act on the efforts only, ``Bᵀ∇H = 0``, and the free flows
        span the same directions ``B``, the result is the
        [`ConstrainedPHS`][sphnn.constrained.ConstrainedPHS]
        ``ẋ = (J − R)∇H + G u + Σ ξ + B λ``, ``0 = Bᵀ∇H`` (``J, R, G, Σ``
        projected off ``B``; arXiv 2509.06674, Definition 3.2), integrated by
        the constrained schemes; otherwise (constraints on the inputs or the
        noise, undetermined outputs) [`ImplicitDiracError`][sphnn.interconnect.ImplicitDiracError]
        is raised and
        its ``report`` names the constraints. Every port must be given one role.
        """
        storage = [storage] if isinstance(storage, str) else list(storage)
        control = [control] if isinstance(control, str) else list(control)
        noise = [noise] if isinstance(noise, str) else list(noise)
        resistive = dict(resistive or {})
        roles = storage + list(resistive) + control + noise
        missing = [p for p in self.port_names if p not in roles]
        if missing or len(set(roles)) != len(roles):
            raise ValueError(f"every port needs exactly one role (storage, resistive, control, "
                             f"noise); unassigned: {missing}, given: {roles}")
        S, C, N = self._columns(storage), self._columns(control), self._columns(noise)
        Rcols = self._columns(list(resistive))
        Rt = np.zeros((len(Rcols), len(Rcols)))
        a = 0
        for p, value in resistive.items():
            size = len(self.port_index(p))
            block = np.broadcast_to(np.asarray(value, np.float64), (size, size)) \
                if np.ndim(value) == 0 else np.asarray(value, np.float64)
            if np.ndim(value) == 0:
                block = float(value) * np.eye(size)
            if block.shape != (size, size):
                raise ValueError(f"resistive {p!r} must be ({size}, {size}), got {block.shape}")
            Rt[a : a + size, a : a + size] = block
            a += size
        F, E = self.F, self.E
        A = np.hstack([F[:, S], E[:, Rcols] - F[:, Rcols] @ Rt, E[:, C], E[:, N]])
        B = np.hstack([E[:, S], F[:, C], F[:, N]])
        nS, nR, nC, nN = len(S), len(Rcols), len(C), len(N)
        labels_in = ([f"e[{p},{i}]" for p in storage for i in range(len(self.port_index(p)))]
                     + [f"u[{p},{i}]" for p in control for i in range(len(self.port_index(p)))]
                     + [f"ξ[{p},{i}]" for p in noise for i in range(len(self.port_index(p)))])
        labels_out = ([f"f[{p},{i}]" for p in storage for i in range(len(self.port_index(p)))]
                      + [f"e[{p},{i}]" for p in resistive for i in range(len(self.port_index(p)))]
                      + [f"y[{p},{i}]" for p in control for i in range(len(self.port_index(p)))]
                      + [f"e[{p},{i}]" for p in noise for i in range(len(self.port_index(p)))])

        U, s, Vt = np.linalg.svd(A)
        r = int(np.sum(s > tol * max(1.0, s[0]))) if s.size else 0
        left_null = U[:, r:]
        constraints = left_null.T @ B
        constraints = constraints[np.linalg.norm(constraints, axis=1) > tol]
        keep = np.r_[0:nS, nS + nR : nS + nR + nC + nN]  # f_S, e_C, e_N must be unique
        free = Vt[r:].T[keep].T if Vt[r:].size else np.zeros((0, len(keep)))
        free = free[np.linalg.norm(free, axis=1) > tol] if free.size else free
        if len(constraints) or len(free):
            report = ImplicitReport(constraints, free, labels_in, [labels_out[i] for i in keep])
            return _constrained_closure(report, A, B, Vt[r:].T, (nS, nR, nC, nN), hamiltonian,
                                        convention, name, self.ports, tol)
        T = np.linalg.pinv(A, rcond=tol) @ B  # z = −T k
        T[np.abs(T) < tol * max(1.0, float(np.abs(T).max(initial=0.0)))] = 0.0  # rounding noise
        xdot = T[:nS]  # ẋ = −f_S = T_S k
        Nss, G, Sig = xdot[:, :nS], xdot[:, nS : nS + nC], xdot[:, nS + nC :]
        Y = -T[nS + nR : nS + nR + nC]
        if nC and (np.abs(Y[:, :nS] - G.T).max() > tol * max(1.0, np.abs(G).max())
                   or np.abs(Y[:, nS:]).max() > tol):
            raise ValueError("the closed Dirac structure is not an input-state-output PHS "
                             "without feedthrough (y ≠ Gᵀ∇H: a resistive element sits on a "
                             "control port)")
        J = 0.5 * (Nss - Nss.T)
        R = -0.5 * (Nss + Nss.T)
        has_R = bool(np.abs(R).max() > tol) if R.size else False
        return PHS(hamiltonian, jnp.asarray(J), R=jnp.asarray(R) if has_R else None,
                   G=jnp.asarray(G) if nC else None, noise=jnp.asarray(Sig) if nN else None,
                   convention=convention, name=name,
                   params=dict(ports=[list(p) for p in self.ports]))


def _constrained_closure(report, A, B, V0, sizes, hamiltonian, convention, name, ports, tol):
    """The implicit closure as ``ẋ = (J − R)∇H + G u + Σ ξ + B_c λ``, ``0 = B_cᵀ∇H``
    (see [`DiracStructure.to_phs`][sphnn.interconnect.DiracStructure.to_phs]), or
    [`ImplicitDiracError`][sphnn.interconnect.ImplicitDiracError] when the
    constraints reach the inputs or the noise, or the multipliers the outputs."""
    nS, nR, nC, nN = sizes
    C = report.constraints
    scale = max(1.0, float(np.abs(B).max(initial=0.0)))
    if len(C) and np.abs(C[:, nS:]).max(initial=0.0) > tol * scale:
        raise ImplicitDiracError(report)  # constraints on u or ξ: not an effort constraint
    if V0.size and np.abs(V0[nS + nR :]).max(initial=0.0) > tol:
        raise ImplicitDiracError(report)  # λ would reach the outputs y or e_N
    Q, q = _row_basis(C[:, :nS], tol) if len(C) else (np.zeros((0, nS)), 0)
    Nf, p = _row_basis(V0[:nS].T, tol) if V0.size else (np.zeros((0, nS)), 0)
    if q != p or (q and np.abs(Nf.T - Q.T @ (Q @ Nf.T)).max() > 1e-7):
        raise ImplicitDiracError(report)  # multipliers and constraints do not pair up
    Q = Q.T  # (nS, q): orthonormal constraint directions
    P = np.eye(nS) - Q @ Q.T
    T = np.linalg.pinv(A, rcond=tol) @ B
    xdot = T[:nS]
    Nss = P @ xdot[:, :nS] @ P
    G, Sig = P @ xdot[:, nS : nS + nC], P @ xdot[:, nS + nC :]
    Y = -T[nS + nR : nS + nR + nC]
    if nC and (np.abs(Y[:, :nS] @ P - G.T).max() > 1e-7 * max(1.0, np.abs(G).max())
               or np.abs(Y[:, nS:]).max() > 1e-7):
        raise ValueError("the closed Dirac structure is not an input-state-output PHS "
                         "without feedthrough (y ≠ Gᵀ∇H on the constraint set)")
    J, R = 0.5 * (Nss - Nss.T), -0.5 * (Nss + Nss.T)
    for M_ in (J, R, G, Sig):
        M_[np.abs(M_) < tol] = 0.0
    return ConstrainedPHS.with_multipliers(
        hamiltonian, jnp.asarray(J), jnp.asarray(Q),
        R=jnp.asarray(R) if np.abs(R).max(initial=0.0) > tol else None,
        G=jnp.asarray(G) if nC else None, noise=jnp.asarray(Sig) if nN else None,
        convention=convention, name=name,
        params=dict(ports=[list(p_) for p_ in ports], constraints=report.describe()))


@dataclass(frozen=True)
class ImplicitReport:
    """Why a closed Dirac structure is implicit (a DAE).

    ``constraints`` ``(q, k)``: rows ``c`` with ``c · (e_S, u, ξ) = 0``, i.e.
    algebraic constraints on ``∇H(x)`` and the inputs that the kernel
    equations impose; ``undetermined`` ``(p, ·)``: directions of
    ``(f_S, y)`` left free by them (Lagrange multipliers). ``inputs`` and
    ``outputs`` label the columns."""

    constraints: np.ndarray
    undetermined: np.ndarray
    inputs: list
    outputs: list

    def describe(self) -> str:
        lines = []
        if len(self.constraints):
            lines.append(f"{len(self.constraints)} algebraic constraint(s) on the efforts and "
                         "inputs that cannot be eliminated:")
            lines += ["  " + _equation(c, self.inputs) + " = 0" for c in self.constraints]
        if len(self.undetermined):
            lines.append(f"{len(self.undetermined)} undetermined flow direction(s) "
                         "(Lagrange multipliers):")
            lines += ["  λ·(" + _equation(c, self.outputs) + ")" for c in self.undetermined]
        return "\n".join(lines)


def _equation(coeffs, labels) -> str:
    c = np.asarray(coeffs)
    c = c / np.max(np.abs(c))
    terms = [f"{v:+.4g}·{lab}" for v, lab in zip(c, labels, strict=True) if abs(v) > 1e-9]
    return " ".join(terms) if terms else "0"


class ImplicitDiracError(ValueError):
    """The storage flows cannot be solved for: the system is a DAE. ``report``
    ([`ImplicitReport`][sphnn.interconnect.ImplicitReport]) names the algebraic constraints."""

    def __init__(self, report: ImplicitReport):
        self.report = report
        super().__init__(
            "the Dirac structure with these port terminations defines an implicit "
            "port-Hamiltonian system (a DAE), not an explicit SPHS:\n" + report.describe()
            + "\nEliminate the constraint (e.g. merge the storage elements it ties together) "
            "or terminate the ports differently."
        )


def compose(DA: DiracStructure, DB: DiracStructure, shared: Sequence, *,
            tol: float = 1e-10) -> DiracStructure:
    """The composition ``D_A ∘ D_B`` over shared ports (paper §1.2)::

        {(f₁, e₁, f₂, e₂) : ∃ (f, e) with (f₁, e₁, f, e) ∈ D_A, (−f, e, f₂, e₂) ∈ D_B}

    i.e. the shared ports are joined with opposite flows and equal efforts, so
    the power ``eᵀf`` leaving A through them enters B. ``shared`` lists port
    names present in both, or pairs ``(name_in_A, name_in_B)``. The shared
    ``(f, e)`` are eliminated by the left null space ``L`` of
    ``[[F_A,s, E_A,s], [−F_B,s, E_B,s]]``:
    ``F = L [F_A,r ⊕ F_B,r]``, ``E = L [E_A,r ⊕ E_B,r]``; the rows are then
    reduced to an orthonormal basis. The result's ports are A's remaining
    ports, then B's; it is Dirac when ``D_A`` and ``D_B`` are.
    """
    pairs = [(s, s) if isinstance(s, str) else tuple(s) for s in shared]
    for a, b in pairs:
        if len(DA.port_index(a)) != len(DB.port_index(b)):
            raise ValueError(f"shared port {a!r} has {len(DA.port_index(a))} pairs in D_A but "
                             f"{b!r} has {len(DB.port_index(b))} in D_B")
    sA = DA._columns([a for a, _ in pairs])
    sB = DB._columns([b for _, b in pairs])
    restA = [(k, v) for k, v in DA.ports if k not in {a for a, _ in pairs}]
    restB = [(k, v) for k, v in DB.ports if k not in {b for _, b in pairs}]
    names = [k for k, _ in restA + restB]
    if len(set(names)) != len(names):
        raise ValueError(f"the composed structure would repeat port names {names}; rename "
                         "them first (DiracStructure.rename)")
    rA, rB = DA._columns([k for k, _ in restA]), DB._columns([k for k, _ in restB])
    M_ = np.block([[DA.F[:, sA], DA.E[:, sA]], [-DB.F[:, sB], DB.E[:, sB]]])
    U, s, _ = np.linalg.svd(M_)
    r = int(np.sum(s > tol * max(1.0, s[0]))) if s.size else 0
    L = U[:, r:].T
    zA, zB = np.zeros((DA.F.shape[0], len(rB))), np.zeros((DB.F.shape[0], len(rA)))
    F = L @ np.block([[DA.F[:, rA], zA], [zB, DB.F[:, rB]]])
    E = L @ np.block([[DA.E[:, rA], zA], [zB, DB.E[:, rB]]])
    basis, _ = _row_basis(np.hstack([F, E]), tol)
    dim = len(rA) + len(rB)
    return DiracStructure(basis[:, :dim], basis[:, dim:], restA + restB)
