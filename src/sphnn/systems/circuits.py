"""Electrical networks from a netlist: storage, resistive and port elements
joined by Kirchhoff's laws, as a constrained SPHS (arXiv 2509.06674, §1.1:
an implicit port-Hamiltonian system on the Dirac structure of the network
graph; §3, Definition 3.2 with noise ports).

Nodal (MNA) form. The differential states are the capacitor charges ``q`` and
the inductor fluxes ``φ_L`` (``H = Σ q²/2C + Σ φ_L²/2L``, efforts: capacitor
voltages ``v_C = q/C`` and inductor currents ``i_L = φ_L/L``); the multipliers
are the capacitor currents ``i_C``, the node potentials ``φ`` (ground
excluded) and the voltage-source currents ``i_V``. With ``A_X`` the incidence
of the branches of kind X (``+1`` at the node a branch leaves, ``−1`` where it
enters; the branch voltage is ``Aᵀφ``)::

    q̇   = i_C                                   (capacitor current)
    φ̇_L = A_Lᵀ φ                                (inductor voltage)
    0   = −v_C + A_Cᵀ φ                         (capacitor voltage = node difference)
    0   = −A_C i_C − A_L i_L − A_R G A_Rᵀ φ − A_V i_V + A_I u_I + A_R S ξ   (KCL)
    0   = A_Vᵀ φ − u_V                          (source voltages)

i.e. ``[ẋ; 0] = (J − R) z + G u + Σ ξ`` with ``z = (v_C, i_L, i_C, φ, i_V)``,
``J`` skew (the incidence blocks), ``R = diag(0, …, A_R G A_Rᵀ, 0)`` with the
conductances ``G = diag(1/R)``, and power-conjugate outputs ``y = −i_V`` of a
voltage source and ``y = A_Iᵀφ`` (the voltage across) of a current source, so
``yᵀu`` is the power the sources deliver.

**Johnson–Nyquist noise.** A resistor at temperature ``T`` carries the thermal
noise of its resistance: a series noise voltage ``σ_v ξ`` with
``σ_v² = 2 k_B T R`` (white, two-sided), built as the resistor to an internal
node ``"a~name"`` followed by a noise voltage source (one more node potential
and source current among the multipliers). Then
``ΣΣᵀ = 2 k_B T R_ext`` (fluctuation–dissipation), the Gibbs law
``∝ exp(−H/k_B T)`` is stationary, and every storage element holds
``k_B T / 2`` on average (equipartition).
"""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..constrained import ConstrainedPHS
from ..structure import PHS

__all__ = ["Circuit", "rc_ladder", "series_rlc", "series_rlc_explicit"]

_KINDS = ("C", "L", "R", "V", "I")


@dataclass(frozen=True)
class _Element:
    kind: str
    name: str
    a: str
    b: str
    value: float
    temperature: float


class Circuit:
    """A netlist builder: add elements between named nodes, then `build`.

    ``Circuit().voltage_source("V", "1", "0").resistor("R", "1", "2", 1.0)
    .inductor("L", "2", "3", 1.0).capacitor("C", "3", "0", 1.0).build()``
    is the series RLC circuit. Node ``ground`` (default ``"0"``) has potential
    zero. Each method returns the circuit, so calls chain.
    """

    def __init__(self, ground: str = "0"):
        self.ground = str(ground)
        self.elements: list[_Element] = []

    def _add(self, kind, name, a, b, value=0.0, temperature=0.0):
        name, a, b = str(name), str(a), str(b)
        if any(e.name == name for e in self.elements):
            raise ValueError(f"element name {name!r} repeats")
        if a == b:
            raise ValueError(f"element {name!r} connects node {a!r} to itself")
        if kind in ("C", "L", "R") and not (float(value) > 0 and np.isfinite(value)):
            raise ValueError(f"element {name!r}: value must be positive, got {value}")
        if temperature < 0:
            raise ValueError(f"resistor {name!r}: temperature must be ≥ 0, got {temperature}")
        self.elements.append(_Element(kind, name, a, b, float(value), float(temperature)))
        return self

    def capacitor(self, name: str, a: str, b: str, C: float) -> Circuit:
        """A linear capacitor ``C`` from ``a`` to ``b`` (state: its charge)."""
        return self._add("C", name, a, b, C)

    def inductor(self, name: str, a: str, b: str, L: float) -> Circuit:
        """A linear inductor ``L`` from ``a`` to ``b`` (state: its flux)."""
        return self._add("L", name, a, b, L)

    def resistor(self, name: str, a: str, b: str, R: float, temperature: float = 0.0) -> Circuit:
        """A resistor ``R`` from ``a`` to ``b``; at ``temperature > 0`` it
        carries Johnson–Nyquist noise (module docstring), one noise column."""
        return self._add("R", name, a, b, R, temperature)

    def voltage_source(self, name: str, a: str, b: str) -> Circuit:
        """An input port imposing ``φ_a − φ_b = u``; output: the current it delivers."""
        return self._add("V", name, a, b)

    def current_source(self, name: str, a: str, b: str) -> Circuit:
        """An input port pushing the current ``u`` into node ``a`` (out of ``b``);
        output: the voltage ``φ_a − φ_b``."""
        return self._add("I", name, a, b)

    # -------------------------------------------------------------- build
    def nodes(self) -> list[str]:
        seen: list[str] = []
        for e in self.elements:
            for v in (e.a, e.b):
                if v != self.ground and v not in seen:
                    seen.append(v)
        return seen

    def build(self, *, k_B: float = 1.0, name: str = "circuit", control=None,
              params: dict | None = None) -> ConstrainedPHS:
        """The constrained SPHS of the network (module docstring). States in
        the order the capacitors and inductors were added; inputs in the order
        of the sources; one noise column per resistor at ``T > 0``."""
        if not any(e.kind in ("C", "L") for e in self.elements):
            raise ValueError("the circuit has no storage element (capacitor or inductor)")
        if not any(self.ground in (e.a, e.b) for e in self.elements):
            raise ValueError(f"no element touches the ground node {self.ground!r}")
        # a resistor at T > 0: R from a to an internal node, then its noise voltage to b
        elements = []
        for e in self.elements:
            if e.kind == "R" and e.temperature > 0:
                mid = f"{e.a}~{e.name}"
                elements.append(_Element("R", e.name, e.a, mid, e.value, 0.0))
                elements.append(_Element("W", e.name, mid, e.b,
                                         np.sqrt(2.0 * k_B * e.temperature * e.value), 0.0))
            else:
                elements.append(e)
        nodes = []
        for e in elements:
            for v in (e.a, e.b):
                if v != self.ground and v not in nodes:
                    nodes.append(v)
        idx = {v: i for i, v in enumerate(nodes)}
        storage = [e for e in elements if e.kind in ("C", "L")]
        caps = [e for e in elements if e.kind == "C"]
        vsrc = [e for e in elements if e.kind in ("V", "W")]  # sources and noise voltages
        ports = [e for e in elements if e.kind in ("V", "I")]
        noisy = [e for e in elements if e.kind == "W"]
        n, nC, nN, nV = len(storage), len(caps), len(nodes), len(vsrc)
        # z = (storage efforts | i_C | φ | i_V, i_W)
        o_iC, o_phi, o_iV = n, n + nC, n + nC + nN
        N = o_iV + nV

        def incidence(e):
            a = np.zeros(nN)
            if e.a != self.ground:
                a[idx[e.a]] += 1.0
            if e.b != self.ground:
                a[idx[e.b]] -= 1.0
            return a

        J = np.zeros((N, N))
        R = np.zeros((N, N))
        G = np.zeros((N, len(ports)))
        S = np.zeros((N, len(noisy)))
        phi = slice(o_phi, o_phi + nN)
        cap_no = {e.name: i for i, e in enumerate(caps)}
        for i, e in enumerate(storage):
            a = incidence(e)
            if e.kind == "C":
                c = o_iC + cap_no[e.name]
                J[i, c], J[c, i] = 1.0, -1.0     # q̇ = i_C;  0 = −v_C + …
                J[c, phi] += a                   # … + A_Cᵀφ
                J[phi, c] -= a                   # KCL: −A_C i_C
            else:
                J[i, phi] += a                   # φ̇_L = A_Lᵀφ
                J[phi, i] -= a                   # KCL: −A_L i_L
        for e in elements:
            if e.kind == "R":
                a = incidence(e)
                R[phi, phi] += np.outer(a, a) / e.value
        for j, e in enumerate(vsrc):
            a = incidence(e)
            J[o_iV + j, phi] += a                # 0 = A_Vᵀφ − u_V (or + σ_v ξ)
            J[phi, o_iV + j] -= a                # KCL: −A_V i_V
        v_no = {id(e): j for j, e in enumerate(vsrc)}
        for p, e in enumerate(ports):
            if e.kind == "V":
                G[o_iV + v_no[id(e)], p] = -1.0
            else:
                G[phi, p] = incidence(e)
        for j, e in enumerate(noisy):
            S[o_iV + v_no[id(e)], j] = e.value  # an emf driving current a → b

        Cs = np.array([e.value for e in storage])
        labels = ([("q_" if e.kind == "C" else "phi_") + e.name for e in storage]
                  + [f"i_{e.name}" for e in caps] + [f"v({v})" for v in nodes]
                  + [f"i_{e.name}" if e.kind == "V" else f"i_noise_{e.name}" for e in vsrc])
        if params is None:
            params = {"elements": [[e.kind, e.name, e.a, e.b, e.value, e.temperature]
                                   for e in self.elements], "k_B": k_B}
        return ConstrainedPHS(
            _Quadratic(jnp.asarray(1.0 / Cs)), jnp.asarray(J),
            R=jnp.asarray(R) if R.any() else None,
            G=jnp.asarray(G) if ports else None,
            noise=jnp.asarray(S) if noisy else None,
            multiplier_dim=N - n, convention="ito", control=control, name=name,
            params=params, labels=tuple(labels))


class _Quadratic(eqx.Module):
    """``H(x) = Σ w_i x_i² / 2`` (``w = 1/C`` for a charge, ``1/L`` for a flux)."""

    w: jnp.ndarray

    def __call__(self, x):
        return 0.5 * jnp.sum(self.w * x**2)


def series_rlc(R: float = 1.0, L: float = 1.0, C: float = 1.0, temperature: float = 0.0,
               k_B: float = 1.0) -> ConstrainedPHS:
    """The series RLC circuit as a netlist (a voltage source ``u`` in series with
    ``R``, ``L`` and ``C``), constrained form: 2 states ``(q, φ_L)``,
    5 multipliers ``(i_C, φ₁, φ₂, φ₃, i_V)``; index 1. Its reduction is
    [`series_rlc_explicit`][sphnn.systems.circuits.series_rlc_explicit]: ``q̇ = φ/L``, ``φ̇ = −q/C −
    Rφ/L + u``."""
    circuit = (Circuit().voltage_source("V", "1", "0")
               .resistor("R", "1", "2", R, temperature=temperature)
               .capacitor("C", "3", "0", C).inductor("L", "2", "3", L))
    return circuit.build(k_B=k_B, name="series_rlc",
                         params=dict(R=R, L=L, C=C, temperature=temperature, k_B=k_B))


def series_rlc_explicit(R: float = 1.0, L: float = 1.0, C: float = 1.0,
                        temperature: float = 0.0, k_B: float = 1.0) -> PHS:
    """The hand-built two-state SPHS of the series RLC circuit: ``x = (q, φ)``,
    ``H = q²/2C + φ²/2L``, ``J = [[0, 1], [−1, 0]]``, ``R = diag(0, R)``,
    ``G = (0, 1)ᵀ`` (the source voltage), output the loop current ``φ/L``; the
    Johnson noise of ``R`` is a voltage ``σ_v = √(2 k_B T R)`` on ``φ̇``."""
    sig = np.sqrt(2.0 * k_B * temperature * R)
    w = jnp.asarray([1.0 / C, 1.0 / L])
    return PHS(_Quadratic(w), jnp.array([[0.0, 1.0], [-1.0, 0.0]]),
               R=jnp.array([[0.0, 0.0], [0.0, R]]), G=jnp.array([[0.0], [1.0]]),
               noise=jnp.array([[0.0], [sig]]) if temperature > 0 else None,
               name="series_rlc_explicit", params=dict(R=R, L=L, C=C, temperature=temperature))


def rc_ladder(N: int = 10, R: float = 1.0, C: float = 1.0, temperature: float = 1.0,
              k_B: float = 1.0) -> ConstrainedPHS:
    """A noisy RC ladder: resistors ``R`` from ground to node 1 and between
    nodes ``k − 1`` and ``k``, a capacitor ``C`` from each node ``k = 1..N`` to
    ground, a current source ``u`` (default 0) into node ``N`` (output: the
    voltage ``v_N``); every resistor at ``temperature`` (Johnson–Nyquist
    noise). States: the charges; stationary mean energy ``k_B T / 2`` per
    capacitor (equipartition). (A voltage source in series with the first
    resistor would feed its current ``(u − v₁)/R`` through to its output: no
    explicit reduction then, see `ConstrainedPHS.reduce`.)"""
    if int(N) < 1:
        raise ValueError(f"rc_ladder needs N ≥ 1 capacitors, got {N}")
    c = Circuit()
    prev = "0"
    for k in range(1, int(N) + 1):
        c.resistor(f"R{k}", prev, str(k), R, temperature=temperature)
        c.capacitor(f"C{k}", str(k), "0", C)
        prev = str(k)
    c.current_source("I", prev, "0")
    return c.build(k_B=k_B, name="rc_ladder",
                   params=dict(N=int(N), R=R, C=C, temperature=temperature, k_B=k_B))
