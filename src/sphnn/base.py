"""``AbstractPHS``: what every port-Hamiltonian system offers, explicit
([`sphnn.PHS`][sphnn.PHS]) or constrained
([`sphnn.constrained.ConstrainedPHS`][sphnn.constrained.ConstrainedPHS]).

Equinox's abstract/final pattern: the abstract base declares the fields
(``eqx.AbstractVar``) and implements what follows from them, the state-wise
evaluation of the structure fields ``J(x)``, ``R(x)``, ``G(x)``, ``Σ(x)``,
the gradient ``∇H(x)`` and the default input ``u(t, x)``; the concrete
classes are final and hold the fields.
"""

# No ``from __future__ import annotations`` here: Equinox reads AbstractVar
# annotations as objects and refuses them as strings.

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .operators import evaluate

__all__ = ["AbstractPHS", "ZeroInput"]

Matrix = Any  # array, lineax operator, or a callable x -> either


class AbstractPHS(eqx.Module):
    """The fields and evaluations shared by the explicit and the constrained
    port-Hamiltonian systems (see the module docstring)."""

    hamiltonian: eqx.AbstractVar[Callable]
    J: eqx.AbstractVar[Matrix]
    R: eqx.AbstractVar[Matrix]
    G: eqx.AbstractVar[Matrix]
    noise: eqx.AbstractVar[Matrix]
    control: eqx.AbstractVar[Callable | None]
    state_dim: eqx.AbstractVar[int]
    input_dim: eqx.AbstractVar[int]

    def J_at(self, x):
        """``J(x)``: the interconnection structure at ``x``."""
        return evaluate(self.J, x)

    def R_at(self, x):
        """``R(x)``: the dissipation at ``x`` (``None`` without one)."""
        return evaluate(self.R, x)

    def G_at(self, x):
        """``G(x)``: the input matrix at ``x`` (``None`` without inputs)."""
        return evaluate(self.G, x)

    def noise_at(self, x):
        """``Σ(x)``: the noise matrix at ``x`` (``None`` without noise)."""
        return evaluate(self.noise, x)

    def grad_H(self, x: Float[Array, " n"]) -> Float[Array, " n"]:
        """``∇H(x)``."""
        return jax.grad(self.hamiltonian)(x)

    def default_input(self, t, x) -> Float[Array, " m_u"]:
        """The system's own input ``u(t, x)`` (zero without a default control)."""
        if self.control is None:
            return jnp.zeros((self.input_dim,), dtype=jnp.result_type(x))
        return jnp.reshape(jnp.asarray(self.control(t, x), dtype=jnp.result_type(x)),
                           (self.input_dim,))


class ZeroInput(eqx.Module):
    """The input of a run without any control, ``u(t, x) = 0`` (``m`` inputs):
    a type of its own so that a scheme can leave out the supplied power
    ``yᵀu`` (a pass over the state per stage) where it is zero by construction."""

    m: int = eqx.field(static=True)

    def __call__(self, t, x) -> Float[Array, " m_u"]:
        return jnp.zeros((self.m,), dtype=jnp.result_type(x))
