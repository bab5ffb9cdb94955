"""Structured fast path: separable Hamiltonians on a split state.

Large port-Hamiltonian networks (mass–spring chains, agents on a ring, discretised
wave equations) are mostly *separable* with constant block structure: with the
state split ``x = (q, p)``, ``q ∈ R^{d_q}``, ``p ∈ R^{d_p}``::

    H(x) = V(q) + T(p)
    J = [[0, D], [−Dᵀ, 0]],   R = [[0, 0], [0, R_p]],   G = [0; G_p],   Σ = [0; Σ_p]

(the port-Hamiltonian form of arXiv:2509.06674, eq. (49), with the
canonical coupling of positions and momenta). [`SeparablePHS`][sphnn.structured.SeparablePHS] is an
explicit SPHS ([`AbstractExplicitPHS`][sphnn.structure.AbstractExplicitPHS]) with the fields of
the [`sphnn.PHS`][sphnn.PHS] it builds — every field (``J``, ``R``, ``G``, ``noise``) is still a
``lineax`` operator and every public method returns the same numbers — whose hot
methods (``grad_H``, ``structure_field``, ``declared_drift``, ``drift``,
``noise_increment``) work on the two halves directly::

    ∇H = (∇V(q), ∇T(p))
    (J − R)∇H = (D ∇T(p),  −Dᵀ∇V(q) − R_p ∇T(p))
    Σ ΔW = (0, Σ_p ΔW)

so no operator slices and reassembles the full state, no zero block is
materialised or multiplied, an analytic gradient is used where the part gives one
(``grad_V``, ``grad_T``), and XLA fuses the whole drift into one pass over memory.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
from jaxtyping import Array

from .structure import PHS, AbstractExplicitPHS, Convention, Matrix, adopt


class SeparablePHS(AbstractExplicitPHS):
    """An explicit SPHS with ``H = V(q) + T(p)`` and the block structure of
    the module docstring (constant blocks, given as matrix-free maps). Final:
    it composes the general form (it builds a [`sphnn.PHS`][sphnn.PHS] and takes
    its validated fields) and overrides the hot methods.

    **Parameters**

    - `V`, `T`:
      Potential ``V: R^{d_q} → R`` and kinetic energy ``T: R^{d_p} → R``.
    - `D`, `D_T`:
      ``p``-space → ``q``-space coupling ``v ↦ D v`` and its transpose
      ``w ↦ Dᵀ w`` (the caller guarantees they are transposes: checked by
      [`sphnn.PHS.validate`][sphnn.PHS.validate] through the skewness of ``J``).
    - `d_q`, `d_p`:
      Sizes of the two halves.
    - `R_p`:
      Dissipation on the momenta, ``v ↦ R_p v`` (symmetric PSD), or ``None``.
    - `G_p`, `input_dim`:
      Input map ``u ↦ G_p u`` into the momenta and the number of inputs.
    - `noise_p`, `noise_dim`:
      Noise map ``w ↦ Σ_p w`` into the momenta (additive) and its columns.
    - `grad_V`, `grad_T`:
      Analytic gradients (default: autodiff of ``V`` and ``T``).
    - `**kwargs`:
      Passed to [`sphnn.PHS`][sphnn.PHS] (``name``, ``params``, ``validate``, ...).
    """

    # the fields of sphnn.PHS (taken from the one built in __init__)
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
    parts: tuple = eqx.field(static=True)
    # the fast path's own
    V: Callable
    T: Callable
    D_mv: Callable
    DT_mv: Callable
    Rp_mv: Callable | None
    Gp_mv: Callable | None
    noisep_mv: Callable | None
    gradV: Callable
    gradT: Callable
    d_q: int = eqx.field(static=True)
    d_p: int = eqx.field(static=True)

    def __init__(self, V: Callable, T: Callable, D: Callable, D_T: Callable, d_q: int,
                 d_p: int, *, R_p: Callable | None = None, G_p: Callable | None = None,
                 input_dim: int = 0, noise_p: Callable | None = None, noise_dim: int = 0,
                 grad_V: Callable | None = None, grad_T: Callable | None = None, **kwargs):
        for name, f in (("V", V), ("T", T), ("D", D), ("D_T", D_T)):
            if not callable(f):
                raise ValueError(f"SeparablePHS: {name} must be a callable, got "
                                 f"{type(f).__name__}")
        if G_p is not None and input_dim < 1:
            raise ValueError(f"SeparablePHS: G_p given, so input_dim must be ≥ 1, got "
                             f"{input_dim}")
        if noise_p is not None and noise_dim < 1:
            raise ValueError(f"SeparablePHS: noise_p given, so noise_dim must be ≥ 1, got "
                             f"{noise_dim}")
        self.V, self.T = V, T
        self.D_mv, self.DT_mv, self.Rp_mv = D, D_T, R_p
        self.Gp_mv = G_p
        self.noisep_mv = noise_p
        self.gradV = jax.grad(V) if grad_V is None else grad_V
        self.gradT = jax.grad(T) if grad_T is None else grad_T
        self.d_q, self.d_p = int(d_q), int(d_p)
        dq = self.d_q
        dtype = jnp.zeros(()).dtype
        state = jax.ShapeDtypeStruct((dq + self.d_p,), dtype)

        def J_full(z):
            return jnp.concatenate([D(z[dq:]), -D_T(z[:dq])])

        def lift(f):
            return lambda w: jnp.concatenate([jnp.zeros((dq,), jnp.result_type(w)), f(w)])

        J = lx.FunctionLinearOperator(J_full, state)
        R = None
        if R_p is not None:
            R = lx.FunctionLinearOperator(lambda z: jnp.concatenate(
                [jnp.zeros_like(z[:dq]), R_p(z[dq:])]), state,
                (lx.symmetric_tag, lx.positive_semidefinite_tag))
        G = None if G_p is None else lx.FunctionLinearOperator(
            lift(G_p), jax.ShapeDtypeStruct((int(input_dim),), dtype))
        S = None if noise_p is None else lx.FunctionLinearOperator(
            lift(noise_p), jax.ShapeDtypeStruct((int(noise_dim),), dtype))
        adopt(self, PHS(_SeparableH(V, T, dq), J, R=R, G=G, noise=S, **kwargs))

    # ------------------------------------------------------------ fast path
    def _split(self, x):
        return x[: self.d_q], x[self.d_q :]

    def _plain(self) -> bool:
        # Only the additive base noise Σ = [0; Σ_p] and no extra drift: the fused path.
        return not (self.structure_noise or self.control_noise or self.extra_drift is not None)

    def grad_H(self, x):
        """``∇H = (∇V(q), ∇T(p))``."""
        q, p = self._split(x)
        return jnp.concatenate([self.gradV(q), self.gradT(p)])

    def _halves(self, x):
        q, p = self._split(x)
        eq, ep = self.gradV(q), self.gradT(p)
        fq = self.D_mv(ep)
        fp = -self.DT_mv(eq)
        if self.Rp_mv is not None:
            fp = fp - self.Rp_mv(ep)
        return fq, fp

    def structure_field(self, x):
        """``(J − R)∇H = (D∇T, −Dᵀ∇V − R_p∇T)``, one concatenation."""
        return jnp.concatenate(self._halves(x))

    def declared_drift(self, t, x, u=None):
        """``(J − R)∇H + G u (+ extra drift)``, with ``G u = (0, G_p u)`` added to
        the momenta half before the halves are joined."""
        fq, fp = self._halves(x)
        if self.input_dim:
            fp = fp + self.Gp_mv(self.input_value(t, x, u))
        f = jnp.concatenate([fq, fp])
        if self.extra_drift is not None:
            f = f + self.extra_drift(x)
        return f

    def euler_step(self, t, x, h, dW, control):
        """``x + b h + Σ ΔW`` computed on the halves and joined once:
        ``(q + h D∇T,  p + h(−Dᵀ∇V − R_p∇T + G_p u) + Σ_p ΔW)``."""
        if not self._plain():
            return super().euler_step(t, x, h, dW, control)
        q, p = self._split(x)
        fq, fp = self._halves(x)
        if self.input_dim:
            fp = fp + self.Gp_mv(self.input_value(t, x, control))
        p_next = p + fp * h
        if self.noisep_mv is not None:
            p_next = p_next + self.noisep_mv(dW)
        return jnp.concatenate([q + fq * h, p_next])

    def noise_increment(self, t, x, dW, u=None):
        """``Σ ΔW = (0, Σ_p ΔW)``."""
        if not self._plain() or self.noisep_mv is None:
            return super().noise_increment(t, x, dW, u)
        # An in-place update, not a concatenation: XLA would fuse the increments'
        # generation (threefry, erf⁻¹) into the padded full-state consumer, whose
        # branchy loop is not vectorised (measured 2.5× the cost of a step).
        w = self.noisep_mv(dW)
        return jnp.zeros((self.d_q + self.d_p,), w.dtype).at[self.d_q :].set(w)

    def noise_free(self) -> AbstractExplicitPHS:
        """The ODE of the drift, still on the fast path (additive noise carries
        no Itô correction)."""
        if not self._plain():
            return super().noise_free()
        return SeparablePHS(self.V, self.T, self.D_mv, self.DT_mv, self.d_q, self.d_p,
                            R_p=self.Rp_mv, G_p=self.Gp_mv, input_dim=self.input_dim,
                            grad_V=self.gradV, grad_T=self.gradT, control=self.control,
                            name=self.name, params=dict(self.params), parts=dict(self.parts),
                            validate=False)



class _SeparableH(eqx.Module):
    """``H(x) = V(q) + T(p)`` (a module, so that parameters of V and T stay leaves)."""

    V: Callable
    T: Callable
    d_q: int = eqx.field(static=True)

    def __call__(self, x):
        return self.V(x[: self.d_q]) + self.T(x[self.d_q :])
