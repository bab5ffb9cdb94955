"""Coupling algebra: the port relation ``u = −(K + D) y + v`` of an
interconnection as a sum of terms (gyrators, feedback, dampers, dense or
graph couplings), resolved to port indices when a network is assembled."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

PortRef = Any  # "name", ("name", k), ("group", copies[, k]), int or int array (global)


@dataclass(frozen=True)
class Term:
    kind: str  # "pair" | "edge" | "matrix" | "damper" | "resistive"
    a: Any
    b: Any
    weight: Any


class Coupling:
    """The port relation ``u = −(K + D) y + v`` over the concatenated inputs
    of the parts of an interconnection: ``K = −Kᵀ`` power-preserving links,
    ``D = Dᵀ ⪰ 0`` dampers.

    Build one with [`gyrator`][sphnn.interconnect.gyrator],
    [`feedback`][sphnn.interconnect.feedback], [`damper`][sphnn.interconnect.damper],
    [`Coupling.dense`][sphnn.interconnect.Coupling.dense],
    [`Coupling.edges`][sphnn.interconnect.Coupling.edges] or
    [`Coupling.resistive`][sphnn.interconnect.Coupling.resistive], and add couplings with ``+``.
    Ports are named
    as in [`interconnect`][sphnn.interconnect.interconnect]; they are resolved (and ``K`` checked
    for
    skewness) when the interconnection is assembled.
    """

    def __init__(self, terms: Sequence[Term] = ()):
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
        return cls([Term("matrix", ports, None, np.asarray(K, dtype=float))])

    @classmethod
    def edges(cls, sources: PortRef, targets: PortRef, gains=1.0) -> Coupling:
        """Graph form: the output of ``sources[e]`` drives the input of
        ``targets[e]`` with gain ``gains[e]``: ``u_t += g y_s``, i.e.
        ``K[t, s] = −g``. The edge list must be skew: each edge ``s → t`` with
        gain ``g`` needs the reciprocal ``t → s`` with gain ``−g`` (checked at
        assembly; [`gyrator`][sphnn.interconnect.gyrator] writes both)."""
        return cls([Term("edge", sources, targets, gains)])

    @classmethod
    def resistive(cls, D, ports: PortRef = None) -> Coupling:
        """A dissipative port relation ``u_p = −D y_p`` with a dense symmetric
        ``D ⪰ 0`` over ``ports`` (checked)."""
        return cls([Term("resistive", ports, None, np.asarray(D, dtype=float))])


def gyrator(a: PortRef, b: PortRef, ratio=1.0) -> Coupling:
    """The gyrator ``u_a = −r y_b``, ``u_b = r y_a`` (``K[a, b] = r``,
    ``K[b, a] = −r``): power-preserving, ``u_aᵀy_a + u_bᵀy_b = 0``.

    ``a`` and ``b`` name ports of equal number; ``ratio`` is a scalar, one
    value per port pair, or a matrix ``Γ`` (``u_a = −Γ y_b``, ``u_b = Γᵀ y_a``).
    Between a mass (force in, velocity out) and a spring (velocity in, force
    out) it is the bond-graph junction: the spring's force acts on the mass
    and the mass's velocity stretches the spring."""
    return Coupling([Term("pair", a, b, ratio)])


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
    return Coupling([Term("damper", a, b, c)])
