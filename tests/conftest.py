"""Tests run in float64: orders and conservation are checked to tight tolerances."""

import jax

jax.config.update("jax_enable_x64", True)
