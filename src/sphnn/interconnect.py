"""Interconnection of SPHS and Dirac structures (docs/interconnection.md, paper §1.2 and §4.1).

Power-preserving interconnection (paper Proposition ``prop:51``)
-----------------------------------------------------------------
``N`` systems ``dXᵢ = [(Jᵢ − Rᵢ)∇Hᵢ + Gᵢuᵢ] dt + Σᵢ dWᵢ``, ``yᵢ = Gᵢᵀ∇Hᵢ``, are
coupled through their control ports by a skew matrix ``K = −Kᵀ`` over the
concatenated inputs::

    uᵢ = −Σⱼ Kᵢⱼ yⱼ + vᵢ                                            (coupling)

With ``x = (x₁, …, x_N)``, ``H(x) = Σᵢ Hᵢ(xᵢ)`` and the block-diagonal
``J_blk, R_blk, G_blk, Σ_blk`` the closed loop is again an SPHS::

    dX = [(J_c − R_c)∇H + G_c v] dt + Σ_blk dW,    y_c = G_cᵀ∇H
    J_c = J_blk − G_blk K G_blkᵀ        (skew because K is)
    R_c = R_blk + G_blk D G_blkᵀ        (D ⪰ 0: dampers between ports)
    G_c = G_blk restricted to the external (free) inputs v

Power balance: ``∇HᵀJ_c∇H = −yᵀKy = 0``: the coupling exchanges energy
between the parts and creates none. Dampers (``damper``) are resistive
elements without storage: a force ``−c (yₐ − y_b)`` on ``a`` and the opposite
one on ``b`` (a dashpot across the relative velocity), i.e. the symmetric
part ``D = c (eₐ − e_b)(eₐ − e_b)ᵀ`` of the port relation, dissipating
``c (yₐ − y_b)² ≥ 0``. A non-skew ``K`` is rejected: it would create energy.

Every composite operator is a ``lineax.FunctionLinearOperator`` that works on
slices of the state (block diagonal) and applies ``K`` and ``D`` in diagonal
(DIA) or segment-sum form, so no dense ``n × n`` matrix is ever formed; ``N``
identical components go in as :func:`replicate` groups and are ``vmap``-ed
over their stacked slices, so assembly and tracing cost grow linearly in
``N`` and do not loop over ``N`` in Python.

Dirac structures (paper §1.2, Definition ``def:oc2``)
------------------------------------------------------
:class:`DiracStructure` is the kernel form ``D = {(f, e) : F f + E e = 0}``,
Dirac iff ``F Eᵀ + E Fᵀ = 0`` (isotropy) and ``rank [F E] = dim`` (maximality);
:func:`compose` is the paper's composition ``D_A ∘ D_B`` over shared ports
with ``(f₁, e₁, f, e) ∈ D_A`` and ``(−f, e, f₂, e₂) ∈ D_B``; and
:meth:`DiracStructure.to_phs` closes storage, resistive and control ports
into a :class:`~sphnn.PHS`, or reports the algebraic constraints of the
implicit (DAE) case.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jaxtyping import Array

from .structure import PHS, _evaluate, _is_constant, as_dense, matvec, rmatvec

__all__ = [
    "Coupling", "DiracStructure", "ImplicitDiracError", "ImplicitReport", "Replicated",
    "compose", "damper", "feedback", "gyrator", "interconnect", "mass", "replicate", "spring",
]

PortRef = Any  # "name", ("name", k), ("group", copies[, k]), int or int array (global)

_DENSE_LIMIT = 64  # composites with n ≤ this and constant structure become dense arrays


# ============================================================== components
def mass(m: float = 1.0, c: float = 0.0, sigma: float = 0.0, convention: str = "ito") -> PHS:
    """A point mass, state ``p`` (momentum): ``H = p²/(2m)``, ``J = 0``,
    ``R = c`` (damping to ground), ``G = 1`` (a force in, the velocity
    ``y = p/m`` out), ``Σ = σ`` (additive noise on ``p``)::

        dp = (−c p/m + u) dt + σ dW
    """
    if m <= 0 or c < 0:
        raise ValueError(f"mass needs m > 0 and c ≥ 0, got m={m}, c={c}")
    return PHS(lambda x: x[0] ** 2 / (2 * m), jnp.zeros((1, 1)),
               R=jnp.full((1, 1), float(c)) if c else None, G=jnp.ones((1, 1)),
               noise=jnp.full((1, 1), float(sigma)) if sigma else None, convention=convention,
               name="mass", params=dict(m=m, c=c, sigma=sigma))


def spring(k: float = 1.0) -> PHS:
    """A linear spring, state ``q`` (elongation): ``H = k q²/2``, ``J = 0``,
    ``G = 1`` (the velocity difference of its ends in, the force ``y = k q``
    out)::

        dq = u dt
    """
    if k < 0:
        raise ValueError(f"spring needs k ≥ 0, got k={k}")
    return PHS(lambda x: 0.5 * k * x[0] ** 2, jnp.zeros((1, 1)), G=jnp.ones((1, 1)),
               name="spring", params=dict(k=k))


@dataclass(frozen=True)
class Replicated:
    """``count`` identical copies of ``component``, named ``f"{name}{i}"``.

    Inside :func:`interconnect` the copies are one group: their states are
    stacked and every structure field is ``vmap``-ed over them, so tracing
    cost does not grow with ``count``. Refer to the group's ports as
    ``(name, copies)`` or ``(name, copies, k)`` with ``copies`` an int or an
    integer array, to one copy as ``f"{name}{i}"``, and to all of them as
    ``name``."""

    component: PHS
    count: int
    name: str


def replicate(component: PHS, count: int, name: str | None = None) -> Replicated:
    """``count`` copies of ``component`` as one vectorised group (see :class:`Replicated`)."""
    if not isinstance(component, PHS):
        raise TypeError(f"replicate needs a PHS, got {type(component).__name__}")
    if int(count) < 1:
        raise ValueError(f"replicate needs count ≥ 1, got {count}")
    return Replicated(component, int(count), component.name if name is None else str(name))


# =============================================================== couplings
@dataclass(frozen=True)
class _Term:
    kind: str  # "pair" | "edge" | "matrix" | "damper" | "resistive"
    a: Any
    b: Any
    weight: Any


class Coupling:
    """The port relation ``u = −(K + D) y + v`` over the concatenated inputs
    of the parts of an interconnection: ``K = −Kᵀ`` power-preserving links,
    ``D = Dᵀ ⪰ 0`` dampers.

    Build one with :func:`gyrator`, :func:`feedback`, :func:`damper`,
    :meth:`Coupling.dense`, :meth:`Coupling.edges` or
    :meth:`Coupling.resistive`, and add couplings with ``+``. Ports are named
    as in :func:`interconnect`; they are resolved (and ``K`` checked for
    skewness) when the interconnection is assembled.
    """

    def __init__(self, terms: Sequence[_Term] = ()):
        self.terms = tuple(terms)

    def __add__(self, other: Coupling) -> Coupling:
        if not isinstance(other, Coupling):
            return NotImplemented
        return Coupling(self.terms + other.terms)

    def __repr__(self) -> str:
        kinds = [t.kind for t in self.terms]
        return f"Coupling({', '.join(f'{k}×{kinds.count(k)}' for k in sorted(set(kinds)))})"

    @classmethod
    def dense(cls, K, ports: PortRef = None) -> Coupling:
        """``u_p = −K y_p`` for a dense skew ``K`` over the ports ``ports``
        (all inputs, in order, by default)."""
        return cls([_Term("matrix", ports, None, np.asarray(K, dtype=float))])

    @classmethod
    def edges(cls, sources: PortRef, targets: PortRef, gains=1.0) -> Coupling:
        """Graph form: the output of ``sources[e]`` drives the input of
        ``targets[e]`` with gain ``gains[e]``: ``u_t += g y_s``, i.e.
        ``K[t, s] = −g``. The edge list must be skew: each edge ``s → t`` with
        gain ``g`` needs the reciprocal ``t → s`` with gain ``−g`` (checked at
        assembly; :func:`gyrator` writes both)."""
        return cls([_Term("edge", sources, targets, gains)])

    @classmethod
    def resistive(cls, D, ports: PortRef = None) -> Coupling:
        """A dissipative port relation ``u_p = −D y_p`` with a dense symmetric
        ``D ⪰ 0`` over ``ports`` (checked)."""
        return cls([_Term("resistive", ports, None, np.asarray(D, dtype=float))])


def gyrator(a: PortRef, b: PortRef, ratio=1.0) -> Coupling:
    """The gyrator ``u_a = −r y_b``, ``u_b = r y_a`` (``K[a, b] = r``,
    ``K[b, a] = −r``): power-preserving, ``u_aᵀy_a + u_bᵀy_b = 0``.

    ``a`` and ``b`` name ports of equal number; ``ratio`` is a scalar, one
    value per port pair, or a matrix ``Γ`` (``u_a = −Γ y_b``, ``u_b = Γᵀ y_a``).
    Between a mass (force in, velocity out) and a spring (velocity in, force
    out) it is the bond-graph junction: the spring's force acts on the mass
    and the mass's velocity stretches the spring."""
    return Coupling([_Term("pair", a, b, ratio)])


def feedback(plant: PortRef, controller: PortRef, gain=1.0) -> Coupling:
    """Negative feedback ``u_plant = −k y_controller + v``,
    ``u_controller = k y_plant``: the power-preserving feedback
    interconnection of passivity theory, i.e. the gyrator of all ports of
    ``plant`` with all ports of ``controller`` (same number of ports)."""
    return gyrator(plant, controller, gain)


def damper(a: PortRef, b: PortRef | None = None, c=1.0) -> Coupling:
    """A linear damper (dashpot, no storage) between ports ``a`` and ``b``:
    ``u_a −= c (y_a − y_b)``, ``u_b −= c (y_b − y_a)``; ``b=None`` damps ``a``
    to ground (``u_a −= c y_a``). It enters ``R_c = R_blk + G D Gᵀ`` with
    ``D = c (e_a − e_b)(e_a − e_b)ᵀ ⪰ 0`` and dissipates ``c (y_a − y_b)²``."""
    if np.any(np.asarray(c) < 0):
        raise ValueError(f"damper needs c ≥ 0 (a negative damper creates energy), got {c}")
    return Coupling([_Term("damper", a, b, c)])


# ------------------------------------------------------------ sparse maps
class _SparseMap(eqx.Module):
    """``y ↦ A y`` for a sparse square ``A`` given by COO triplets: dense for a
    few ports, diagonal (DIA) form when few diagonals carry all entries (a
    chain or ring: pure shifted slices, no gather), segment sum otherwise.
    Work and memory are linear in the number of entries."""

    mode: str = eqx.field(static=True)
    size: int = eqx.field(static=True)
    offsets: tuple = eqx.field(static=True)
    values: Array | None
    rows: Array | None
    cols: Array | None

    def __init__(self, rows, cols, vals, size: int):
        self.size = int(size)
        self.offsets = ()
        self.rows = self.cols = None
        nnz = len(vals)
        if self.size <= _DENSE_LIMIT:
            A = np.zeros((self.size, self.size))
            np.add.at(A, (rows, cols), vals)
            self.mode, self.values = "dense", jnp.asarray(A)
            return
        offs, inverse = np.unique(cols - rows, return_inverse=True)
        if len(offs) <= 16 and len(offs) * self.size <= 4 * nnz + 64:
            V = np.zeros((len(offs), self.size))
            np.add.at(V, (inverse, rows), vals)
            self.mode, self.values = "dia", jnp.asarray(V)
            self.offsets = tuple(int(d) for d in offs)
            return
        self.mode = "segment"
        self.values = jnp.asarray(vals)
        self.rows = jnp.asarray(rows, dtype=jnp.int32)
        self.cols = jnp.asarray(cols, dtype=jnp.int32)

    def __call__(self, y):
        if self.mode == "dense":
            return self.values @ y
        m = self.size
        if self.mode == "dia":
            # (A y)_r = Σ_d V[d, r] y[r + d]; ``lax.pad`` with negative padding shifts
            # without a gather (stacking the shifts is ~50× slower on XLA:CPU).
            zero = jnp.zeros((), y.dtype)
            out = jnp.zeros_like(y)
            for k, d in enumerate(self.offsets):
                out = out + self.values[k] * jax.lax.pad(y, zero, [(-d, d, 0)])
            return out
        return jax.ops.segment_sum(self.values * y[self.cols], self.rows, num_segments=m)


def _coo_sum(rows, cols, vals, size):
    """Merge duplicate entries; drop zeros."""
    if len(vals) == 0:
        return rows, cols, vals
    key = rows.astype(np.int64) * size + cols
    uniq, inv = np.unique(key, return_inverse=True)
    summed = np.zeros(len(uniq))
    np.add.at(summed, inv, vals)
    keep = summed != 0
    return (uniq // size)[keep], (uniq % size)[keep], summed[keep]


# ================================================================== layout
@dataclass(frozen=True)
class _Spec:
    name: str
    count: int
    replicated: bool
    n: int  # per copy
    m: int
    M: int
    x0: int  # offsets into the composite state, inputs and noise columns
    u0: int
    w0: int
    zero: tuple = ()  # fields that are constant zero arrays (skipped)


@dataclass
class _Layout:
    specs: list
    n: int = 0
    m: int = 0
    M: int = 0
    by_name: dict = field(default_factory=dict)

    def port_label(self, i: int) -> str:
        for s in self.specs:
            if s.u0 <= i < s.u0 + s.count * s.m:
                copy, k = divmod(i - s.u0, s.m)
                return f"{s.name}{copy}[{k}]" if s.replicated else f"{s.name}[{k}]"
        return f"port {i}"

    def _spec_of(self, name: str):
        if name in self.by_name:
            return self.by_name[name], None
        match = re.fullmatch(r"(.*?)(\d+)", name)
        if match and match.group(1) in self.by_name:
            s = self.by_name[match.group(1)]
            i = int(match.group(2))
            if s.replicated and 0 <= i < s.count and str(i) == match.group(2):
                return s, i
        known = sorted(self.by_name)
        raise KeyError(f"unknown part {name!r} in a port reference; parts: {known}"
                       " (copies of a replicated group are name0, name1, …)")

    def resolve(self, ref: PortRef) -> np.ndarray:
        """Global input indices of a port reference (copies-major, ports-minor)."""
        if ref is None:
            return np.arange(self.m)
        if isinstance(ref, (int, np.integer)) or (
            isinstance(ref, np.ndarray) and np.issubdtype(ref.dtype, np.integer)
        ):
            idx = np.atleast_1d(np.asarray(ref, dtype=np.int64))
            if idx.size and (idx.min() < 0 or idx.max() >= self.m):
                raise ValueError(f"port index out of range [0, {self.m}): {ref}")
            return idx
        if isinstance(ref, str):
            s, copy = self._spec_of(ref)
            copies = np.arange(s.count) if copy is None else np.array([copy])
            return self._ports(s, copies, slice(None), ref)
        if isinstance(ref, tuple) and ref and isinstance(ref[0], str):
            s, copy = self._spec_of(ref[0])
            if copy is not None or not s.replicated:
                if len(ref) != 2:
                    raise ValueError(f"port reference {ref!r}: use (part, port)")
                copies = np.array([0 if copy is None else copy])
                return self._ports(s, copies, ref[1], ref)
            if len(ref) not in (2, 3):
                raise ValueError(f"port reference {ref!r}: use (group, copies) or "
                                 "(group, copies, port)")
            copies = np.atleast_1d(np.asarray(ref[1], dtype=np.int64))
            if copies.size and (copies.min() < 0 or copies.max() >= s.count):
                raise ValueError(f"copies out of range [0, {s.count}) in {ref!r}")
            return self._ports(s, copies, ref[2] if len(ref) == 3 else slice(None), ref)
        if isinstance(ref, (list, tuple)):
            return np.concatenate([self.resolve(r) for r in ref]) if ref else np.zeros(0, int)
        raise TypeError(f"cannot read {ref!r} as a port reference")

    def _ports(self, s, copies, k, ref):
        local = np.arange(s.m)[k] if not isinstance(k, (int, np.integer)) else np.array([k])
        local = np.atleast_1d(local)
        if s.m == 0 or (local.size and (local.min() < 0 or local.max() >= s.m)):
            raise ValueError(f"port reference {ref!r}: part {s.name!r} has {s.m} input(s)")
        base = s.u0 + (copies * s.m if s.replicated else 0 * copies)
        return (base[:, None] + local[None, :]).reshape(-1)


def _pairs(a, b, w, what):
    if len(a) != len(b) and len(b) != 1 and len(a) != 1:
        raise ValueError(f"{what}: {len(a)} ports against {len(b)} ports")
    L = max(len(a), len(b))
    return np.broadcast_to(a, (L,)), np.broadcast_to(b, (L,)), np.broadcast_to(w, (L,))


def _assemble(layout: _Layout, coupling: Coupling, tol: float):
    Kr, Kc, Kv, Dr, Dc, Dv = [], [], [], [], [], []

    def add(lst, r, c, v):
        if not np.all(np.isfinite(np.asarray(v, float))):
            raise ValueError(f"coupling {t.kind!r} between {t.a!r} and {t.b!r}: its weights "
                             f"must be finite numbers, got {np.asarray(v).ravel()[:4]}")
        lst[0].append(np.asarray(r, np.int64).ravel())
        lst[1].append(np.asarray(c, np.int64).ravel())
        lst[2].append(np.asarray(v, float).ravel())

    K, D = (Kr, Kc, Kv), (Dr, Dc, Dv)
    for t in coupling.terms:
        if t.kind == "pair":
            a, b = layout.resolve(t.a), layout.resolve(t.b)
            w = np.asarray(t.weight, float)
            if w.ndim == 2:
                if w.shape != (len(a), len(b)):
                    raise ValueError(f"gyrator ratio matrix must be {(len(a), len(b))}, "
                                     f"got {w.shape}")
                A, B = np.meshgrid(a, b, indexing="ij")
                add(K, A, B, w)
                add(K, B, A, -w)
            else:
                if len(a) != len(b):
                    raise ValueError(
                        f"gyrator({t.a!r}, {t.b!r}): the ports have different sizes ({len(a)} "
                        f"and {len(b)}); a gyrator pairs equal numbers of ports (give a "
                        f"ratio matrix of shape ({len(a)}, {len(b)}) to couple unequal ones)")
                a, b, w = _pairs(a, b, w, "gyrator")
                add(K, a, b, w)
                add(K, b, a, -w)
        elif t.kind == "edge":
            s, d = layout.resolve(t.a), layout.resolve(t.b)
            s, d, g = _pairs(s, d, np.asarray(t.weight, float), "edges")
            add(K, d, s, -g)
        elif t.kind == "matrix":
            p = layout.resolve(t.a)
            W = t.weight
            if W.shape != (len(p), len(p)):
                raise ValueError(f"coupling matrix must be ({len(p)}, {len(p)}) over the "
                                 f"ports, got {W.shape}")
            r, c = np.nonzero(W)
            add(K, p[r], p[c], W[r, c])
        elif t.kind == "damper":
            a = layout.resolve(t.a)
            if t.b is None:
                _, a, c = _pairs(a, a, np.asarray(t.weight, float), "damper")
                add(D, a, a, c)
            else:
                a, b, c = _pairs(a, layout.resolve(t.b), np.asarray(t.weight, float), "damper")
                add(D, a, a, c)
                add(D, b, b, c)
                add(D, a, b, -c)
                add(D, b, a, -c)
        elif t.kind == "resistive":
            p = layout.resolve(t.a)
            W = t.weight
            if W.shape != (len(p), len(p)):
                raise ValueError(f"resistive matrix must be ({len(p)}, {len(p)}), got {W.shape}")
            asym = float(np.max(np.abs(W - W.T))) if W.size else 0.0
            low = float(np.min(np.linalg.eigvalsh(0.5 * (W + W.T)))) if W.size else 0.0
            scale = max(1.0, float(np.max(np.abs(W)))) if W.size else 1.0
            if asym > tol * scale or low < -tol * scale:
                raise ValueError(f"resistive coupling must be symmetric PSD: max|D − Dᵀ| = "
                                 f"{asym:.3g}, min eigenvalue {low:.3g}")
            r, c = np.nonzero(W)
            add(D, p[r], p[c], W[r, c])
        else:  # pragma: no cover
            raise ValueError(f"unknown coupling term {t.kind!r}")

    m = layout.m

    def cat(lst):
        if not lst[0]:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        return _coo_sum(np.concatenate(lst[0]), np.concatenate(lst[1]), np.concatenate(lst[2]),
                        m)

    K, D = cat(K), cat(D)
    _check_skew_coo(*K, m, tol, layout)
    return K, D


def _check_skew_coo(rows, cols, vals, m, tol, layout):
    if len(vals) == 0:
        return
    r = np.concatenate([rows, cols])
    c = np.concatenate([cols, rows])
    v = np.concatenate([vals, vals])
    sr, sc, sv = _coo_sum(r, c, v, m)  # K + Kᵀ
    scale = max(1.0, float(np.max(np.abs(vals))))
    bad = np.abs(sv) > tol * scale
    if bad.any():
        i = int(np.argmax(np.abs(sv) * bad))
        a, b = int(sr[i]), int(sc[i])
        lookup = {(int(x), int(y)): float(z) for x, y, z in zip(rows, cols, vals, strict=True)
                  if (x, y) in ((a, b), (b, a))}
        kab, kba = lookup.get((a, b), 0.0), lookup.get((b, a), 0.0)
        raise ValueError(
            "coupling K must be skew (K = −Kᵀ) for a power-preserving interconnection: "
            f"max|K + Kᵀ| = {float(np.max(np.abs(sv))):.3g}, e.g. K[{layout.port_label(a)}, "
            f"{layout.port_label(b)}] = {kab:.6g} but K[{layout.port_label(b)}, "
            f"{layout.port_label(a)}] = {kba:.6g}. A symmetric part would create or destroy "
            "energy: write power-preserving links with gyrator/feedback (or reciprocal edges) "
            "and dissipative ones with damper / Coupling.resistive."
        )


# ================================================================= network
def _block(sys, spec, attr, x_b, v_b, transpose=False):
    """Apply a part's structure field (J, R, G or noise) on its slice; ``vmap``
    over the copies of a replicated group."""
    F = getattr(sys, attr)
    op = rmatvec if transpose else matvec
    if not spec.replicated:
        return op(_evaluate(F, x_b), v_b)
    V = v_b.reshape(spec.count, -1)
    if _is_constant(F):
        if isinstance(F, lx.AbstractLinearOperator):
            out = jax.vmap(lambda v: op(F, v))(V)
        else:
            out = V @ F if transpose else V @ F.T
    else:
        X = x_b.reshape(spec.count, spec.n)
        out = jax.vmap(lambda xi, vi: op(F(xi), vi))(X, V)
    return out.reshape(-1)


def _vmapped(spec, fn, x_b):
    """``fn`` of one copy's state, stacked over a group (flattened)."""
    if not spec.replicated:
        return fn(x_b)
    return jax.vmap(fn)(x_b.reshape(spec.count, spec.n)).reshape(-1)


class _Network(eqx.Module):
    """The assembled interconnection: the parts (one PHS per group), the
    coupling maps and the layout. Every composite field is a method here."""

    systems: tuple
    specs: tuple = eqx.field(static=True)
    K: _SparseMap | None
    D: _SparseMap | None
    ext_range: tuple | None = eqx.field(static=True)
    ext_index: Array | None
    n: int = eqx.field(static=True)
    m: int = eqx.field(static=True)
    M: int = eqx.field(static=True)
    m_ext: int = eqx.field(static=True)

    def _slice(self, s, x, size):
        return None if x is None else x[s.x0 : s.x0 + s.count * size]

    def _xs(self, s, x):
        return None if x is None else x[s.x0 : s.x0 + s.count * s.n]

    def hamiltonian(self, x):
        total = jnp.zeros((), dtype=jnp.result_type(x))
        for s, sys in zip(self.specs, self.systems, strict=True):
            xb = self._xs(s, x)
            if s.replicated:
                total = total + jnp.sum(jax.vmap(sys.hamiltonian)(xb.reshape(s.count, s.n)))
            else:
                total = total + sys.hamiltonian(xb)
        return total

    def _diag(self, attr, x, v):
        out = []
        for s, sys in zip(self.specs, self.systems, strict=True):
            vb = v[s.x0 : s.x0 + s.count * s.n]
            if getattr(sys, attr) is None or attr in s.zero:
                out.append(jnp.zeros_like(vb))
            else:
                out.append(_block(sys, s, attr, self._xs(s, x), vb))
        return jnp.concatenate(out)

    def outputs(self, x, v):
        """``G_blkᵀ v`` (all inputs)."""
        out = [_block(sys, s, "G", self._xs(s, x), v[s.x0 : s.x0 + s.count * s.n], True)
               for s, sys in zip(self.specs, self.systems, strict=True) if s.m]
        return jnp.concatenate(out)

    def inputs(self, x, u):
        """``G_blk u`` (all inputs)."""
        out = []
        for s, sys in zip(self.specs, self.systems, strict=True):
            if s.m:
                ub = u[s.u0 : s.u0 + s.count * s.m]
                out.append(_block(sys, s, "G", self._xs(s, x), ub))
            else:
                out.append(jnp.zeros((s.count * s.n,), u.dtype))
        return jnp.concatenate(out)

    def J_mv(self, x, v):
        out = self._diag("J", x, v)
        if self.K is not None:
            out = out - self.inputs(x, self.K(self.outputs(x, v)))
        return out

    def R_mv(self, x, v):
        out = self._diag("R", x, v)
        if self.D is not None:
            out = out + self.inputs(x, self.D(self.outputs(x, v)))
        return out

    def embed(self, w):
        if self.ext_range is not None:
            a, b = self.ext_range
            return jnp.concatenate([jnp.zeros((a,), w.dtype), w, jnp.zeros((self.m - b,), w.dtype)])
        return jnp.zeros((self.m,), w.dtype).at[self.ext_index].set(w)

    def restrict(self, u):
        if self.ext_range is not None:
            return u[self.ext_range[0] : self.ext_range[1]]
        return u[self.ext_index]

    def G_mv(self, x, w):
        return self.inputs(x, self.embed(w))

    def noise_mv(self, x, w):
        out = []
        for s, sys in zip(self.specs, self.systems, strict=True):
            if s.M:
                wb = w[s.w0 : s.w0 + s.count * s.M]
                out.append(_block(sys, s, "noise", self._xs(s, x), wb))
            else:
                out.append(jnp.zeros((s.count * s.n,), w.dtype))
        return jnp.concatenate(out)

    def extra_drift(self, x):
        out = []
        for s, sys in zip(self.specs, self.systems, strict=True):
            xb = self._xs(s, x)
            out.append(jnp.zeros_like(xb) if sys.extra_drift is None
                       else _vmapped(s, sys.extra_drift, xb))
        return jnp.concatenate(out)

    def control(self, t, x):
        out = []
        for s, sys in zip(self.specs, self.systems, strict=True):
            if s.m:
                xb = self._xs(s, x)
                out.append(_vmapped(s, lambda xi, sys=sys: sys.default_input(t, xi), xb))
        return self.restrict(jnp.concatenate(out))


class _Hamiltonian(eqx.Module):
    """``H(x) = Σᵢ Hᵢ(xᵢ)`` (Proposition ``prop:51``)."""

    net: _Network

    def __call__(self, x):
        return self.net.hamiltonian(x)


class _Field(eqx.Module):
    """A state-dependent composite field ``x ↦`` lineax operator."""

    net: _Network
    which: str = eqx.field(static=True)

    def __call__(self, x):
        return _operator(self.net, self.which, x)


class _Method(eqx.Module):
    net: _Network
    which: str = eqx.field(static=True)

    def __call__(self, *args):
        return getattr(self.net, self.which)(*args)


def _operator(net: _Network, which: str, x=None):
    dtype = jnp.zeros(()).dtype if x is None else jnp.result_type(x)
    size = {"J": net.n, "R": net.n, "G": net.m_ext, "noise": net.M}[which]
    fn = {"J": net.J_mv, "R": net.R_mv, "G": net.G_mv, "noise": net.noise_mv}[which]
    tags = (lx.symmetric_tag, lx.positive_semidefinite_tag) if which == "R" else ()
    return lx.FunctionLinearOperator(lambda v: fn(x, v), jax.ShapeDtypeStruct((size,), dtype),
                                     tags)


# ================================================ general stochastic coupling
@dataclass
class _Plan:
    """Where every Brownian column of the parts goes in the composite (see
    :func:`interconnect`, ``shared_noise`` and ``correlation``)."""

    M: int  # composite Σ columns (after the composite's control-driver block)
    m_ctrl: int  # composite control-driver columns (external ports with ε_C)
    control_noise: float
    blk: tuple  # (rows, cols, vals): part Σ column ← composite column
    s_cols: list  # per spec: composite columns of its ε_S drivers (per copy) or None
    c_cols: np.ndarray  # per input: composite column of its ε_C driver (internal), −1 else
    c_eps: np.ndarray
    part_cols: list  # per spec, per copy: composite index of each own column (None: shared)
    correlations: list  # (spec index, C_part)

    def scatter_correlation(self):
        size = self.m_ctrl + self.M
        C = np.eye(size)
        for i, Cp in self.correlations:
            Cp = np.asarray(Cp)
            for cols in self.part_cols[i]:
                if any(c is None for c in cols):
                    raise ValueError("a part with its own correlation has a column in "
                                     "shared_noise; give correlation= over the composite")
                idx = np.asarray(cols)
                C[np.ix_(idx, idx)] = Cp
        return jnp.asarray(C)


def _disturbance_plan(layout, specs, systems, ext, net, shared_noise, tol) -> _Plan:
    ext = np.asarray(ext, dtype=np.int64)
    ext_pos = {int(g): i for i, g in enumerate(ext)}
    coupled = set(np.flatnonzero(_coupling_pattern(net, layout.m)).tolist())
    eps_ext = {float(sys.control_noise) for s, sys in zip(specs, systems, strict=True)
               if s.m and np.isin(np.arange(s.u0, s.u0 + s.count * s.m), ext).any()}
    driven_ext = {e for e in eps_ext if e}
    if driven_ext and len(eps_ext) > 1:
        raise ValueError(f"external ports of parts with different control-driver strengths "
                         f"ε_C = {sorted(eps_ext)}: the composite has one ε_C for its external "
                         "ports (close the ports or use one ε_C)")
    control_noise = driven_ext.pop() if driven_ext else 0.0
    m_ctrl = len(ext) if control_noise else 0

    # shared columns: (global part-Σ column) -> [(shared index, gain)]
    claimed: dict[int, list] = {}
    shared = list(shared_noise or [])
    for j, entry in enumerate(shared):
        refs = [entry] if isinstance(entry, tuple) else list(entry)
        if not refs:
            raise ValueError(f"shared_noise[{j}] names no noise column")
        for ref in refs:
            if not (isinstance(ref, tuple) and len(ref) in (2, 3) and isinstance(ref[0], str)):
                raise ValueError(f"shared_noise[{j}]: expected (part, column[, gain]), got {ref!r}")
            spec, copy = layout._spec_of(ref[0])
            k, gain = int(ref[1]), float(ref[2]) if len(ref) == 3 else 1.0
            if not 0 <= k < spec.M:
                raise ValueError(f"shared_noise[{j}]: part {ref[0]!r} has {spec.M} noise "
                                 f"column(s), got column {k}")
            copies = range(spec.count) if copy is None else [copy]
            for i in copies:
                col = spec.w0 + i * spec.M + k
                if col in claimed:
                    raise ValueError(f"shared_noise: noise column {k} of {ref[0]!r} is shared "
                                     "twice")
                claimed[col] = [(j, gain)]

    rows, cols, vals = [], [], []
    s_cols, part_cols, correlations = [], [], []
    c_cols = np.full(layout.m, -1, np.int64)
    c_eps = np.zeros(layout.m)
    M = 0
    for si, (s, sys) in enumerate(zip(specs, systems, strict=True)):
        eps_s, eps_c = float(sys.structure_noise), float(sys.control_noise)
        s_here, copies_cols = [], []
        for i in range(s.count):
            own = []
            if eps_s:
                s_here.append(M)
                own.append(m_ctrl + M)
                M += 1
            if eps_c and s.m:
                for kk in range(s.m):
                    g = s.u0 + (i * s.m if s.replicated else 0) + kk
                    if g in ext_pos:
                        if g in coupled:
                            raise NotImplementedError(
                                f"port {layout.port_label(g)} has a control driver and is both "
                                "coupled and external; make it internal (external=...)")
                        own.append(ext_pos[g])
                    else:
                        c_cols[g], c_eps[g] = M, eps_c
                        own.append(m_ctrl + M)
                        M += 1
            for kk in range(s.M):
                col = s.w0 + i * s.M + kk
                if col in claimed:
                    own.append(None)
                    continue
                rows.append(col)
                cols.append(M)
                vals.append(1.0)
                own.append(m_ctrl + M)
                M += 1
            copies_cols.append(own)
        s_cols.append(np.asarray(s_here, np.int64) if eps_s else None)
        part_cols.append(copies_cols)
        if sys.correlation is not None:
            correlations.append((si, sys.correlation))
    for col, targets in claimed.items():
        for j, gain in targets:
            rows.append(col)
            cols.append(M + j)
            vals.append(gain)
    M += len(shared)
    blk = (np.asarray(rows, np.int64), np.asarray(cols, np.int64), np.asarray(vals, float))
    return _Plan(M, m_ctrl, control_noise, blk, s_cols, c_cols, c_eps, part_cols, correlations)


def _coupling_pattern(net, m):
    """Inputs touched by the coupling ``K + D`` (rows or columns with an entry)."""
    touched = np.zeros(m, bool)
    for M_ in (net.K, net.D):
        if M_ is None:
            continue
        if M_.mode == "dense":
            A = np.asarray(M_.values)
            touched |= (np.abs(A).sum(0) + np.abs(A).sum(1)) > 0
        elif M_.mode == "dia":
            V = np.asarray(M_.values)
            for k, d in enumerate(M_.offsets):
                r = np.flatnonzero(V[k])
                touched[r] = True
                touched[np.clip(r + d, 0, m - 1)] = True
        else:
            touched[np.asarray(M_.rows)] = True
            touched[np.asarray(M_.cols)] = True
    return touched


class _Disturbances(eqx.Module):
    """The composite's Brownian columns as ``x ↦`` a lineax operator ``w ↦ B(x) w``:
    the parts' ``Σᵢ`` (private or shared columns), their structure drivers
    ``ε_S V_S,i`` and the control drivers ``ε_C Gᵢ diag(uᵢ)`` of internal ports."""

    net: _Network
    rows: Array
    cols: Array
    vals: Array
    s_cols: tuple
    c_cols: Array
    c_eps: Array
    M: int = eqx.field(static=True)
    has_c: bool = eqx.field(static=True)

    def __init__(self, net, plan: _Plan):
        self.net = net
        r, c, v = plan.blk
        self.rows, self.cols, self.vals = (jnp.asarray(r, jnp.int32), jnp.asarray(c, jnp.int32),
                                           jnp.asarray(v))
        self.s_cols = tuple(None if a is None else jnp.asarray(a, jnp.int32) for a in plan.s_cols)
        self.c_cols = jnp.asarray(np.clip(plan.c_cols, 0, None), jnp.int32)
        self.c_eps = jnp.asarray(plan.c_eps)
        self.M = plan.M
        self.has_c = bool(np.any(plan.c_eps))

    def mv(self, x, w):
        net = self.net
        out = jnp.zeros((net.n,), w.dtype)
        if net.M:
            wp = jax.ops.segment_sum(self.vals * w[self.cols], self.rows, num_segments=net.M)
            out = net.noise_mv(x, wp)
        for s, sys, sc in zip(net.specs, net.systems, self.s_cols, strict=True):
            if sc is None:
                continue
            V = _vmapped(s, sys.structure_field, net._xs(s, x))
            coef = jnp.repeat(sys.structure_noise * w[sc], s.n)
            out = out.at[s.x0 : s.x0 + s.count * s.n].add(V * coef)
        if self.has_c:
            y = net.outputs(x, jax.grad(net.hamiltonian)(x))
            u = jnp.zeros_like(y)
            for M_ in (net.K, net.D):
                if M_ is not None:
                    u = u - M_(y)
            out = out + net.inputs(x, self.c_eps * u * w[self.c_cols])
        return out

    def __call__(self, x):
        dtype = jnp.zeros(()).dtype if x is None else jnp.result_type(x)
        return lx.FunctionLinearOperator(lambda w: self.mv(x, w),
                                         jax.ShapeDtypeStruct((self.M,), dtype))


# ============================================================= interconnect
def interconnect(
    systems: Mapping[str, PHS | Replicated] | Sequence[PHS | Replicated],
    coupling: Coupling | Array | None = None,
    *,
    external: PortRef = None,
    name: str = "interconnection",
    dense: bool | None = None,
    validate: bool = False,
    tol: float = 1e-10,
    shared_noise: Sequence | None = None,
    correlation=None,
) -> PHS:
    """Power-preserving interconnection of SPHS (paper Proposition ``prop:51``).

    ``uᵢ = −Σⱼ (K + D)ᵢⱼ yⱼ + vᵢ`` closes the control ports; the result is the
    SPHS on ``x = (x₁, …, x_N)`` with ``H = Σᵢ Hᵢ(xᵢ)``,
    ``J_c = J_blk − G K Gᵀ``, ``R_c = R_blk + G D Gᵀ``, block-diagonal ``Σ``
    (no noise correlation across parts) and input ``G_c`` on the external
    ports ``v`` (their outputs ``y_c = G_cᵀ∇H`` are the parts' own outputs).

    Parameters
    ----------
    systems:
        ``{name: PHS | replicate(...)}`` or a list (then named by
        ``sys.name``, with an index appended to repeated names). The state is
        the concatenation in this order; ``sys.parts`` (and a simulated
        trajectory's ``meta["parts"]``, read by ``traj.part(name)``) maps each
        name — and each copy ``f"{group}{i}"`` of a replicated group — to its
        ``[start, stop)`` slice.
    coupling:
        A :class:`Coupling` (sum of :func:`gyrator`, :func:`feedback`,
        :func:`damper`, :meth:`Coupling.edges`, …) or a dense skew matrix over
        all inputs. ``K`` must be skew: anything else is rejected with the
        offending pair of ports. Port references: ``"part"`` (all its
        inputs), ``("part", k)``, ``("group", copies)``,
        ``("group", copies, k)``, ``"group3"`` (one copy), or global indices.
    external:
        The inputs that stay free (``v``); all of them by default, ``()`` for
        none. A part's default control (a forcing) must sit on external ports.
    dense:
        Materialise J, R, G, Σ as arrays; by default only when the structure is
        constant and ``n ≤ 64``. Otherwise every field is a
        ``lineax.FunctionLinearOperator`` (or a function of ``x`` returning
        one, when a part's field depends on its state) and no ``n × n``
        matrix exists.
    validate:
        Re-check the composite (J skew, R PSD, shapes) at a probe state. Off
        by default: the parts were validated when they were built, ``K`` is
        checked to be skew and ``D`` PSD here, and ``J_c``, ``R_c`` inherit
        skewness and semi-definiteness from them by construction.

    Conventions: when all noisy parts share a convention the composite keeps
    it; when they differ (an Itô part and a Stratonovich part) every part is
    converted to its **Itô** form with :meth:`PHS.to_ito` (the correction
    ``½(DΣ)Σ`` moves into that part's extra drift) and the composite is Itô.

    General stochastic interconnection (arXiv 2509.06674, eq. (2.1) and
    Theorem 3.1 for the composite):

    - **drivers in parts**: a part's structure driver ``ε_S V_S,i δW^S`` (its
      own ``V_S,i = (J_i − R_i)∇H_i``) and control drivers ``ε_C G_i
      diag(u_i) δW^C`` (``u_i`` its *coupled* input ``−((K + D)y)_i``) become
      state-dependent Stratonovich columns of the composite noise; the
      composite is then Stratonovich (Itô parts with state-dependent noise are
      converted with :meth:`PHS.to_stratonovich`), and its Itô correction
      ``½ Σ C_kl (D B_k) B_l`` is computed as for any single system. Control
      drivers on *external* ports stay control drivers of the composite (all
      such parts must share one ``ε_C``; such a port cannot also be coupled).
    - ``shared_noise``: noise ports joined to common disturbances, a list of
      composite columns, each a list of ``(part, k)`` or ``(part, k, gain)``:
      column ``k`` of that part's ``Σ`` is driven by the shared Brownian
      motion (times ``gain``); ``("group", k)`` drives column ``k`` of every
      copy of a replicated group by the same one. Columns not named stay
      private.
    - ``correlation``: ``C`` over the composite's Brownian columns, in the
      order ``[control drivers of external ports, then per part (in order, per
      copy): ε_S column, ε_C columns of its internal ports, its private Σ
      columns; then the shared columns]`` (``sys.noise_dim`` of them). By
      default the parts' own correlations, block-diagonally.
    """
    items = _named_items(systems)
    conventions = {s.convention for _, (s, _) in items if s.base_noise_dim}
    mixed = len(conventions) > 1
    convention = conventions.pop() if len(conventions) == 1 else "ito"
    drivers = any(isinstance(s, PHS) and (s.structure_noise or s.control_noise)
                  for _, (s, _) in items)
    general = drivers or shared_noise is not None or correlation is not None
    if drivers:  # driver columns are Stratonovich: the composite's Σ is read that way
        mixed, convention = False, "stratonovich"

    specs, systems_t, parts, correlations = [], [], [], []
    n = m = M = 0
    for nm, (sys, count) in items:
        if not isinstance(sys, PHS):
            raise TypeError(f"part {nm!r} must be a PHS, got {type(sys).__name__}")
        if drivers and sys.convention == "ito" and sys.base_noise_dim:
            sys = sys.to_stratonovich()
        if mixed:
            sys = sys.to_ito()
        replicated = count is not None
        c = 1 if count is None else count
        zero = tuple(a for a in ("J", "R") if _is_zero(getattr(sys, a)))
        spec = _Spec(nm, c, replicated, sys.state_dim, sys.input_dim, sys.base_noise_dim,
                     n, m, M, zero)
        parts.append((nm, (n, n + c * sys.state_dim)))
        if replicated:
            parts.extend((f"{nm}{i}", (n + i * sys.state_dim, n + (i + 1) * sys.state_dim))
                         for i in range(c))
        if sys.correlation is not None:
            correlations.append((M, c, sys.correlation))
        n, m, M = n + c * spec.n, m + c * spec.m, M + c * spec.M
        specs.append(spec)
        systems_t.append(sys)
    names = [p for p, _ in parts]
    if len(set(names)) != len(names):
        dup = sorted({p for p in names if names.count(p) > 1})
        raise ValueError(f"part names must be unique, {dup} repeat (a copy of a replicated "
                         "group is named group0, group1, …)")

    layout = _Layout(specs, n, m, M, {s.name: s for s in specs})
    if coupling is None:
        coupling = Coupling()
    elif not isinstance(coupling, Coupling):
        coupling = Coupling.dense(coupling)
    (Kr, Kc, Kv), (Dr, Dc, Dv) = _assemble(layout, coupling, tol)

    ext = layout.resolve(external)
    if len(np.unique(ext)) != len(ext):
        raise ValueError("external ports repeat")
    ext_range = None
    if len(ext) == 0 or np.array_equal(ext, np.arange(ext[0], ext[0] + len(ext))):
        ext_range = (int(ext[0]), int(ext[0]) + len(ext)) if len(ext) else (0, 0)
    for s, sys in zip(specs, systems_t, strict=True):
        ports = np.arange(s.u0, s.u0 + s.count * s.m)
        if sys.control is not None and not np.isin(ports, ext).all():
            raise ValueError(f"part {s.name!r} has a default control (forcing), but not all of "
                             "its inputs are external; keep them in `external`")

    net = _Network(
        systems=tuple(systems_t), specs=tuple(specs),
        K=_SparseMap(Kr, Kc, Kv, m) if len(Kv) else None,
        D=_SparseMap(Dr, Dc, Dv, m) if len(Dv) else None,
        ext_range=ext_range,
        ext_index=None if ext_range is not None else jnp.asarray(ext, dtype=jnp.int32),
        n=n, m=m, M=M, m_ext=len(ext),
    )

    const = {a: all(_is_constant(getattr(s, a)) for s in systems_t) for a in ("J", "R", "G",
                                                                           "noise")}
    const_J = const["J"] and (const["G"] or net.K is None)
    const_R = const["R"] and (const["G"] or net.D is None)
    dense = (n <= _DENSE_LIMIT) if dense is None else bool(dense)

    def field_(which, constant, present=True):
        if not present:
            return None
        if constant:
            op = _operator(net, which)
            return op.as_matrix() if dense else op
        return _Field(net, which)

    has_R = net.D is not None or any(s.R is not None for s in systems_t)
    if correlations and not general:
        if M > 4096:
            raise NotImplementedError(f"correlated noise in parts of a composite with {M} noise "
                                      "columns (dense block-diagonal C) is not supported")
        C = np.eye(M)
        for w0, c, Ci in correlations:
            Ci = np.asarray(Ci)
            for i in range(c):
                a = w0 + i * len(Ci)
                C[a : a + len(Ci), a : a + len(Ci)] = Ci
        correlation = jnp.asarray(C)

    noise_field = field_("noise", const["noise"], M > 0)
    control_noise = 0.0
    if general:
        plan = _disturbance_plan(layout, specs, systems_t, ext, net, shared_noise, tol)
        control_noise = plan.control_noise
        if correlation is not None and correlations:
            raise ValueError("give the correlation either in the parts or as correlation= over "
                             "the composite's columns, not both")
        if correlation is None and correlations:
            correlation = plan.scatter_correlation()
        noise_field = None
        if plan.M:
            dist = _Disturbances(net, plan)
            noise_field = dist
            if not drivers and const["noise"]:
                noise_field = dist(None).as_matrix() if dense else dist(None)

    groups = {s.name: [sys.name, s.count] for s, sys in zip(specs, systems_t, strict=True)}
    return PHS(
        _Hamiltonian(net),
        field_("J", const_J),
        R=field_("R", const_R, has_R),
        G=field_("G", const["G"], net.m_ext > 0),
        noise=noise_field,
        convention=convention,
        control_noise=control_noise,
        correlation=correlation,
        control=_Method(net, "control") if any(s.control is not None for s in systems_t)
        else None,
        extra_drift=_Method(net, "extra_drift") if any(s.extra_drift is not None
                                                         for s in systems_t) else None,
        state_dim=n,
        name=name,
        params=dict(parts=groups, links=int(len(Kv)), dampers=int(len(Dv)),
                    external_inputs=int(len(ext))),
        parts=tuple(parts),
        validate=validate,
    )


def _is_zero(F) -> bool:
    if F is None or callable(F) or isinstance(F, lx.AbstractLinearOperator | jax.core.Tracer):
        return False  # a traced (learned) field: inside jit/grad it is never known to be zero
    return not bool(np.any(np.asarray(F)))


def _named_items(systems):
    if isinstance(systems, Mapping):
        raw = [(str(k), v) for k, v in systems.items()]
    else:
        raw = [(v.name, v) for v in systems]
        names = [k for k, _ in raw]
        seen: dict[str, int] = {}
        out = []
        for k, v in raw:
            if names.count(k) > 1:
                out.append((f"{k}{seen.get(k, 0)}", v))
                seen[k] = seen.get(k, 0) + 1
            else:
                out.append((k, v))
        raw = out
    if not raw:
        raise ValueError("interconnect needs at least one system")
    for k, v in raw:
        part = v.component if isinstance(v, Replicated) else v
        if not (hasattr(part, "hamiltonian") and hasattr(part, "state_dim")):
            raise TypeError(f"interconnect: part {k!r} is a {type(part).__name__}, expected a "
                            f"sphnn.PHS (or replicate(PHS, count))")
    return [(k, (v.component, v.count)) if isinstance(v, Replicated) else (k, (v, None))
            for k, v in raw]


# ========================================================= Dirac structures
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
    (paper §1.2, Definition ``def:oc2``).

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

    def __init__(self, F, E, ports: Mapping[str, int] | Sequence | None = None):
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
    def from_phs(cls, sys: PHS, x=None, *, storage: str = "storage",
                 resistive: str = "resistive", control: str = "control",
                 noise: str | None = None) -> DiracStructure:
        """The Dirac structure of ``sys`` at the state ``x`` (paper, Dirac
        structure of Cordoni et al., with ``f_S = −ẋ``, ``e_S = ∇H``)::

            f_S = −J e_S − f_R − G f_C (− Σ f_N),  e_R = e_S,  e_C = Gᵀ e_S (, e_N = Σᵀ e_S)

        Control ports carry the input as flow and the output as effort
        (``f_C = u``, ``e_C = y``); the resistive port (one pair per state,
        only when ``R`` is present) is closed by ``f_R = −R e_R`` in
        :meth:`to_phs`; ``noise`` adds the noise port (``f_N = ξ``)."""
        n = sys.state_dim
        x = jnp.zeros((n,)) if x is None else jnp.asarray(x)
        J = np.asarray(as_dense(sys.J_at(x)), np.float64)
        blocks_F, blocks_E, ports = [np.eye(n)], [J], [(storage, n)]
        lower: list[tuple[np.ndarray, int]] = []  # rows "e_port = Bᵀ e_S"
        if sys.R is not None:
            blocks_F.append(np.eye(n))
            blocks_E.append(np.zeros((n, n)))
            ports.append((resistive, n))
            lower.append((np.eye(n), n))
        for label, M_ in ((control, sys.G_at(x) if sys.input_dim else None),
                          (noise, sys.noise_at(x) if noise and sys.base_noise_dim else None)):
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
    ) -> PHS:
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
        :class:`~sphnn.constrained.ConstrainedPHS`
        ``ẋ = (J − R)∇H + G u + Σ ξ + B λ``, ``0 = Bᵀ∇H`` (``J, R, G, Σ``
        projected off ``B``; arXiv 2509.06674, Definition 3.2), integrated by
        the constrained schemes; otherwise (constraints on the inputs or the
        noise, undetermined outputs) :class:`ImplicitDiracError` is raised and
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
    (see :meth:`DiracStructure.to_phs`), or :class:`ImplicitDiracError` when the
    constraints reach the inputs or the noise, or the multipliers the outputs."""
    from .constrained import ConstrainedPHS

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
    (:class:`ImplicitReport`) names the algebraic constraints."""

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

