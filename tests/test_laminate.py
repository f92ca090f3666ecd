"""Materials and classical laminated plate theory against independent hand computations."""

import numpy as np
import pytest

import jaxflutter as jf
from jaxflutter.laminate import transformed_reduced_stiffness


def _qbar_by_rotation(Q, angle_deg):
    """Independent Q̄: rotate the stiffness with the Reuter-corrected transformation."""
    t = np.deg2rad(angle_deg)
    c, s = np.cos(t), np.sin(t)
    T = np.array([[c * c, s * s, 2 * c * s], [s * s, c * c, -2 * c * s],
                  [-c * s, c * s, c * c - s * s]])
    R = np.diag([1.0, 1.0, 2.0])
    return np.linalg.inv(T) @ Q @ R @ T @ np.linalg.inv(R)


@pytest.mark.parametrize("angle", [-40.0, 0.0, 30.0, 40.0, 90.0])
def test_qbar_matches_rotation(angle):
    Q = np.asarray(jf.graphite_epoxy().reduced_stiffness())
    np.testing.assert_allclose(np.asarray(transformed_reduced_stiffness(Q, angle)),
                               _qbar_by_rotation(Q, angle), rtol=1e-12, atol=1e-6)


def test_abd_of_minus40_40_minus40_by_hand():
    ge = jf.graphite_epoxy()
    t = 0.016
    lam = jf.Laminate([jf.Ply(ge, t, -40.0), jf.Ply(ge, t, 40.0), jf.Ply(ge, t, -40.0)])
    A, B, D = (np.asarray(m) for m in lam.abd())
    # Hand computation: Q from the engineering constants, Q̄ by rotation, z integrals by
    # Simpson's rule on each ply (exact for the quadratic z² weight).
    E1, E2, G12, nu12 = 22.5e6, 1.17e6, 0.66e6, 0.22
    nu21 = nu12 * E2 / E1
    d = 1 - nu12 * nu21
    Q = np.array([[E1 / d, nu12 * E2 / d, 0], [nu12 * E2 / d, E2 / d, 0], [0, 0, G12]])
    z = np.array([-1.5, -0.5, 0.5, 1.5]) * t
    A_h, B_h, D_h = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3))
    for k, ang in enumerate([-40.0, 40.0, -40.0]):
        qb = _qbar_by_rotation(Q, ang)
        z0, z1 = z[k], z[k + 1]
        zm = 0.5 * (z0 + z1)
        simpson = lambda f: (z1 - z0) / 6 * (f(z0) + 4 * f(zm) + f(z1))  # noqa: E731
        A_h += qb * simpson(lambda x: 1.0)
        B_h += qb * simpson(lambda x: x)
        D_h += qb * simpson(lambda x: x * x)
    np.testing.assert_allclose(A, A_h, rtol=1e-12)
    np.testing.assert_allclose(D, D_h, rtol=1e-12)
    np.testing.assert_allclose(B, 0.0, atol=1e-9 * np.abs(A).max() * t)
    np.testing.assert_allclose(B_h, 0.0, atol=1e-9 * np.abs(A).max() * t)
    # An anisotropic stack: the extension–shear and bending–twist terms are there.
    assert abs(A[0, 2]) > 0.1 * A[0, 0] and abs(D[0, 2]) > 0.1 * D[0, 0]
    # D110: every ply at 0°, so D11 = Q11 h³ / 12.
    np.testing.assert_allclose(float(lam.d110), Q[0, 0] * (3 * t) ** 3 / 12, rtol=1e-12)


def test_unsymmetric_stack_has_coupling():
    ge = jf.graphite_epoxy()
    _, B, _ = jf.Laminate([jf.Ply(ge, 0.01, 0.0), jf.Ply(ge, 0.01, 90.0)]).abd()
    assert abs(float(B[0, 0])) > 0


def test_isotropic_plate_bending_stiffness():
    al = jf.aluminum()
    np.testing.assert_allclose(float(al.G), 10.5e6 / (2 * 1.31), rtol=1e-14)
    lam = jf.Laminate([jf.Ply(al, 0.054)])
    D = 10.5e6 * 0.054**3 / (12 * (1 - 0.31**2))
    A, B, Dm = lam.abd()
    np.testing.assert_allclose(np.asarray(Dm), D * np.array(
        [[1, 0.31, 0], [0.31, 1, 0], [0, 0, (1 - 0.31) / 2]]), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(float(lam.d110), D, rtol=1e-12)
    np.testing.assert_allclose(float(lam.mass_per_area), 2.588e-4 * 0.054, rtol=1e-14)


def test_presets_table_a1():
    p = jf.pzt5a()
    assert float(p.d1) == float(p.d2) == -7.51e-9 and float(p.v_max) == 820.0
    m = jf.mfc()
    assert m.field == "fibre" and float(m.d1) == 2.09e-8 and float(m.v_max) == 2000.0
    assert float(m.electrode_spacing) > 0
    with pytest.raises(ValueError, match="unknown material 'unobtainium'"):
        jf.material("unobtainium")
