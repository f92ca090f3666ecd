"""Von Kármán force and tangent against finite differences; exact condensation; modal
polynomial tensors against the reduced potential."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import jaxflutter as jf
from jaxflutter.nonlinear import (
    condensed_energy,
    condensed_force,
    internal_force,
    modal_stiffness,
    strain_energy,
    tangent_stiffness,
)


def _model(symmetric: bool):
    ge = jf.graphite_epoxy()
    angles = (-40.0, 40.0, -40.0) if symmetric else (0.0, 45.0, 90.0)
    lam = jf.Laminate([jf.Ply(ge, 0.016, a) for a in angles])
    return jf.assemble(jf.Panel(3.0, 2.4, lam, "clamped", (3, 3)))


@pytest.fixture(scope="module")
def unsymmetric():
    return _model(symmetric=False)


@pytest.fixture(scope="module")
def symmetric():
    return _model(symmetric=True)


def _random_state(model, scale, seed=0):
    kb, km = jax.random.split(jax.random.PRNGKey(seed))
    h = float(model.h)
    w_b = scale * h * jax.random.normal(kb, (model.n_bending,))
    w_m = 1e-3 * scale * h * jax.random.normal(km, (model.membrane.shape[0],))
    return w_b, w_m


def test_force_is_the_energy_gradient(unsymmetric):
    m = unsymmetric
    w_b, w_m = _random_state(m, 2.0)
    f_b, f_m = internal_force(m, w_b, w_m)
    d_b, d_m = _random_state(m, 1.0, seed=1)
    eps = 1e-4
    u = jax.jit(strain_energy)
    fd = (u(m, w_b + eps * d_b, w_m + eps * d_m)
          - u(m, w_b - eps * d_b, w_m - eps * d_m)) / (2 * eps)
    np.testing.assert_allclose(float(fd), float(f_b @ d_b + f_m @ d_m), rtol=1e-7)


def test_tangent_is_the_force_jacobian(unsymmetric):
    m = unsymmetric
    w_b, w_m = _random_state(m, 2.0)
    K = np.asarray(tangent_stiffness(m, w_b, w_m))
    d_b, d_m = _random_state(m, 1.0, seed=2)
    eps = 1e-5
    force = jax.jit(internal_force)
    fp = jnp.concatenate(force(m, w_b + eps * d_b, w_m + eps * d_m))
    fm = jnp.concatenate(force(m, w_b - eps * d_b, w_m - eps * d_m))
    fd = np.asarray((fp - fm) / (2 * eps))
    np.testing.assert_allclose(K @ np.concatenate([d_b, d_m]), fd, rtol=1e-6,
                               atol=1e-8 * np.abs(fd).max())
    # At zero it is the assembled linear stiffness.
    K0 = np.asarray(tangent_stiffness(m, 0 * w_b, 0 * w_m))
    nb = m.n_bending
    np.testing.assert_allclose(K0[:nb, :nb], m.bending, atol=1e-9 * np.abs(m.bending).max())
    np.testing.assert_allclose(K0[:nb, nb:], m.coupling, atol=1e-9 * np.abs(m.membrane).max())
    np.testing.assert_allclose(K0[nb:, nb:], m.membrane, atol=1e-9 * np.abs(m.membrane).max())


@pytest.mark.slow
def test_condensation_is_exact(unsymmetric):
    m = unsymmetric
    w_b, _ = _random_state(m, 3.0)
    f = np.asarray(condensed_force(m, w_b))
    g = np.asarray(jax.grad(condensed_energy, argnums=1)(m, w_b))
    np.testing.assert_allclose(f, g, rtol=1e-9, atol=1e-9 * np.abs(f).max())
    # The in-plane force vanishes at the condensed state, and small linear responses
    # reproduce K_b − K_bm K_m⁻¹ K_mb.
    from jaxflutter.nonlinear import inplane_response
    _, f_m = internal_force(m, w_b, inplane_response(m, w_b))
    assert np.abs(np.asarray(f_m)).max() < 1e-9 * np.abs(f).max()
    K_c = m.bending - m.coupling @ np.linalg.solve(m.membrane, m.coupling.T)
    small = 1e-6 * w_b
    np.testing.assert_allclose(condensed_force(m, small), K_c @ small, rtol=1e-5,
                               atol=1e-5 * np.abs(K_c @ small).max())


@pytest.mark.slow
@pytest.mark.parametrize("which", ["symmetric", "unsymmetric"])
def test_modal_tensors_are_exact_and_derive_from_the_reduced_potential(which, request):
    m = request.getfixturevalue(which)
    phi = jf.natural_modes(m, 4).shapes
    # Scale the modes to unit peak deflection (q then reads in units of length).
    phi = phi / jnp.abs(phi).max(axis=0)[None, :]
    ms = modal_stiffness(m, phi)
    h = float(m.h)
    q = h * jax.random.normal(jax.random.PRNGKey(3), (4,))
    direct = phi.T @ condensed_force(m, phi @ q)
    np.testing.assert_allclose(ms(q), direct, rtol=1e-9, atol=1e-9 * np.abs(direct).max())
    # Galerkin: f = ∇Π of the reduced potential Π(q) = U(Φ q, W_m*(Φ q)).
    grad_pi = jax.grad(lambda x: condensed_energy(m, phi @ x))(q)
    np.testing.assert_allclose(ms(q), grad_pi, rtol=1e-9, atol=1e-9 * np.abs(direct).max())
    C = np.asarray(ms.cubic)
    for perm in [(1, 0, 2, 3), (2, 1, 0, 3), (3, 1, 2, 0), (0, 2, 1, 3), (0, 3, 2, 1)]:
        np.testing.assert_allclose(C, C.transpose(perm), atol=1e-9 * np.abs(C).max())
    Q = np.asarray(ms.quadratic)
    if which == "symmetric":
        assert np.abs(Q).max() < 1e-9 * np.abs(C).max() * h
    else:
        assert np.abs(Q).max() > 1e-6 * np.abs(C).max() * h  # B ≠ 0: quadratic terms
        for perm in [(1, 0, 2), (2, 1, 0), (0, 2, 1)]:
            np.testing.assert_allclose(Q, Q.transpose(perm), atol=1e-9 * np.abs(Q).max())


@pytest.mark.slow
def test_linear_modal_stiffness_and_modes_use_the_condensed_stiffness(unsymmetric):
    m = unsymmetric
    K_c = np.asarray(m.bending - m.coupling @ np.linalg.solve(m.membrane, m.coupling.T))
    np.testing.assert_allclose(m.linear_stiffness, K_c, rtol=1e-12, atol=1e-12 * np.abs(K_c).max())
    assert np.abs(K_c - np.asarray(m.bending)).max() > 1e-6 * np.abs(K_c).max()  # B ≠ 0 matters
    nm = jf.natural_modes(m, 3)
    ref = scipy.linalg.eigh(K_c, np.asarray(m.mass), eigvals_only=True)[:3]
    np.testing.assert_allclose(np.asarray(nm.frequencies_rad_s) ** 2, ref, rtol=1e-10)
    ms = modal_stiffness(m, nm.shapes)
    Phi = np.asarray(nm.shapes)
    np.testing.assert_allclose(ms.linear, Phi.T @ K_c @ Phi, rtol=1e-9,
                               atol=1e-9 * np.abs(ref).max())
