"""Sampled-data (digital) control, the hybrid continuous/discrete interconnection of
arXiv:2509.06674, §1.2: the energy the sampling adds or removes.

With a zero-order hold of period ``Δ`` (``solve(..., control=β, control_period=Δ)``)
the applied input is ``u_k = β(t_k, X_{t_k})`` on ``[t_k, t_k + Δ)``. For a storage ``V``
(``H``, or ``H_d`` of an IDA design), Itô's formula splits the supply
``∫ ∇VᵀG u_held dt`` of the held input into what the continuous-time law would supply
and the rest,

    ∫ ∇V(X_t)ᵀ G(X_t) (u_held(t) − β(t, X_t)) dt,

the energy the sampling adds (``> 0``) or removes (``< 0``) compared with the
continuous design. It is zero for ``Δ → 0`` and grows with ``Δ``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float


def sampling_energy(system, traj, ctrl: Callable, V: Callable | None = None
                    ) -> Float[Array, "P T"]:
    """Cumulative ``∫ ∇VᵀG(u_held − β) dt`` per path and saved time (module docstring),
    by left-point sums over the saved intervals of ``traj`` (a
    [`sphnn.Trajectory`][sphnn.Trajectory] or [`sphnn.Solution`][sphnn.Solution] whose ``u`` is the
    held input; save every step for a fine sum). ``V`` defaults to ``system.hamiltonian``."""
    V = system.hamiltonian if V is None else V
    if traj.u is None:
        raise ValueError("sampling_energy: the trajectory carries no input u")
    t = jnp.asarray(traj.t)
    x = jnp.asarray(traj.x)
    u = jnp.asarray(traj.u, x.dtype)

    def one(tk, xk, uk):
        y = system.G_at(xk).T @ jax.grad(V)(xk)
        return jnp.vdot(y, uk - jnp.reshape(ctrl(tk, xk), uk.shape))

    per = jax.vmap(jax.vmap(one, in_axes=(0, 0, 0)), in_axes=(None, 0, 0))(t, x, u)
    inc = per[:, :-1] * jnp.diff(t)[None, :]
    zero = jnp.zeros((x.shape[0], 1), x.dtype)
    return jnp.concatenate([zero, jnp.cumsum(inc, axis=1)], axis=1)
