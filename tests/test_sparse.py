"""The sparse linear layer against the dense reference on 8 × 8 meshes: matrices, natural modes,
aeroelastic modes (right and left), damped eigenvalues and both flutter boundaries."""

import numpy as np
import pytest
import scipy.linalg

import jaxflutter as jf
from jaxflutter import sparse
from jaxflutter.aerodynamics import aerodynamic_influence


@pytest.fixture(scope="module")
def unsymmetric_8():
    """A [0/45/90] clamped panel: B ≠ 0, so K_L is the condensed (dense) Schur complement."""
    ge = jf.graphite_epoxy()
    lam = jf.Laminate([jf.Ply(ge, 0.016, t) for t in (0.0, 45.0, 90.0)])
    return jf.assemble(jf.Panel(3.0, 2.4, lam, "clamped", (8, 8)))


@pytest.fixture(params=["isotropic", "composite", "unsymmetric"])
def model(request):
    return request.getfixturevalue({"isotropic": "isotropic_8", "composite": "composite_8",
                                    "unsymmetric": "unsymmetric_8"}[request.param])


_DENSE_BOUNDARIES = {}


def _dense_boundary(model, yaw, ca):
    """The dense oracle's flutter boundary, computed once per model and flow (two tests ask
    for the composite's at 30°; it costs tens of seconds)."""
    key = (id(model), yaw, ca)
    if key not in _DENSE_BOUNDARIES:
        _DENSE_BOUNDARIES[key] = model, jf.flutter_boundary(model, yaw, ca, eigensolver="dense")
    return _DENSE_BOUNDARIES[key][1]


def _nearest_relative_error(found, reference):
    return max(np.min(np.abs(found - r)) / abs(r) for r in reference)


def test_sparse_matrices_are_the_assembled_ones(model):
    sm = sparse.sparse_matrices(model)
    for name in ("mass", "bending", "ax", "ay", "damping", "membrane", "coupling"):
        dense = np.asarray(getattr(model, name))
        np.testing.assert_allclose(getattr(sm, name).toarray(), dense,
                                   atol=1e-13 * max(np.abs(dense).max(), 1e-300), err_msg=name)
    x = np.random.default_rng(0).standard_normal((model.n_bending, 3))
    np.testing.assert_allclose(sm.stiffness_product(x), np.asarray(model.linear_stiffness) @ x,
                               rtol=1e-10, atol=1e-12 * np.abs(model.linear_stiffness).max())
    abd = np.abs(np.asarray(model.element_abd))
    assert sm.coupled == bool(abd[:, :3, 3:].max() > 1e-8 * abd[:, 3:, 3:].max())  # B ≠ 0


def test_natural_and_aeroelastic_modes_match_the_dense_solve(model):
    sm = sparse.sparse_matrices(model)
    K, M = np.asarray(model.linear_stiffness), np.asarray(model.mass)
    w2 = scipy.linalg.eigh(K, M, eigvals_only=True)
    mu, shapes = sparse.natural_modes(sm, 12)
    np.testing.assert_allclose(mu, w2[:12], rtol=1e-8)
    np.testing.assert_allclose(shapes.T @ M @ shapes, np.eye(12), atol=1e-10)

    A = np.asarray(model.d110 / model.a**3 * aerodynamic_influence(model, 30.0))
    lam = 100.0
    ev = scipy.linalg.eigvals(K + lam * A, M)
    ev = ev[np.argsort(ev.real)]
    mu, right, left = sparse.undamped_modes(sm, lam, 30.0, 12, left=True)
    assert _nearest_relative_error(mu, ev[:10]) < 1e-8
    scale = np.linalg.norm(K + lam * A)
    for i in range(12):  # right and left eigenvectors of the same eigenvalue
        r, lv = right[:, i], left[:, i]
        assert np.linalg.norm((K + lam * A - mu[i] * M) @ r) < 1e-9 * scale * np.linalg.norm(r)
        assert np.linalg.norm(lv @ (K + lam * A - mu[i] * M)) < 1e-9 * scale * np.linalg.norm(lv)


def test_damped_eigenvalues_match_the_dense_solve(model):
    sm = sparse.sparse_matrices(model)
    s_dense = np.asarray(jf.aeroelastic_eigenvalues(model, 150.0, 30.0, 0.1))
    lowest = s_dense[s_dense.imag > 0]
    lowest = lowest[np.argsort(lowest.imag)][:10]
    s, z = sparse.damped_eigenvalues(sm, 150.0, 30.0, 0.1, 30)
    assert _nearest_relative_error(s, lowest) < 1e-8
    nb = model.n_bending
    np.testing.assert_allclose(z[nb:], z[:nb] * s, rtol=1e-8, atol=1e-10 * np.abs(z).max())


def test_damped_crossing_is_the_dense_onset(model, composite_case):
    """Newton's method on the full problem, from a guess 3 % off in λ and 2 % in ω: at the λ it
    returns, the dense spectrum has an eigenvalue on the imaginary axis at its s, and its ∂s/∂λ
    is the dense eigenvalue's central difference."""
    sm, ca, yaw = sparse.sparse_matrices(model), float(composite_case.ca), 30.0
    lam_cr = _dense_boundary(model, yaw, ca).lambda_cr
    s_dense = np.asarray(jf.aeroelastic_eigenvalues(model, lam_cr, yaw, ca))
    s0 = s_dense[np.argmax(s_dense.real)]
    K = np.asarray(model.linear_stiffness + lam_cr * model.d110 / model.a**3
                   * aerodynamic_influence(model, yaw))
    C = np.sqrt(lam_cr * ca) * np.asarray(model.d110 / (model.omega0 * model.a**4)
                                         * model.damping)
    phi0 = scipy.linalg.null_space(K + s0 * C + s0**2 * np.asarray(model.mass), rcond=1e-6)[:, 0]
    phi0 = phi0 + 0.05 * np.random.default_rng(1).standard_normal(phi0.shape)
    lam, s, phi, ds_dlam = sparse.damped_crossing(sm, yaw, ca, 1.03 * lam_cr, 1.02 * s0, phi0)
    assert s.real == 0.0 and lam == pytest.approx(lam_cr, rel=1e-8)
    s_at = np.asarray(jf.aeroelastic_eigenvalues(model, lam, yaw, ca))
    nearest = s_at[np.argmin(np.abs(s_at - s))]
    assert abs(nearest - s) < 1e-9 * abs(s)
    h = 1e-6 * lam  # s(λ) curves sharply here (a near-coalescence): a small step
    fd = [np.asarray(jf.aeroelastic_eigenvalues(model, lam + d, yaw, ca)) for d in (h, -h)]
    fd = [v[np.argmin(np.abs(v - s))] for v in fd]
    assert ds_dlam == pytest.approx((fd[0] - fd[1]) / (2 * h), rel=1e-5)
    assert sparse.damped_crossing(sm, yaw, ca, 1.03 * lam_cr, 1.02 * s0, phi0)[0] == lam


def test_coalescing_pair_is_the_dense_pair(model):
    """Subspace iteration for the two ω² nearest a shift, before and after they coalesce."""
    sm = sparse.sparse_matrices(model)
    lam_c = jf.lambda_coalescence(model, 30.0, eigensolver="dense")
    K = np.asarray(model.linear_stiffness)
    A = np.asarray(model.d110 / model.a**3 * aerodynamic_influence(model, 30.0))
    M = np.asarray(model.mass)
    past = scipy.linalg.eigvals(K + 1.001 * lam_c * A, M)
    shift = float(past[np.argmax(np.abs(past.imag))].real)  # where the pair meets
    for lam in (0.999 * lam_c, 1.001 * lam_c):
        ev = scipy.linalg.eigvals(K + lam * A, M)
        pair = ev[np.argsort(np.abs(ev - shift))[:2]]
        mu, X = sparse.coalescing_pair(sm, lam, 30.0, shift)
        # By imaginary part first: a conjugate pair's real parts agree only to round-off.
        order = [np.lexsort((v.real, v.imag)) for v in (np.asarray(mu), pair)]
        np.testing.assert_allclose(np.asarray(mu)[order[0]], pair[order[1]], rtol=1e-8)
        np.testing.assert_allclose(X.T @ M @ X, np.eye(2), atol=1e-10)
        # X spans an invariant subspace: (K + λA) X = M X R.
        R = X.T @ (K + lam * A) @ X
        assert np.linalg.norm((K + lam * A) @ X - M @ X @ R) < 1e-8 * np.linalg.norm(K @ X)


def test_aeroelastic_basis_matches_the_dense_basis(isotropic_8, isotropic_8_coalescence):
    """The basis from the sparse solve equals the dense one (right and left, up to sign)."""
    lam0 = 0.9 * isotropic_8_coalescence
    basis = jf.aeroelastic_modes(isotropic_8, 6, 0.0, lambda_coalescence=isotropic_8_coalescence)
    K = np.asarray(isotropic_8.linear_stiffness
                   + lam0 * isotropic_8.d110 / isotropic_8.a**3
                   * aerodynamic_influence(isotropic_8, 0.0))
    M = np.asarray(isotropic_8.mass)
    mu, vl, vr = scipy.linalg.eig(K, M, left=True, right=True)
    order = np.argsort(mu.real)[:6]
    np.testing.assert_allclose(np.asarray(basis.frequencies_rad_s) ** 2, mu.real[order],
                               rtol=1e-8)
    R, L = np.asarray(basis.right), np.asarray(basis.left)
    for i, j in enumerate(order):
        for ours, ref in ((R[:, i], vr[:, j].real), (L[:, i], vl[:, j].real)):
            cos = abs(ours @ ref) / (np.linalg.norm(ours) * np.linalg.norm(ref))
            assert cos > 1 - 1e-10
    np.testing.assert_allclose(L.T @ M @ R, np.eye(6), atol=1e-10)


@pytest.mark.parametrize("which, yaw", [("isotropic_8", 0.0), ("composite_8", 30.0)])
def test_flutter_boundaries_match_the_dense_solve(which, yaw, request, composite_case):
    model = request.getfixturevalue(which)
    ca = float(composite_case.ca)
    fast = jf.flutter_boundary(model, yaw, ca, eigensolver="sparse")
    reference = _dense_boundary(model, yaw, ca)
    for name in ("lambda_coalescence", "coalescence_omega_rad_s", "lambda_cr",
                 "cr_omega_rad_s"):
        assert getattr(fast, name) == pytest.approx(getattr(reference, name), rel=1e-8), name


def test_bracketing_fallbacks_give_the_same_boundaries(composite_8, composite_case,
                                                       monkeypatch):
    """Where Newton's method or the pair's subspace iteration does not converge, the refinement
    falls back to ARPACK and Brent's method, with the same result."""
    ca = float(composite_case.ca)
    fast = jf.flutter_boundary(composite_8, 30.0, ca)
    sparse.clear_caches()
    monkeypatch.setattr(sparse, "damped_crossing", lambda *args: None)
    monkeypatch.setattr(sparse, "coalescing_pair", lambda *args: None)
    slow = jf.flutter_boundary(composite_8, 30.0, ca)
    sparse.clear_caches()
    for name in ("lambda_coalescence", "coalescence_omega_rad_s", "lambda_cr",
                 "cr_omega_rad_s"):
        assert getattr(slow, name) == pytest.approx(getattr(fast, name), rel=1e-8), name
    assert (slow.coalescence_modes, slow.cr_modes) == (fast.coalescence_modes, fast.cr_modes)


def test_unknown_eigensolver_is_an_error(isotropic_8):
    with pytest.raises(ValueError, match="eigensolver"):
        jf.flutter_boundary(isotropic_8, eigensolver="lapack")
