"""Differentiable Lyapunov and continuous algebraic Riccati solvers, and the LQR gain.

No CARE solver ships with JAX, so this module builds one (DESIGN.md):

- **Lyapunov** `A X + X Aᵀ = C`: the Kronecker form (I ⊗ A + A ⊗ I) vec X = vec C solved by
  LU. Exact and differentiable through `jnp.linalg.solve`; the system has m² unknowns, meant for
  the reduced models' state sizes (m ≤ ~60).
- **CARE** `Aᵀ P + P A − P B R⁻¹ Bᵀ P + Q = 0`: forward by the matrix sign function of the
  Hamiltonian [[A, −B R⁻¹ Bᵀ], [−Q, −Aᵀ]] (Newton iteration with determinant scaling, which needs
  only inverses), whose stable invariant subspace gives P; then Newton–Kleinman steps (each a
  Lyapunov solve in the closed-loop matrix) polish P to machine accuracy.
- **Derivatives** by implicit differentiation (`jax.custom_jvp`): differentiating the CARE gives
  A_clᵀ dP + dP A_cl = −(dAᵀ P + P dA + dQ − P dB K − Kᵀ dBᵀ P + Kᵀ dR K), a Lyapunov equation
  in A_cl = A − B K, K = R⁻¹ Bᵀ P. The rule is linear in the tangents, so reverse mode follows by
  transposition; forward and reverse mode both work.

A pair (A, B) that is not stabilisable (or (A, Q) with an unobservable mode on the imaginary
axis) has no stabilising solution: `lqr_gain` raises a `ValueError` for concrete inputs, and
under `jit` an equinox runtime error, never a NaN gain.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

#: Newton iterations of the matrix sign function (quadratic convergence; 30 suffice for any
#: well-posed problem of the sizes here, the rest is a safety margin).
SIGN_ITERATIONS = 60
#: Newton–Kleinman polishing steps after the sign-function estimate.
KLEINMAN_STEPS = 3


def solve_continuous_lyapunov(A: Float[Array, "m m"], C: Float[Array, "m m"]
                              ) -> Float[Array, "m m"]:
    """X with A X + X Aᵀ = C (as `scipy.linalg.solve_continuous_lyapunov(A, C)`)."""
    m = A.shape[0]
    eye = jnp.eye(m, dtype=A.dtype)
    # vec is column-major: vec(A X) = (I ⊗ A) vec X, vec(X Aᵀ) = (A ⊗ I) vec X.
    op = jnp.kron(eye, A) + jnp.kron(A, eye)
    x = jnp.linalg.solve(op, C.T.reshape(-1))
    return x.reshape(m, m).T


def _sign_function(H):
    def body(_, Z):
        # Determinant scaling c = |det Z|^(1/N) speeds up the first iterations.
        _, logdet = jnp.linalg.slogdet(Z)
        c = jnp.exp(logdet / Z.shape[0])
        return 0.5 * (Z / c + c * jnp.linalg.inv(Z))

    return jax.lax.fori_loop(0, SIGN_ITERATIONS, body, H)


def _care_forward(A, B, Q, R):
    n = A.shape[0]
    S = B @ jnp.linalg.solve(R, B.T)
    Qs = 0.5 * (Q + Q.T)
    H = jnp.block([[A, -S], [-Qs, -A.T]])
    W = _sign_function(H)
    # W = −I on the stable invariant subspace, spanned by [I; P]: (W + I) [I; P] = 0, i.e.
    # [W12; W22 + I] P = −[W11 + I; W21] (overdetermined, consistent: least squares).
    eye = jnp.eye(n, dtype=A.dtype)
    lhs = jnp.concatenate([W[:n, n:], W[n:, n:] + eye], axis=0)
    rhs = -jnp.concatenate([W[:n, :n] + eye, W[n:, :n]], axis=0)
    P = jnp.linalg.lstsq(lhs, rhs)[0]
    P = 0.5 * (P + P.T)

    def kleinman(_, P):
        # The Newton step in correction form, Aclᵀ ΔP + ΔP Acl = −Res(P): its right-hand side
        # is the small residual, not Q + P S P, so an ill-conditioned problem (R with a 1e10
        # condition number) keeps the accuracy the sign function's estimate had or gains.
        Acl = A - S @ P
        residual = A.T @ P + P @ A - P @ S @ P + Qs
        dP = solve_continuous_lyapunov(Acl.T, -residual)
        P = P + 0.5 * (dP + dP.T)
        return P

    return jax.lax.fori_loop(0, KLEINMAN_STEPS, kleinman, P)


@jax.custom_jvp
def solve_continuous_are(A: Float[Array, "n n"], B: Float[Array, "n k"], Q: Float[Array, "n n"],
                         R: Float[Array, "k k"]) -> Float[Array, "n n"]:
    """The stabilising solution P of Aᵀ P + P A − P B R⁻¹ Bᵀ P + Q = 0 (as
    `scipy.linalg.solve_continuous_are(A, B, Q, R)`), differentiable in all four arguments.
    Q is used through its symmetric part. Does not check that a stabilising solution exists:
    use `lqr_gain`, or check `closed_loop_is_stable` yourself."""
    return _care_forward(A, B, Q, R)


@solve_continuous_are.defjvp
def _care_jvp(primals, tangents):
    A, B, Q, R = primals
    dA, dB, dQ, dR = tangents
    P = solve_continuous_are(A, B, Q, R)
    K = jnp.linalg.solve(R, B.T @ P)
    Acl = A - B @ K
    dQs = 0.5 * (dQ + dQ.T)
    G = dA.T @ P + P @ dA + dQs - P @ dB @ K - K.T @ dB.T @ P + K.T @ dR @ K
    dP = solve_continuous_lyapunov(Acl.T, -G)
    return P, 0.5 * (dP + dP.T)


def closed_loop_is_stable(A, B, K) -> Array:
    """Whether every eigenvalue of A − B K has a negative real part."""
    return jnp.all(jnp.linalg.eigvals(A - B @ K).real < 0)


def _check_matrices(A, B, Q, R):
    if A.ndim != 2 or A.shape[0] != A.shape[1] or B.ndim != 2 or B.shape[0] != A.shape[0]:
        raise ValueError(f"A must be square (n, n) and B (n, k); got A {A.shape}, B {B.shape}")
    n, k = B.shape
    for name, got, want in (("Q", Q.shape, (n, n)), ("R", R.shape, (k, k))):
        if got != want:
            raise ValueError(f"{name} has shape {got}, expected {want}")


def lqr_gain_and_status(A: Float[Array, "n n"], B: Float[Array, "n k"], Q: Float[Array, "n n"],
                        R: Float[Array, "k k"]) -> tuple[Float[Array, "k n"], Array]:
    """(K, ok): `lqr_gain` without raising, for a batch in which some (A, B) may not be
    stabilisable; `ok` is False there (and K is not a stabilising gain)."""
    A, B, Q, R = (jnp.asarray(v, dtype=float) for v in (A, B, Q, R))
    _check_matrices(A, B, Q, R)
    concrete = not any(isinstance(v, jax.core.Tracer) for v in (A, B, Q, R))
    if concrete and np.any(np.linalg.eigvalsh(0.5 * np.asarray(R + R.T)) <= 0):
        raise ValueError("R must be symmetric positive definite")
    P = solve_continuous_are(A, B, Q, R)
    K = jnp.linalg.solve(R, B.T @ P)
    return K, jnp.all(jnp.isfinite(K)) & closed_loop_is_stable(A, B, K)


def lqr_gain(A: Float[Array, "n n"], B: Float[Array, "n k"], Q: Float[Array, "n n"],
             R: Float[Array, "k k"]) -> Float[Array, "k n"]:
    """The LQR gain K = R⁻¹ Bᵀ P minimising ∫ (xᵀ Q x + uᵀ R u) dt for ẋ = A x + B u,
    u = −K x (paper eqs. 28–30). Differentiable (see the module docstring).

    Raises `ValueError` (or, under `jit`, an equinox runtime error) if (A, B) is not
    stabilisable — no stabilising Riccati solution exists — or R is not positive definite.
    """
    A, B, Q, R = (jnp.asarray(v, dtype=float) for v in (A, B, Q, R))
    K, ok = lqr_gain_and_status(A, B, Q, R)
    concrete = not any(isinstance(v, jax.core.Tracer) for v in (A, B, Q, R))
    if concrete:
        if not bool(ok):
            raise ValueError("(A, B) is not stabilisable: the Riccati equation has no "
                             "stabilising solution (an unstable mode the actuators cannot reach)")
        return K
    return eqx.error_if(K, ~ok, "(A, B) is not stabilisable: no stabilising Riccati solution")
