"""PHS (structure.py): the port-Hamiltonian drift and outputs, and that every
malformed structure is refused with a ValueError naming what is wrong.

The large-operator checks (agents_ring above the dense limit) go through the
random-probe path of the validation, the small ones through the dense path.
"""

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest

import sphnn
from sphnn.systems import agents_ring

J2 = sphnn.canonical_J(1)


def quad(x):
    return 0.5 * jnp.sum(x**2)


# ------------------------------------------------------------ the structure
def test_canonical_J():
    expected = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-1, 0, 0, 0], [0, -1, 0, 0]])
    np.testing.assert_array_equal(sphnn.canonical_J(2), expected)


def test_drift_output_and_sizes():
    # H = ½ xᵀQx with a non-diagonal Q, so ∇H = Qx mixes components.
    Q = jnp.array([[2.0, 0.5], [0.5, 1.0]])
    R = jnp.array([[0.0, 0.0], [0.0, 0.3]])
    G = jnp.array([[1.0], [2.0]])
    S = jnp.array([[0.1, 0.0], [0.2, 0.4]])
    sys = sphnn.PHS(lambda x: 0.5 * x @ Q @ x, J2, R=R, G=G, noise=S)
    x, u = jnp.array([0.7, -1.3]), jnp.array([0.25])
    e = Q @ x
    np.testing.assert_allclose(sys.grad_H(x), e, rtol=1e-14)
    np.testing.assert_allclose(sys.drift(0.0, x, u), (J2 - R) @ e + G @ u, rtol=1e-14)
    np.testing.assert_allclose(sys.output(0.0, x), G.T @ e, rtol=1e-14)
    np.testing.assert_allclose(sys.noise_output(0.0, x), S.T @ e, rtol=1e-14)
    np.testing.assert_allclose(sys.diffusion(0.0, x), S)
    assert (sys.state_dim, sys.input_dim, sys.noise_dim) == (2, 1, 2)
    # Additive Itô noise: the Stratonovich drift is the same.
    np.testing.assert_allclose(sys.stratonovich_drift(0.0, x, u), sys.drift(0.0, x, u))


def test_state_dependent_structure_is_evaluated_at_x():
    J = lambda x: x[0] * J2
    R = lambda x: jnp.diag(jnp.array([0.0, x[1] ** 2]))
    sys = sphnn.PHS(quad, J, R=R, state_dim=2)
    x = jnp.array([2.0, 3.0])
    np.testing.assert_allclose(sys.drift(0.0, x), (2.0 * J2 - jnp.diag(jnp.array([0, 9.0]))) @ x)


def test_drivers_stack_columns():
    # B = [ε_S V_S, ε_C G diag(u), Σ], noise_increment = B ΔW without forming B.
    S = jnp.array([[0.0], [0.5]])
    G = jnp.array([[0.0], [1.0]])
    sys = sphnn.PHS(quad, J2, R=jnp.diag(jnp.array([0.0, 0.2])), G=G, noise=S,
                    structure_noise=0.3, control_noise=0.1)
    x, u, dW = jnp.array([1.0, 2.0]), jnp.array([4.0]), jnp.array([0.1, -0.2, 0.3])
    V = sys.structure_field(x)
    B = jnp.concatenate([0.3 * V[:, None], 0.1 * G * u[None, :], S], axis=1)
    np.testing.assert_allclose(sys.diffusion(0.0, x, u), B)
    np.testing.assert_allclose(sys.noise_increment(0.0, x, dW, u), B @ dW, rtol=1e-14)
    assert sys.noise_dim == 3
    np.testing.assert_array_equal(sys.stratonovich_mask, [True, True, False])


# --------------------------------------------------------- invalid inputs
def test_non_skew_J():
    with pytest.raises(ValueError, match="J must be skew-symmetric"):
        sphnn.PHS(quad, jnp.array([[0.0, 1.0], [1.0, 0.0]]))


def test_non_square_J():
    with pytest.raises(ValueError, match="J must be a square"):
        sphnn.PHS(quad, jnp.zeros((2, 3)))


def test_state_dependent_J_checked_at_given_states():
    # Skew at the probe, not at x[0] = 1: validate(xs) must find it.
    sys = sphnn.PHS(quad, lambda x: J2 + x[0] ** 8 * jnp.eye(2) * (x[0] > 0.9), state_dim=2)
    with pytest.raises(ValueError, match=r"J must be skew-symmetric.*x = \[1, 0\]"):
        sys.validate(jnp.array([[0.0, 0.0], [1.0, 0.0]]))


def test_non_symmetric_R():
    with pytest.raises(ValueError, match="R must be symmetric"):
        sphnn.PHS(quad, J2, R=jnp.array([[1.0, 0.5], [0.0, 1.0]]))


def test_non_psd_R():
    with pytest.raises(ValueError, match="R must be positive semi-definite: min eigenvalue -1"):
        sphnn.PHS(quad, J2, R=jnp.diag(jnp.array([1.0, -1.0])))


def test_G_wrong_rows():
    with pytest.raises(ValueError, match=r"G must have shape \(2, 1\)"):
        sphnn.PHS(quad, J2, G=jnp.ones((3, 1)))


def test_G_vector_instead_of_matrix():
    with pytest.raises(ValueError, match=r"G must be an \(2, m\) matrix"):
        sphnn.PHS(quad, J2, G=jnp.ones(2))


def test_noise_wrong_shape():
    with pytest.raises(ValueError, match=r"noise must have shape \(2, 1\)"):
        sphnn.PHS(quad, J2, noise=jnp.ones((1, 1)))


def test_noise_callable_returning_a_vector():
    with pytest.raises(ValueError, match=r"noise must be an \(2, m\) matrix"):
        sphnn.PHS(quad, J2, noise=lambda x: 0.1 * x)


def test_nan_in_H():
    with pytest.raises(ValueError, match="hamiltonian is not finite"):
        sphnn.PHS(lambda x: jnp.sum(x**2) * jnp.nan, J2)


def test_nan_in_J():
    with pytest.raises(ValueError, match="J is not finite"):
        sphnn.PHS(quad, jnp.array([[0.0, jnp.nan], [-1.0, 0.0]]))


def test_hamiltonian_non_scalar():
    with pytest.raises(ValueError, match=r"hamiltonian must return a scalar, got shape \(2,\)"):
        sphnn.PHS(lambda x: x**2, J2)


@pytest.mark.unchecked  # the library's own message, which a type check pre-empts
def test_hamiltonian_not_callable():
    with pytest.raises(ValueError, match="hamiltonian must be a callable"):
        sphnn.PHS(jnp.ones(2), J2)


@pytest.mark.unchecked  # the library's own message, which a type check pre-empts
def test_bad_convention():
    with pytest.raises(ValueError, match="convention must be 'ito' or 'stratonovich', got 'strat'"):
        sphnn.PHS(quad, J2, noise=jnp.ones((2, 1)), convention="strat")


def test_correlation_wrong_shape():
    with pytest.raises(ValueError, match=r"correlation must be \(2, 2\)"):
        sphnn.PHS(quad, J2, noise=jnp.eye(2), correlation=jnp.eye(3))


def test_correlation_not_psd():
    with pytest.raises(ValueError, match="correlation must be positive semi-definite"):
        sphnn.PHS(quad, J2, noise=jnp.eye(2), correlation=jnp.array([[1.0, 1.5], [1.5, 1.0]]))


def test_correlation_not_symmetric():
    with pytest.raises(ValueError, match="correlation must be symmetric"):
        sphnn.PHS(quad, J2, noise=jnp.eye(2), correlation=jnp.array([[1.0, 0.2], [0.1, 1.0]]))


def test_callable_J_needs_state_dim():
    with pytest.raises(ValueError, match="pass state_dim"):
        sphnn.PHS(quad, lambda x: J2)


def test_valid_singular_correlation_accepted():
    # Perfectly correlated drivers (C singular, PSD) are allowed.
    sys = sphnn.PHS(quad, J2, noise=jnp.eye(2), correlation=jnp.ones((2, 2)))
    assert sys.noise_dim == 2


# ----------------------------------------------- large (lineax) operators
def _ring_with(N, **fields):
    base = agents_ring(N=N)
    parts = dict(J=base.J, R=base.R, G=base.G, noise=base.noise)
    parts.update(fields)
    return sphnn.PHS(base.hamiltonian, **parts)


@pytest.mark.parametrize("N", [6, 300])  # 2N = 600 > 512 uses the probe check
def test_agents_ring_negative_R_refused(N):
    base = agents_ring(N=N)
    state = jax.ShapeDtypeStruct((2 * N,), jnp.float64)
    neg = lx.FunctionLinearOperator(lambda z: -base.R.mv(z), state)
    with pytest.raises(ValueError, match="R must be positive semi-definite"):
        _ring_with(N, R=neg)


@pytest.mark.parametrize("N", [6, 300])
def test_agents_ring_non_symmetric_R_refused(N):
    state = jax.ShapeDtypeStruct((2 * N,), jnp.float64)
    shift = lx.FunctionLinearOperator(lambda z: jnp.roll(z, 1), state)
    with pytest.raises(ValueError, match="R must be symmetric"):
        _ring_with(N, R=shift)


@pytest.mark.parametrize("N", [6, 300])
def test_agents_ring_non_skew_J_refused(N):
    base = agents_ring(N=N)
    state = jax.ShapeDtypeStruct((2 * N,), jnp.float64)
    bad = lx.FunctionLinearOperator(lambda z: base.J.mv(z) + 0.1 * z, state)
    with pytest.raises(ValueError, match="J must be skew-symmetric"):
        _ring_with(N, J=bad)


def test_agents_ring_wrong_R_size_refused():
    state = jax.ShapeDtypeStruct((10,), jnp.float64)
    with pytest.raises(ValueError, match=r"R must have shape \(600, 600\)"):
        _ring_with(300, R=lx.FunctionLinearOperator(lambda z: z, state))
