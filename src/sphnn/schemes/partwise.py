"""Discrete interconnection of collocation-discretised parts (arXiv 2509.06674,
§1.2: discrete Dirac structures; Kotyczka & Lefèvre's discrete-time PHS,
Definition 3.5).

Each part ``i`` of an interconnection is discretised by the s-stage Gauss
method and the parts are joined at the *stages* by the power-preserving port
relation ``u_i = −Σ_j (K + D)_ij y_j + v_i`` evaluated at the stage efforts.
Solving all stage equations together is the Gauss method of the composite
(the coupling is linear and instantaneous in the stage variables), so the
composite path is the composite's Gauss path; what this scheme adds is the
**part-wise discrete energy balance**. With the stage increment ``K_{i,p}`` of
part ``p`` (its rows of the composite's), ``e_{p,i} = ∇H_p(X_{p,i})`` and
``g_{p,i}`` its noise increment::

    H_p(x_p') − H_p(x_p) = −h Σ_i b_i e_{p,i}ᵀR_p e_{p,i}         (dissipated[p])
                         + h Σ_i b_i y_{p,i}ᵀu_{p,i}              (port[p])
                         + Σ_i b_i e_{p,i}ᵀ g_{p,i}               (noise[p])
                         + defect_p

with ``h y_{p,i}ᵀu_{p,i} = e_{p,i}ᵀ(K_{p,i} − h(J_p − R_p)e_{p,i} − g_{p,i})``, the
power through the part's port (exact for quadratic ``H_p``: Gauss quadrature
integrates each part's ``∇H_p(x_p(τ))ᵀẋ_p(τ)``). The discrete interconnection is
power-preserving: ``Σ_p port[p] = h Σ_i b_i (y_iᵀv_i − y_iᵀD y_i)``, the external
supply minus the dampers, because ``yᵀKy = 0`` at every stage; so the
composite's discrete balance is the sum of the parts'.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from ..operators import inner, matvec
from .collocation import TABLEAUX, AbstractImplicitScheme, Gauss

__all__ = ["PartwiseGauss", "partwise"]


class PartwiseGauss(AbstractImplicitScheme):
    """The Gauss method of a composite that also reports each part's discrete
    energy balance (module docstring): ``aux`` holds the composite's
    ``dissipated``, ``supplied``, ``injected``, ``noise`` and, per part ``p``,
    ``stored[p]``, ``dissipated[p]``, ``port[p]`` and ``noise[p]``.

    ``parts``: ``((name, start, stop, part PHS), …)``; build it with
    [`partwise`][sphnn.schemes.partwise.partwise]. The composite must be Stratonovich or have
    additive noise (the stage field is the Stratonovich drift)."""

    parts: tuple = ()
    stages: int = eqx.field(default=1, static=True)
    names: tuple = eqx.field(default=(), static=True)
    slices: tuple = eqx.field(default=(), static=True)

    name: ClassVar[str] = "partwise_gauss"
    strong_order: ClassVar[float] = 0.5
    weak_order: ClassVar[float] = 1.0
    preserves: ClassVar[str] = ("the discrete energy balance of every part and of the "
                                "composite (exact for quadratic H)")

    def step(self, system, t, h, x, dW, control):
        b = jnp.asarray(TABLEAUX[self.stages][2], x.dtype)
        dtype = x.dtype
        gauss = Gauss(stages=self.stages, rtol=self.rtol, atol=self.atol,
                      max_steps=self.max_steps, linear_solver=self.linear_solver,
                      iteration=self.iteration)
        X, K, (U, _, Gs), converged = gauss.collocate(system, t, h, x, dW, control)
        x_next = x + b @ K
        aux = {}

        def composite_terms(Xi, ui, gi):
            e = system.grad_H(Xi)
            Rx = system.R_at(Xi)
            dis = -inner(e, matvec(Rx, e)) if Rx is not None else jnp.zeros((), dtype)
            sup = inner(system.output(0.0, Xi), ui) if system.input_dim else \
                jnp.zeros((), dtype)
            return dis, sup, inner(e, gi)

        dis, sup, noi = jax.vmap(composite_terms)(X, U, Gs)
        aux["dissipated"], aux["supplied"] = h * (b @ dis), h * (b @ sup)
        aux["noise"], aux["injected"] = b @ noi, jnp.zeros((), dtype)
        for name, (a, z_), part in zip(self.names, self.slices, self.parts, strict=True):
            def part_terms(Xi, Ki, gi, part=part, a=a, z_=z_):
                xp, kp, gp = Xi[a:z_], Ki[a:z_], gi[a:z_]
                e = part.grad_H(xp)
                Rx = part.R_at(xp)
                Re = matvec(Rx, e) if Rx is not None else jnp.zeros_like(e)
                own = h * (matvec(part.J_at(xp), e) - Re)
                return -inner(e, Re), inner(e, kp - own - gp), inner(e, gp)

            pd, pp, pn = jax.vmap(part_terms)(X, K, Gs)
            aux[f"stored[{name}]"] = part.hamiltonian(x_next[a:z_]) - part.hamiltonian(x[a:z_])
            aux[f"dissipated[{name}]"] = h * (b @ pd)
            aux[f"port[{name}]"] = b @ pp
            aux[f"noise[{name}]"] = b @ pn
        aux["converged"] = converged
        return x_next, aux


def partwise(composite, systems, stages: int = 1, **newton) -> PartwiseGauss:
    """A [`PartwiseGauss`][sphnn.schemes.partwise.PartwiseGauss] scheme for ``composite =
    interconnect(systems, …)`` (``systems`` the same ``{name: PHS}``; replicated groups are not
    split)."""
    slices = dict(composite.parts)
    names, sl, parts = [], [], []
    for name, part in dict(systems).items():
        if name not in slices:
            raise ValueError(f"part {name!r} is not a part of the composite; parts: "
                             f"{sorted(slices)}")
        if part.structure_noise or part.control_noise:
            raise ValueError(f"part {name!r} has drivers: its noise is not additive on its "
                             "own rows; the part-wise balance needs ε_S = ε_C = 0")
        names.append(name)
        sl.append(tuple(slices[name]))
        parts.append(part)
    if stages not in TABLEAUX:
        raise ValueError(f"Gauss collocation has 1, 2 or 3 stages, got {stages}")
    return PartwiseGauss(parts=tuple(parts), stages=stages, names=tuple(names),
                         slices=tuple(sl), **newton)
