"""Assembled, constrained matrices: symmetry, definiteness, skew aerodynamics, DOF counts."""

import numpy as np
import pytest

import jaxflutter as jf
from jaxflutter.assembly import free_dofs
from jaxflutter.cases import load_case


@pytest.mark.parametrize("which", ["isotropic_8", "composite_8"])
def test_constrained_matrices(which, request):
    m = request.getfixturevalue(which)
    for name in ("mass", "bending", "membrane", "damping"):
        K = np.asarray(getattr(m, name))
        np.testing.assert_allclose(K, K.T, atol=1e-12 * np.abs(K).max())
        assert np.linalg.eigvalsh(K).min() > 0, name
    for name in ("ax", "ay"):
        A = np.asarray(getattr(m, name))
        assert np.abs(A).max() > 0
        # w = 0 on every edge removes the boundary term of ∫ Nᵀ N,x: A is skew.
        np.testing.assert_allclose(A, -A.T, atol=1e-12 * np.abs(A).max())


def test_free_dof_counts():
    nx, ny = 4, 3
    nodes = (nx + 1) * (ny + 1)
    boundary_nodes = 2 * (nx + ny)
    fb, fm = free_dofs(nx, ny, "simply_supported")
    # w on all boundary nodes; w,y on the x = 0, a edges; w,x on the y = 0, b edges.
    assert fb.size == 4 * nodes - boundary_nodes - 2 * (ny + 1) - 2 * (nx + 1)
    fb, fm = free_dofs(nx, ny, "clamped")
    assert fb.size == 4 * (nodes - boundary_nodes)
    assert fm.size == 2 * (nodes - boundary_nodes)


def test_assemble_with_per_element_properties_matches_uniform(isotropic_case):
    panel = isotropic_case.panel.with_mesh((3, 3))
    m1 = jf.assemble(panel)
    lam = panel.laminate
    m2 = jf.assemble(panel, element_abd=np.broadcast_to(lam.abd_matrix(), (9, 6, 6)),
                     element_mass_per_area=np.full(9, float(lam.mass_per_area)))
    np.testing.assert_allclose(m1.bending, m2.bending)
    with pytest.raises(ValueError, match="element_abd"):
        jf.assemble(panel, element_abd=np.zeros((4, 6, 6)))


def test_a_mesh_too_large_for_the_machine_is_one_clear_error(monkeypatch):
    from jaxflutter import assembly

    panel = load_case("isotropic-ss").panel.with_mesh((40, 30))
    need = 40 * 30 * assembly.BYTES_PER_ELEMENT
    monkeypatch.setattr(assembly, "_physical_memory", lambda: need - 1)
    with pytest.raises(ValueError, match=r"mesh: 40 x 30 elements need about .* GiB"):
        jf.assemble(panel)
    monkeypatch.setattr(assembly, "_physical_memory", lambda: None)  # unknown: not checked
    assembly.check_mesh_fits(10**5, 10**5)
