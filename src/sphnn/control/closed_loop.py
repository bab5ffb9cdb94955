"""``closed_loop(system, ctrl)``: the feedback loop as an SPHS again, so that every tool
(energy ledger, passivity, generator, simulate) applies to it.

- damping injection ``u = −K y``: ``(H, J − G K_a Gᵀ, R + G K_s Gᵀ, G, Σ)``;
- IDA-PBC ([`sphnn.control.energy_shaping`][sphnn.control.energy_shaping]), optionally plus the
  stochastic compensation on the same ``H_d``: ``(H_d, J_d, R_d + ρ s(x) G Gᵀ, G, Σ)`` — the
  storage is ``H_d``;
- any other law: the system with ``ctrl`` as its default input (storage ``H``); the
  ledger's ``supplied`` term is then the energy the controller adds or removes.

The closed loop keeps the input port ``G`` for an external input ``v`` (``u = β(x) + v``).
"""

from __future__ import annotations

import jax.numpy as jnp

from ..structure import PHS, as_dense
from .compensation import StochasticCompensation, noise_injection
from .feedback import DampingInjection, Sum
from .ida import EnergyShaping


def _has_drivers(system) -> bool:
    return bool(system.structure_noise or system.control_noise)


def _copy(system, **changes) -> PHS:
    fields = dict(
        hamiltonian=system.hamiltonian, J=system.J, R=system.R, G=system.G, noise=system.noise,
        convention=system.convention, structure_noise=system.structure_noise,
        control_noise=system.control_noise, correlation=system.correlation, control=system.control,
        extra_drift=system.extra_drift, state_dim=system.state_dim, name=system.name,
        params=dict(system.params), parts=dict(system.parts), validate=False,
    )
    fields.update(changes)
    return PHS(**fields)


def closed_loop(system, ctrl, *, name: str | None = None) -> PHS:
    """The closed loop of ``system`` under ``ctrl`` (module docstring) as a [`PHS`][sphnn.PHS]."""
    name = name or f"closed_loop({system.name})"
    if not system.input_dim:
        raise ValueError("closed_loop: the system has no input port G")
    if isinstance(ctrl, DampingInjection) and not _has_drivers(system) and ctrl.system is system:
        return _damped(system, ctrl.K, name)
    ida, comp = _ida_parts(ctrl)
    if ida is not None and ida.system is system:
        if _has_drivers(system):
            raise ValueError(
                "closed_loop: with structure or control drivers (ε_S, ε_C > 0) the IDA "
                "closed loop is not an SPHS in H_d; simulate the system with control=ctrl instead")
        return _shaped(system, ida, comp, name)
    return _copy(system, control=ctrl, name=name)


def _ida_parts(ctrl):
    if isinstance(ctrl, EnergyShaping):
        return ctrl, None
    if isinstance(ctrl, Sum) and len(ctrl.parts) == 2:
        a, b = ctrl.parts
        if isinstance(a, EnergyShaping) and isinstance(b, StochasticCompensation) \
                and b.H_d is a.H_d:
            return a, b
    return None, None


def _damped(system, K, name):
    K_s, K_a = 0.5 * (K + K.T), 0.5 * (K - K.T)
    constant = not any(callable(M) and not hasattr(M, "as_matrix")
                       for M in (system.J, system.R, system.G))
    n = system.state_dim

    def J(x):
        G = as_dense(system.G_at(x))
        return as_dense(system.J_at(x)) - G @ K_a @ G.T

    def R(x):
        G = as_dense(system.G_at(x))
        R0 = system.R_at(x)
        R0 = jnp.zeros((n, n), x.dtype) if R0 is None else as_dense(R0)
        return R0 + G @ K_s @ G.T

    if constant:
        x0 = jnp.zeros((n,))
        return _copy(system, J=J(x0), R=R(x0), control=None, name=name)
    return _copy(system, J=J, R=R, control=None, name=name)


def _shaped(system, ida: EnergyShaping, comp, name):
    def R(x):
        R_d = ida.R_d_at(x)
        if comp is None or not system.noise_dim:
            return R_d
        G = as_dense(system.G_at(x))
        s = jnp.maximum(noise_injection(system, comp.H_d, 0.0, x), 0.0)
        return R_d + comp.rho * s * (G @ G.T)

    return _copy(system, hamiltonian=ida.H_d, J=ida.J_d_at, R=R, control=None, name=name)


def storage(closed):
    """The closed loop's storage function (``H_d`` for IDA designs)."""
    return closed.hamiltonian


__all__ = ["closed_loop", "storage"]
