"""General stochastic interconnection: where every Brownian column of the parts
goes in the composite (private or shared columns, structure and control
drivers, correlations; arXiv 2509.06674, eq. (2.1) and Theorem 3.1)."""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jaxtyping import Array

from ._network import Network, vmapped


@dataclass
class DisturbancePlan:
    """Where every Brownian column of the parts goes in the composite (see
    [`interconnect`][sphnn.interconnect.interconnect], ``shared_noise`` and ``correlation``)."""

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


def disturbance_plan(layout, specs, systems, ext, net, shared_noise, tol) -> DisturbancePlan:
    ext = np.asarray(ext, dtype=np.int64)
    ext_pos = {int(g): i for i, g in enumerate(ext)}
    coupled = set(np.flatnonzero(_coupling_pattern(net, layout.m)).tolist())
    eps_ext = {float(system.control_noise) for s, system in zip(specs, systems, strict=True)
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
            spec, copy = layout.spec_of(ref[0])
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
    for si, (s, system) in enumerate(zip(specs, systems, strict=True)):
        eps_s, eps_c = float(system.structure_noise), float(system.control_noise)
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
        if system.correlation is not None:
            correlations.append((si, system.correlation))
    for col, targets in claimed.items():
        for j, gain in targets:
            rows.append(col)
            cols.append(M + j)
            vals.append(gain)
    M += len(shared)
    blk = (np.asarray(rows, np.int64), np.asarray(cols, np.int64), np.asarray(vals, float))
    return DisturbancePlan(M, m_ctrl, control_noise, blk, s_cols, c_cols, c_eps, part_cols,
                           correlations)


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


class Disturbances(eqx.Module):
    """The composite's Brownian columns as ``x ↦`` a lineax operator ``w ↦ B(x) w``:
    the parts' ``Σᵢ`` (private or shared columns), their structure drivers
    ``ε_S V_S,i`` and the control drivers ``ε_C Gᵢ diag(uᵢ)`` of internal ports."""

    net: Network
    rows: Array
    cols: Array
    vals: Array
    s_cols: tuple
    c_cols: Array
    c_eps: Array
    M: int = eqx.field(static=True)
    has_c: bool = eqx.field(static=True)

    def __init__(self, net, plan: DisturbancePlan):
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
        for s, system, sc in zip(net.specs, net.systems, self.s_cols, strict=True):
            if sc is None:
                continue
            V = vmapped(s, system.structure_field, net.part_state(s, x))
            coef = jnp.repeat(system.structure_noise * w[sc], s.n)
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
