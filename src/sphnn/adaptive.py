"""Adaptive steps around sphnn's own (structure-preserving) schemes.

For the deterministic and weakly noisy cases, [`adaptive_solve`][sphnn.adaptive.adaptive_solve] runs
any one-step scheme of [`sphnn.schemes`][sphnn.schemes] — the implicit midpoint rule, the Gauss
collocation methods, the discrete gradient — with an error estimate of its own
(*step doubling*, Hairer–Nørsett–Wanner I, §II.4): every attempted step of size
``h`` is taken once as one step and once as two steps of ``h/2`` on the same
Brownian path; with ``p`` the scheme's deterministic order the Richardson
estimate of the local error of the two-half-step result is::

    err = |x_{h/2,h/2} − x_h| / (2^p − 1)

measured in the mixed norm ``‖err / (atol + rtol max(|x|, |x'|))‖_RMS``. A step
with norm ≤ 1 is accepted and the two half steps are kept; the next ``h`` comes
from a PI controller (Gustafsson; the proportional–integral part of Diffrax's
``PIDController``)::

    h' = h · clip(safety · e_k^{−β₁/(p+1)} · e_{k−1}^{β₂/(p+1)}, f_min, f_max).

**Energy balance.** An accepted step is two steps of the scheme itself, so its
discrete energy balance (arXiv:2509.06674, Definition 8) is the sum of
the two half steps' balances, exact per accepted step as for fixed steps (round-off
for the discrete gradient, and for Gauss collocation with quadratic ``H``); the
rejected attempts leave no trace in the state or the ledger.

**Noise.** Increments come from Diffrax's ``VirtualBrownianTree`` (one tree per
path): ``W(s, t)`` for any ``s < t`` on one fixed Brownian path, so a rejected and
retried step sees the same path (no bias from rejection). The error estimate then
also measures the noise discretisation; this pays only for *weak* noise, where the
drift error dominates.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int, PRNGKeyArray

from .calculus import correlation_factor
from .schemes import AbstractScheme, get_scheme

#: Deterministic order of each scheme (the Richardson denominator and the controller's exponent).
ORDERS = {"euler_maruyama": 1, "heun": 2, "milstein": 1, "rk4": 4, "midpoint": 2, "gauss1": 2,
          "gauss2": 4, "gauss3": 6, "discrete_gradient": 2, "partwise": 2}

OK, MAX_STEPS, STEP_UNDERFLOW = 0, 1, 2


class AdaptiveSolution(NamedTuple):
    """``t (T,)``, ``x (P, T, n)`` at the requested times; ``balance``: per term
    ``(P, T − 1)``, the scheme's discrete energy balance summed over the accepted
    steps of each save interval; ``accepted``, ``rejected`` ``(P,)`` step counts;
    ``status (P,)``: 0 ok, 1 ``max_steps`` attempts used up, 2 step size below
    ``dt_min`` (the error or the stage solve cannot be controlled)."""

    t: Float[Array, " T"]
    x: Float[Array, "P T n"]
    balance: dict
    accepted: Int[Array, " P"]
    rejected: Int[Array, " P"]
    status: Int[Array, " P"]


def adaptive_solve(
    system,
    x0: Float[Array, "*P n"],
    ts: Float[Array, " T"],
    *,
    scheme: str | AbstractScheme = "midpoint",
    rtol: float = 1e-6,
    atol: float = 1e-6,
    dt0: float | None = None,
    dt_min: float | None = None,
    key: PRNGKeyArray | None = None,
    n_paths: int | None = None,
    max_steps: int = 100_000,
    safety: float = 0.9,
    factors: tuple[float, float] = (0.2, 5.0),
    pi: tuple[float, float] = (0.7, 0.4),
    brownian_tol: float | None = None,
) -> AdaptiveSolution:
    """Integrate ``system`` from ``x0`` over the times ``ts`` (increasing; ``ts[0]``
    the start) with adaptive steps of ``scheme`` controlled by step doubling (see
    the module docstring). Every requested time is hit exactly (steps are cut
    to land on it).

    ``key`` is needed for a stochastic system (one Brownian tree per path,
    resolved to ``brownian_tol``, default ``1e-3 · (ts[-1] − ts[0])``);
    ``n_paths`` replicates a single ``x0``. ``dt0``: the first attempted step
    (default ``(ts[1] − ts[0]) / 10``). Pure and jit-able (``jax.vmap`` over paths
    of one ``lax.while_loop`` each)."""
    scheme = get_scheme(scheme)
    if scheme.name not in ORDERS:
        raise ValueError(f"adaptive_solve: no order known for scheme {scheme.name!r}; "
                         f"expected one of {sorted(ORDERS)}")
    for name, v in (("rtol", rtol), ("atol", atol)):
        if not v > 0:
            raise ValueError(f"adaptive_solve: {name} must be > 0, got {v}")
    if getattr(scheme, "requires_constraint", False):
        raise ValueError("adaptive_solve: constrained schemes are not supported")
    ts = jnp.asarray(ts, dtype=jnp.result_type(float))
    if ts.ndim != 1 or ts.shape[0] < 2:
        raise ValueError(f"adaptive_solve: ts must be a 1-D grid of ≥ 2 times, got shape "
                         f"{ts.shape}")
    x0 = jnp.asarray(x0, dtype=ts.dtype)
    if x0.ndim == 1:
        x0 = jnp.broadcast_to(x0, (n_paths or 1, x0.shape[0]))
    elif n_paths is not None and n_paths != x0.shape[0]:
        raise ValueError(f"adaptive_solve: n_paths={n_paths} but x0 has {x0.shape[0]} rows")
    if x0.shape[-1] != system.state_dim:
        raise ValueError(f"adaptive_solve: x0 has {x0.shape[-1]} components, the system "
                         f"{system.state_dim}")
    M = system.noise_dim
    if M and key is None:
        raise ValueError("adaptive_solve: the system is stochastic, pass key=jax.random.key(…)")
    span = float(ts[-1] - ts[0]) if not isinstance(ts, jax.core.Tracer) else None
    tol = (jnp.asarray(rtol, ts.dtype), jnp.asarray(atol, ts.dtype))  # traced: no recompile
    return _run(scheme, system, x0, ts, key, *tol,
                dt0, dt_min, max_steps, safety, factors, pi,
                brownian_tol if brownian_tol is not None else
                (1e-3 * span if span else 1e-3), ORDERS[scheme.name])


@eqx.filter_jit
def _run(scheme, system, x0, ts, key, rtol, atol, dt0, dt_min, max_steps, safety, factors, pi,
         brownian_tol, order):
    import diffrax

    P, n = x0.shape
    T = ts.shape[0]
    dtype = x0.dtype
    M = system.noise_dim
    factor = correlation_factor(system)
    u_fn = system.default_input
    h0 = (ts[1] - ts[0]) / 10 if dt0 is None else jnp.asarray(dt0, dtype)
    h_min = (ts[-1] - ts[0]) * 1e-12 if dt_min is None else jnp.asarray(dt_min, dtype)
    f_lo, f_hi = factors
    b1, b2 = pi[0] / (order + 1), pi[1] / (order + 1)
    richardson = 2.0**order - 1.0
    dx0 = jax.eval_shape(lambda: scheme.step(system, ts[0], h0, x0[0], jnp.zeros((M,), dtype),
                                             u_fn)[1])
    terms = sorted(k for k in dx0 if k != "converged")

    def one(x_start, k):
        if M:
            bm = diffrax.VirtualBrownianTree(ts[0], ts[-1], tol=brownian_tol, shape=(M,),
                                             key=k)

            def W(a, b):  # pyright: ignore[reportRedeclaration]  (one W per branch)
                w = bm.evaluate(a, b)
                return w if factor is None else factor @ w
        else:
            def W(a, b):
                return jnp.zeros((0,), dtype)

        def step(t, h, x, dW):
            x1, aux = scheme.step(system, t, h, x, dW, u_fn)
            ok = aux.get("converged", jnp.asarray(True)) & jnp.all(jnp.isfinite(x1))
            return x1, {k_: aux[k_] for k_ in terms}, ok

        def body(c):
            t, x, h, e_prev, idx, xs, bal, acc, rej, status = c
            target = ts[idx]
            h_try = jnp.minimum(h, target - t)
            lands = h_try >= target - t
            tm = t + 0.5 * h_try
            dW1, dW2 = W(t, tm), W(tm, t + h_try)
            full, _, ok0 = step(t, h_try, x, dW1 + dW2)
            xh, a1, ok1 = step(t, 0.5 * h_try, x, dW1)
            x2, a2, ok2 = step(tm, 0.5 * h_try, xh, dW2)
            scale = atol + rtol * jnp.maximum(jnp.abs(x), jnp.abs(x2))
            e = jnp.sqrt(jnp.mean(((x2 - full) / (richardson * scale)) ** 2))
            ok = ok0 & ok1 & ok2 & jnp.isfinite(e)
            e = jnp.where(ok, e, jnp.inf)
            accept = e <= 1.0
            e_safe = jnp.maximum(e, 1e-10)
            grow = jnp.clip(safety * e_safe ** (-b1) * e_prev ** b2, f_lo, f_hi)
            shrink = jnp.where(ok, jnp.clip(safety * e_safe ** (-1.0 / (order + 1)), f_lo, 1.0),
                               0.25)
            h_next = h_try * jnp.where(accept, grow, shrink)
            # a step cut to land on a save time does not shrink the next one
            h_next = jnp.where(accept & lands, jnp.maximum(h_next, h), h_next)
            t_new = jnp.where(accept, jnp.where(lands, target, t + h_try), t)
            x_new = jnp.where(accept, x2, x)
            seg = idx - 1
            bal = {k_: bal[k_].at[seg].add(jnp.where(accept, a1[k_] + a2[k_], 0.0))
                   for k_ in terms}
            saved = accept & lands
            xs = jnp.where(saved, xs.at[idx].set(x_new), xs)
            idx = idx + saved.astype(idx.dtype)
            status = jnp.where(~accept & (h_next < h_min), STEP_UNDERFLOW, status)
            e_prev = jnp.where(accept, e_safe, e_prev)
            return (t_new, x_new, h_next, e_prev, idx, xs, bal, acc + accept, rej + ~accept,
                    status)

        def cond(c):
            idx, acc, rej, status = c[4], c[7], c[8], c[9]
            return (idx < T) & (acc + rej < max_steps) & (status == OK)

        xs0 = jnp.zeros((T, n), dtype).at[0].set(x_start)
        bal0 = {k_: jnp.zeros((T - 1,), dtype) for k_ in terms}
        zero = jnp.zeros((), jnp.int32)
        init = (ts[0], x_start, h0, jnp.ones((), dtype), jnp.ones((), jnp.int32), xs0, bal0,
                zero, zero, zero)
        out = jax.lax.while_loop(cond, body, init)
        idx, xs, bal, acc, rej, status = out[4], out[5], out[6], out[7], out[8], out[9]
        status = jnp.where((status == OK) & (idx < T), MAX_STEPS, status)
        return xs, bal, acc, rej, status

    keys = jax.random.split(key, P) if M else jnp.zeros((P,), jnp.uint32)
    xs, bal, acc, rej, status = jax.vmap(one)(x0, keys)
    return AdaptiveSolution(t=ts, x=xs, balance=bal, accepted=acc, rejected=rej, status=status)
