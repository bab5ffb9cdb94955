"""Control of stochastic port-Hamiltonian systems (arXiv:2509.06674, §6).

Controllers are Equinox modules called as ``u = ctrl(t, x)`` (usable as
``simulate(..., control=ctrl)`` and ``solve(..., control=ctrl)``): damping injection,
IDA-PBC energy shaping with its matching condition, the stochastic compensation ``μ``
of ``u = −K(x) + μ(x)``, the LQR baseline, the neural gradient-field controller
(Colonius–Grüne, adapted to SPHS). [`closed_loop`][sphnn.control.closed_loop] gives the loop back as
an SPHS; [`lyapunov_check`][sphnn.control.lyapunov_check] verifies ``LV ≤ −cV + d`` and ``E V(X_t) ≤
e^{−ct}E V(X_0) + d/c``.
"""

from __future__ import annotations

from .closed_loop import closed_loop, storage
from .compensation import StochasticCompensation, noise_injection, stochastic_compensation
from .feedback import Controller, DampingInjection, LinearFeedback, Sum, damping_injection
from .ida import EnergyShaping, MatchingError, energy_shaping, potential_shaping
from .lqr import linearise, lqr, quadratic_lyapunov
from .lyapunov import LyapunovReport, fit_decrease, lyapunov_check
from .sampled import sampling_energy

__all__ = [
    "Controller", "DampingInjection", "EnergyShaping", "LinearFeedback", "LyapunovReport",
    "MatchingError", "StochasticCompensation", "Sum", "closed_loop", "damping_injection",
    "energy_shaping", "fit_decrease", "linearise", "lqr", "lyapunov_check", "noise_injection",
    "potential_shaping", "quadratic_lyapunov", "sampling_energy", "stochastic_compensation",
    "storage",
]
