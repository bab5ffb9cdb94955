"""The assembled network: the parts (one PHS per replicated group), the
coupling maps and the composite fields ``H``, ``J_c``, ``R_c``, ``G_c``,
``Σ_blk`` as matrix-free lineax operators."""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
from jaxtyping import Array

from ..operators import evaluate, is_constant, matvec, rmatvec
from ..structure import AbstractExplicitPHS
from ._sparse import SparseMap


@dataclass(frozen=True)
class Replicated:
    """``count`` identical copies of ``component``, named ``f"{name}{i}"``.

    Inside [`interconnect`][sphnn.interconnect.interconnect] the copies are one group: their
    states are
    stacked and every structure field is ``vmap``-ed over them, so tracing
    cost does not grow with ``count``. Refer to the group's ports as
    ``(name, copies)`` or ``(name, copies, k)`` with ``copies`` an int or an
    integer array, to one copy as ``f"{name}{i}"``, and to all of them as
    ``name``."""

    component: AbstractExplicitPHS
    count: int
    name: str


def replicate(component: AbstractExplicitPHS, count: int, name: str | None = None) -> Replicated:
    """``count`` copies of ``component`` as one vectorised group (see
    [`Replicated`][sphnn.interconnect.Replicated])."""
    if not isinstance(component, AbstractExplicitPHS):
        raise TypeError(f"replicate needs a PHS, got {type(component).__name__}")
    if int(count) < 1:
        raise ValueError(f"replicate needs count ≥ 1, got {count}")
    return Replicated(component, int(count), component.name if name is None else str(name))


def _block(system, spec, attr, x_b, v_b, transpose=False):
    """Apply a part's structure field (J, R, G or noise) on its slice; ``vmap``
    over the copies of a replicated group."""
    F = getattr(system, attr)
    op = rmatvec if transpose else matvec
    if not spec.replicated:
        return op(evaluate(F, x_b), v_b)
    V = v_b.reshape(spec.count, -1)
    if is_constant(F):
        if isinstance(F, lx.AbstractLinearOperator):
            out = jax.vmap(lambda v: op(F, v))(V)
        else:
            out = V @ F if transpose else V @ F.T
    else:
        X = x_b.reshape(spec.count, spec.n)
        out = jax.vmap(lambda xi, vi: op(F(xi), vi))(X, V)
    return out.reshape(-1)


def vmapped(spec, fn, x_b):
    """``fn`` of one copy's state, stacked over a group (flattened)."""
    if not spec.replicated:
        return fn(x_b)
    return jax.vmap(fn)(x_b.reshape(spec.count, spec.n)).reshape(-1)


class Network(eqx.Module):
    """The assembled interconnection: the parts (one PHS per group), the
    coupling maps and the layout. Every composite field is a method here."""

    systems: tuple
    specs: tuple = eqx.field(static=True)
    K: SparseMap | None
    D: SparseMap | None
    ext_range: tuple | None = eqx.field(static=True)
    ext_index: Array | None
    n: int = eqx.field(static=True)
    m: int = eqx.field(static=True)
    M: int = eqx.field(static=True)
    m_ext: int = eqx.field(static=True)

    def _slice(self, s, x, size):
        return None if x is None else x[s.x0 : s.x0 + s.count * size]

    def part_state(self, s, x):
        return None if x is None else x[s.x0 : s.x0 + s.count * s.n]

    def hamiltonian(self, x):
        total = jnp.zeros((), dtype=jnp.result_type(x))
        for s, system in zip(self.specs, self.systems, strict=True):
            xb = self.part_state(s, x)
            if s.replicated:
                total = total + jnp.sum(jax.vmap(system.hamiltonian)(xb.reshape(s.count, s.n)))
            else:
                total = total + system.hamiltonian(xb)
        return total

    def _diag(self, attr, x, v):
        out = []
        for s, system in zip(self.specs, self.systems, strict=True):
            vb = v[s.x0 : s.x0 + s.count * s.n]
            if getattr(system, attr) is None or attr in s.zero:
                out.append(jnp.zeros_like(vb))
            else:
                out.append(_block(system, s, attr, self.part_state(s, x), vb))
        return jnp.concatenate(out)

    def outputs(self, x, v):
        """``G_blkᵀ v`` (all inputs)."""
        out = [_block(system, s, "G", self.part_state(s, x), v[s.x0 : s.x0 + s.count * s.n], True)
               for s, system in zip(self.specs, self.systems, strict=True) if s.m]
        return jnp.concatenate(out)

    def inputs(self, x, u):
        """``G_blk u`` (all inputs)."""
        out = []
        for s, system in zip(self.specs, self.systems, strict=True):
            if s.m:
                ub = u[s.u0 : s.u0 + s.count * s.m]
                out.append(_block(system, s, "G", self.part_state(s, x), ub))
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
        for s, system in zip(self.specs, self.systems, strict=True):
            if s.M:
                wb = w[s.w0 : s.w0 + s.count * s.M]
                out.append(_block(system, s, "noise", self.part_state(s, x), wb))
            else:
                out.append(jnp.zeros((s.count * s.n,), w.dtype))
        return jnp.concatenate(out)

    def extra_drift(self, x):
        out = []
        for s, system in zip(self.specs, self.systems, strict=True):
            xb = self.part_state(s, x)
            out.append(jnp.zeros_like(xb) if system.extra_drift is None
                       else vmapped(s, system.extra_drift, xb))
        return jnp.concatenate(out)

    def control(self, t, x):
        out = []
        for s, system in zip(self.specs, self.systems, strict=True):
            if s.m:
                xb = self.part_state(s, x)
                out.append(vmapped(s, lambda xi, system=system: system.default_input(t, xi), xb))
        return self.restrict(jnp.concatenate(out))


class CompositeHamiltonian(eqx.Module):
    """``H(x) = Σᵢ Hᵢ(xᵢ)`` (Proposition 3)."""

    net: Network

    def __call__(self, x):
        return self.net.hamiltonian(x)


class CompositeField(eqx.Module):
    """A state-dependent composite field ``x ↦`` lineax operator."""

    net: Network
    which: str = eqx.field(static=True)

    def __call__(self, x):
        return composite_operator(self.net, self.which, x)


class NetworkMethod(eqx.Module):
    net: Network
    which: str = eqx.field(static=True)

    def __call__(self, *args):
        return getattr(self.net, self.which)(*args)


def composite_operator(net: Network, which: str, x=None):
    dtype = jnp.zeros(()).dtype if x is None else jnp.result_type(x)
    size = {"J": net.n, "R": net.n, "G": net.m_ext, "noise": net.M}[which]
    fn = {"J": net.J_mv, "R": net.R_mv, "G": net.G_mv, "noise": net.noise_mv}[which]
    tags = (lx.symmetric_tag, lx.positive_semidefinite_tag) if which == "R" else ()
    return lx.FunctionLinearOperator(lambda v: fn(x, v), jax.ShapeDtypeStruct((size,), dtype),
                                     tags)
