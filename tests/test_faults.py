"""Injected faults: each gives one clear error or the right outcome, never a NaN passed off as a
result. (A fixed-step run outside its stability interval, `step_unstable`: test_design; an EKF
with no sensors and a model with no actuators: test_control.)"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl

import jaxflutter as jf
from jaxflutter import control, sparse
from jaxflutter.simulate import lco_batch


@pytest.mark.parametrize("field, value", [("cubic", np.nan), ("stiffness", np.inf),
                                          ("aero_x", -np.inf), ("panel_output", np.nan)])
def test_a_reduced_model_with_nan_or_inf_is_refused_by_every_solve(aem2_8, field, value):
    tensor = getattr(aem2_8, field)
    bad = eqx.tree_at(lambda r: getattr(r, field), aem2_8,
                      tensor.at[(0,) * tensor.ndim].set(value))
    k = 2 * aem2_8.size
    with_actuator = eqx.tree_at(lambda r: r.actuation, bad, jnp.ones((aem2_8.size, 1)))
    for solve in (lambda: jf.lco_response(bad, 800.0),
                  lambda: lco_batch(bad, jnp.array([800.0]), jnp.zeros(1)),
                  lambda: jf.simulate(bad, jnp.zeros(k), jnp.linspace(0, 1, 4), 800.0),
                  lambda: jf.lco_sweep(bad, [800.0], progress=False),
                  lambda: jf.critical_pressure(bad, 0.0, 0.01),
                  lambda: control.controller_gain(with_actuator, 800.0),
                  lambda: control.closed_loop(with_actuator, jnp.zeros((1, k)), 800.0,
                                              v_max=820.0)):
        with pytest.raises(ValueError, match=f"rom.{field} holds NaN or inf"):
            solve()


def test_a_gain_with_nan_is_refused(aem2_8):
    rom = eqx.tree_at(lambda r: r.actuation, aem2_8, jnp.ones((aem2_8.size, 1)))
    gain = jnp.full((1, 2 * aem2_8.size), jnp.nan)
    with pytest.raises(ValueError, match="gain holds NaN"):
        control.closed_loop(rom, gain, 800.0, v_max=820.0)


@pytest.mark.parametrize("field", ["element_mass", "element_bending"])
def test_an_indefinite_element_matrix_is_a_clear_error(isotropic_8, field):
    """A negative density or stiffness in one element: refused before the eigen-solves (they
    returned NaN frequencies and 'no flutter boundary found')."""
    model = eqx.tree_at(lambda m: getattr(m, field), isotropic_8,
                        getattr(isotropic_8, field).at[10].multiply(-50.0))
    for solve in (lambda: jf.natural_modes(model, 4), lambda: jf.flutter_boundary(model),
                  lambda: sparse.natural_modes(sparse.sparse_matrices(model), 4)):
        with pytest.raises(ValueError, match=f"model.{field}: element 10 is not positive"):
            solve()


def test_a_singular_mass_matrix_gives_the_finite_modes_or_a_clear_error(isotropic_8):
    """Massless elements (a singular M): the sparse shift-invert solve finds the finite
    eigenvalues of K x = ω² M x, those of the dense generalised problem (SciPy; the others
    are infinite), also through `natural_modes`; its dense Cholesky-based solve says it needs
    M definite."""
    model = eqx.tree_at(lambda m: m.element_mass, isotropic_8,
                        isotropic_8.element_mass.at[:20].set(0.0))
    omega2, _ = sparse.natural_modes(sparse.sparse_matrices(model), 4)
    K, M = np.asarray(model.linear_stiffness), np.asarray(model.mass)
    assert np.linalg.matrix_rank(M) < M.shape[0]
    mu = sl.eig(K, M, right=False)
    reference = np.sort(mu[np.isfinite(mu)].real)[:4]
    np.testing.assert_allclose(omega2, reference, rtol=1e-8)
    np.testing.assert_allclose(np.asarray(jf.natural_modes(model, 4).frequencies_rad_s) ** 2,
                               reference, rtol=1e-8)  # the sparse solve is the default
    with pytest.raises(ValueError, match="mass matrix is singular"):
        jf.natural_modes(model, 4, dense=True)
    boundary = jf.flutter_boundary(model)
    assert np.isfinite(boundary.lambda_cr) and boundary.lambda_cr > 0


def test_a_panel_with_rigid_modes_has_zero_frequencies_and_no_flutter_boundary(isotropic_8):
    """No stiffness at all (every mode rigid, as an unconstrained plate's rigid modes): the
    natural frequencies are 0 (the right outcome), the flutter search says why it has no
    boundary (it failed with 'math domain error')."""
    model = eqx.tree_at(lambda m: m.element_bending, isotropic_8,
                        jnp.zeros_like(isotropic_8.element_bending))
    np.testing.assert_allclose(np.asarray(jf.natural_modes(model, 4).frequencies_rad_s), 0.0,
                               atol=1e-6)
    with pytest.raises(ValueError, match="rigid-body mode"):
        jf.flutter_boundary(model)


def test_an_actuator_set_that_cannot_reach_the_flutter_mode_is_a_clear_error(aem2_8):
    """Above λ_cr the linear model is unstable; an actuator with no authority over it (zero
    coupling) cannot stabilise it: no stabilising Riccati solution, an error that says so."""
    rom = eqx.tree_at(lambda r: r.actuation, aem2_8, jnp.zeros((aem2_8.size, 1)))
    lam = 1.5 * jf.critical_pressure(aem2_8, 0.0, 0.01)
    with pytest.raises(ValueError, match="not stabilisable at lam"):
        control.controller_gain(rom, lam, 0.0, 0.01)


def _exact_care(A, B, Q, R, P0, digits=40, steps=4):
    """The CARE's stabilising solution to `digits` digits: Newton's method in mpmath from a
    double-precision solution `P0` (each step a Kronecker-form Lyapunov solve)."""
    import mpmath as mp

    mp.mp.dps = digits
    n = A.shape[0]
    Am, Qm = mp.matrix(A.tolist()), mp.matrix(Q.tolist())
    Bm = mp.matrix(B.tolist())
    S = Bm * mp.inverse(mp.matrix(R.tolist())) * Bm.T
    P = mp.matrix(P0.tolist())
    for _ in range(steps):
        Acl = Am - S * P
        residual = Am.T * P + P * Am - P * S * P + Qm
        op = mp.zeros(n * n, n * n)  # vec(Aclᵀ X + X Acl), row-major vec
        for i in range(n):
            for j in range(n):
                for k in range(n):
                    op[i * n + j, k * n + j] += Acl[k, i]
                    op[i * n + j, i * n + k] += Acl[k, j]
        dP = mp.lu_solve(op, mp.matrix([-residual[i, j] for i in range(n) for j in range(n)]))
        P = P + mp.matrix([[dP[i * n + j] for j in range(n)] for i in range(n)])
    return np.array(P.tolist(), dtype=float)


@pytest.mark.parametrize("construction", ["control weight", "similarity"])
def test_riccati_with_condition_1e10_against_scipy(construction):
    """CARE problems whose data have condition number ≥ 1e10: R = diag(1, 1e-10), or
    A = T D T⁻¹ with cond(T) = 10^5.5 (cond(A) = 2.6e10). Against a 40-digit solution (Newton
    in mpmath from SciPy's) the gain's relative error is within 1e-5; measured: control weight
    6.6e-6 (SciPy's `solve_continuous_are` 8.8e-8), similarity 8.9e-7 (SciPy 9.9e-7). The
    closed loop is stable."""
    rng = np.random.default_rng(0)
    n, k = 8, 2
    A, B = rng.standard_normal((n, n)), rng.standard_normal((n, k))
    Q, R = np.eye(n), np.eye(k)
    if construction == "control weight":
        R = np.diag([1.0, 1e-10])
        rtol = 1e-5
    else:
        U, _, Vt = np.linalg.svd(rng.standard_normal((n, n)))
        T = U @ np.diag(np.logspace(0, -5.5, n)) @ Vt
        A = T @ np.diag(rng.standard_normal(n)) @ np.linalg.inv(T)
        rtol = 1e-5
    assert max(np.linalg.cond(R), np.linalg.cond(A)) >= 1e10
    P_scipy = sl.solve_continuous_are(A, B, Q, R)
    K_exact = np.linalg.solve(R, B.T @ _exact_care(A, B, Q, R, P_scipy))
    K = np.asarray(jf.lqr_gain(A, B, Q, R))

    def error(K):
        return np.linalg.norm(K - K_exact) / np.linalg.norm(K_exact)

    scipy_error = error(np.linalg.solve(R, B.T @ P_scipy))
    print(f"{construction}: gain error {error(K):.1e} (SciPy {scipy_error:.1e})")
    assert error(K) <= rtol
    assert np.all(np.linalg.eigvals(A - B @ K).real < 0)
