"""Tests run in float64: orders and conservation are checked to tight tolerances.

Run-time checks, in every test module: sphnn is imported through jaxtyping's
import hook, so every annotated function and module of the package checks its
shapes and types (jaxtyping + beartype, with PEP 484's numeric tower: an ``int``
is a valid ``float``, as for the static checker), and implicit rank promotion is
an error (``jax_numpy_rank_promotion="raise"``). ``@pytest.mark.unchecked``
turns both off for one test, with a one-line reason where it is used.
``SPHNN_TYPECHECK=0`` skips the hook (rank promotion still raises).
"""

import os

import jax
import jaxtyping
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")

if os.environ.get("SPHNN_TYPECHECK", "1") != "0":
    jaxtyping.install_import_hook(
        "sphnn", "beartype.beartype(conf=beartype.BeartypeConf(is_pep484_tower=True))")


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "unchecked: no run-time shape/type or rank-promotion checks for this test")


@pytest.fixture(autouse=True)
def _unchecked(request):
    if not request.node.get_closest_marker("unchecked"):
        yield
        return
    jaxtyping.config.update("jaxtyping_disable", True)
    try:
        with jax.numpy_rank_promotion("allow"):
            yield
    finally:
        jaxtyping.config.update("jaxtyping_disable", False)
