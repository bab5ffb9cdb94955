"""Training data for port-Hamiltonian networks: generated from any SPHS, or loaded.

A [`Dataset`][sphnn.nn.data.Dataset] holds ``N`` trajectories on a common number of times ``T``:
times ``t (N, T)``, states ``x (N, T, n)``, time derivatives ``dx (N, T, n)``
and, when known, the true energy ``energy (N, T)``. Splits are by trajectory
(never by time point, so that validation and test states are unseen paths).

Derivatives are exact where the generating system is deterministic (the
vector field evaluated at the true states, as Desai et al. did) and forward
finite differences ``(x_{k+1} − x_k)/Δt`` otherwise (for an SDE the forward
difference is the Euler estimate of the Itô drift, ``E[ΔX]/Δt = f + O(Δt)``).
"""

from __future__ import annotations

from ._batching import Batch, make_batch, sample_indices
from ._dataset import FORMAT, FORMAT_VERSION, Dataset, load_trajectories
from ._generation import generate, uniform
from ._readers import CSV_COLUMNS, CSV_LAYOUT, estimate_derivatives, read_trajectories

__all__ = ["CSV_COLUMNS", "CSV_LAYOUT", "FORMAT", "FORMAT_VERSION", "Batch", "Dataset",
           "estimate_derivatives", "generate", "load_trajectories", "make_batch",
           "read_trajectories", "sample_indices", "uniform"]
