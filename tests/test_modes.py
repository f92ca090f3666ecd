"""In-vacuo modes against SciPy and the exact simply supported plate frequencies."""

import jax
import numpy as np
import pytest
import scipy.linalg

import jaxflutter as jf


def _exact_ss(case, count):
    lam = case.panel.laminate
    D, rho_h = float(lam.d110), float(lam.mass_per_area)
    a, b = float(case.panel.a), float(case.panel.b)
    w = sorted(np.pi**2 * (m**2 / a**2 + n**2 / b**2) * np.sqrt(D / rho_h)
               for m in range(1, 8) for n in range(1, 8))
    return np.array(w[:count])


@pytest.mark.parametrize("dense", [None, True])
def test_natural_modes_match_scipy(composite_8, dense):
    """The sparse shift-invert solve (the default for a few modes) and the dense one: SciPy's
    eigenvalues, mass-normalised shapes that are eigenvectors (no degenerate pair here)."""
    nm = jf.natural_modes(composite_8, 10, dense=dense)
    K, M = np.asarray(composite_8.bending), np.asarray(composite_8.mass)
    ref, vectors = scipy.linalg.eigh(K, M)
    np.testing.assert_allclose(np.asarray(nm.frequencies_rad_s) ** 2, ref[:10], rtol=1e-10)
    X = np.asarray(nm.shapes)
    np.testing.assert_allclose(X.T @ M @ X, np.eye(10), atol=1e-10)
    np.testing.assert_allclose(np.abs(np.sum(X * (M @ vectors[:, :10]), axis=0)), 1.0,
                               rtol=1e-8)  # each shape is SciPy's, up to sign


def test_natural_modes_take_the_dense_solve_where_the_sparse_one_cannot(isotropic_8):
    """All modes, a traced model or ARPACK's limit (k < nb − 1, with the sparse solve's margin
    of 6 modes): the dense solve; asking for the sparse one there is refused by name."""
    nb = isotropic_8.n_bending
    assert jf.natural_modes(isotropic_8).frequencies_rad_s.shape == (nb,)
    np.testing.assert_allclose(jf.natural_modes(isotropic_8, nb - 1).frequencies_rad_s,
                               jf.natural_modes(isotropic_8).frequencies_rad_s[:nb - 1])
    traced = jax.jit(lambda m: jf.natural_modes(m, 4).frequencies_rad_s)(isotropic_8)
    np.testing.assert_allclose(traced, jf.natural_modes(isotropic_8, 4).frequencies_rad_s,
                               rtol=1e-10)
    for n_modes in (None, nb - 7):
        with pytest.raises(ValueError, match="dense: the sparse solve"):
            jf.natural_modes(isotropic_8, n_modes, dense=False)


def test_isotropic_ss_frequencies_exact_and_converging(isotropic_case):
    exact = _exact_ss(isotropic_case, 6)
    errors = {}
    for n in (4, 8, 12, 16):
        model = jf.assemble(isotropic_case.panel.with_mesh((n, n)))
        w = np.asarray(jf.natural_modes(model, 6).frequencies_rad_s)
        errors[n] = np.abs(w / exact - 1)
    assert errors[12].max() < 5e-3  # the default mesh (12 × 12) within 0.5 %
    for coarse, fine in ((4, 8), (8, 12), (12, 16)):
        assert np.all(errors[fine] < errors[coarse])
    # Conforming element: frequencies converge from above at about h⁴.
    rate = np.log(errors[8] / errors[16]) / np.log(2.0)
    assert np.all(rate > 3.5)


def test_bad_mode_count(isotropic_8):
    with pytest.raises(ValueError, match="n_modes"):
        jf.natural_modes(isotropic_8, 0)
