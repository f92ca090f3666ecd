"""Piezoelectric patches: moment per volt by hand, mass/stiffness on covered elements,
actuator/sensor reciprocity, the patched flutter boundary, the reduced model's I/O, and
layout files' round trip."""

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import jaxflutter as jf
from jaxflutter import piezo
from jaxflutter.cases import default_layout, load_case
from jaxflutter.laminate import transformed_reduced_stiffness


def test_moment_per_volt_by_hand():
    pz = jf.pzt5a()
    h = 0.054
    q11 = 9.0e6 / (1 - 0.3**2)
    expected = q11 * (1 + 0.3) * (-7.51e-9) * (h + 0.009)  # Q11 d31 + Q12 d32, times h + h_p
    np.testing.assert_allclose(piezo.moment_per_volt(pz, 0.0, h), [expected, expected, 0.0],
                               rtol=1e-12, atol=1e-18)
    mfc = jf.mfc()
    e1, e2, nu12 = 5.29e6, 1.10e6, 0.25
    nu21 = nu12 * e2 / e1
    q11, q22, q12 = e1 / (1 - nu12 * nu21), e2 / (1 - nu12 * nu21), nu12 * e2 / (1 - nu12 * nu21)
    d11, d12 = 2.09e-8, -8.27e-9
    scale = 0.009 / float(mfc.electrode_spacing) * (h + 0.009)
    np.testing.assert_allclose(piezo.moment_per_volt(mfc, 0.0, h),
                               [(q11 * d11 + q12 * d12) * scale, (q12 * d11 + q22 * d12) * scale,
                                0.0], rtol=1e-12, atol=1e-18)
    turned = piezo.moment_per_volt(mfc, 90.0, h)  # fibres along y: the components swap
    np.testing.assert_allclose(turned[:2], [(q12 * d11 + q22 * d12) * scale,
                                            (q11 * d11 + q12 * d12) * scale], rtol=1e-10)
    assert abs(float(turned[2])) < 1e-10 * abs(float(turned[0]))


def test_composite_presets_embed_their_patches():
    """As the paper's: bonded on the isotropic panel, embedded in the composites (the layers
    form the outer 0.009 in of each face, so the patched mass per area is the host's with
    0.018 in of graphite-epoxy replaced by PZT5A); placement lays its patches the same way."""
    iso, comp = load_case("isotropic-ss"), load_case("composite-clamped")
    assert iso.patch_depth is None and default_layout(iso).embedded_depth is None
    assert comp.patch_depth == 0.0 and load_case("composite-clamped-yaw").patch_depth == 0.0
    layout = default_layout(comp, "pzt5a")
    assert layout.embedded_depth == 0.0
    _, mass = piezo.patched_element_properties(comp.panel, layout)
    host = comp.panel.laminate
    rho_ge = host.plies[0].material.rho
    np.testing.assert_allclose(mass[layout.covered],
                               host.mass_per_area + 2 * 0.009 * (7.10e-4 - rho_ge))
    assert comp.replace(yaw=10.0).patch_depth == 0.0


def test_default_layout_covers_22_elements(patched):
    case, layout, model = patched
    assert int(layout.covered.sum()) == 22
    np.testing.assert_allclose(layout.area_fraction, 22 / 144)
    abd, mass = piezo.patched_element_properties(case.panel, layout)
    bare = case.panel.laminate
    covered = layout.covered
    np.testing.assert_allclose(mass[~covered], bare.mass_per_area)
    np.testing.assert_allclose(mass[covered], bare.mass_per_area + 2 * 7.10e-4 * 0.009)
    # Independent: the covered elements' ABD is that of the stack [PZT5A, host, PZT5A].
    pz = jf.pzt5a()
    stack = jf.Laminate([jf.Ply(pz, 0.009), *bare.plies, jf.Ply(pz, 0.009)])
    np.testing.assert_allclose(abd[covered], np.broadcast_to(stack.abd_matrix(), (22, 6, 6)),
                               rtol=1e-12, atol=1e-9 * float(stack.abd_matrix().max()))
    assert np.all(np.asarray(abd[covered, 3, 3]) > float(bare.abd_matrix()[3, 3]))
    # Normalisation stays the bare panel's.
    assert float(model.d110) == pytest.approx(float(bare.d110))
    assert float(model.rho_h) == pytest.approx(float(bare.mass_per_area))


def test_embedded_layers_replace_host_material():
    """Embedded pairs: the covered elements' ABD and mass are those of the laminate with the
    piezoelectric layers in place of the host plies, and the moment per volt is the through-
    thickness integral of Q̄ d E z over the two layers."""
    pz, mfc = jf.pzt5a(), jf.mfc()
    # Flush with the faces of the aluminium panel: the stack [PZT5A, Al (h − 2 h_p), PZT5A],
    # i.e. the pair bonded on a host 2 h_p thinner.
    iso = load_case("isotropic-ss").replace(mesh=(4, 4))
    h, hp = 0.054, 0.009
    flush = piezo.patch_layout((4, 4), pz, [[(1, 1)]], [[(2, 2)]], embedded_depth=0.0)
    abd, mass = piezo.patched_element_properties(iso.panel, flush)
    al = iso.panel.laminate.plies[0].material
    stack = jf.Laminate([jf.Ply(pz, hp), jf.Ply(al, h - 2 * hp), jf.Ply(pz, hp)])
    np.testing.assert_allclose(abd[flush.covered], np.broadcast_to(stack.abd_matrix(), (2, 6, 6)),
                               rtol=1e-12, atol=1e-9 * float(stack.abd_matrix().max()))
    np.testing.assert_allclose(mass[flush.covered], stack.mass_per_area, rtol=1e-12)
    np.testing.assert_allclose(mass[~flush.covered], iso.panel.laminate.mass_per_area)
    np.testing.assert_allclose(piezo.moment_per_volt(pz, 0.0, h, 0.0),
                               piezo.moment_per_volt(pz, 0.0, h - 2 * hp), rtol=1e-12)
    # Across a ply interface of the [−40/40/−40] panel (plies 0.016 thick), MFC at 30°:
    # layers at 0.010 below the faces span z = ±[0.005, 0.014].
    comp = load_case("composite-clamped").replace(mesh=(4, 4))
    ge = comp.panel.laminate.plies[0].material
    deep = piezo.patch_layout((4, 4), mfc, [[(0, 0)]], [], fibre_angle=30.0,
                              embedded_depth=0.010)
    abd, mass = piezo.patched_element_properties(comp.panel, deep)
    stack = jf.Laminate([jf.Ply(ge, 0.010, -40.0), jf.Ply(mfc, hp, 30.0), jf.Ply(ge, 0.010, 40.0),
                         jf.Ply(mfc, hp, 30.0), jf.Ply(ge, 0.010, -40.0)])
    np.testing.assert_allclose(abd[0], stack.abd_matrix(), rtol=1e-12,
                               atol=1e-9 * float(stack.abd_matrix().max()))
    np.testing.assert_allclose(mass[0], stack.mass_per_area, rtol=1e-12)
    # M_φ = Σ_layers ∫ Q̄ d_θ (±V/e) z dz, by quadrature.
    z = np.linspace(0.005, 0.014, 2001)
    qbar = np.asarray(transformed_reduced_stiffness(mfc.reduced_stiffness(), 30.0))
    t = np.deg2rad(30.0)
    d1, d2 = float(mfc.d1), float(mfc.d2)
    d = np.array([d1 * np.cos(t)**2 + d2 * np.sin(t)**2, d1 * np.sin(t)**2 + d2 * np.cos(t)**2,
                  2 * (d1 - d2) * np.sin(t) * np.cos(t)])
    by_quadrature = 2 * qbar @ d / float(mfc.electrode_spacing) * np.trapezoid(z, z)
    np.testing.assert_allclose(piezo.moment_per_volt(mfc, 30.0, 0.048, 0.010), by_quadrature,
                               rtol=1e-10)
    with pytest.raises(ValueError, match="embedded_depth"):
        piezo.patched_element_properties(
            comp.panel, piezo.patch_layout((4, 4), mfc, [[(0, 0)]], [], embedded_depth=0.02))
    with pytest.raises(ValueError, match="embedded_depth"):
        piezo.patch_layout((4, 4), mfc, [[(0, 0)]], [], embedded_depth=-0.001)


def test_sensor_is_the_transpose_of_the_actuator(patched):
    case, _, model = patched
    pz = jf.pzt5a()
    groups = [[(i, j) for i in (2, 3) for j in (5, 6)], [(9, 6)]]
    both = piezo.patch_layout((12, 12), pz, groups, groups)  # self-sensing patches
    np.testing.assert_array_equal(piezo.sensor_coupling(model, both),
                                  piezo.actuator_coupling(model, both).T)
    # Doubling the density doubles the coupling (linear in density).
    half = piezo.patch_layout((12, 12), pz, groups, groups, density=0.5 * both.density)
    np.testing.assert_allclose(piezo.actuator_coupling(model, half),
                               0.5 * piezo.actuator_coupling(model, both))


def test_uniform_moment_does_no_work_on_rigid_free_motion():
    """∫ B_kᵀ M dA is the work-conjugate of curvature: on a free element it vanishes for the
    rigid modes 1, x, y (zero curvature)."""
    basis = jf.ElementBasis(1.0, 1.0)
    m = jnp.array([1.0, 0.7, 0.2])
    f = jnp.einsum("g,gik,i->k", basis.weights, basis.Bk, m)
    x = jnp.array([0.0, 1.0, 1.0, 0.0])
    y = jnp.array([0.0, 0.0, 1.0, 1.0])
    rigid = [jnp.stack([jnp.ones(4), jnp.zeros(4), jnp.zeros(4), jnp.zeros(4)], 1).ravel(),
             jnp.stack([x, jnp.ones(4), jnp.zeros(4), jnp.zeros(4)], 1).ravel(),
             jnp.stack([y, jnp.zeros(4), jnp.ones(4), jnp.zeros(4)], 1).ravel()]
    for r in rigid:
        assert abs(float(f @ r)) < 1e-12
    # and for w = x²/2 (κ_x = −1) it is −M_x times the area.
    wq = jnp.stack([x**2 / 2, x, jnp.zeros(4), jnp.zeros(4)], 1).ravel()
    np.testing.assert_allclose(float(f @ wq), -1.0, rtol=1e-12)


def test_patches_raise_the_flutter_boundary(patched):
    _, _, model = patched
    fb = jf.flutter_boundary(model, 0.0, 0.01)
    assert 560.0 < fb.lambda_cr < 640.0  # bare 514.9; the paper's own layout: 512 → 612


def test_reduced_model_inputs_and_outputs(patched):
    case, layout, model = patched
    kbp = piezo.actuator_coupling(model, layout)
    kpb = piezo.sensor_coupling(model, layout)
    basis = jf.natural_mode_basis(model, 2, families=1)
    rom = jf.reduced_model(model, basis, actuator_coupling=kbp, sensor_coupling=kpb)
    assert rom.input_matrix().shape == (4, 2) and rom.output_matrix().shape == (2, 4)
    # A static voltage: the modal equilibrium K q̂ = actuation V equals the FE solution
    # K_L W = −K_bφ V projected on the basis (Galerkin NMs, λ = 0).
    v = jnp.array([100.0, -50.0])
    q = jnp.linalg.solve(rom.stiffness, rom.actuation @ v)
    R = basis.right
    k_modal = R.T @ model.linear_stiffness @ R
    q_ref = jnp.linalg.solve(k_modal, -(R.T @ kbp @ v)) / model.h
    np.testing.assert_allclose(q, q_ref, rtol=1e-10)
    np.testing.assert_allclose(rom.output_matrix()[:, :2] @ q, -model.h * (kpb @ R @ q),
                               rtol=1e-12)


def test_bad_layouts():
    pz = jf.pzt5a()
    with pytest.raises(ValueError, match="outside"):
        piezo.patch_layout((4, 4), pz, [[(4, 0)]], [])
    with pytest.raises(ValueError, match="two channels"):
        piezo.patch_layout((4, 4), pz, [[(1, 1)], [(1, 1)]], [])
    with pytest.raises(ValueError, match="density"):
        piezo.patch_layout((4, 4), pz, [[(1, 1)]], [], density=np.full(16, 1.5))
    with pytest.raises(ValueError, match="actuator"):
        default_layout(load_case("isotropic-ss"), "quartz")


def test_layout_to_dict_is_the_inverse_of_layout_from_dict(patched):
    """A layout → its layout-file data → the same layout (arrays, channels, material, mesh);
    and file data (rectangles, any element order) → a layout → the same data, normalised."""
    case, layout, model = patched
    back = piezo.layout_from_dict(piezo.layout_to_dict(layout), case.panel.mesh)
    assert bool(eqx.tree_equal(back, layout))
    np.testing.assert_array_equal(piezo.actuator_coupling(model, back),
                                  piezo.actuator_coupling(model, layout))
    data = {"material": "mfc", "fibre_angle": 30.0, "embedded_depth": 0.004,
            "actuators": [{"i": [2, 3], "j": [0, 1]}, [[5, 5], [0, 5]]],
            "sensors": [[[4, 4], [4, 3]]]}
    embedded = piezo.layout_from_dict(data, (6, 6))
    assert piezo.layout_to_dict(embedded) == {
        "material": "mfc", "fibre_angle": 30.0, "embedded_depth": 0.004,
        "actuators": [[[2, 0], [3, 0], [2, 1], [3, 1]], [[0, 5], [5, 5]]],
        "sensors": [[[4, 3], [4, 4]]]}
    assert bool(eqx.tree_equal(piezo.layout_from_dict(piezo.layout_to_dict(embedded), (6, 6)),
                               embedded))
    # What a layout file cannot say is refused, not rounded.
    part = piezo.patch_layout((6, 6), jf.pzt5a(), [[(0, 0)]], [], density=np.full(36, 0.5))
    with pytest.raises(ValueError, match="density"):
        piezo.layout_to_dict(part)
    empty = dataclasses.replace(embedded, n_actuators=3)
    with pytest.raises(ValueError, match="channel 2"):
        piezo.layout_to_dict(empty)
    softer = eqx.tree_at(lambda x: x.material.v_max, embedded, jnp.asarray(100.0))
    with pytest.raises(ValueError, match="material"):
        piezo.layout_to_dict(softer)


def test_shuffled_layouts_keep_everything_but_the_places():
    """`shuffled_layouts` of an embedded MFC layout with a self-sensing element: the same
    material, angle, mounting, area, channels with their element counts, and self-sensing
    pairs, on other elements; reproducible by seed, different between draws."""
    layout = jf.patch_layout((6, 6), jf.mfc(), [[(0, 1), (0, 2)], [(4, 1), (4, 2), (4, 3)]],
                             [[(0, 2), (3, 3)]], fibre_angle=30.0, embedded_depth=0.0)
    draws = jf.shuffled_layouts(layout, 4, seed=3)
    again = jf.shuffled_layouts(layout, 4, seed=3)
    for d, same in zip(draws, again):
        assert eqx.tree_equal(d.material, layout.material) and float(d.fibre_angle) == 30.0
        assert d.embedded_depth == 0.0 and d.area_fraction == layout.area_fraction
        assert (d.n_actuators, d.n_sensors) == (2, 1)
        for name in ("actuator_channel", "sensor_channel"):
            old, new = np.asarray(getattr(layout, name)), np.asarray(getattr(d, name))
            assert all(np.sum(new == c) == np.sum(old == c) for c in (-1, 0, 1))
            np.testing.assert_array_equal(new, np.asarray(getattr(same, name)))
        both = (np.asarray(d.actuator_channel) >= 0) & (np.asarray(d.sensor_channel) >= 0)
        assert both.sum() == 1
    assert len({tuple(np.flatnonzero(d.covered)) for d in draws}) == 4
    with pytest.raises(ValueError, match="count"):
        jf.shuffled_layouts(layout, 0)
