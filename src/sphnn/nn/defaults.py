"""The training defaults, in one place: what ``sphnn train`` and
[`default_loss`][sphnn.nn.defaults.default_loss] use when a user does not choose (switch them here).

Stochastic models learn by the **local-linearisation (EKF) transition
likelihood** ([`ekf_likelihood`][sphnn.nn.likelihood.ekf_likelihood] with
``EKF_OPTIONS``): the law of ``X_{k+1}`` given ``X_k`` is the Gaussian of the
model's own moment equations over the sampling interval (mean by an RK4 step
of the learned drift, covariance from ``A = ∂f_θ/∂x`` by autodiff and
``Σ_θΣ_θᵀ``), so neither the drift nor ``ΣΣᵀ`` carries the ``O(Δt)`` bias of
the one-step increment losses. Measured on the tutorial's noisy damped
pendulum (``c = 0.5``, ``σ = 0.3``, ``Δt = 0.05``, 100 paths, CLI defaults,
float32, seed 0): σ_p 0.301 (0.3 % off) and drift relative RMS 4.2 % after
4000 steps (5.7 % after 2000; in float64 σ_p 0.299 and 2.9 %), against σ_p
0.296 and 7.5 % for the centred drift–diffusion loss below (whose Euler
residual ``ΔX/Δt − f`` is biased by ``½ḟΔt``, which the structure
``q̇ = ∂H/∂p`` turns into a drift error).
Hence ``STOCHASTIC_STEPS = 4000``: about 45 ms of CPU per step at batch 4096
(width 64, 2-D) against 11 ms for the drift–diffusion loss.

The paper's losses stay available by name: ``--loss dd`` is the **centred** drift–diffusion loss
([`sphnn.nn.drift_diffusion_loss`][sphnn.nn.drift_diffusion_loss] with ``centred=True``, ``λ = 1``):
the paper's uncentred second moment ``ΔXΔXᵀ`` has mean ``ΣΣᵀΔt + ffᵀΔt²``,
so its minimiser over-estimates ``ΣΣᵀ`` by ``ffᵀΔt`` (arXiv 2509.06674,
eqs. (42), (44)); the centred form uses the drift
residual and removes that bias. Measured on a noisy damped pendulum
(``c = 0.5``, ``σ = 0.3``, ``Δt = 0.05``): σ_p 0.299 centred against 0.50
uncentred. ``λ = 1`` rather than the paper's 100: the centred second moment
depends on the drift, and a large ``λ`` feeds its fourth-moment noise into the
drift fit (drift error 6.7 % at λ = 100 against 4.3 % at λ = 1 on the same
data). The paper's loss stays available: ``--no-centred --lam 100``.

The one-step increments of noisy data are noisy (``σ/√Δt`` per sample), so
stochastic models train on large batches (``STOCHASTIC_BATCH``): at 256
samples per step the minibatch noise, not the data, limited the drift error
(10 % against 4 % at 4096).
"""

from __future__ import annotations

LR = 3e-3
"""Peak learning rate of [`sphnn.nn.fit`][sphnn.nn.fit] and ``sphnn train`` (cosine decay to
1 %): on the noisy pendulum above, the drift error after 2000 steps is 4.3 %
at 3e-3 against 5.9 % at 1e-3."""

BATCH = 256
"""Minibatch size for deterministic models."""

STOCHASTIC_LOSS = "ekf"
"""The loss of stochastic models when none is named (``sphnn train --loss``)."""

EKF_OPTIONS = {"substeps": 1, "jacobian": "start", "frozen": True}
"""Options of the default EKF likelihood (and of ``sphnn train --loss ekf``):
one RK4 step per sampling interval for the mean, ``A`` and ``Σ_θ`` frozen at
``x_k`` for the covariance and ``A`` kept out of the gradient (a consistent
estimating equation at half the cost; see
[`transition_moments`][sphnn.nn.moments.transition_moments])."""

STEPS = 2000
"""Optimiser steps of ``sphnn train`` for deterministic models."""

STOCHASTIC_STEPS = 4000
"""Optimiser steps of ``sphnn train`` for stochastic models (see above)."""

STOCHASTIC_CENTRED = True
"""Centred drift–diffusion loss by default (the unbiased estimator of ΣΣᵀ)."""

STOCHASTIC_LAM = 1.0
"""λ of the drift–diffusion loss by default."""

STOCHASTIC_BATCH = 4096
"""Minibatch size for stochastic models by default."""

DETERMINISTIC_LOSS = "qp"
"""The loss of deterministic models when none is named."""

DRIFT_BIAS_WARNING = 0.1
"""Warn when the uncentred loss is used and ``‖ffᵀΔt‖ / ‖ΔXΔXᵀ‖`` exceeds this."""


def ekf_loss():
    """The default EKF transition likelihood (``EKF_OPTIONS``)."""
    from .likelihood import ekf_likelihood

    return ekf_likelihood(**EKF_OPTIONS)


def default_loss(model):
    """The loss to train ``model`` with when the user names none: the EKF
    transition likelihood (``EKF_OPTIONS``) for a stochastic model, the
    vector-field loss ``qp_loss`` otherwise."""
    from . import losses

    if getattr(model, "is_stochastic", False):
        return ekf_loss()
    return losses.qp_loss


__all__ = ["BATCH", "DETERMINISTIC_LOSS", "DRIFT_BIAS_WARNING", "EKF_OPTIONS", "LR",
           "STEPS", "STOCHASTIC_BATCH", "STOCHASTIC_CENTRED", "STOCHASTIC_LAM", "STOCHASTIC_LOSS",
           "STOCHASTIC_STEPS", "default_loss", "ekf_loss"]
