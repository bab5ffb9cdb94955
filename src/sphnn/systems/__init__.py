"""Reference systems, each a function returning a [`sphnn.PHS`][sphnn.PHS].

``get(name, **params)`` builds one by name; `REGISTRY` is what the CLI's
``sphnn systems`` lists.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass

import jax.numpy as jnp

from .agents_ring import agents_ring, agents_ring_initial
from .ball_and_beam import ball_and_beam, ball_and_beam_initial
from .cartesian_pendulum import cartesian_pendulum, cartesian_pendulum_initial
from .circuits import Circuit, rc_ladder, series_rlc, series_rlc_explicit
from .components import mass, spring
from .duffing import duffing
from .mass_spring import mass_spring
from .pendulum import pendulum
from .robot_arm import arm_geometry, robot_arm
from .stochastic_rotation import stochastic_rotation
from .van_der_pol import van_der_pol


@dataclass(frozen=True)
class SystemEntry:
    build: Callable
    initial_state: Callable  # (**params) -> x0
    summary: str


def _first_line(f) -> str:
    return inspect.getdoc(f).splitlines()[0]


def _arm_initial(dof: int = 3, **_):
    return jnp.concatenate([jnp.full((dof,), 0.5), jnp.zeros((dof,))])


REGISTRY: dict[str, SystemEntry] = {
    "mass_spring": SystemEntry(mass_spring, lambda **_: jnp.array([1.0, 0.0]),
                               "H = p²/2m + kq²/2, R = diag(0, c), noise σ on p"),
    "duffing": SystemEntry(duffing, lambda **_: jnp.array([1.0, 0.0]),
                           "H = p²/2 + αq²/2 + βq⁴/4, forcing γ sin ωt (chaotic=true variant)"),
    "robot_arm": SystemEntry(robot_arm, _arm_initial,
                             "planar serial arm, H = ½pᵀM(q)⁻¹p + V(q), joint torques"),
    "pendulum": SystemEntry(pendulum, lambda **_: jnp.array([1.0, 0.0]),
                            "H = p²/2ml² + mgl(1 − cos q), R = diag(0, c), noise σ on p"),
    "ball_and_beam": SystemEntry(ball_and_beam, ball_and_beam_initial,
                                 "ball on a beam (Hauser–Sastry–Kokotović), torque input, "
                                 "noise on p"),
    "agents_ring": SystemEntry(agents_ring, agents_ring_initial,
                               "N agents on a ring, matrix-free J, R, Σ (paper §4.3)"),
    "stochastic_rotation": SystemEntry(stochastic_rotation, lambda **_: jnp.array([1.0, 0.0]),
                                       "dX = JX dt + cJX∘dW, coisotropic multiplicative noise"),
    "van_der_pol": SystemEntry(van_der_pol, lambda **_: jnp.array([2.0, 0.0]),
                               "q̈ − μ(1 − q²)q̇ + q = σẆ, limit cycle (not passive)"),
}
# constrained (DAE) systems: integrate with the constrained schemes or .reduce() them
REGISTRY.update({
    "cartesian_pendulum": SystemEntry(
        cartesian_pendulum, cartesian_pendulum_initial,
        "pendulum in Cartesian (q, p) ∈ R⁴, rod |q| = ℓ by a multiplier (constrained)"),
    "series_rlc": SystemEntry(series_rlc, lambda **_: jnp.array([1.0, 0.0]),
                              "series RLC netlist + Kirchhoff laws, Johnson noise (constrained)"),
    "rc_ladder": SystemEntry(rc_ladder, lambda N=10, **_: jnp.zeros((int(N),)),
                             "noisy RC ladder, N capacitors, equipartition (constrained)"),
})


def _entry(name: str) -> SystemEntry:
    if name not in REGISTRY:
        raise ValueError(f"unknown system {name!r}; expected one of {sorted(REGISTRY)}")
    return REGISTRY[name]


def parameters(name: str) -> dict:
    """The parameters of a reference system with their defaults."""
    sig = inspect.signature(_entry(name).build)
    return {k: p.default for k, p in sig.parameters.items()}


def _check_params(name: str, params: dict) -> None:
    known = parameters(name)
    unknown = sorted(set(params) - set(known))
    if unknown:
        raise ValueError(
            f"unknown parameter(s) {unknown} for system {name!r}; expected some of {sorted(known)}"
        )


def get(name: str, **params):
    """Build the reference system ``name`` with ``params`` (clear errors for an
    unknown name or parameter)."""
    entry = _entry(name)
    _check_params(name, params)
    return entry.build(**params)


def initial_state(name: str, **params):
    """A default initial state for the reference system ``name``."""
    _check_params(name, params)
    return _entry(name).initial_state(**params)


__all__ = [
    "REGISTRY", "agents_ring", "agents_ring_initial", "arm_geometry", "ball_and_beam",
    "ball_and_beam_initial", "duffing", "get",
    "initial_state", "mass_spring", "parameters", "pendulum", "robot_arm", "stochastic_rotation",
    "van_der_pol",
]
__all__ += ["Circuit", "cartesian_pendulum", "cartesian_pendulum_initial", "rc_ladder",
            "series_rlc", "series_rlc_explicit"]
__all__ += ["mass", "spring"]  # components for interconnections (not in REGISTRY)
