"""The energy ledger of simulated paths (the Itô energy balance of arXiv
2509.06674) and the port supply ``∫uᵀy δZ^C``; [`sphnn.energy`][sphnn.energy] describes
each term."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..calculus import energy_injection
from ..operators import matvec

__all__ = ["Ledger", "energy_ledger", "path_inputs", "port_supply"]

_BALANCE_KEYS = ("dissipated", "supplied", "injected", "noise")


class Ledger(eqx.Module):
    """Cumulative energy terms per path and time, each ``(paths, times)`` and
    zero at ``t_0``: ``stored = dissipated + supplied + injected + martingale +
    residual`` holds identically (see the module docstring for each term).

    ``H0`` is ``H(X_0)`` per path; ``method`` says how the terms were obtained
    (``"scheme"``: the implicit scheme's exact discrete balance;
    ``"left-point"``: Itô sums at the saved resolution); ``notes`` lists
    caveats (e.g. a missing martingale term)."""

    t: Float[Array, " T"]
    H0: Float[Array, " P"]
    stored: Float[Array, "P T"]
    dissipated: Float[Array, "P T"]
    supplied: Float[Array, "P T"]
    injected: Float[Array, "P T"]
    martingale: Float[Array, "P T"]
    residual: Float[Array, "P T"]
    method: str = eqx.field(static=True, default="left-point")
    notes: tuple = eqx.field(static=True, default=())

    TERMS = ("stored", "dissipated", "supplied", "injected", "martingale", "residual")

    def as_dict(self) -> dict[str, Array]:
        return {k: getattr(self, k) for k in self.TERMS}

    def increments(self) -> dict[str, Array]:
        """Per-interval (not cumulative) terms, each ``(paths, times − 1)``."""
        return {k: jnp.diff(getattr(self, k), axis=1) for k in self.TERMS}

    def summary(self, index: int = -1) -> dict[str, float]:
        """Path means of the cumulative terms at one saved time (default: the last)."""
        return {k: float(jnp.mean(getattr(self, k)[:, index])) for k in self.TERMS}


def energy_ledger(system, traj) -> Ledger:
    """The energy ledger of ``traj`` (paths of ``system``) (docs/conventions.md, "Energy ledger").

    ``stored = H(X_t) − H(X_0)`` is split into ``dissipated = −∫∇HᵀR∇H dt``,
    ``supplied = ∫yᵀu dt``, ``injected = ∫(∇Hᵀ(c + a) + ½tr(BCBᵀ∇²H)) dt``,
    ``martingale = ∫∇HᵀB dW`` and the ``residual``; each ``(paths, times)``,
    cumulative. Works for every scheme: implicit schemes' exact discrete
    balances are used where the trajectory carries them. The martingale term
    needs ``traj.dW`` (``simulate(..., keep_increments=True)``, the default);
    without it the term is zero and its energy stays in the residual."""
    # Analyse in the working precision whatever precision the file was saved in.
    x = jnp.asarray(traj.x, dtype=jnp.result_type(float))
    P, T, n = x.shape
    if n != system.state_dim:
        raise ValueError(f"trajectory has {n} state components, the system {system.state_dim}")
    if T < 2:
        raise ValueError("the energy ledger needs at least two saved times")
    if P < 1:
        raise ValueError("the energy ledger needs at least one path, got 0 (n_paths ≥ 1)")
    t = jnp.asarray(traj.t, dtype=x.dtype)
    u = path_inputs(system, traj, t, x)
    dW = None if traj.dW is None else jnp.asarray(traj.dW, dtype=x.dtype)
    notes = []
    if system.noise_dim and dW is None:
        notes.append("traj.dW is missing: the martingale term is zero and its energy is "
                     "counted in the residual")
    if dW is not None and dW.shape != (P, T - 1, system.noise_dim):
        raise ValueError(f"traj.dW has shape {dW.shape}, expected {(P, T - 1, system.noise_dim)}")
    balance = traj.balance or {}
    exact = all(k in balance for k in _BALANCE_KEYS)

    H = _hamiltonians(system, x)
    stored = H - H[:, :1]
    zeros = jnp.zeros((P, T - 1), x.dtype)
    if exact:
        bal = {k: jnp.asarray(v, x.dtype) for k, v in balance.items()}
        dis, sup = bal["dissipated"], bal["supplied"]
        mart = zeros if dW is None else _martingale(system, t, x, u, dW)
        noise_energy = bal["injected"] + bal["noise"] + bal.get("supplied_noise", zeros)
        inj = noise_energy - mart
        method = "scheme"
    else:
        dis, sup, inj, mart = _left_point(system, t, x, u, dW)
        method = "left-point"
    d_stored = jnp.diff(stored, axis=1)
    res = d_stored - (dis + sup + inj + mart)

    def cum(v):
        return jnp.concatenate([jnp.zeros((P, 1), v.dtype), jnp.cumsum(v, axis=1)], axis=1)

    return Ledger(t=t, H0=H[:, 0], stored=stored, dissipated=cum(dis), supplied=cum(sup),
                  injected=cum(inj), martingale=cum(mart), residual=cum(res), method=method,
                  notes=tuple(notes))


def path_inputs(system, traj, t, x):
    """The inputs ``u`` per path and saved time: the recorded ones, else the
    system's default input evaluated along the paths."""
    if not system.input_dim:
        return jnp.zeros(x.shape[:2] + (0,), x.dtype)
    if traj.u is not None:
        return jnp.asarray(traj.u, x.dtype)
    return _per_state(lambda ti, xi: system.default_input(ti, xi), t, x)


def _per_state(f, t, x, *rest):
    """``f(t_k, x_{p,k}, *rest_{p,k})`` over paths (vmap) and times (lax.map)."""
    over_paths = jax.vmap(f, in_axes=(None, 0) + (0,) * len(rest))
    xs = (t, jnp.swapaxes(x, 0, 1)) + tuple(jnp.swapaxes(r, 0, 1) for r in rest)
    out = jax.lax.map(lambda a: over_paths(*a), xs)
    return jax.tree_util.tree_map(lambda v: jnp.swapaxes(v, 0, 1), out)


@eqx.filter_jit
def _hamiltonians(system, x):
    return jax.vmap(jax.vmap(system.hamiltonian))(x)


@eqx.filter_jit
def _martingale(system, t, x, u, dW):
    def one(tk, xk, uk, dwk):
        return jnp.vdot(system.grad_H(xk), system.noise_increment(tk, xk, dwk, uk))

    return _per_state(one, t[:-1], x[:, :-1], u[:, :-1], dW)


@eqx.filter_jit
def _left_point(system, t, x, u, dW):
    dt = jnp.diff(t)[None, :]  # (1, T−1): the same step on every path

    def one(tk, xk, uk, dwk):
        e = system.grad_H(xk)
        Rx = system.R_at(xk)
        dis = -jnp.vdot(e, matvec(Rx, e)) if Rx is not None else jnp.zeros((), xk.dtype)
        sup = jnp.vdot(system.output(tk, xk), uk) if system.input_dim else jnp.zeros((), xk.dtype)
        noisy = system.noise_dim or system.extra_drift is not None
        inj = (energy_injection(system, tk, xk, uk) if noisy else jnp.zeros((), xk.dtype))
        mart = (jnp.vdot(e, system.noise_increment(tk, xk, dwk, uk)) if dwk is not None
                else jnp.zeros((), xk.dtype))
        return dis, sup, inj, mart

    if dW is None:
        dis, sup, inj, mart = _per_state(lambda a, b, c: one(a, b, c, None), t[:-1], x[:, :-1],
                                         u[:, :-1])
    else:
        dis, sup, inj, mart = _per_state(one, t[:-1], x[:, :-1], u[:, :-1], dW)
    return dis * dt, sup * dt, inj * dt, mart


def port_supply(system, traj, ledger: Ledger | None = None) -> Float[Array, "P T"]:
    """Cumulative supplied energy ``∫₀ᵗ uᵀy δZ^C`` per path and time (module
    docstring): the ledger's ``∫uᵀy ds`` plus the control drivers' Stratonovich
    part when ``ε_C > 0``."""
    ledger = energy_ledger(system, traj) if ledger is None else ledger
    S = ledger.supplied
    if not (system.control_noise and system.input_dim):
        return S
    P, T = S.shape
    balance = traj.balance or {}
    if "supplied_noise" in balance:
        inc = jnp.asarray(balance["supplied_noise"], S.dtype)
    else:
        if traj.dW is None:
            raise ValueError("the control drivers' supply ε_C∫(u⊙y)ᵀ∘dW^C needs traj.dW "
                             "(simulate with keep_increments=True)")
        x = jnp.asarray(traj.x, S.dtype)
        t = jnp.asarray(traj.t, S.dtype)
        u = path_inputs(system, traj, t, x)
        y = _per_state(lambda ti, xi: system.output(ti, xi), t, x)
        g = system.control_noise * u * y  # (P, T, m)
        i0 = 1 if system.structure_noise else 0
        dWc = jnp.asarray(traj.dW, S.dtype)[:, :, i0 : i0 + system.input_dim]
        inc = jnp.sum(0.5 * (g[:, :-1] + g[:, 1:]) * dWc, axis=-1)
    return S + jnp.concatenate([jnp.zeros((P, 1), S.dtype), jnp.cumsum(inc, axis=1)], axis=1)
