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
    reference = jf.flutter_boundary(model, yaw, ca, eigensolver="dense")
    for name in ("lambda_coalescence", "coalescence_omega_rad_s", "lambda_cr",
                 "cr_omega_rad_s"):
        assert getattr(fast, name) == pytest.approx(getattr(reference, name), rel=1e-8), name


def test_unknown_eigensolver_is_an_error(isotropic_8):
    with pytest.raises(ValueError, match="eigensolver"):
        jf.flutter_boundary(isotropic_8, eigensolver="lapack")
