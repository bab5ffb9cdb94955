"""The stochastic port-Hamiltonian system (SPHS) as an immutable Equinox module.

Itô form (paper eq. ``new``, ``eq:phs_drift``)::

    dX = [ (J(X) − R(X)) ∇H(X) + G(X) u ] dt + Σ(X) dW
    y  = G(X)ᵀ ∇H(X),        z = Σ(X)ᵀ ∇H(X)

with ``J = −Jᵀ`` and ``R = Rᵀ ⪰ 0``. The same object can carry a Stratonovich
noise (``convention="stratonovich"``), a structure driver ``Z = t + ε_S W^S``
and control drivers ``Z^C_i = t + ε_C W^{C,i}`` (paper eq. ``lcsphs``), both
always Stratonovich, and a correlation matrix ``C`` between all Brownian
columns ``B(x) = [ε_S V_S, ε_C G diag(u), Σ]``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jaxtyping import Array, Float

from .calculus import drift_correction

Matrix = Any  # array, lineax operator, or a callable x -> either
Convention = Literal["ito", "stratonovich"]


def canonical_J(d: int) -> Float[Array, "2d 2d"]:
    """Canonical symplectic matrix ``[[0, I], [−I, 0]]`` for ``x = (q, p) ∈ R^{2d}``."""
    eye = jnp.eye(d)
    zero = jnp.zeros((d, d))
    return jnp.block([[zero, eye], [-eye, zero]])


def matvec(M, v):
    """``M v`` for a dense matrix or a lineax operator (never materialised)."""
    if isinstance(M, lx.AbstractLinearOperator):
        return M.mv(v)
    return M @ v


def rmatvec(M, v):
    """``Mᵀ v`` for a dense matrix or a lineax operator."""
    if isinstance(M, lx.AbstractLinearOperator):
        return M.transpose().mv(v)
    return M.T @ v


def as_dense(M) -> Array:
    """Materialise a dense matrix or a lineax operator."""
    if isinstance(M, lx.AbstractLinearOperator):
        return M.as_matrix()
    return jnp.asarray(M)


def operator_shape(M) -> tuple[int, int]:
    if isinstance(M, lx.AbstractLinearOperator):
        return (M.out_size(), M.in_size())
    return tuple(jnp.shape(M))  # type: ignore[return-value]


def _is_constant(M) -> bool:
    return M is None or not callable(M) or isinstance(M, lx.AbstractLinearOperator)


def _evaluate(M, x):
    """Evaluate a structure field at ``x``: arrays/operators are constant."""
    if M is None:
        return None
    if _is_constant(M):
        return M
    return M(x)


def _to_field(M):
    if M is None or isinstance(M, lx.AbstractLinearOperator) or callable(M):
        return M
    return jnp.asarray(M, dtype=float)


class PHS(eqx.Module):
    """A stochastic port-Hamiltonian system.

    Parameters
    ----------
    hamiltonian:
        ``H: R^n -> R``, any JAX-traceable function (or Equinox module).
    J, R, G, noise:
        Interconnection (skew), dissipation (symmetric PSD), input port
        ``(n, m_u)`` and noise ``Σ`` ``(n, m)``: each an array, a callable
        ``x -> array``, or a ``lineax`` linear operator (for large sparse
        structure, e.g. :func:`sphnn.systems.agents_ring`).
    convention:
        How ``Σ dW`` is read: ``"ito"`` or ``"stratonovich"``.
    structure_noise, control_noise:
        ``ε_S`` and ``ε_C`` of the drivers ``t + ε W`` (always Stratonovich).
    correlation:
        ``C`` with ``d⟨W^k, W^l⟩ = C_kl dt`` over all Brownian columns in the
        order ``[structure, controls, noise]``; identity by default.
    control:
        Default input ``u(t, x)`` entering through ``G`` (e.g. a forcing),
        used when a simulation is given no control of its own.
    extra_drift:
        A drift term ``x -> a(x)`` outside the ``(J − R)∇H`` form, written in
        the system's own convention. It appears when a system is converted
        between Itô and Stratonovich (:meth:`to_ito`, :meth:`to_stratonovich`).
    state_dim:
        Needed only when ``J`` is a callable.
    parts:
        ``{name: (start, stop)}`` state slices of the subsystems of an
        interconnection (:func:`sphnn.interconnect`); simulated trajectories
        carry it as ``meta["parts"]`` for ``traj.part(name)``.
    validate:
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
        parts: tuple = (),
        validate: bool | int | Array = True,
        probe: Array | None = None,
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
        self.J = _to_field(J)
        self.R = _to_field(R)
        self.G = _to_field(G)
        self.noise = _to_field(noise)
        self.convention = convention
        self.structure_noise = float(structure_noise)
        self.control_noise = float(control_noise)
        self.control = control
        self.extra_drift = extra_drift
        self.name = name
        self.params = tuple(sorted((params or {}).items()))
        self.parts = tuple((str(k), (int(a), int(b))) for k, (a, b) in dict(parts).items())

        if _is_constant(self.J):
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
        x = _probe_state(n) if probe is None else jnp.asarray(probe, dtype=float)

        self.input_dim = _columns("G", _evaluate(self.G, x), n)
        self.base_noise_dim = _columns("noise", _evaluate(self.noise, x), n)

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
            _check_correlation(C)
            self.correlation = C

        if not _is_traced(x, self):
            states = _validation_states(validate, x, n)
            if states is not None:
                self.validate(states)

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
            or (self.control_noise and not _is_constant(self.G))
            or not _is_constant(self.noise)
        )

    # ---------------------------------------------------------- evaluations
    def J_at(self, x):
        return _evaluate(self.J, x)

    def R_at(self, x):
        return _evaluate(self.R, x)

    def G_at(self, x):
        return _evaluate(self.G, x)

    def noise_at(self, x):
        return _evaluate(self.noise, x)

    def grad_H(self, x: Float[Array, " n"]) -> Float[Array, " n"]:
        """``∇H(x)``."""
        return jax.grad(self.hamiltonian)(x)

    def default_input(self, t, x) -> Float[Array, " m_u"]:
        """The system's own input ``u(t, x)`` (zero without a default control)."""
        if self.control is None:
            return jnp.zeros((self.input_dim,), dtype=jnp.result_type(x))
        return jnp.reshape(jnp.asarray(self.control(t, x), dtype=jnp.result_type(x)),
                           (self.input_dim,))

    def structure_field(self, x: Float[Array, " n"]) -> Float[Array, " n"]:
        """``V_S(x) = (J(x) − R(x)) ∇H(x)``."""
        e = self.grad_H(x)
        f = matvec(self.J_at(x), e)
        Rx = self.R_at(x)
        if Rx is not None:
            f = f - matvec(Rx, e)
        return f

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
        systems (:class:`sphnn.structured.SeparablePHS`) fuse it."""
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
    def _replace(self, **changes) -> PHS:
        fields = dict(
            hamiltonian=self.hamiltonian, J=self.J, R=self.R, G=self.G, noise=self.noise,
            convention=self.convention, structure_noise=self.structure_noise,
            control_noise=self.control_noise, correlation=self.correlation,
            control=self.control, extra_drift=self.extra_drift, state_dim=self.state_dim,
            name=self.name, params=dict(self.params), parts=self.parts, validate=False,
        )
        fields.update(changes)
        return PHS(**fields)

    def _shifted(self, sign: float, mask: np.ndarray, convention: Convention) -> PHS:
        if self.base_noise_dim == 0 or _is_constant(self.noise) or self.convention == convention:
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

    def to_ito(self) -> PHS:
        """The same SDE with ``Σ`` read in the Itô sense: the correction
        ``½ Σ_{k∈Σ} Σ_l C_kl (D Σ_k) B_l`` moves into the drift."""
        mask = np.zeros(self.noise_dim, bool)
        mask[self.noise_dim - self.base_noise_dim :] = True
        return self._shifted(+1.0, mask, "ito")

    def to_stratonovich(self) -> PHS:
        """The same SDE with ``Σ`` read in the Stratonovich sense."""
        mask = np.zeros(self.noise_dim, bool)
        mask[self.noise_dim - self.base_noise_dim :] = True
        return self._shifted(-1.0, mask, "stratonovich")

    def noise_free(self) -> PHS:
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
    def validate(self, xs: Float[Array, "k n"] | None = None, *, rtol: float | None = None) -> PHS:
        """Check the structure at the states ``xs`` (``(k, n)`` or ``(n,)``).

        Raises a ``ValueError`` naming the field, the state and the size of the
        violation: J not skew, R not symmetric PSD, wrong shapes of G and Σ,
        non-finite values. Returns ``self`` so that it chains.
        """
        n = self.state_dim
        xs = _probe_state(n)[None] if xs is None else jnp.atleast_2d(jnp.asarray(xs, float))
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
            _finite("hamiltonian", H, x)
            _finite("grad_H", self.grad_H(x), x)
            _check_square("J", self.J_at(x), n, x)
            _check_skew(self.J_at(x), x, tol)
            if self.R is not None:
                _check_square("R", self.R_at(x), n, x)
                _check_psd(self.R_at(x), x, tol)
            if self.G is not None:
                _check_rows("G", self.G_at(x), n, x, self.input_dim)
            if self.noise is not None:
                _check_rows("noise", self.noise_at(x), n, x, self.base_noise_dim)
        return self


# ---------------------------------------------------------------- checking
def _validation_states(validate, x, n):
    """The states ``PHS(validate=...)`` checks: ``None``, the probe, ``k`` samples
    around it (fixed seed) or given states."""
    if validate is None or validate is False:
        return None
    if validate is True:
        return x[None]
    if isinstance(validate, int | np.integer):
        k = int(validate)
        if k < 1:
            raise ValueError(f"validate must be True, False, a number of states ≥ 1 or an "
                             f"array (k, {n}) of states, got {validate}")
        rng = np.random.default_rng(2)
        scales = np.array([0.3, 1.0, 3.0, 10.0])[np.arange(k) % 4][:, None]
        samples = np.asarray(x)[None] + scales * rng.standard_normal((k, n))
        return jnp.concatenate([x[None], jnp.asarray(samples, x.dtype)])[:k]
    states = jnp.asarray(validate, dtype=float)
    if states.ndim != 2 or states.shape[1] != n:
        raise ValueError(f"validate: states must have shape (k, {n}), got {states.shape}")
    return states


def _probe_state(n: int) -> Array:
    # A fixed, generic state: zeros would make ∇H vanish for most systems.
    return 0.3 * jnp.asarray(np.random.default_rng(0).standard_normal(n))


def _columns(field, M, n) -> int:
    # A vector (n,) for G or Σ is a common slip; name it instead of an IndexError.
    if M is None:
        return 0
    shape = operator_shape(M)
    if len(shape) != 2:
        raise ValueError(f"{field} must be an ({n}, m) matrix (state_dim rows), got shape {shape}")
    return int(shape[1])


def _is_traced(x, tree) -> bool:
    leaves = jax.tree_util.tree_leaves(eqx.filter(tree, eqx.is_array))
    return any(isinstance(leaf, jax.core.Tracer) for leaf in [x, *leaves])


def _fmt(x) -> str:
    x = np.asarray(x)
    if x.size > 6:
        return f"[{', '.join(f'{v:.3g}' for v in x[:6])}, ...] (n={x.size})"
    return "[" + ", ".join(f"{v:.3g}" for v in x) + "]"


def _finite(field, value, x):
    if isinstance(value, lx.AbstractLinearOperator):
        return
    if not bool(jnp.all(jnp.isfinite(jnp.asarray(value)))):
        raise ValueError(f"{field} is not finite at x = {_fmt(x)}")


def _check_square(field, M, n, x):
    shape = operator_shape(M)
    if shape != (n, n):
        raise ValueError(f"{field} must have shape ({n}, {n}), got {shape} at x = {_fmt(x)}")
    _finite(field, M, x)


def _check_rows(field, M, n, x, cols):
    shape = operator_shape(M)
    if len(shape) != 2 or shape[0] != n or shape[1] != cols:
        raise ValueError(
            f"{field} must have shape ({n}, {cols}) (state_dim rows), got {shape} at x = {_fmt(x)}"
        )
    _finite(field, M, x)


_DENSE_LIMIT = 512  # above this, structure is checked with random probes


def _quadratic_forms(M, n, k=8):
    """Random forms ``(uᵀMv, vᵀMu, vᵀMv/|v|², |u||v|)`` for large operators
    (``vᵀMv/|v|²`` is a Rayleigh quotient, ≥ λ_min: a negative one proves M not PSD)."""
    rng = np.random.default_rng(1)
    U = jnp.asarray(rng.standard_normal((k, n)))
    V = jnp.asarray(rng.standard_normal((k, n)))
    MV = jax.vmap(lambda v: matvec(M, v))(V)
    MU = jax.vmap(lambda u: matvec(M, u))(U)
    return (jnp.sum(U * MV, 1), jnp.sum(V * MU, 1), jnp.sum(V * MV, 1) / jnp.sum(V * V, 1),
            jnp.linalg.norm(U, axis=1) * jnp.linalg.norm(V, axis=1), MV)


def _check_skew(J, x, tol):
    n = operator_shape(J)[0]
    if n <= _DENSE_LIMIT:
        A = as_dense(J)
        violation = float(jnp.max(jnp.abs(A + A.T)))
        scale = max(1.0, float(jnp.max(jnp.abs(A))))
    else:
        uMv, vMu, _, norms, MV = _quadratic_forms(J, n)
        violation = float(jnp.max(jnp.abs(uMv + vMu) / norms))
        scale = max(1.0, float(jnp.max(jnp.abs(MV))))
    if violation > tol * scale:
        raise ValueError(
            f"J must be skew-symmetric (J = -Jᵀ): max|J + Jᵀ| = {violation:.3g} at x = {_fmt(x)}"
        )


def _check_psd(R, x, tol):
    n = operator_shape(R)[0]
    if n <= _DENSE_LIMIT:
        A = as_dense(R)
        asym = float(jnp.max(jnp.abs(A - A.T)))
        scale = max(1.0, float(jnp.max(jnp.abs(A))))
        min_eig = float(jnp.min(jnp.linalg.eigvalsh(0.5 * (A + A.T)))) if n else 0.0
    else:
        uMv, vMu, rayleigh, norms, MV = _quadratic_forms(R, n)
        asym = float(jnp.max(jnp.abs(uMv - vMu) / norms))
        scale = max(1.0, float(jnp.max(jnp.abs(MV))))
        min_eig = float(jnp.min(rayleigh))  # ≥ λ_min: a necessary check
    if asym > tol * scale:
        raise ValueError(
            f"R must be symmetric: max|R − Rᵀ| = {asym:.3g} at x = {_fmt(x)}"
        )
    if min_eig < -tol * scale:
        raise ValueError(
            f"R must be positive semi-definite: min eigenvalue {min_eig:.3g} at x = {_fmt(x)}"
        )


def _check_correlation(C):
    asym = float(jnp.max(jnp.abs(C - C.T))) if C.size else 0.0
    if asym > 1e-10:
        raise ValueError(f"correlation must be symmetric: max|C − Cᵀ| = {asym:.3g}")
    if C.size:
        min_eig = float(jnp.min(jnp.linalg.eigvalsh(C)))
        if min_eig < -1e-10:
            raise ValueError(
                f"correlation must be positive semi-definite: min eigenvalue {min_eig:.3g}"
            )
