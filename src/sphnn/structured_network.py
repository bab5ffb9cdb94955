"""Structured fast path for interconnected networks of replicated parts.

[`sphnn.interconnect`][sphnn.interconnect] closes the parts' ports with a sparse coupling
(arXiv:2509.06674, Proposition 3)::

    J_c − R_c = (J_blk − R_blk) − G_blk (K + D) G_blkᵀ

Applied as written — four composite operators, each slicing the state into
its parts and joining the results — a drift evaluation makes one pass over
memory per operator and per join. [`NetworkPHS`][sphnn.structured_network.NetworkPHS] is the same
explicit SPHS ([`AbstractExplicitPHS`][sphnn.structure.AbstractExplicitPHS]) with the fields of
the composite [`sphnn.PHS`][sphnn.PHS] (every field and public method unchanged) whose hot
methods (``grad_H``, ``structure_field``, ``declared_drift``, ``drift``,
``euler_step``, ``noise_increment``) work group by group on the parts'
stacked states ``X_g`` (``count × n_g``)::

    e_g = ∇H_g(X_g)                        (the part's own grad_H: analytic where it has one)
    y_g = e_g G_g                          (outputs, per copy)
    u_a = −Σ_b L_ab y_b + v_a              (L = K + D split into blocks between groups)
    f_g = e_g (J_g − R_g)ᵀ + u_g G_gᵀ

with each block ``L_ab`` a cyclic band (a few shifted slices with scalar or
per-copy weights, no gather) when the coupling is a graph over the copies,
the small per-copy products written out as scalar multiply–adds (no batched
dot), the zero blocks skipped, and a single join of the groups at the end:
XLA fuses the whole step into one pass over the state.

It applies when every part's J, R, G and Σ are constant arrays and the
composite has no drivers, shared or correlated noise, or extra drift; any
other case (and any call the fast path does not cover) falls back to
[`sphnn.PHS`][sphnn.PHS].
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .operators import cyclic_shift, is_constant
from .structure import PHS, AbstractExplicitPHS, Convention, Matrix, adopt

#: Bands (distinct cyclic offsets) up to which a coupling block is applied by shifts.
MAX_BANDS = 8
#: Per-copy sizes up to which small products are written out as multiply–adds.
SMALL = 4


def _small_matmul(V, A, transpose=False):
    """``V @ A`` (or ``V @ Aᵀ``) for ``V (c, k)`` and a small constant ``A``:
    scalar multiply–adds over the few columns (XLA:CPU runs a batched
    ``(c, k) @ (k, l)`` dot as a call that breaks the step's fusion)."""
    A = A.T if transpose else A
    k, l_ = A.shape
    if max(k, l_) > SMALL:
        return V @ A
    cols = [sum(V[:, j] * A[j, i] for j in range(k)) for i in range(l_)]
    return jnp.stack(cols, axis=1)


class _Block(eqx.Module):
    """``w ↦ A w`` for one block ``A`` (``rows × cols``) of the coupling
    ``L = K + D`` between two groups' ports: cyclic bands (``A[r, (r + d) mod
    N]``, weights a scalar where a band is uniform) when square with few
    offsets, else a segment sum."""

    mode: str = eqx.field(static=True)
    rows: int = eqx.field(static=True)
    offsets: tuple = eqx.field(static=True)
    uniform: tuple = eqx.field(static=True)  # per band: the scalar weight, or None
    weights: tuple  # per band: (rows,) weights where not uniform, else None
    r: Array | None
    c: Array | None
    v: Array | None

    def __init__(self, r, c, v, rows: int, cols: int):
        self.rows = int(rows)
        self.r = self.c = self.v = None
        self.offsets, self.uniform, self.weights = (), (), ()
        offs = np.unique((c - r) % rows) if rows == cols else None
        if offs is not None and len(offs) <= MAX_BANDS:
            self.mode = "bands"
            uni, wts = [], []
            for d in offs:
                w = np.zeros(rows)
                sel = (c - r) % rows == d
                np.add.at(w, r[sel], v[sel])
                if np.all(w == w[0]):
                    uni.append(float(w[0]))
                    wts.append(None)
                else:
                    uni.append(None)
                    wts.append(jnp.asarray(w))
            self.offsets = tuple(int(d) for d in offs)
            self.uniform, self.weights = tuple(uni), tuple(wts)
        else:
            self.mode = "segment"
            self.r = jnp.asarray(r, jnp.int32)
            self.c = jnp.asarray(c, jnp.int32)
            self.v = jnp.asarray(v)

    def __call__(self, w, shifted=None):
        """``A w``; ``shifted(d)``, when given, returns ``w[(r + d) mod N]``
        (computed from the shifted state instead of shifting ``w``)."""
        if self.mode == "segment":
            return jax.ops.segment_sum(self.v * w[self.c], self.r, num_segments=self.rows)
        out = None
        for d, a, wt in zip(self.offsets, self.uniform, self.weights, strict=True):
            wd = cyclic_shift(w, d) if shifted is None else shifted(d)
            term = wd * (a if a is not None else wt)
            out = term if out is None else out + term
        return out


def _coo(smap):
    """COO triplets ``(rows, cols, values)`` of a `SparseMap` (NumPy)."""
    if smap is None:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    if smap.mode == "dense":
        A = np.asarray(smap.values)
        r, c = np.nonzero(A)
        return r, c, A[r, c]
    if smap.mode == "dia":
        V = np.asarray(smap.values)
        rs, cs, vs = [], [], []
        for k, d in enumerate(smap.offsets):
            r = np.nonzero(V[k])[0]
            rs.append(r)
            cs.append(r + d)
            vs.append(V[k, r])
        return np.concatenate(rs), np.concatenate(cs), np.concatenate(vs)
    return np.asarray(smap.rows), np.asarray(smap.cols), np.asarray(smap.values)


def qualifies(net) -> bool:
    """Whether the fast path covers the network ``net``: constant array
    fields in every part, no drivers, no extra drift."""
    for system in net.systems:
        if system.structure_noise or system.control_noise or system.extra_drift is not None:
            return False
        for F in (system.J, system.R, system.G, system.noise):
            if F is not None and not (is_constant(F) and isinstance(F, jax.Array | np.ndarray)):
                return False
    return True


class NetworkPHS(AbstractExplicitPHS):
    """The composite [`sphnn.PHS`][sphnn.PHS] of [`sphnn.interconnect`][sphnn.interconnect] with the
    fused hot methods of the module docstring (same numbers up to the order
    of float additions). Final: it takes the composite's fields (composition,
    not a subclass of ``PHS``)."""

    # the fields of sphnn.PHS (taken from the composite)
    hamiltonian: Callable
    J: Matrix
    R: Matrix
    G: Matrix
    noise: Matrix
    convention: Convention = eqx.field(static=True)
    structure_noise: float = eqx.field(static=True)
    control_noise: float = eqx.field(static=True)
    correlation: Array | None
    control: Callable | None
    extra_drift: Callable | None
    state_dim: int = eqx.field(static=True)
    input_dim: int = eqx.field(static=True)
    base_noise_dim: int = eqx.field(static=True)
    name: str = eqx.field(static=True)
    params: tuple = eqx.field(static=True)
    parts: tuple = eqx.field(static=True)
    # the fast path's own
    net: eqx.Module
    blocks: tuple  # per group a: ((b, _Block), ...) with L_ab ≠ 0

    def __init__(self, phs: AbstractExplicitPHS, net):
        adopt(self, phs)
        self.net = net
        kr, kc, kv = _coo(net.K)
        dr, dc, dv = _coo(net.D)
        r, c, v = (np.concatenate(a) for a in ((kr, dr), (kc, dc), (kv, dv)))
        blocks = []
        for sa in net.specs:
            row = []
            ia = (r >= sa.u0) & (r < sa.u0 + sa.count * sa.m)
            for b, sb in enumerate(net.specs):
                sel = ia & (c >= sb.u0) & (c < sb.u0 + sb.count * sb.m)
                if sa.m and sb.m and np.any(sel):
                    row.append((b, _Block(r[sel] - sa.u0, c[sel] - sb.u0, v[sel],
                                          sa.count * sa.m, sb.count * sb.m)))
            blocks.append(tuple(row))
        self.blocks = tuple(blocks)

    # ------------------------------------------------------------ fast path
    def _plain(self) -> bool:
        return not (self.structure_noise or self.control_noise or self.extra_drift is not None)

    def _groups(self, x):
        return [x[s.x0 : s.x0 + s.count * s.n].reshape(s.count, s.n) for s in self.net.specs]

    def _grads(self, X):
        return [jax.vmap(system.grad_H)(Xg) for system, Xg in zip(self.net.systems, X, strict=True)]

    def _fields(self, t, x, u, with_input: bool):
        """Per group ``f_g = e_g (J_g − R_g)ᵀ + u_g G_gᵀ`` (``u`` the coupled
        input plus the external one when ``with_input``)."""
        net = self.net
        X = self._groups(x)
        E = self._grads(X)
        Y = [(_small_matmul(e, system.G).reshape(-1) if s.m else None)
             for s, system, e in zip(net.specs, net.systems, E, strict=True)]

        def shifted(b):
            # The outputs of copies i + k, from the state of those copies: XLA:CPU
            # vectorises a shifted slice of the state but not a shifted computed
            # value (a scalar loop that also drags the step's noise generation).
            s, system = net.specs[b], net.systems[b]
            if s.n > SMALL:
                return None

            def at(d):
                if d % s.m:
                    return cyclic_shift(Y[b], d)
                Xs = cyclic_shift(X[b], d // s.m)
                return _small_matmul(jax.vmap(system.grad_H)(Xs), system.G).reshape(-1)
            return at

        ext = None
        if with_input and self.input_dim:
            ext = net.embed(self.input_value(t, x, u))
        out = []
        for a, (s, system, e) in enumerate(zip(net.specs, net.systems, E, strict=True)):
            f = None
            if system.J is not None and "J" not in s.zero:
                f = _small_matmul(e, system.J, transpose=True)
            if system.R is not None and "R" not in s.zero:
                fr = _small_matmul(e, system.R, transpose=True)
                f = -fr if f is None else f - fr
            if s.m:
                ua = None
                for b, blk in self.blocks[a]:
                    term = blk(Y[b], shifted(b))
                    ua = -term if ua is None else ua - term
                if ext is not None:
                    ve = ext[s.u0 : s.u0 + s.count * s.m]
                    ua = ve if ua is None else ua + ve
                if ua is not None:
                    fu = _small_matmul(ua.reshape(s.count, s.m), system.G, transpose=True)
                    f = fu if f is None else f + fu
            out.append(jnp.zeros_like(X[a]) if f is None else f)
        return X, out

    def _noise(self, dW):
        """Per group ``Σ_g ΔW_g`` (``None`` for a noise-free group)."""
        out = []
        for s, system in zip(self.net.specs, self.net.systems, strict=True):
            if s.M and system.noise is not None:
                w = dW[s.w0 : s.w0 + s.count * s.M].reshape(s.count, s.M)
                out.append(_small_matmul(w, system.noise, transpose=True))
            else:
                out.append(None)
        return out

    @staticmethod
    def _join(parts):
        return jnp.concatenate([p.reshape(-1) for p in parts])

    def grad_H(self, x):
        """``∇H = (∇H_g(X_g))_g``, each part's own gradient."""
        return self._join(self._grads(self._groups(x)))

    def structure_field(self, x):
        """``(J_c − R_c)∇H`` group by group, one join."""
        return self._join(self._fields(0.0, x, None, with_input=False)[1])

    def declared_drift(self, t, x, u=None):
        if not self._plain():
            return super().declared_drift(t, x, u)
        return self._join(self._fields(t, x, u, with_input=True)[1])

    def euler_step(self, t, x, h, dW, control):
        """``x + b h + Σ ΔW`` group by group, joined once."""
        if not self._plain():
            return super().euler_step(t, x, h, dW, control)
        X, F = self._fields(t, x, control, with_input=True)
        noise = self._noise(dW) if self.noise is not None else [None] * len(X)
        return self._join([Xg + fg * h if ng is None else Xg + fg * h + ng
                           for Xg, fg, ng in zip(X, F, noise, strict=True)])

    def noise_increment(self, t, x, dW, u=None):
        if not self._plain() or self.noise is None:
            return super().noise_increment(t, x, dW, u)
        X = self._groups(x)
        return self._join([jnp.zeros_like(Xg) if ng is None else ng
                           for Xg, ng in zip(X, self._noise(dW), strict=True)])

    def noise_free(self) -> AbstractExplicitPHS:
        """The ODE of the drift, still on the fast path (constant Σ: no Itô correction)."""
        base = super().noise_free()
        if not self._plain():
            return base
        return NetworkPHS(base, self.net)


def structured(phs: PHS, net, block_noise: bool = True) -> AbstractExplicitPHS:
    """``phs`` on the fast path when [`qualifies`][sphnn.structured_network.qualifies] holds and its
    noise is the parts' own, block-diagonal (``block_noise``), else ``phs`` itself."""
    if not (block_noise and qualifies(net)) or phs.structure_noise or phs.control_noise:
        return phs
    return NetworkPHS(phs, net)
