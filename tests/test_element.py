"""The BFS element: interpolation, rigid modes, exact quadrature, energy ↔ matrices."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxflutter as jf
from jaxflutter.element import ElementBasis, bending_shape_functions, element_matrices

AE, BE = 2.0, 1.5


@pytest.fixture(scope="module")
def basis():
    return ElementBasis(AE, BE)


def _unsymmetric_abd():
    ge = jf.graphite_epoxy()
    return jf.Laminate([jf.Ply(ge, 0.02, 30.0), jf.Ply(ge, 0.02, -60.0)]).abd_matrix()


def test_shape_functions_interpolate_nodal_values():
    nodes = [(0, 0), (AE, 0), (AE, BE), (0, BE)]
    f = lambda p: bending_shape_functions(p[0], p[1], AE, BE)  # noqa: E731
    for n, (x, y) in enumerate(nodes):
        p = jnp.array([x, y], dtype=float)
        vals = np.asarray(f(p))
        d = np.asarray(jax.jacfwd(f)(p))
        dxy = np.asarray(jax.jacfwd(jax.jacfwd(f))(p))[:, 0, 1]
        for k, got in enumerate([vals, d[:, 0], d[:, 1], dxy]):
            expect = np.zeros(16)
            expect[4 * n + k] = 1.0
            np.testing.assert_allclose(got, expect, atol=1e-12)


def test_free_element_has_exactly_three_rigid_bending_modes(basis):
    abd = jf.Laminate([jf.Ply(jf.aluminum(), 0.05)]).abd_matrix()
    K = np.asarray(element_matrices(basis, abd, 1.0).bending)
    ev = np.linalg.eigvalsh(K)
    assert np.sum(np.abs(ev) < 1e-10 * ev.max()) == 3
    # w = 1, x, y are in its null space.
    nodes = [(0, 0), (AE, 0), (AE, BE), (0, BE)]
    for field in ([1, 0, 0], [None, 1, 0], [None, 0, 1]):
        w = []
        for x, y in nodes:
            value = 1.0 if field[0] == 1 else (x if field[1] == 1 else y)
            w += [value, float(field[1] == 1), float(field[2] == 1), 0.0]
        np.testing.assert_allclose(K @ np.array(w), 0.0, atol=1e-9 * ev.max())


def test_linear_matrices_are_the_energy_hessian(basis):
    abd = _unsymmetric_abd()
    mats = element_matrices(basis, abd, 1.0)

    def energy(x):
        return jf.element_strain_energy(basis, abd, x[:16], x[16:])

    H = np.asarray(jax.jit(jax.hessian(energy))(jnp.zeros(24)))
    np.testing.assert_allclose(H[:16, :16], mats.bending, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(H[16:, 16:], mats.membrane, rtol=1e-10, atol=1e-6)
    np.testing.assert_allclose(H[:16, 16:], mats.coupling, rtol=1e-10, atol=1e-8)
    assert np.abs(np.asarray(mats.coupling)).max() > 0  # B ≠ 0 really couples


@pytest.mark.slow
def test_seven_point_gauss_integrates_the_von_karman_energy_exactly():
    abd = _unsymmetric_abd()
    x = jax.random.normal(jax.random.PRNGKey(0), (24,))
    energy = jax.jit(jf.element_strain_energy)
    e = {n: float(energy(ElementBasis(AE, BE, n), abd, x[:16], x[16:])) for n in (6, 7, 8, 10)}
    np.testing.assert_allclose(e[7], e[10], rtol=1e-13)
    np.testing.assert_allclose(e[8], e[10], rtol=1e-13)
    assert abs(e[6] - e[10]) > 1e-11 * abs(e[10])  # fewer points are not exact
