"""sphnn: stochastic port-Hamiltonian systems and port-Hamiltonian neural networks.

The public surface is re-exported here.
"""

from __future__ import annotations

import jax

from .version import __version__  # noqa: F401  (sphnn.__version__)


def enable_x64(enabled: bool = True) -> None:
    """Switch JAX to float64 (tests of orders and conservation run in float64).

    Also honoured from the environment: ``JAX_ENABLE_X64=1``."""
    jax.config.update("jax_enable_x64", bool(enabled))


from . import calculus, schemes, systems  # noqa: E402
from .calculus import coisotropy_residual, generator, ito_correction  # noqa: E402
from .energy import Ledger, PassivityReport, check_passivity, energy_ledger  # noqa: E402
from .interconnect import (  # noqa: E402
    Coupling,
    DiracStructure,
    ImplicitDiracError,
    compose,
    damper,
    feedback,
    gyrator,
    interconnect,
    replicate,
)
from .simulate import SimulationError, simulate  # noqa: E402
from .solve import Solution, solve, solve_adaptive  # noqa: E402
from .structure import PHS, canonical_J  # noqa: E402
from .trajectory import Trajectory  # noqa: E402

__all__ = [
    "Ledger", "PassivityReport", "check_passivity", "energy_ledger",
    "Coupling", "DiracStructure", "ImplicitDiracError", "compose", "damper", "feedback", "gyrator",
    "interconnect", "replicate",
    "PHS", "SimulationError", "Solution", "Trajectory", "calculus", "canonical_J",
    "coisotropy_residual",
    "enable_x64", "generator", "ito_correction", "schemes", "simulate", "solve", "solve_adaptive",
    "systems",
]


def __getattr__(name: str):
    """``sphnn.nn`` (learning: models, losses, training) and ``sphnn.control``
    (controllers, Lyapunov checks, tuning) are imported on first use, so that
    ``import sphnn`` does not pay for Optax, SciPy, evosax and the networks."""
    if name in ("nn", "control"):
        import importlib

        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'sphnn' has no attribute {name!r}")
