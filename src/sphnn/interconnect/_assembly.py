"""Network assembly: [`interconnect`][sphnn.interconnect.interconnect] builds the composite SPHS
of parts
coupled through their ports (arXiv 2509.06674, Proposition 5.1)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jaxtyping import ArrayLike

from ..limits import DENSE_COMPOSITE_LIMIT
from ..operators import is_constant
from ..structure import PHS, AbstractExplicitPHS
from ..structured_network import structured
from ._coupling import Coupling, PortRef
from ._disturbances import Disturbances, disturbance_plan
from ._layout import Layout, PartSpec, assemble
from ._network import (
    CompositeField,
    CompositeHamiltonian,
    Network,
    NetworkMethod,
    Replicated,
    composite_operator,
)
from ._sparse import SparseMap


def interconnect(
    systems: (Mapping[str, AbstractExplicitPHS | Replicated]
             | Sequence[AbstractExplicitPHS | Replicated]),
    coupling: Coupling | ArrayLike | None = None,
    *,
    external: PortRef = None,
    name: str = "interconnection",
    dense: bool | None = None,
    validate: bool = False,
    tol: float = 1e-10,
    shared_noise: Sequence | None = None,
    correlation=None,
) -> AbstractExplicitPHS:
    """Power-preserving interconnection of SPHS (paper Proposition 3).

    ``uᵢ = −Σⱼ (K + D)ᵢⱼ yⱼ + vᵢ`` closes the control ports; the result is the
    SPHS on ``x = (x₁, …, x_N)`` with ``H = Σᵢ Hᵢ(xᵢ)``,
    ``J_c = J_blk − G K Gᵀ``, ``R_c = R_blk + G D Gᵀ``, block-diagonal ``Σ``
    (no noise correlation across parts) and input ``G_c`` on the external
    ports ``v`` (their outputs ``y_c = G_cᵀ∇H`` are the parts' own outputs).

    **Parameters**

    - `systems`:
      ``{name: PHS | replicate(...)}`` or a list (then named by
      ``system.name``, with an index appended to repeated names). The state is
      the concatenation in this order; ``system.parts`` (and a simulated
      trajectory's ``meta["parts"]``, read by ``traj.part(name)``) maps each
      name — and each copy ``f"{group}{i}"`` of a replicated group — to its
      ``[start, stop)`` slice.
    - `coupling`:
      A [`Coupling`][sphnn.interconnect.Coupling] (sum of
      [`gyrator`][sphnn.interconnect.gyrator], [`feedback`][sphnn.interconnect.feedback],
      [`damper`][sphnn.interconnect.damper],
      [`Coupling.edges`][sphnn.interconnect.Coupling.edges], …) or a dense skew matrix over
      all inputs. ``K`` must be skew: anything else is rejected with the
      offending pair of ports. Port references: ``"part"`` (all its
      inputs), ``("part", k)``, ``("group", copies)``,
      ``("group", copies, k)``, ``"group3"`` (one copy), or global indices.
    - `external`:
      The inputs that stay free (``v``); all of them by default, ``()`` for
      none. A part's default control (a forcing) must sit on external ports.
    - `dense`:
      Materialise J, R, G, Σ as arrays; by default only when the structure is
      constant and ``n ≤ 64``. Otherwise every field is a
      ``lineax.FunctionLinearOperator`` (or a function of ``x`` returning
      one, when a part's field depends on its state) and no ``n × n``
      matrix exists.
    - `validate`:
      Re-check the composite (J skew, R PSD, shapes) at a probe state. Off
      by default: the parts were validated when they were built, ``K`` is
      checked to be skew and ``D`` PSD here, and ``J_c``, ``R_c`` inherit
      skewness and semi-definiteness from them by construction.

    - `Conventions`: when all noisy parts share a convention the composite keeps
    it; when they differ (an Itô part and a Stratonovich part) every part is
    converted to its **Itô** form with [`PHS.to_ito`][sphnn.PHS.to_ito] (the correction
    ``½(DΣ)Σ`` moves into that part's extra drift) and the composite is Itô.

    General stochastic interconnection (arXiv 2509.06674, eq. (2.1) and
    Theorem 3.1 for the composite):

    - **drivers in parts**: a part's structure driver ``ε_S V_S,i δW^S`` (its
      own ``V_S,i = (J_i − R_i)∇H_i``) and control drivers ``ε_C G_i
      diag(u_i) δW^C`` (``u_i`` its *coupled* input ``−((K + D)y)_i``) become
      state-dependent Stratonovich columns of the composite noise; the
      composite is then Stratonovich (Itô parts with state-dependent noise are
      converted with [`PHS.to_stratonovich`][sphnn.PHS.to_stratonovich]), and its Itô correction
      ``½ Σ C_kl (D B_k) B_l`` is computed as for any single system. Control
      drivers on *external* ports stay control drivers of the composite (all
      such parts must share one ``ε_C``; such a port cannot also be coupled).
    - ``shared_noise``: noise ports joined to common disturbances, a list of
      composite columns, each a list of ``(part, k)`` or ``(part, k, gain)``:
      column ``k`` of that part's ``Σ`` is driven by the shared Brownian
      motion (times ``gain``); ``("group", k)`` drives column ``k`` of every
      copy of a replicated group by the same one. Columns not named stay
      private.
    - ``correlation``: ``C`` over the composite's Brownian columns, in the
      order ``[control drivers of external ports, then per part (in order, per
      copy): ε_S column, ε_C columns of its internal ports, its private Σ
      columns; then the shared columns]`` (``system.noise_dim`` of them). By
      default the parts' own correlations, block-diagonally.
    """
    items = _named_items(systems)
    conventions = {s.convention for _, (s, _) in items if s.base_noise_dim}
    mixed = len(conventions) > 1
    convention = conventions.pop() if len(conventions) == 1 else "ito"
    drivers = any(isinstance(s, AbstractExplicitPHS) and (s.structure_noise or s.control_noise)
                  for _, (s, _) in items)
    general = drivers or shared_noise is not None or correlation is not None
    if drivers:  # driver columns are Stratonovich: the composite's Σ is read that way
        mixed, convention = False, "stratonovich"

    specs, systems_t, parts, correlations = [], [], [], []
    n = m = M = 0
    for nm, (system, count) in items:
        if not isinstance(system, AbstractExplicitPHS):
            raise TypeError(f"part {nm!r} must be a PHS, got {type(system).__name__}")
        if drivers and system.convention == "ito" and system.base_noise_dim:
            system = system.to_stratonovich()
        if mixed:
            system = system.to_ito()
        replicated = count is not None
        c = 1 if count is None else count
        zero = tuple(a for a in ("J", "R") if _is_zero(getattr(system, a)))
        spec = PartSpec(nm, c, replicated, system.state_dim, system.input_dim,
                        system.base_noise_dim, n, m, M, zero)
        parts.append((nm, (n, n + c * system.state_dim)))
        if replicated:
            parts.extend((f"{nm}{i}", (n + i * system.state_dim, n + (i + 1) * system.state_dim))
                         for i in range(c))
        if system.correlation is not None:
            correlations.append((M, c, system.correlation))
        n, m, M = n + c * spec.n, m + c * spec.m, M + c * spec.M
        specs.append(spec)
        systems_t.append(system)
    names = [p for p, _ in parts]
    if len(set(names)) != len(names):
        dup = sorted({p for p in names if names.count(p) > 1})
        raise ValueError(f"part names must be unique, {dup} repeat (a copy of a replicated "
                         "group is named group0, group1, …)")

    layout = Layout(specs, n, m, M, {s.name: s for s in specs})
    if coupling is None:
        coupling = Coupling()
    elif not isinstance(coupling, Coupling):
        coupling = Coupling.dense(coupling)
    (Kr, Kc, Kv), (Dr, Dc, Dv) = assemble(layout, coupling, tol)

    ext = layout.resolve(external)
    if len(np.unique(ext)) != len(ext):
        raise ValueError("external ports repeat")
    ext_range = None
    if len(ext) == 0 or np.array_equal(ext, np.arange(ext[0], ext[0] + len(ext))):
        ext_range = (int(ext[0]), int(ext[0]) + len(ext)) if len(ext) else (0, 0)
    for s, system in zip(specs, systems_t, strict=True):
        ports = np.arange(s.u0, s.u0 + s.count * s.m)
        if system.control is not None and not np.isin(ports, ext).all():
            raise ValueError(f"part {s.name!r} has a default control (forcing), but not all of "
                             "its inputs are external; keep them in `external`")

    net = Network(
        systems=tuple(systems_t), specs=tuple(specs),
        K=SparseMap(Kr, Kc, Kv, m) if len(Kv) else None,
        D=SparseMap(Dr, Dc, Dv, m) if len(Dv) else None,
        ext_range=ext_range,
        ext_index=None if ext_range is not None else jnp.asarray(ext, dtype=jnp.int32),
        n=n, m=m, M=M, m_ext=len(ext),
    )

    const = {a: all(is_constant(getattr(s, a)) for s in systems_t) for a in ("J", "R", "G",
                                                                           "noise")}
    const_J = const["J"] and (const["G"] or net.K is None)
    const_R = const["R"] and (const["G"] or net.D is None)
    dense = (n <= DENSE_COMPOSITE_LIMIT) if dense is None else bool(dense)

    def field_(which, constant, present=True):
        if not present:
            return None
        if constant:
            op = composite_operator(net, which)
            return op.as_matrix() if dense else op
        return CompositeField(net, which)

    has_R = net.D is not None or any(s.R is not None for s in systems_t)
    if correlations and not general:
        if M > 4096:
            raise NotImplementedError(f"correlated noise in parts of a composite with {M} noise "
                                      "columns (dense block-diagonal C) is not supported")
        C = np.eye(M)
        for w0, c, Ci in correlations:
            Ci = np.asarray(Ci)
            for i in range(c):
                a = w0 + i * len(Ci)
                C[a : a + len(Ci), a : a + len(Ci)] = Ci
        correlation = jnp.asarray(C)

    noise_field = field_("noise", const["noise"], M > 0)
    control_noise = 0.0
    if general:
        plan = disturbance_plan(layout, specs, systems_t, ext, net, shared_noise, tol)
        control_noise = plan.control_noise
        if correlation is not None and correlations:
            raise ValueError("give the correlation either in the parts or as correlation= over "
                             "the composite's columns, not both")
        if correlation is None and correlations:
            correlation = plan.scatter_correlation()
        noise_field = None
        if plan.M:
            dist = Disturbances(net, plan)
            noise_field = dist
            if not drivers and const["noise"]:
                noise_field = dist(None).as_matrix() if dense else dist(None)

    groups = {s.name: [system.name, s.count] for s, system in zip(specs, systems_t, strict=True)}
    composite = PHS(
        CompositeHamiltonian(net),
        field_("J", const_J),
        R=field_("R", const_R, has_R),
        G=field_("G", const["G"], net.m_ext > 0),
        noise=noise_field,
        convention=convention,
        control_noise=control_noise,
        correlation=correlation,
        control=NetworkMethod(net, "control") if any(s.control is not None for s in systems_t)
        else None,
        extra_drift=NetworkMethod(net, "extra_drift") if any(s.extra_drift is not None
                                                         for s in systems_t) else None,
        state_dim=n,
        name=name,
        params=dict(parts=groups, links=int(len(Kv)), dampers=int(len(Dv)),
                    external_inputs=int(len(ext))),
        parts=tuple(parts),
        validate=validate,
    )
    # The same system on the fused group-by-group path (sphnn.structured_network).
    return structured(composite, net, block_noise=not (general or dense))


def _is_zero(F) -> bool:
    if F is None or callable(F) or isinstance(F, lx.AbstractLinearOperator | jax.core.Tracer):
        return False  # a traced (learned) field: inside jit/grad it is never known to be zero
    return not bool(np.any(np.asarray(F)))


def _named_items(systems):
    if isinstance(systems, Mapping):
        raw = [(str(k), v) for k, v in systems.items()]
    else:
        raw = [(v.name, v) for v in systems]
        names = [k for k, _ in raw]
        seen: dict[str, int] = {}
        out = []
        for k, v in raw:
            if names.count(k) > 1:
                out.append((f"{k}{seen.get(k, 0)}", v))
                seen[k] = seen.get(k, 0) + 1
            else:
                out.append((k, v))
        raw = out
    if not raw:
        raise ValueError("interconnect needs at least one system")
    for k, v in raw:
        part = v.component if isinstance(v, Replicated) else v
        if not (hasattr(part, "hamiltonian") and hasattr(part, "state_dim")):
            raise TypeError(f"interconnect: part {k!r} is a {type(part).__name__}, expected a "
                            f"sphnn.PHS (or replicate(PHS, count))")
    return [(k, (v.component, v.count)) if isinstance(v, Replicated) else (k, (v, None))
            for k, v in raw]
