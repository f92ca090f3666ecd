"""Modal bases (biorthonormality, eigen-residuals, families, multi-yaw), the deflection
operator, the reduced model's force against the FE condensed force, and a new basis reusing
the compiled model."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxflutter as jf
from jaxflutter._checks import check_finite_arrays
from jaxflutter.cases import load_case
from jaxflutter.nonlinear import condensed_force
from jaxflutter.rom import BasisSpec, half_wave_numbers


@pytest.mark.parametrize("text, spec", [
    ("nm:6", BasisSpec("nm", ((6, None),))),
    ("aem:2", BasisSpec("aem", ((2, None),))),
    ("nm:6x1", BasisSpec("nm", ((6, None),), (1,))),
    ("AEM: 3x2", BasisSpec("aem", ((3, None),), (1, 2))),
    ("nm:8x1,3,5", BasisSpec("nm", ((8, None),), (1, 3, 5))),
    ("aem:2@0,2@90,1@22.5", BasisSpec("aem", ((2, 0.0), (2, 90.0), (1, 22.5)))),
    ("span:7@60,7@15", BasisSpec("span", ((7, 60.0), (7, 15.0)))),
])
def test_parse_basis(text, spec):
    assert jf.parse_basis(text) == spec
    assert jf.parse_basis(str(spec)) == spec


@pytest.mark.parametrize("text", ["", "aem", "aem:", "mode:2", "nm:0", "aem:2@", "aem:two",
                                  "nm:2@30", "aem:2@0,3", "aem:1@nan", "nm:0x1",
                                  "nm:6x1,1", "nm:6x0,3", "span:2x1", "span:2@0,3"])
def test_malformed_basis_is_one_clear_error(text):
    with pytest.raises(ValueError, match="basis"):
        jf.parse_basis(text)


def _w_rows(model):
    return np.flatnonzero(np.asarray(model.free_bending) % 4 == 0)


def test_aeroelastic_modes_are_biorthonormal_eigenvectors(isotropic_8, isotropic_8_coalescence):
    m = isotropic_8
    lam0 = 0.9 * isotropic_8_coalescence
    basis = jf.aeroelastic_modes(m, 4, 0.0, lambda_coalescence=isotropic_8_coalescence)
    np.testing.assert_allclose(basis.lam0, lam0)
    R, L = np.asarray(basis.right), np.asarray(basis.left)
    M = np.asarray(m.mass)
    K = np.asarray(jf.aeroelastic_stiffness(m, lam0, 0.0))
    w2 = np.asarray(basis.frequencies_rad_s) ** 2
    np.testing.assert_allclose(L.T @ M @ R, np.eye(4), atol=1e-10)
    scale = np.linalg.norm(K @ R, axis=0)
    assert np.max(np.linalg.norm(K @ R - M @ R * w2, axis=0) / scale) < 1e-10
    assert np.max(np.linalg.norm(K.T @ L - M @ L * w2, axis=0)
                  / np.linalg.norm(K.T @ L, axis=0)) < 1e-10
    w = R[_w_rows(m)]
    np.testing.assert_allclose(w[np.argmax(np.abs(w), axis=0), range(4)], 1.0)
    assert np.all(np.abs(w) <= 1.0 + 1e-12)
    # AEMs of a square panel at Λ = 0: the lowest two are the (1,1)+(2,1) family.
    np.testing.assert_array_equal(half_wave_numbers(m, R[:, :2])[:, 1], [1, 1])


def test_lam0_at_or_above_the_coalescence_is_an_error(isotropic_8, isotropic_8_coalescence):
    for lam0 in (isotropic_8_coalescence, 1.2 * isotropic_8_coalescence):
        with pytest.raises(ValueError, match="lam0"):
            jf.aeroelastic_modes(isotropic_8, 2, 0.0, lam0,
                                 lambda_coalescence=isotropic_8_coalescence)
    with pytest.raises(ValueError, match="basis"):
        jf.aeroelastic_modes(isotropic_8, 10_000, 0.0, lambda_coalescence=500.0)


def test_natural_mode_families_are_the_m1_modes(isotropic_8):
    basis = jf.natural_mode_basis(isotropic_8, 6, families=1)
    np.testing.assert_array_equal(half_wave_numbers(isotropic_8, basis.right),
                                  [[m, 1] for m in range(1, 7)])
    odd = jf.modal_basis(isotropic_8, "nm:2x1,3")
    assert sorted(map(tuple, half_wave_numbers(isotropic_8, odd.right))) == [
        (1, 1), (1, 3), (2, 1), (2, 3)]
    ratio = (np.asarray(basis.frequencies_rad_s) / basis.frequencies_rad_s[0])
    np.testing.assert_allclose(ratio[:3], [(m * m + 1) / 2 for m in (1, 2, 3)], rtol=2e-3)
    M = np.asarray(isotropic_8.mass)
    np.testing.assert_allclose(np.asarray(basis.left).T @ M @ np.asarray(basis.right),
                               np.eye(6), atol=1e-10)


def test_multi_yaw_basis_is_rebiorthonormalised(composite_8):
    m = composite_8
    parts = [jf.aeroelastic_modes(m, 2, yaw, lambda_coalescence=lc)
             for yaw, lc in ((0.0, 150.0), (90.0, 150.0))]
    both = jf.combine_bases(m, parts)
    R, L = np.asarray(both.right), np.asarray(both.left)
    np.testing.assert_allclose(L.T @ np.asarray(m.mass) @ R, np.eye(4), atol=1e-9)
    assert 1.0 <= both.condition < 1e3
    np.testing.assert_allclose(R[:, :2], parts[0].right)  # right vectors are kept as they are
    with pytest.raises(ValueError, match="dependent"):
        jf.combine_bases(m, [parts[0], parts[0]])


def test_span_basis_keeps_the_span_and_drops_dependent_directions(composite_8):
    m = composite_8
    M, K = np.asarray(m.mass), np.asarray(m.linear_stiffness)
    parts = [jf.aeroelastic_modes(m, 2, yaw, lambda_coalescence=lc)
             for yaw, lc in ((0.0, 150.0), (90.0, 150.0))]
    span = jf.span_basis(m, parts + [parts[0]])  # the repeat adds no direction
    assert span.size == 4 and span.kind == "span"
    R, L = np.asarray(span.right), np.asarray(span.left)
    np.testing.assert_allclose(L.T @ M @ R, np.eye(4), atol=1e-9)
    for p in parts:  # every input vector lies in the span (M-orthogonal projection)
        v = np.asarray(p.right)
        residual = v - R @ (L.T @ M @ v)
        assert np.sqrt(np.sum(residual * (M @ residual))) < 1e-8 * np.sqrt(np.sum(v * (M @ v)))
    # In-vacuo Ritz modes: K projected is diagonal with the reported ω².
    k = L.T @ K @ R
    np.testing.assert_allclose(k, np.diag(np.diag(k)), atol=1e-8 * np.abs(k).max())
    np.testing.assert_allclose(np.sqrt(np.diag(k)), span.frequencies_rad_s, rtol=1e-10)
    # The span of natural modes gives those modes' frequencies back (Rayleigh–Ritz is exact).
    nm = jf.natural_mode_basis(m, 5)
    np.testing.assert_allclose(jf.span_basis(m, [nm]).frequencies_rad_s, nm.frequencies_rad_s,
                               rtol=1e-9)
    # Its modes have no yaw (NaN), which the models' input checks accept.
    assert np.all(np.isnan(np.asarray(span.yaw)))
    check_finite_arrays("rom", jf.reduced_model(m, span))


def test_deflection_matrix_interpolates_exactly(isotropic_8):
    m = isotropic_8
    a, b = float(m.a), float(m.b)

    def f(x, y):  # biquadratic, satisfies the simply supported conditions
        return x * (a - x) * y * (b - y)

    nx, ny = m.mesh
    xs, ys = np.meshgrid(np.linspace(0, a, nx + 1), np.linspace(0, b, ny + 1), indexing="xy")
    x, y = xs.ravel(), ys.ravel()
    full = np.stack([f(x, y), (a - 2 * x) * y * (b - y), x * (a - x) * (b - 2 * y),
                     (a - 2 * x) * (b - 2 * y)], axis=1).ravel()
    wb = full[np.asarray(m.free_bending)]
    pts = np.random.default_rng(0).uniform([0, 0], [a, b], size=(50, 2))
    pts = np.concatenate([pts, [[a, b], [0.75 * a, 0.5 * b]]])
    np.testing.assert_allclose(jf.deflection_matrix(m, pts) @ wb, f(pts[:, 0], pts[:, 1]),
                               rtol=1e-12, atol=1e-9)
    with pytest.raises(ValueError, match="points"):
        jf.deflection_matrix(m, [[a + 1.0, 0.0]])


@pytest.mark.slow
@pytest.mark.parametrize("which", ["isotropic", "unsymmetric"])
def test_reduced_force_equals_the_projected_fe_force(which, aem2_8, request):
    if which == "isotropic":
        model, rom = request.getfixturevalue("isotropic_8"), aem2_8
    else:
        ge = jf.graphite_epoxy()
        lam = jf.Laminate([jf.Ply(ge, 0.016, t) for t in (0.0, 45.0, 90.0)])
        model = jf.assemble(jf.Panel(3.0, 2.4, lam, "clamped", (3, 3)))
        rom = jf.reduced_model(model, jf.natural_mode_basis(model, 3))
        assert float(jnp.max(jnp.abs(rom.quadratic))) > 1e-3  # B ≠ 0: quadratic terms
    basis = rom.basis
    R, L = basis.right, basis.left
    q = jnp.asarray(np.random.default_rng(1).normal(size=rom.size))
    h, w0 = model.h, model.omega0
    m_inv = jnp.linalg.inv(L.T @ model.mass @ R)
    fe = m_inv @ (L.T @ condensed_force(model, h * R @ q)) / (h * w0**2)
    reduced = rom.stiffness @ q + rom.nonlinear_force(q)
    np.testing.assert_allclose(reduced, fe, rtol=1e-9, atol=1e-9 * float(jnp.max(jnp.abs(fe))))


def test_packed_cubic_force_is_the_full_contraction(aem2_8):
    """The force on the distinct monomials equals the n⁴ contraction, for any tensor (one not
    symmetric in its trailing indices too: only its symmetric part acts)."""
    n = 5
    rng = np.random.default_rng(3)
    rom = eqx.tree_at(lambda r: (r.stiffness, r.quadratic, r.cubic), aem2_8,
                      (jnp.eye(n), jnp.asarray(rng.normal(size=(n, n, n))),
                       jnp.asarray(rng.normal(size=(n, n, n, n)))))
    i, j, k, orderings = jf.rom.cubic_monomials(n)
    assert len(i) == n * (n + 1) * (n + 2) // 6 and orderings.sum() == n**3
    q = jnp.asarray(rng.normal(size=n))
    full = (jnp.einsum("rstu,s,t,u->r", rom.cubic, q, q, q)
            + jnp.einsum("rst,s,t->r", rom.quadratic, q, q))
    np.testing.assert_allclose(rom.nonlinear_force(q), full, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(rom.nonlinear_force(q, rom.packed_cubic()), full, rtol=1e-13,
                               atol=1e-13)


def test_reduced_model_critical_pressure_tracks_the_fe_boundary(isotropic_8, aem2_8):
    fb = jf.flutter_boundary(isotropic_8, 0.0, 0.01)
    lcr = jf.critical_pressure(aem2_8, 0.0, 0.01)
    assert abs(lcr - fb.lambda_cr) < 5e-3 * fb.lambda_cr  # 2 AEMs: within 0.5 %
    n_stable = jf.critical_pressure(aem2_8, 0.0, 0.0)
    assert n_stable < lcr  # damping delays the onset


def test_linear_state_matrix_is_the_jacobian_at_rest(aem2_8):
    x0 = jnp.zeros(2 * aem2_8.size)
    jac = jax.jacfwd(aem2_8.state_derivative)(x0, 700.0, 10.0, 0.01)
    np.testing.assert_allclose(jac, aem2_8.linear_state_matrix(700.0, 10.0, 0.01), atol=1e-12)


def test_another_basis_is_data_not_a_recompile(isotropic_8, isotropic_8_coalescence, aem2_8):
    """A basis' condition number is an array leaf: a reduced model on another basis of the
    same size and kind (AEMs at another λ0) runs the compiled function again, untraced, and
    gives its own model's answer."""
    lc = isotropic_8_coalescence
    other = jf.reduced_model(isotropic_8, jf.aeroelastic_modes(isotropic_8, 2, 0.0, 0.5 * lc,
                                                                 lambda_coalescence=lc))
    conditions = [float(rom.basis.condition) for rom in (aem2_8, other)]
    assert conditions[0] != conditions[1] and all(eqx.is_array(rom.basis.condition)
                                                   for rom in (aem2_8, other))

    def growth(rom, lam):  # the largest real part of the linear open loop's eigenvalues
        return jnp.max(jnp.linalg.eigvals(rom.linear_state_matrix(lam, 0.0, 0.01)).real)

    compiled = eqx.filter_jit(eqx.debug.assert_max_traces(growth, max_traces=1))
    for rom in (aem2_8, other):
        np.testing.assert_allclose(compiled(rom, 700.0), growth(rom, 700.0), rtol=1e-10)
    assert float(compiled(aem2_8, 700.0)) != float(compiled(other, 700.0))


def test_yawed_preset_basis_builds_on_its_own_mesh():
    """The yawed preset's basis (the paper's multi-yaw set as its span) on the bare 12 × 12
    panel at Λ = −60°: all seven directions kept and well conditioned — the same set as
    re-biorthonormalised AEMs is refused there as numerically dependent (condition 1.6e8)."""
    case = load_case("composite-clamped-yaw")
    model = jf.assemble(case.panel)
    basis = jf.modal_basis(model, case.basis, float(case.yaw))
    assert basis.kind == "span" and basis.size == 7 and basis.condition < 10
    with pytest.raises(ValueError, match="numerically dependent"):
        jf.modal_basis(model, case.basis.replace("span:", "aem:", 1), float(case.yaw))
