"""Energy shaping: interconnection and damping assignment (IDA-PBC).

For ``dx = [(J − R)∇H + G u] dt + Σ dW`` and a desired structure ``(H_d, J_d, R_d)``
the law (Ortega, van der Schaft, Maschke, Escobar 2002; arXiv:2509.06674, §6's
deterministic design ``K``)::

    u = (GᵀG)⁻¹ Gᵀ [(J_d − R_d)∇H_d − (J − R)∇H]

gives the closed-loop drift ``(J_d − R_d)∇H_d`` exactly when the matching condition

    G^⊥ [(J_d − R_d)∇H_d − (J − R)∇H] = 0      (G^⊥ G = 0, G^⊥ of full rank)

holds. [`energy_shaping`][sphnn.control.ida.energy_shaping] evaluates it at sampled states and
refuses a design that fails it. Potential shaping of a mechanical system (``H_d = H + φ(q)``,
``J_d = J``, ``R_d = R + G K_v Gᵀ``) is the common special case,
[`potential_shaping`][sphnn.control.ida.potential_shaping].
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..structure import as_dense
from .feedback import Controller, gain_matrix


class MatchingError(ValueError):
    """The matching condition of an IDA-PBC design fails."""


def _field_at(M, x, default):
    if M is None:
        return default
    return as_dense(M(x) if callable(M) else M)


class EnergyShaping(Controller):
    """The IDA-PBC law of the module docstring; ``H_d``, ``J_d``, ``R_d`` are kept
    for [`sphnn.control.closed_loop`][sphnn.control.closed_loop] (whose storage is then ``H_d``)."""

    system: eqx.Module
    H_d: Callable
    J_d: object
    R_d: object

    def J_d_at(self, x):
        return _field_at(self.J_d, x, as_dense(self.system.J_at(x)))

    def R_d_at(self, x):
        R = self.system.R_at(x)
        zero = jnp.zeros((x.shape[0], x.shape[0]), x.dtype)
        return _field_at(self.R_d, x, zero if R is None else as_dense(R))

    def target_minus_open(self, x) -> Float[Array, " n"]:
        """``w(x) = (J_d − R_d)∇H_d − (J − R)∇H``."""
        e_d = jax.grad(self.H_d)(x)
        return (self.J_d_at(x) - self.R_d_at(x)) @ e_d - self.system.structure_field(x)

    def __call__(self, t, x):
        G = as_dense(self.system.G_at(x))
        return jnp.linalg.solve(G.T @ G, G.T @ self.target_minus_open(x))

    def matching_residual(self, x) -> Float[Array, ""]:
        """``|G^⊥ w(x)|``: the part of ``w`` outside the range of ``G``."""
        G = as_dense(self.system.G_at(x))
        w = self.target_minus_open(x)
        return jnp.linalg.norm(w - G @ jnp.linalg.solve(G.T @ G, G.T @ w))


def _probe_states(n: int, states) -> Array:
    if states is not None:
        xs = jnp.atleast_2d(jnp.asarray(states, dtype=float))
        if xs.shape[-1] != n:
            raise ValueError(f"states must have {n} components, got shape {xs.shape}")
        return xs
    # A fixed probe set (not a random experiment): 64 states, scale 0.5.
    return 0.5 * jax.random.normal(jax.random.key(0), (64, n))


@eqx.filter_jit
def _matching_numbers(ctrl: EnergyShaping, xs):
    """Per state: the matching residual, the size of the terms, the relative skewness
    of ``J_d`` and the relative smallest eigenvalue of ``R_d``."""

    def one(x):
        Jd, Rd = ctrl.J_d_at(x), ctrl.R_d_at(x)
        scale = (jnp.linalg.norm(Jd @ jax.grad(ctrl.H_d)(x))
                 + jnp.linalg.norm(ctrl.system.structure_field(x)))
        skew = jnp.max(jnp.abs(Jd + Jd.T)) / jnp.maximum(1.0, jnp.max(jnp.abs(Jd)))
        lam = jnp.linalg.eigvalsh(0.5 * (Rd + Rd.T))[0] / jnp.maximum(1.0, jnp.max(jnp.abs(Rd)))
        return ctrl.matching_residual(x), scale, skew, lam

    return jax.vmap(one)(xs)


def energy_shaping(system, H_d: Callable, J_d=None, R_d=None, *, states=None,
                   rtol: float = 1e-6) -> EnergyShaping:
    """The IDA-PBC controller for ``(H_d, J_d, R_d)`` (``None``: the system's own
    ``J`` and ``R``). ``J_d``, ``R_d``: arrays or callables ``x -> (n, n)``.

    The matching condition is evaluated at ``states`` (``(k, n)``; default a fixed
    probe set); a residual above ``rtol`` times the size of the terms raises a
    [`MatchingError`][sphnn.control.ida.MatchingError] (a ``ValueError``) naming the largest
    residual and the state where it occurs. ``J_d`` must be skew and ``R_d`` symmetric PSD there.
    """
    if not system.input_dim:
        raise ValueError("energy_shaping: the system has no input port G")
    if not callable(H_d):
        raise ValueError(f"energy_shaping: H_d must be a callable x -> scalar, got "
                         f"{type(H_d).__name__}")
    ctrl = EnergyShaping(system, H_d, J_d, R_d)
    xs = _probe_states(system.state_dim, states)
    res, scale, skew, min_eig = (np.asarray(v) for v in _matching_numbers(ctrl, xs))
    worst = int(np.argmax(res / (1.0 + scale)))
    if not np.all(np.isfinite(res)):
        raise MatchingError("energy_shaping: the matching residual is not finite at "
                            f"x = {np.asarray(xs[int(np.argmax(~np.isfinite(res)))]).round(4)}")
    if res[worst] > rtol * (1.0 + scale[worst]):
        raise MatchingError(
            f"energy_shaping: the matching condition G^⊥[(J_d − R_d)∇H_d − (J − R)∇H] = 0 "
            f"fails: largest residual {res[worst]:.3g} at x = {np.asarray(xs[worst]).round(4)} "
            f"(state {worst} of {len(res)}); this H_d cannot be reached through G — shape "
            "only what the input acts on, or change J_d"
        )
    if skew.max() > 1e-8:
        raise ValueError("energy_shaping: J_d must be skew-symmetric")
    if min_eig.min() < -1e-8:
        raise ValueError("energy_shaping: R_d must be positive semi-definite")
    return ctrl


def potential_shaping(system, phi: Callable, damping=0.0, *, states=None) -> EnergyShaping:
    """Potential shaping of a mechanical SPHS ``x = (q, p)``: ``H_d = H + φ(q)``,
    ``J_d = J``, ``R_d = R + G K_v Gᵀ`` (``damping``: ``K_v ⪰ 0``, a number or an
    ``(m, m)`` matrix). With canonical ``J`` the law is
    ``u = −(GᵀG)⁻¹Gᵀ[(0, ∇φ) + G K_v Gᵀ∇H_d]``; the matching condition is that
    ``∇φ(q)`` lies in the range of the momentum rows of ``G`` (every degree of
    freedom that φ shapes must be actuated).

    Example (mass-spring, move the rest point to ``q*`` with stiffness ``k_d``):
    ``φ(q) = ½ k_d (q − q*)² − ½ k q²``.
    """
    n = system.state_dim
    if n % 2:
        raise ValueError(f"potential_shaping: x = (q, p) needs an even state_dim, got {n}")
    d = n // 2
    K_v = gain_matrix(damping, system.input_dim, "potential_shaping")

    def H_d(x):
        return system.hamiltonian(x) + phi(x[:d])

    def R_d(x):
        R = system.R_at(x)
        R = jnp.zeros((n, n), x.dtype) if R is None else as_dense(R)
        G = as_dense(system.G_at(x))
        return R + G @ K_v @ G.T

    return energy_shaping(system, H_d, None, R_d, states=states)
