"""Linear flutter boundaries: the classical square-plate value, robustness of the bracketing,
and the composite panel at three yaw angles."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxflutter as jf
from jaxflutter.flutter import _bisect, _Problem, _scan_bracket
from jaxflutter.modes import StandardForm

CLASSICAL_SS_SQUARE = 512.6  # converged coalescence λ of the simply supported square plate


@pytest.fixture(scope="module")
def isotropic_boundary(isotropic_8):
    return jf.flutter_boundary(isotropic_8, 0.0, 0.01)


def test_isotropic_coalescence_near_classical(isotropic_8, isotropic_boundary):
    fb = isotropic_boundary
    assert abs(fb.lambda_coalescence / CLASSICAL_SS_SQUARE - 1) < 1e-2
    # (1,1) with (2,1): natural modes 2 and 3 of the square plate, (2,1) and (1,2), are
    # degenerate, so the eigen-solver returns mixtures of the two in a round-off-set order;
    # the partner must be one of that pair (the frequency of mode 2, not of mode 4).
    omega = np.asarray(jf.natural_modes(isotropic_8, 4).frequencies_rad_s)
    assert fb.coalescence_modes[0] == 1 and fb.coalescence_modes[1] in (2, 3)
    assert abs(omega[fb.coalescence_modes[1] - 1] / omega[1] - 1) < 1e-8 < omega[3] / omega[1] - 1
    # Damping delays the onset a little.
    assert fb.lambda_coalescence < fb.lambda_cr < 1.02 * fb.lambda_coalescence
    assert fb.cr_omega_rad_s > 0


def test_boundary_is_bracketed_tightly(isotropic_8, isotropic_boundary):
    lam = isotropic_boundary.lambda_coalescence
    below = jf.aeroelastic_frequencies_squared(isotropic_8, lam * (1 - 1e-6))
    above = jf.aeroelastic_frequencies_squared(isotropic_8, lam * (1 + 1e-6))
    assert np.abs(np.asarray(below).imag).max() < 1e-6 * np.abs(np.asarray(below)).max()
    assert np.abs(np.asarray(above).imag).max() > 0
    lam = isotropic_boundary.lambda_cr
    s_below = np.asarray(jf.aeroelastic_eigenvalues(isotropic_8, lam * (1 - 1e-6), 0.0, 0.01))
    s_above = np.asarray(jf.aeroelastic_eigenvalues(isotropic_8, lam * (1 + 1e-6), 0.0, 0.01))
    assert s_below.real.max() < 0 < s_above.real.max()


def test_coalescence_converges_with_mesh(isotropic_case, isotropic_boundary):
    coarse = jf.flutter_boundary(jf.assemble(isotropic_case.panel.with_mesh((4, 4))), 0.0, 0.01)
    e4 = abs(coarse.lambda_coalescence - CLASSICAL_SS_SQUARE)
    e8 = abs(isotropic_boundary.lambda_coalescence - CLASSICAL_SS_SQUARE)
    assert e8 < e4


def _crossing_form(eps, damping=0.0):
    """Two modes whose ω² cross at λ = 100.3 with a weak skew coupling `eps`: a coalescence
    window of width ≈ 4·100.3·eps that lies between scan points."""
    return StandardForm(
        stiffness=jnp.diag(jnp.array([100.3, 200.6])),
        aero_stiffness=jnp.array([[1.0, eps], [-eps, 0.0]]),
        aero_damping=damping * jnp.eye(2),
        to_physical=jnp.eye(2))


def test_narrow_coalescence_window_between_scan_points_is_found():
    eps = 1e-5
    problem = _Problem(_crossing_form(eps), damped=False, ca=0.0, n_track=2)
    lo, hi = _scan_bracket(problem)
    lo, hi = _bisect(problem, lo, hi)
    # Exact entry into the window: (λ − 100.3)² = 4 λ² ε²  →  λ = 100.3 / (1 + 2ε).
    # (Bisection on the boolean test sees the window once Im ω² > COMPLEX_TOL |ω²|, a few
    # 1e-7 later; the full-problem refinement uses Brent's method on a smooth function.)
    np.testing.assert_allclose(hi, 100.3 / (1 + 2 * eps), rtol=1e-6)


def test_pure_crossing_is_not_a_coalescence():
    problem = _Problem(_crossing_form(0.0), damped=False, ca=0.0, n_track=2)
    with pytest.raises(RuntimeError, match="no flutter boundary"):
        _scan_bracket(problem, lam_max=512.0)


def test_weak_damped_instability_between_scan_points_is_found():
    # With light damping the window shrinks but stays: a real part pokes above zero briefly.
    problem = _Problem(_crossing_form(1e-4, damping=1e-5), damped=True, ca=1.0, n_track=2)
    lo, hi = _scan_bracket(problem)
    assert 100.0 < hi < 100.5
    assert problem.unstable(problem.eig(hi)) and not problem.unstable(problem.eig(lo))


def test_coalesced_pair_is_ordered_by_real_part():
    # Equal Im s to round-off: the sort by Im alone would order the pair at random, and each
    # member's real-part curve would zigzag between the two (a spurious dip per scan point).
    problem = _Problem(_crossing_form(0.0), damped=True, ca=1.0, n_track=3)
    for sign in (1.0, -1.0):
        vals = np.array([-2.0 + 5.0j, -1.0 + 5.0j * (1 + sign * 1e-14), -0.5 + 9.0j,
                         -2.0 - 5.0j, -1.0 - 5.0j, -0.5 - 9.0j])
        vals = vals[np.argsort(vals.imag)]
        np.testing.assert_array_equal(problem._select(vals).real, [-2.0, -1.0, -0.5])


def test_composite_boundaries_three_yaws(composite_case, composite_8):
    fbs = {yaw: jf.flutter_boundary(composite_8, yaw, 0.01) for yaw in (0.0, 60.0, -60.0)}
    for fb in fbs.values():
        assert fb.lambda_coalescence <= fb.lambda_cr * (1 + 1e-9)
    # Flutter of the two lowest modes at 0° and +60°; the yaw sign matters for this stack.
    assert fbs[0.0].cr_modes == (1, 2) and fbs[60.0].cr_modes == (1, 2)
    assert fbs[60.0].lambda_cr < fbs[0.0].lambda_cr < fbs[-60.0].lambda_cr
    # At Λ = 0 a weak coalescence of two close higher modes comes first without damping.
    assert fbs[0.0].coalescence_modes != (1, 2)
    assert fbs[0.0].lambda_coalescence < 0.9 * fbs[0.0].lambda_cr
    # Mesh convergence of the onset at 0°: 6 × 6 against 8 × 8.
    coarse = jf.flutter_boundary(jf.assemble(composite_case.panel.with_mesh((6, 6))), 0.0, 0.01)
    assert abs(coarse.lambda_cr / fbs[0.0].lambda_cr - 1) < 0.02


def test_bad_flutter_inputs(isotropic_8):
    with pytest.raises(ValueError, match="yaw"):
        jf.flutter_boundary(isotropic_8, float("nan"), 0.01)
    with pytest.raises(ValueError, match="ca"):
        jf.flutter_boundary(isotropic_8, 0.0, -1.0)
    with pytest.raises(ValueError, match="lam"):
        jf.aeroelastic_eigenvalues(isotropic_8, -5.0)


def test_coalescence_refinement_solves_each_lambda_once(isotropic_8, monkeypatch):
    """The sparse refinement's pair solves (one LU each) are not repeated at a λ it has
    already solved (the bracket ends), and the value is the one the caches hold."""
    from jaxflutter import sparse

    solved = []
    pair = sparse.coalescing_pair

    def counted(sm, lam, *args, **kwargs):
        solved.append(float(lam))
        return pair(sm, lam, *args, **kwargs)

    expected = jf.lambda_coalescence(isotropic_8)
    sparse.clear_caches()
    monkeypatch.setattr(sparse, "coalescing_pair", counted)
    assert jf.lambda_coalescence(isotropic_8) == pytest.approx(expected, rel=1e-9)
    assert len(solved) >= 3 and len(solved) == len(set(solved))
