"""In-vacuo modes against SciPy and the exact simply supported plate frequencies."""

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


def test_natural_modes_match_scipy(composite_8):
    nm = jf.natural_modes(composite_8, 10)
    ref = scipy.linalg.eigh(np.asarray(composite_8.bending), np.asarray(composite_8.mass),
                            eigvals_only=True)[:10]
    np.testing.assert_allclose(np.asarray(nm.frequencies_rad_s) ** 2, ref, rtol=1e-10)
    X = np.asarray(nm.shapes)
    np.testing.assert_allclose(X.T @ np.asarray(composite_8.mass) @ X, np.eye(10), atol=1e-10)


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
