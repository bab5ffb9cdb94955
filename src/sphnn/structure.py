"""The stochastic port-Hamiltonian system (SPHS) as an immutable Equinox module.

Itô form (paper eq. (33), (49))::

    dX = [ (J(X) − R(X)) ∇H(X) + G(X) u ] dt + Σ(X) dW
    y  = G(X)ᵀ ∇H(X),        z = Σ(X)ᵀ ∇H(X)

with ``J = −Jᵀ`` and ``R = Rᵀ ⪰ 0``. The same object can carry a Stratonovich
noise (``convention="stratonovich"``), a structure driver ``Z = t + ε_S W^S``
and control drivers ``Z^C_i = t + ε_C W^{C,i}`` (paper eq. (9)), both
always Stratonovich, and a correlation matrix ``C`` between all Brownian
columns ``B(x) = [ε_S V_S, ε_C G diag(u), Σ]``.
"""

# No ``from __future__ import annotations``: Equinox reads AbstractVar
# annotations as objects and refuses them as strings.

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

import equinox as eqx
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .base import AbstractPHS
from .calculus import drift_correction
from .checks import (
    check_correlation,
    check_finite,
    check_psd,
    check_rows,
    check_skew,
    check_square,
    column_count,
    is_traced,
    probe_state,
    validation_states,
)
from .operators import (  # noqa: F401  (re-exported: sphnn.structure.as_dense, …)
    as_dense,
    evaluate,
    is_constant,
    matvec,
    operator_shape,
    rmatvec,
    to_field,
)

Matrix = Any  # array, lineax operator, or a callable x -> either
Convention = Literal["ito", "stratonovich"]


def canonical_J(d: int) -> Float[Array, "n n"]:
    """Canonical symplectic matrix ``[[0, I], [−I, 0]]`` for ``x = (q, p) ∈ R^{2d}``."""
    eye = jnp.eye(d)
    zero = jnp.zeros((d, d))
    return jnp.block([[zero, eye], [-eye, zero]])


class AbstractExplicitPHS(AbstractPHS):
    """What every explicit SPHS offers, written once on its fields: the sizes,
    the drift in both conventions (paper eq. (33), (49)), the Euler step, the
    noise increment, the outputs, the conversions between conventions and the
    validation.

    Equinox's abstract/final pattern: the final classes hold the fields and
    build them, [`sphnn.PHS`][sphnn.PHS] (the general form) and the fast paths
    [`sphnn.structured.SeparablePHS`][sphnn.structured.SeparablePHS] and
    [`sphnn.structured_network.NetworkPHS`][sphnn.structured_network.NetworkPHS],
    which take the fields of a validated ``PHS`` ([`adopt`][sphnn.structure.adopt])
    and override the hot methods. Test "is an explicit SPHS" with
    ``isinstance(system, AbstractExplicitPHS)``."""

    convention: eqx.AbstractVar[Convention]
    structure_noise: eqx.AbstractVar[float]
    control_noise: eqx.AbstractVar[float]
    correlation: eqx.AbstractVar[Array | None]
    extra_drift: eqx.AbstractVar[Callable | None]
    base_noise_dim: eqx.AbstractVar[int]
    name: eqx.AbstractVar[str]
    params: eqx.AbstractVar[tuple]
    parts: eqx.AbstractVar[tuple]

    # ----------------------------------------------------------------- sizes
    @property
    def noise_dim(self) -> int:
        """Number of Brownian columns ``M`` of ``B = [ε_S V_S, ε_C G diag(u), Σ]``."""
        return (
            (1 if self.structure_noise else 0)
            + (self.input_dim if self.control_noise else 0)
            + self.base_noise_dim
        )

    @property
    def is_stochastic(self) -> bool:
        return self.noise_dim > 0

    @property
    def stratonovich_mask(self) -> np.ndarray:
        """Which Brownian columns are Stratonovich (drivers always; Σ by convention)."""
        strat = self.convention == "stratonovich"
        return np.array(
            [True] * (1 if self.structure_noise else 0)
            + [True] * (self.input_dim if self.control_noise else 0)
            + [strat] * self.base_noise_dim,
            dtype=bool,
        )

    @property
    def has_state_dependent_noise(self) -> bool:
        """False when every Brownian column is constant in ``x`` (no Itô correction)."""
        return bool(
            self.structure_noise
            or (self.control_noise and not is_constant(self.G))
            or not is_constant(self.noise)
        )

    # ---------------------------------------------------------- evaluations
    # J_at, R_at, G_at, noise_at, grad_H, default_input: see AbstractPHS

    def structure_field(self, x: Float[Array, " n"]) -> Float[Array, " n"]:
        """``V_S(x) = (J(x) − R(x)) ∇H(x)``."""
        e = self.grad_H(x)
        Jx, Rx = self.J_at(x), self.R_at(x)
        if Rx is None:
            return matvec(Jx, e)
        if not (isinstance(Jx, lx.AbstractLinearOperator)
                or isinstance(Rx, lx.AbstractLinearOperator)):
            return matvec(Jx - Rx, e)  # one product; a constant J − R is formed once
        return matvec(Jx, e) - matvec(Rx, e)

    def input_value(self, t, x, u=None) -> Float[Array, " m_u"]:
        """The input at ``(t, x)``: ``u`` itself, ``u(t, x)`` for a feedback, or
        the default input when ``u`` is ``None``."""
        if u is None:
            return self.default_input(t, x)
        return u(t, x) if callable(u) else u

    def declared_drift(self, t, x, u=None) -> Float[Array, " n"]:
        """The drift as written, ``(J − R)∇H + G u (+ extra drift)``, in the
        system's own convention (no correction). ``u``: an input value, a
        feedback ``u(t, x)`` or ``None`` (the default input)."""
        f = self.structure_field(x)
        if self.input_dim:
            f = f + matvec(self.G_at(x), self.input_value(t, x, u))
        if self.extra_drift is not None:
            f = f + self.extra_drift(x)
        return f

    def _needs_correction(self, u) -> bool:
        # A feedback makes the control columns ε_C G diag(u(x)) state-dependent.
        feedback = self.control_noise and self.input_dim and (
            callable(u) or (u is None and self.control is not None))
        return bool(self.has_state_dependent_noise or feedback)

    def drift(self, t, x: Float[Array, " n"], u=None) -> Float[Array, " n"]:
        """The Itô drift ``b(x)``: declared drift plus the Itô correction
        ``½ Σ_{k Strat} Σ_l C_kl (D B_k) B_l`` (the conversion theorem of
        arXiv:2509.06674). For a feedback ``u(t, x)`` (or ``None`` with a default control) the
        correction includes ``∂u/∂x`` in the control columns; for an input value
        it is held fixed (zero-order hold)."""
        f = self.declared_drift(t, x, u)
        if self.stratonovich_mask.any() and self._needs_correction(u):
            f = f + drift_correction(self, t, x, u, self.stratonovich_mask)
        return f

    def stratonovich_drift(self, t, x, u=None) -> Float[Array, " n"]:
        """The Stratonovich drift: declared drift minus the Itô-to-Stratonovich
        correction of the Itô-read columns."""
        f = self.declared_drift(t, x, u)
        ito = ~self.stratonovich_mask
        if ito.any() and self._needs_correction(u):
            f = f - drift_correction(self, t, x, u, ito)
        return f

    def euler_step(self, t, x, h, dW: Float[Array, " M"], control) -> Float[Array, " n"]:
        """``x + b(x) h + B(x) ΔW``, one Euler–Maruyama step (``control``: a
        feedback ``u(t, x)``, its ``∂u/∂x`` enters the Itô correction). Structured
        systems ([`sphnn.structured.SeparablePHS`][sphnn.structured.SeparablePHS]) fuse it."""
        return x + self.drift(t, x, control) * h + self.noise_increment(t, x, dW, control(t, x))

    def noise_increment(self, t, x, dW: Float[Array, " M"], u=None) -> Float[Array, " n"]:
        """``B(x) dW = ε_S V_S dW^S + ε_C G (u ⊙ dW^C) + Σ dW^N`` without forming B."""
        out = jnp.zeros_like(x)
        i = 0
        if self.structure_noise:
            out = out + self.structure_noise * self.structure_field(x) * dW[0]
            i = 1
        if self.control_noise and self.input_dim:
            dWc = dW[i : i + self.input_dim]
            out = out + self.control_noise * matvec(self.G_at(x),
                                                    self.input_value(t, x, u) * dWc)
            i += self.input_dim
        if self.base_noise_dim:
            out = out + matvec(self.noise_at(x), dW[i:])
        return out

    def diffusion(self, t, x: Float[Array, " n"], u=None):
        """All Brownian columns ``B(x) = [ε_S V_S, ε_C G diag(u), Σ]``, ``(n, M)``.

        With only ``Σ`` present the matrix or operator ``Σ(x)`` itself is returned
        (a lineax operator stays an operator)."""
        if not (self.structure_noise or self.control_noise):
            S = self.noise_at(x)
            return jnp.zeros((self.state_dim, 0)) if S is None else S
        cols = []
        if self.structure_noise:
            cols.append(self.structure_noise * self.structure_field(x)[:, None])
        if self.control_noise and self.input_dim:
            u = self.input_value(t, x, u)
            cols.append(self.control_noise * as_dense(self.G_at(x)) * u[None, :])
        if self.base_noise_dim:
            cols.append(as_dense(self.noise_at(x)))
        return jnp.concatenate(cols, axis=1)

    def output(self, t, x: Float[Array, " n"]) -> Float[Array, " m_u"]:
        """Power-conjugate output ``y = G(x)ᵀ ∇H(x)``."""
        if not self.input_dim:
            return jnp.zeros((0,), dtype=jnp.result_type(x))
        return rmatvec(self.G_at(x), self.grad_H(x))

    def noise_output(self, t, x) -> Float[Array, " m"]:
        """Noise-port output ``z = Σ(x)ᵀ ∇H(x)``."""
        if not self.base_noise_dim:
            return jnp.zeros((0,), dtype=jnp.result_type(x))
        return rmatvec(self.noise_at(x), self.grad_H(x))

    # ----------------------------------------------------------- conventions
    def _replace(self, **changes) -> "PHS":
        fields = dict(
            hamiltonian=self.hamiltonian, J=self.J, R=self.R, G=self.G, noise=self.noise,
            convention=self.convention, structure_noise=self.structure_noise,
            control_noise=self.control_noise, correlation=self.correlation,
            control=self.control, extra_drift=self.extra_drift, state_dim=self.state_dim,
            name=self.name, params=dict(self.params), parts=self.parts, validate=False,
        )
        fields.update(changes)
        return PHS(**fields)

    def _shifted(self, sign: float, mask: np.ndarray, convention: Convention) -> "PHS":
        if self.base_noise_dim == 0 or is_constant(self.noise) or self.convention == convention:
            return self._replace(convention=convention)
        if self.control_noise and self.input_dim and self.correlation is not None:
            # The moved correction would contain C_kl (DΣ_k)(ε_C G u)_l, a function
            # of the input, but extra_drift sees x only: refuse rather than freeze u.
            ctrl = slice(1 if self.structure_noise else 0,
                         (1 if self.structure_noise else 0) + self.input_dim)
            if bool(jnp.any(self.correlation[mask][:, ctrl] != 0)):
                raise ValueError(
                    "cannot convert: Σ is correlated with the control drivers, so the "
                    "Itô–Stratonovich correction depends on u; keep the system in its "
                    "convention (drift() already includes the correction)"
                )
        old, extra = self, self.extra_drift

        def new_extra(x):
            c = sign * drift_correction(old, 0.0, x, None, mask)
            return c if extra is None else extra(x) + c

        return self._replace(convention=convention, extra_drift=new_extra)

    def to_ito(self) -> "PHS":
        """The same SDE with ``Σ`` read in the Itô sense: the correction
        ``½ Σ_{k∈Σ} Σ_l C_kl (D Σ_k) B_l`` moves into the drift."""
        mask = np.zeros(self.noise_dim, bool)
        mask[self.noise_dim - self.base_noise_dim :] = True
        return self._shifted(+1.0, mask, "ito")

    def to_stratonovich(self) -> "PHS":
        """The same SDE with ``Σ`` read in the Stratonovich sense."""
        mask = np.zeros(self.noise_dim, bool)
        mask[self.noise_dim - self.base_noise_dim :] = True
        return self._shifted(-1.0, mask, "stratonovich")

    def noise_free(self) -> "AbstractExplicitPHS":
        """The ODE ``ẋ = b(x)`` of the Itô drift: every Brownian column removed,
        the Itô correction they carried kept as an extra drift (the noise-free
        flow of an SDE, e.g. of a learned model).

        Raises ``ValueError`` with control drivers (``ε_C > 0``): their
        correction depends on the input, which an extra drift ``a(x)`` cannot
        carry."""
        if not self.is_stochastic:
            return self
        if self.control_noise and self.input_dim:
            raise ValueError("noise_free: with control drivers (control_noise > 0) the Itô "
                             "correction depends on u; simulate the system instead")
        old, extra = self, self.extra_drift
        if old.has_state_dependent_noise and old.stratonovich_mask.any():
            def new_extra(x):
                c = drift_correction(old, 0.0, x, None, old.stratonovich_mask)
                return c if extra is None else extra(x) + c
        else:
            new_extra = extra
        return self._replace(noise=None, structure_noise=0.0, correlation=None,
                             convention="ito", extra_drift=new_extra)

    # ------------------------------------------------------------ validation
    # Not `Self`: the jaxtyping hook checks methods one by one, where beartype refuses it.
    def validate(self, xs: Float[ArrayLike, "k n"] | Float[ArrayLike, " n"] | None = None, *,
                 rtol: float | None = None) -> "AbstractExplicitPHS":
        """Check the structure at the states ``xs`` (``(k, n)`` or ``(n,)``).

        Raises a ``ValueError`` naming the field, the state and the size of the
        violation: J not skew, R not symmetric PSD, wrong shapes of G and Σ,
        non-finite values. Returns ``self`` so that it chains.
        """
        n = self.state_dim
        xs = probe_state(n)[None] if xs is None else jnp.atleast_2d(jnp.asarray(xs, float))
        if xs.shape[-1] != n:
            raise ValueError(f"validate: states must have {n} components, got shape {xs.shape}")
        tol = rtol if rtol is not None else (1e-8 if xs.dtype == jnp.float64 else 1e-4)
        for x in np.asarray(xs):
            x = jnp.asarray(x)
            H = self.hamiltonian(x)
            if jnp.shape(H) != ():
                raise ValueError(f"hamiltonian must return a scalar, got shape {jnp.shape(H)}")
            if not jnp.issubdtype(jnp.result_type(H), jnp.floating):
                raise ValueError(f"hamiltonian must return a real floating-point scalar (it "
                                 f"is differentiated), got dtype {jnp.result_type(H)}")
            check_finite("hamiltonian", H, x)
            check_finite("grad_H", self.grad_H(x), x)
            check_square("J", self.J_at(x), n, x)
            check_skew(self.J_at(x), x, tol)
            if self.R is not None:
                check_square("R", self.R_at(x), n, x)
                check_psd(self.R_at(x), x, tol)
            if self.G is not None:
                check_rows("G", self.G_at(x), n, x, self.input_dim)
            if self.noise is not None:
                check_rows("noise", self.noise_at(x), n, x, self.base_noise_dim)
        return self


class PHS(AbstractExplicitPHS):
    """A stochastic port-Hamiltonian system.

    **Parameters**

    - `hamiltonian`:
      ``H: R^n -> R``, any JAX-traceable function (or Equinox module).
    - `J`, `R`, `G`, `noise`:
      Interconnection (skew), dissipation (symmetric PSD), input port
      ``(n, m_u)`` and noise ``Σ`` ``(n, m)``: each an array, a callable
      ``x -> array``, or a ``lineax`` linear operator (for large sparse
      structure, e.g. [`sphnn.systems.agents_ring`][sphnn.systems.agents_ring]).
    - `convention`:
      How ``Σ dW`` is read: ``"ito"`` or ``"stratonovich"``.
    - `structure_noise`, `control_noise`:
      ``ε_S`` and ``ε_C`` of the drivers ``t + ε W`` (always Stratonovich).
    - `correlation`:
      ``C`` with ``d⟨W^k, W^l⟩ = C_kl dt`` over all Brownian columns in the
      order ``[structure, controls, noise]``; identity by default.
    - `control`:
      Default input ``u(t, x)`` entering through ``G`` (e.g. a forcing),
      used when a simulation is given no control of its own.
    - `extra_drift`:
      A drift term ``x -> a(x)`` outside the ``(J − R)∇H`` form, written in
      the system's own convention. It appears when a system is converted
      between Itô and Stratonovich (`to_ito`, `to_stratonovich`).
    - `state_dim`:
      Needed only when ``J`` is a callable.
    - `parts`:
      ``{name: (start, stop)}`` state slices of the subsystems of an
      interconnection ([`sphnn.interconnect`][sphnn.interconnect.interconnect]); simulated
      trajectories carry it as ``meta["parts"]`` for ``traj.part(name)``.
    - `validate`:
      Check the structure on construction (skipped under tracing): ``True``
      at one probe state; an integer ``k`` at ``k`` states sampled around
      the probe on the scales 0.3, 1, 3 and 10 (a ``J(x)`` that is skew only
      near the probe is caught); an array ``(k, n)`` at those states (e.g.
      visited states); ``False`` not at all.
    """

    hamiltonian: Callable
    J: Matrix
    R: Matrix
    G: Matrix
    noise: Matrix
    convention: Convention = eqx.field(static=True)
    structure_noise: float = eqx.field(static=True)
    control_noise: float = eqx.field(static=True)
    correlation: Array | None
    control: Callable | None
    extra_drift: Callable | None
    state_dim: int = eqx.field(static=True)
    input_dim: int = eqx.field(static=True)
    base_noise_dim: int = eqx.field(static=True)
    name: str = eqx.field(static=True)
    params: tuple = eqx.field(static=True)
    parts: tuple = eqx.field(static=True)  # ((name, (start, stop)), ...) of an interconnection

    def __init__(
        self,
        hamiltonian: Callable,
        J: Matrix,
        R: Matrix = None,
        G: Matrix = None,
        noise: Matrix = None,
        convention: Convention = "ito",
        structure_noise: float = 0.0,
        control_noise: float = 0.0,
        correlation=None,
        *,
        control: Callable | None = None,
        extra_drift: Callable | None = None,
        state_dim: int | None = None,
        name: str = "custom",
        params: dict | None = None,
        parts: Mapping[str, Sequence[int]] | tuple = (),  # {name: (start, stop)} or its items
        validate: bool | int | ArrayLike = True,
        probe: ArrayLike | None = None,
    ):
        if convention not in ("ito", "stratonovich"):
            raise ValueError(
                f"convention must be 'ito' or 'stratonovich', got {convention!r}"
            )
        if not callable(hamiltonian):
            raise ValueError(
                f"hamiltonian must be a callable x -> scalar, got {type(hamiltonian).__name__}"
            )
        self.hamiltonian = hamiltonian
        self.J = to_field(J)
        self.R = to_field(R)
        self.G = to_field(G)
        self.noise = to_field(noise)
        self.convention = convention
        self.structure_noise = float(structure_noise)
        self.control_noise = float(control_noise)
        self.control = control
        self.extra_drift = extra_drift
        self.name = name
        self.params = tuple(sorted((params or {}).items()))
        self.parts = tuple((str(k), (int(a), int(b))) for k, (a, b) in dict(parts).items())

        if is_constant(self.J):
            shape = operator_shape(self.J)
            if len(shape) != 2 or shape[0] != shape[1]:
                raise ValueError(f"J must be a square (n, n) matrix, got shape {shape}")
            n = shape[0]
            if state_dim is not None and state_dim != n:
                raise ValueError(f"state_dim={state_dim} but J has shape {shape}")
        elif state_dim is None:
            if probe is None:
                raise ValueError("J is a callable: pass state_dim (or a probe state)")
            n = int(jnp.shape(probe)[0])
        else:
            n = int(state_dim)
        self.state_dim = n
        x = probe_state(n) if probe is None else jnp.asarray(probe, dtype=float)

        self.input_dim = column_count("G", evaluate(self.G, x), n)
        self.base_noise_dim = column_count("noise", evaluate(self.noise, x), n)

        M = self.noise_dim
        if correlation is None:
            self.correlation = None
        else:
            C = jnp.asarray(correlation, dtype=float)
            if C.shape != (M, M):
                raise ValueError(
                    f"correlation must be ({M}, {M}) over the Brownian columns "
                    f"[structure, controls, noise], got shape {C.shape}"
                )
            check_correlation(C)
            self.correlation = C

        if not is_traced(x, self):
            states = validation_states(validate, x, n)
            if states is not None:
                self.validate(states)


def adopt(target: AbstractExplicitPHS, phs: AbstractExplicitPHS) -> None:
    """Set every field of [`PHS`][sphnn.structure.PHS] on ``target`` from the
    validated ``phs`` (call it in the ``__init__`` of a final fast-path class that
    declares those fields): the fast paths compose the general form rather than
    subclass it."""
    for f in dataclasses.fields(PHS):
        setattr(target, f.name, getattr(phs, f.name))


# ---------------------------------------------------------------- checking
