"""Tests run in float64: orders and conservation are checked to tight tolerances.

Run-time checks: sphnn is imported through jaxtyping's import hook, so every
annotated function and module of the package checks its shapes and types
(jaxtyping + beartype) when the checks are on, and implicit rank promotion is
an error (``jax_numpy_rank_promotion="raise"``). They are on for the test
modules in ``CHECKED`` (verified under both checks) and off elsewhere until a
module is verified and added; ``@pytest.mark.unchecked`` turns them off for
one test (a test of the library's own friendly error for a bad argument, which
the type check would pre-empt). ``SPHNN_CHECK_ALL=1`` turns them on in every
module (to verify one before adding it); ``SPHNN_TYPECHECK=0`` skips the hook.
"""

import os

import jax
import jaxtyping
import pytest

jax.config.update("jax_enable_x64", True)

if os.environ.get("SPHNN_TYPECHECK", "1") != "0":
    jaxtyping.install_import_hook("sphnn", "beartype.beartype")
jaxtyping.config.update("jaxtyping_disable", True)  # on per test below

CHECKED = {
    "test_calculus",
    "test_discrete_gradient",
    "test_explicit_schemes",
    "test_helpers",
    "test_house",
    "test_solve",
    "test_structure",
    "test_systems",
}


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "unchecked: no run-time shape/type or rank-promotion checks for this test")


@pytest.fixture(autouse=True)
def _runtime_checks(request):
    module = request.module.__name__.rpartition(".")[2]
    everywhere = os.environ.get("SPHNN_CHECK_ALL") == "1"  # to verify a module before adding it
    if (module not in CHECKED and not everywhere) or request.node.get_closest_marker("unchecked"):
        yield
        return
    jaxtyping.config.update("jaxtyping_disable", False)
    try:
        with jax.numpy_rank_promotion("raise"):
            yield
    finally:
        jaxtyping.config.update("jaxtyping_disable", True)
