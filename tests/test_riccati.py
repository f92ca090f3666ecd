"""The differentiable Lyapunov/CARE solvers and the LQR gain against SciPy and finite
differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import jaxflutter as jf
from jaxflutter.riccati import solve_continuous_are, solve_continuous_lyapunov


def _system(rng, n, k):
    A = rng.normal(size=(n, n))
    B = rng.normal(size=(n, k))
    L = rng.normal(size=(n, n))
    Q = L @ L.T / n + 0.1 * np.eye(n)
    M = rng.normal(size=(k, k))
    R = M @ M.T + 0.5 * np.eye(k)
    return A, B, Q, R


def _scipy_gain(A, B, Q, R):
    return np.linalg.solve(R, B.T @ scipy.linalg.solve_continuous_are(A, B, Q, R))


@pytest.mark.parametrize("n, k, seed", [(2, 1, 0), (4, 2, 1),  # each size compiles anew
                                        pytest.param(8, 3, 2, marks=pytest.mark.slow),
                                        pytest.param(14, 7, 3, marks=pytest.mark.slow)])
def test_lqr_gain_matches_scipy(n, k, seed):
    A, B, Q, R = _system(np.random.default_rng(seed), n, k)
    P = np.asarray(solve_continuous_are(A, B, Q, R))
    P_ref = scipy.linalg.solve_continuous_are(A, B, Q, R)
    np.testing.assert_allclose(P, P_ref, rtol=1e-8, atol=1e-8 * np.abs(P_ref).max())
    K_ref = _scipy_gain(A, B, Q, R)
    np.testing.assert_allclose(jf.lqr_gain(A, B, Q, R), K_ref, rtol=1e-8,
                               atol=1e-8 * np.abs(K_ref).max())


def test_lqr_gain_on_the_panel(aem2_8):
    """The 2-AEM panel past flutter (λ = 800, unstable), driven by modal forces."""
    A = np.asarray(aem2_8.linear_state_matrix(800.0, 0.0, 0.01))
    assert np.max(np.linalg.eigvals(A).real) > 0
    n = aem2_8.size
    B = np.concatenate([np.zeros((n, n)), np.eye(n)])
    omega = np.sqrt(np.abs(np.linalg.eigvals(A[n:, :n])))
    Q = np.diag(np.concatenate([omega, omega]))
    R = 1e-2 * np.eye(n)
    K = np.asarray(jf.lqr_gain(A, B, Q, R))
    K_ref = _scipy_gain(A, B, Q, R)
    np.testing.assert_allclose(K, K_ref, rtol=1e-8, atol=1e-8 * np.abs(K_ref).max())
    assert np.max(np.linalg.eigvals(A - B @ K).real) < 0


def test_lyapunov_matches_scipy():
    rng = np.random.default_rng(4)
    A = rng.normal(size=(6, 6)) - 3 * np.eye(6)
    C = rng.normal(size=(6, 6))
    np.testing.assert_allclose(solve_continuous_lyapunov(A, C),
                               scipy.linalg.solve_continuous_lyapunov(A, C), atol=1e-12)


def test_lqr_gradient_matches_central_differences():
    rng = np.random.default_rng(5)
    A, B, Q, R = _system(rng, 4, 2)
    W = rng.normal(size=(2, 4))

    def objective(A, B, Q, R):
        return jnp.sum(W * jf.lqr_gain(A, B, Q, R))

    grads = jax.grad(objective, argnums=(0, 1, 2, 3))(A, B, Q, R)
    eps = 1e-6
    for i, (X, g) in enumerate(zip((A, B, Q, R), grads)):
        D = rng.normal(size=X.shape)
        if i >= 2:  # Q and R are symmetric: perturb them symmetrically
            D = D + D.T
        args_p, args_m = [A, B, Q, R], [A, B, Q, R]
        args_p[i], args_m[i] = X + eps * D, X - eps * D
        fd = (objective(*args_p) - objective(*args_m)) / (2 * eps)
        np.testing.assert_allclose(float(jnp.sum(g * D)), float(fd), rtol=1e-5)
    # Forward mode gives the same directional derivative.
    D = rng.normal(size=A.shape)
    _, jvp = jax.jvp(lambda a: objective(a, B, Q, R), (A,), (D,))
    np.testing.assert_allclose(float(jvp), float(jnp.sum(grads[0] * D)), rtol=1e-10)


def test_unstabilisable_pair_is_a_clear_error():
    A = np.diag([1.0, -1.0])  # the unstable mode x1 gets no input
    B = np.array([[0.0], [1.0]])
    with pytest.raises(ValueError, match="stabilisable"):
        jf.lqr_gain(A, B, np.eye(2), np.eye(1))
    with pytest.raises(Exception, match="stabilisable"):
        jax.jit(jf.lqr_gain)(A, B, np.eye(2), np.eye(1)).block_until_ready()
    with pytest.raises(ValueError, match="R"):
        jf.lqr_gain(np.eye(2), B, np.eye(2), -np.eye(1))
    with pytest.raises(ValueError, match="Q"):
        jf.lqr_gain(np.eye(2), B, np.eye(3), np.eye(1))
