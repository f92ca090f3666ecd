"""dλ_cr/dθ through the eigenvalue sensitivity and dλ_c/dθ through the coalescing pair's
discriminant, against central differences of the boundaries themselves."""

import equinox as eqx
import jax
import jax.numpy as jnp
import pytest

import jaxflutter as jf
from jaxflutter.piezo import assemble_with_patches, patch_layout

GE = jf.graphite_epoxy()


def _clamped(theta):
    """The clamped [−θ/θ/−θ] composite panel (8 × 8)."""
    lam = jf.Laminate([jf.Ply(GE, 0.016, a) for a in (-theta, theta, -theta)])
    return jf.Panel(30.0, 24.0, lam, "clamped", (8, 8))


def _central(f, x, h):
    return (float(f(x + h)) - float(f(x - h))) / (2 * h)


def test_value_is_the_flutter_boundary(composite_8):
    lam = float(jf.lambda_cr(composite_8, 0.0, 0.01))
    assert lam == pytest.approx(jf.flutter_boundary(composite_8, 0.0, 0.01).lambda_cr, rel=1e-7)


@pytest.mark.slow
def test_ply_angle_derivative_matches_central_differences():
    def f(theta):
        return jf.lambda_cr(jf.assemble(_clamped(theta)), 0.0, 0.01)

    grad = float(jax.grad(f)(40.0))
    assert grad == pytest.approx(_central(f, 40.0, 1e-3), rel=1e-5)


def test_patch_density_and_yaw_derivatives_match_central_differences():
    """A bonded PZT5A pair on one side of the clamped panel: B ≠ 0 there, so the in-plane
    condensation's derivative is part of it."""
    layout = patch_layout((8, 8), jf.pzt5a(), [[(1, 3), (1, 4), (2, 3), (2, 4)]], [])
    panel = _clamped(40.0)

    def f(rho, yaw=30.0):
        scaled = eqx.tree_at(lambda lay: lay.density, layout, rho * layout.density)
        return jf.lambda_cr(assemble_with_patches(panel, scaled), yaw, 0.01)

    grad = float(jax.grad(f)(0.7))
    assert abs(grad) > 1.0  # the patches move the boundary
    assert grad == pytest.approx(_central(f, 0.7, 1e-4), rel=1e-5)
    d_yaw = float(jax.grad(lambda y: f(0.7, y))(30.0))
    assert d_yaw == pytest.approx(_central(lambda y: f(0.7, y), 30.0, 1e-3), rel=1e-5)


def test_under_jit_is_one_clear_error(composite_8):
    with pytest.raises(TypeError, match="eagerly"):
        jax.jit(lambda m: jf.lambda_cr(m, 0.0, 0.01))(composite_8)
    with pytest.raises(ValueError, match="ca"):
        jf.lambda_cr(composite_8, 0.0, -1.0)
    assert jnp.ndim(jf.lambda_cr(composite_8, 0.0, 0.01)) == 0


def test_coalescence_value_is_the_flutter_boundary(composite_8):
    lam = float(jf.coalescence_pressure(composite_8, 30.0))
    assert lam == pytest.approx(jf.lambda_coalescence(composite_8, 30.0), rel=1e-7)
    with pytest.raises(TypeError, match="eagerly"):
        jax.jit(lambda m: jf.coalescence_pressure(m, 0.0))(composite_8)


@pytest.mark.slow
def test_coalescence_derivatives_match_central_differences():
    """dλ_c/dθ (ply angle) and dλ_c/dΛ (yaw) of the clamped [−θ/θ/−θ] panel."""
    def f(theta, yaw=30.0):
        return jf.coalescence_pressure(jf.assemble(_clamped(theta)), yaw)

    grad = float(jax.grad(f)(40.0))
    assert abs(grad) > 0.1  # the ply angle moves the boundary
    assert grad == pytest.approx(_central(f, 40.0, 1e-3), rel=1e-5)
    d_yaw = float(jax.grad(lambda y: f(40.0, y))(30.0))
    assert d_yaw == pytest.approx(_central(lambda y: f(40.0, y), 30.0, 1e-3), rel=1e-5)


@pytest.mark.slow
def test_coalescence_patch_density_derivative_matches_central_differences():
    """A bonded PZT5A pair changes mass as well as stiffness: the restricted pencil's mass
    block (Wᵀ M_b V) moves too, which the ply-angle and yaw checks do not exercise."""
    layout = patch_layout((8, 8), jf.pzt5a(), [[(1, 3), (1, 4), (2, 3), (2, 4)]], [])
    panel = _clamped(40.0)

    def f(rho):
        scaled = eqx.tree_at(lambda lay: lay.density, layout, rho * layout.density)
        return jf.coalescence_pressure(assemble_with_patches(panel, scaled), 30.0)

    grad = float(jax.grad(f)(0.7))
    assert abs(grad) > 0.1  # the patches move the boundary
    assert grad == pytest.approx(_central(f, 0.7, 1e-4), rel=1e-5)
