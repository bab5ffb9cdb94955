"""Port-Hamiltonian neural networks: data, models, the paper's losses,
training and evaluation.

    data     = sphnn.nn.generate(system, n_traj=25, t1=30, dt=0.1, key=key)
    train, val, test = data.split((0.8, 0.1, 0.1))
    model    = sphnn.nn.PHNN(2, t_scale=data.horizon)
    result   = sphnn.nn.fit(model, train, sphnn.nn.qp_loss, val_data=val, steps=2000)
    metrics  = sphnn.nn.evaluate(result.model, test, system)
    result.model.as_system()       # a sphnn.PHS: simulate, ledger, passivity apply
"""

from . import parts, registry
from .data import Batch, Dataset, generate, load_trajectories, make_batch, sample_indices, uniform
from .defaults import default_loss
from .evaluate import (
                       diffusion_error,
                       drift_error,
                       energy_mse,
                       evaluate,
                       flow,
                       law_comparison,
                       mae_over_time,
                       rollout,
                       state_mse,
)
from .excitation import FilteredNoise, Multisine, Steps
from .guidelines import coisotropy_residual, fit_coisotropic, generator_penalty
from .likelihood import ekf_likelihood, kalman_filter_loss, observed_only
from .losses import (
                       LOSSES,
                       Loss,
                       coisotropy_penalty,
                       drift_diffusion_loss,
                       gaussian_nll_loss,
                       qp_loss,
                       rk4_loss,
                       rollout_loss,
                       ver_loss,
)
from .models import (
                       HNN,
                       MODELS,
                       PHNN,
                       LearnedModel,
                       MLPField,
                       NoisyPHNN,
                       Separable,
                       StochasticPHNN,
)
from .ported import MechanicalEnergy, NetworkModel, PortedPHNN, spring_network, transition_loss
from .splitting import splitting_likelihood
from .stochastic_layers import StochasticMLP, with_layer_noise
from .train import CheckpointError, FitResult, fit, load, save

__all__ = [
    "HNN", "LOSSES", "MODELS", "PHNN", "Batch", "CheckpointError", "Dataset", "FitResult",
    "LearnedModel", "Loss", "MLPField", "Separable", "StochasticPHNN", "coisotropy_penalty",
    "default_loss", "diffusion_error", "drift_diffusion_loss", "drift_error", "energy_mse",
    "evaluate", "fit", "flow",
    "gaussian_nll_loss", "generate", "law_comparison", "load", "load_trajectories",
    "mae_over_time", "make_batch", "qp_loss", "rk4_loss", "rollout",
    "rollout_loss", "sample_indices", "save", "state_mse", "uniform", "ver_loss",
    "FilteredNoise", "Multisine", "NetworkModel", "PortedPHNN", "Steps", "spring_network",
    "transition_loss",
]
__all__ += ["StochasticMLP", "coisotropy_residual", "ekf_likelihood", "fit_coisotropic",
            "generator_penalty", "kalman_filter_loss", "observed_only", "splitting_likelihood",
            "with_layer_noise"]
__all__ += ["NoisyPHNN", "parts", "registry"]
__all__ += ["MechanicalEnergy"]
