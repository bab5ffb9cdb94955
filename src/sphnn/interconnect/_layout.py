"""Port layout of an interconnection: where each part's states, inputs and
noise columns sit in the composite, port references resolved to global
indices, and the coupling terms assembled into checked COO triplets
(``K`` skew, ``D`` symmetric PSD)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from ._coupling import Coupling, PortRef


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




@dataclass(frozen=True)
class PartSpec:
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
class Layout:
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

    def spec_of(self, name: str):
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
            s, copy = self.spec_of(ref)
            copies = np.arange(s.count) if copy is None else np.array([copy])
            return self._ports(s, copies, slice(None), ref)
        if isinstance(ref, tuple) and ref and isinstance(ref[0], str):
            s, copy = self.spec_of(ref[0])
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


def assemble(layout: Layout, coupling: Coupling, tol: float):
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
