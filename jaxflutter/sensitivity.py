"""The flutter onset λ_cr as a differentiable function of the panel (`lambda_cr`).

λ_cr is where the critical damped eigenvalue s(λ, θ) of Q(s) φ = (s² M_b + s g_a G̃ + K_L + λ Ã_a)
φ = 0 crosses the imaginary axis, Re s(λ_cr, θ) = 0, so by the implicit function theorem

    dλ_cr/dθ = −(∂Re s/∂θ) / (∂Re s/∂λ),   ∂s/∂p = −ψᵀ (∂Q/∂p) φ / ψᵀ (∂Q/∂s) φ,

with φ and ψ the right and left null vectors of Q(s) (ψᵀ Q(s) = 0; plain transpose). θ is
anything the `FEModel` depends on — ply angles, ply thicknesses, material constants, patch
densities, the geometry — and the yaw angle and C_a; JAX differentiates ψᵀ Q(s) φ through the
element matrices (`jax.custom_jvp`), so no dense matrix and no finite difference is involved.

K_L = K_b − K_bm K_m⁻¹ K_mb depends on θ through the in-plane condensation too:
d(ψᵀ K_L φ) = d(ψᵀ K_b φ − ψᵀ K_bm u_φ − u_ψᵀ K_mb φ + u_ψᵀ K_m u_φ) with the in-plane responses
u_φ = K_m⁻¹ K_mb φ, u_ψ = K_m⁻¹ K_mb ψ held fixed.

The value is found host side (`jaxflutter.flutter`'s search, then Newton steps on Re s = 0 to
round-off, so that central differences of it can check the derivative), which is why
`lambda_cr` runs eagerly: under `jax.grad`, `jax.jvp` or `jax.jacfwd`, not under `jit`.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import flutter, sparse
from ._checks import check_nonnegative
from .assembly import FEModel, _element_rows
from .element import aerodynamic_matrices

#: Newton steps on Re s(λ) = 0 after the search (quadratic convergence: 2–3 are used). They
#: stop at 1e-13 relative or where the steps stop shrinking (the eigen-solve's round-off, larger
#: on a weak crossing); a last step above 1e-9 relative is a failure.
_NEWTON_STEPS = 8
_NEWTON_RTOL = 1e-13
_NEWTON_ACCEPT = 1e-9


def _null_vectors(sm: sparse.SparseMatrices, lam, yaw, ca, s):
    """Right and left null vectors of Q(s) (nb,), by two steps of inverse iteration each, and
    their in-plane responses K_m⁻¹ K_mb φ, K_m⁻¹ K_mb ψ."""
    K = sm.bending + lam * sm.aero_stiffness(yaw)
    C = math.sqrt(lam * ca) * sm.aero_damping
    fact = sm.factorise(K + s * C + s**2 * sm.mass)
    rng = np.random.default_rng(0)
    phi = rng.standard_normal(sm.n_bending) + 0j
    psi = rng.standard_normal(sm.n_bending) + 0j
    for _ in range(2):
        phi = fact.solve(phi)
        phi /= np.linalg.norm(phi)
        psi = fact.solve(psi, trans="T")
        psi /= np.linalg.norm(psi)

    def inplane(v):
        if not sm.coupled:
            return np.zeros(sm.membrane.shape[0], dtype=complex)
        rhs = sm.coupling.T @ v
        lu = sm._membrane_lu
        return lu.solve(rhs.real) + 1j * lu.solve(rhs.imag)

    return phi, psi, inplane(phi), inplane(psi)


def _derivatives(sm, lam, yaw, ca, s, phi, psi):
    """∂s/∂λ from ψᵀ (∂Q/∂λ) φ / ψᵀ (∂Q/∂s) φ (host side)."""
    G = sm.aero_damping
    dq_ds = psi @ (2 * s * (sm.mass @ phi) + math.sqrt(lam * ca) * (G @ phi))
    dq_dlam = psi @ (sm.aero_stiffness(yaw) @ phi
                     + (s * 0.5 * math.sqrt(ca / lam) if ca else 0.0) * (G @ phi))
    return -dq_dlam / dq_ds


def critical_eigenpair(model: FEModel, yaw_deg: float = 0.0, ca: float = 0.0):
    """λ_cr to round-off and the critical eigenvalue s with its null vectors, host side:
    (λ_cr, s, φ, ψ, u_φ, u_ψ). The search is `jaxflutter.flutter`'s onset search (12 modes
    tracked); Newton's method on Re s(λ) = 0 then polishes λ_cr."""
    yaw, ca = float(yaw_deg), float(ca)
    searches = flutter._Searches(model, yaw, 12, 24, "sparse")
    lam, _ = searches.boundary(True, ca)
    sm = searches.matrices if searches.matrices is not None else sparse.sparse_matrices(model)
    s_all = searches.full(True, ca).eig(lam)
    s = s_all[np.argmax(s_all.real)]
    previous = np.inf
    for _ in range(_NEWTON_STEPS):
        vals, _ = sparse.damped_eigenvalues(sm, lam, yaw, ca, 4, shift=complex(0.0, s.imag))
        s = vals[np.argmin(np.abs(vals - s))]
        phi, psi, _, _ = _null_vectors(sm, lam, yaw, ca, s)
        step = -s.real / _derivatives(sm, lam, yaw, ca, s, phi, psi).real
        if abs(step) >= previous:  # round-off reached: keep the last iterate
            break
        lam, previous = lam + step, abs(step)
        if previous <= _NEWTON_RTOL * lam:
            break
    if previous > _NEWTON_ACCEPT * lam:
        raise RuntimeError(f"the Newton steps on Re s = 0 did not converge near λ = {lam:.8g} "
                           f"(last step {previous:.3g})")
    vals, _ = sparse.damped_eigenvalues(sm, lam, yaw, ca, 4, shift=complex(0.0, s.imag))
    s = vals[np.argmin(np.abs(vals - s))]
    return (lam, s, *_null_vectors(sm, lam, yaw, ca, s))


@eqx.filter_jit
def _form_derivatives(model, yaw_deg, ca, lam, s, vectors, tangents):
    """d(ψᵀQφ) along the tangents of (model, yaw, ca), and ∂/∂λ, ∂/∂s (compiled once)."""
    def form(m, y, c, lam_, s_):
        return _quadratic_form(m, y, c, lam_, s_, *vectors)

    _, d_theta = jax.jvp(lambda m, y, c: form(m, y, c, lam, s), (model, yaw_deg, ca), tangents)
    _, d_lam = jax.jvp(lambda x: form(model, yaw_deg, ca, x, s), (lam,), (jnp.ones_like(lam),))
    _, d_s = jax.jvp(lambda x: form(model, yaw_deg, ca, lam, x), (s,), (jnp.ones_like(s),))
    return d_theta, d_lam, d_s


def _quadratic_form(model: FEModel, yaw_deg, ca, lam, s, phi, psi, u_phi, u_psi):
    """ψᵀ Q(s; λ) φ with the in-plane responses held fixed, from the element matrices (its
    derivative with respect to anything the model depends on is ψᵀ dQ φ)."""
    aero = aerodynamic_matrices(model.basis)
    bdofs, mdofs = model.element_free_dofs

    def bending(v):
        return _element_rows(v, bdofs)

    def inplane(v):
        return _element_rows(v, mdofs)

    pe, qe = bending(phi), bending(psi)
    ue, we = inplane(u_phi), inplane(u_psi)
    t = jnp.deg2rad(yaw_deg)
    aero_k = model.d110 / model.a**3 * (jnp.cos(t) * aero.ax + jnp.sin(t) * aero.ay)
    aero_c = jnp.sqrt(lam * ca) * model.d110 / (model.omega0 * model.a**4) * aero.damping
    per_element = (s**2 * model.element_mass + model.element_bending
                   + (lam * aero_k + s * aero_c)[None])
    form = jnp.einsum("ei,eij,ej->", qe, per_element, pe)
    form = form - jnp.einsum("ei,eij,ej->", qe, model.element_coupling, ue)
    form = form - jnp.einsum("ei,eji,ej->", we, model.element_coupling, pe)
    return form + jnp.einsum("ei,eij,ej->", we, model.element_membrane, ue)


def _host(model: FEModel, yaw_deg, ca):
    try:
        yaw, c = float(yaw_deg), float(ca)
        np.asarray(model.element_abd)
    except jax.errors.ConcretizationTypeError:
        raise TypeError("lambda_cr searches host side: call it eagerly (under "
                        "jax.grad or jax.jvp), not inside jax.jit or jax.vmap") from None
    return critical_eigenpair(model, yaw, c)


@jax.custom_jvp
def _lambda_cr(model: FEModel, yaw_deg, ca):
    return jnp.asarray(_host(model, yaw_deg, ca)[0])


@_lambda_cr.defjvp
def _lambda_cr_jvp(primals, tangents):
    model, yaw_deg, ca = primals
    lam, s, *vectors = _host(model, yaw_deg, ca)
    lam_j = jnp.asarray(lam)
    d_theta, d_lam, d_s = _form_derivatives(model, yaw_deg, ca, lam_j, jnp.asarray(s),
                                            tuple(jnp.asarray(v) for v in vectors), tangents)
    ds_theta, ds_lam = -d_theta / d_s, -d_lam / d_s
    return lam_j, -jnp.real(ds_theta) / jnp.real(ds_lam)


def lambda_cr(model: FEModel, yaw_deg: float = 0.0, ca: float = 0.0):
    """The flutter onset λ_cr of the FE model (as `flutter_boundary(...).lambda_cr`, polished
    to round-off), differentiable with respect to everything `model` depends on and to
    `yaw_deg` and `ca` (module docstring). Eager: call it under `jax.grad`/`jax.jvp`, not `jit`.

    **Returns:** a JAX scalar.
    """
    check_nonnegative("ca", ca)
    return _lambda_cr(model, jnp.asarray(yaw_deg, dtype=float),
                              jnp.asarray(ca, dtype=float))
