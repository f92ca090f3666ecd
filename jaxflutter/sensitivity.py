"""The flutter onset λ_cr (`lambda_cr`) and the undamped coalescence λ_c
(`coalescence_pressure`, at the end of the module) as differentiable functions of the panel.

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

    return phi, psi, _inplane(sm, phi), _inplane(sm, psi)


def _inplane(sm: sparse.SparseMatrices, v):
    """The in-plane response K_m⁻¹ K_mb v of a bending vector v (nb,)."""
    if not sm.coupled:
        return np.zeros(sm.membrane.shape[0], dtype=v.dtype)
    rhs = sm.coupling.T @ v
    lu = sm._membrane_lu
    if np.iscomplexobj(rhs):
        return lu.solve(rhs.real) + 1j * lu.solve(rhs.imag)
    return lu.solve(rhs)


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
    lam, _, _ = searches.boundary(True, ca)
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


def _forms(model: FEModel, yaw_deg, phi, psi, u_phi, u_psi):
    """The bilinear forms ψᵀ X φ of M_b, K_L, Ã_a and G̃ (without √(λ C_a)), with the in-plane
    responses held fixed, from the element matrices (their derivatives with respect to anything
    the model depends on are ψᵀ dX φ)."""
    aero = aerodynamic_matrices(model.basis)
    bdofs, mdofs = model.element_free_dofs
    pe, qe = _element_rows(phi, bdofs), _element_rows(psi, bdofs)
    ue, we = _element_rows(u_phi, mdofs), _element_rows(u_psi, mdofs)
    t = jnp.deg2rad(yaw_deg)

    def form(q, mats, p):
        return jnp.einsum("ei,eij,ej->", q, mats, p)

    aero_k = model.d110 / model.a**3 * (jnp.cos(t) * aero.ax + jnp.sin(t) * aero.ay)
    stiffness = (form(qe, model.element_bending, pe) - form(qe, model.element_coupling, ue)
                 - jnp.einsum("ei,eji,ej->", we, model.element_coupling, pe)
                 + form(we, model.element_membrane, ue))
    return {"mass": form(qe, model.element_mass, pe), "stiffness": stiffness,
            "aero": form(qe, aero_k[None], pe),
            "damping": form(qe, aero.damping[None], pe) * model.d110 / (model.omega0
                                                                          * model.a**4)}


def _quadratic_form(model: FEModel, yaw_deg, ca, lam, s, phi, psi, u_phi, u_psi):
    """ψᵀ Q(s; λ) φ with the in-plane responses held fixed (`_forms`)."""
    f = _forms(model, yaw_deg, phi, psi, u_phi, u_psi)
    return (s**2 * f["mass"] + f["stiffness"] + lam * f["aero"]
            + s * jnp.sqrt(lam * ca) * f["damping"])


def _concrete(model: FEModel, *numbers) -> tuple[float, ...]:
    """`numbers` as floats; a TypeError if the model or they are traced by jit/vmap (the
    boundary is searched host side)."""
    try:
        np.asarray(model.element_abd)
        return tuple(float(x) for x in numbers)
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        raise TypeError("the flutter boundary is searched host side: call it eagerly (under "
                        "jax.grad or jax.jvp), not inside jax.jit or jax.vmap") from None


def _host(model: FEModel, yaw_deg, ca):
    return critical_eigenpair(model, *_concrete(model, yaw_deg, ca))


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


# --- The undamped coalescence ---------------------------------------------------------------
#
# At λ_c two undamped eigenvalues μ = ω² of (K_L + λ Ã_a) φ = μ M_b φ meet and turn complex; each
# alone is not differentiable there, but the pair's discriminant is: on the pair's invariant
# subspace (right basis V, left W, nb × 2) the pencil restricts to R = (Wᵀ M_b V)⁻¹ Wᵀ (K_L + λ
# Ã_a) V, and D = (tr R)² − 4 det R = (μ_a − μ_b)² is smooth in λ and θ, D > 0 before λ_c and
# D < 0 after. To first order the restricted block changes by W and V held fixed (their own
# change is a similarity, under which D is invariant), so
#
#     dλ_c/dθ = −(∂D/∂θ) / (∂D/∂λ)   with V, W fixed.

#: Half-width (relative) of the bracket about the search's λ_c on which D is interpolated.
_COALESCENCE_BRACKET = 1e-6


def _discriminant(model: FEModel, yaw_deg, lam, vectors):
    """D = (tr R)² − 4 det R of the pencil restricted to the pair's subspace (`vectors`: V, W
    (nb, 2) and their in-plane responses)."""
    V, W, UV, UW = vectors
    forms = [[_forms(model, yaw_deg, V[:, j], W[:, i], UV[:, j], UW[:, i]) for j in range(2)]
             for i in range(2)]
    N = jnp.array([[f["mass"] for f in row] for row in forms])
    T = jnp.array([[f["stiffness"] + lam * f["aero"] for f in row] for row in forms])
    R = jnp.linalg.solve(N, T)
    return jnp.trace(R) ** 2 - 4 * jnp.linalg.det(R)


def coalescence_pair(model: FEModel, yaw_deg: float = 0.0):
    """λ_c polished to round-off and the coalescing pair's real invariant subspaces just past
    it, host side: (λ_c, (V, W, UV, UW)). The search is `jaxflutter.flutter`'s (12 modes
    tracked, cached); D(λ) = (μ_a − μ_b)² of the two full eigenvalues nearest the pair is then
    interpolated (secant steps) on a bracket of ±`_COALESCENCE_BRACKET` about it."""
    yaw = float(yaw_deg)
    # The search's (cached) λ_c and the pair's ω_c there: ω_c² is where the two meet.
    lam_c, omega_c, _ = flutter._cached_coalescence(
        flutter._Searches(model, yaw, 12, 24, "sparse"), 12, 24, "sparse")
    sm = sparse.sparse_matrices(model)
    centre = omega_c**2

    def disc(lam):
        vals, _ = sparse.undamped_modes(sm, lam, yaw, 4, shift=centre)
        a, b = vals[np.argsort(np.abs(vals - centre))[:2]]
        return float(((a - b) ** 2).real)

    lo, hi = lam_c * (1 - _COALESCENCE_BRACKET), lam_c * (1 + _COALESCENCE_BRACKET)
    d_lo, d_hi = disc(lo), disc(hi)
    if not d_lo > 0 > d_hi:
        raise RuntimeError(f"the coalescence near λ = {lam_c:.8g} is not bracketed by "
                           f"±{_COALESCENCE_BRACKET:g} (D = {d_lo:.3g}, {d_hi:.3g})")
    for _ in range(2):  # D is smooth: two secant steps from the bracket
        lam = lo - d_lo * (hi - lo) / (d_hi - d_lo)
        d = disc(lam)
        if d > 0:
            lo, d_lo = lam, d
        else:
            hi, d_hi = lam, d
    # The pair's real 2-D invariant subspaces, from a member of the complex pair just past λ_c
    # (far enough that its left and right vectors pair up; D's derivative moves by the same
    # relative amount, 2e-7).
    vals, right, left = sparse.undamped_modes(sm, lam * (1 + 2 * flutter.REFINE_RTOL), yaw, 4,
                                              left=True, shift=centre)
    k = int(np.argmin(np.abs(vals - centre)))
    V = np.stack([right[:, k].real, right[:, k].imag], axis=1)
    W = np.stack([left[:, k].real, left[:, k].imag], axis=1)
    V, W = np.linalg.qr(V)[0], np.linalg.qr(W)[0]
    U = [np.stack([_inplane(sm, X[:, j]) for j in range(2)], axis=1) for X in (V, W)]
    return lam, (V, W, *U)


@eqx.filter_jit
def _discriminant_derivatives(model, yaw_deg, lam, vectors, tangents):
    """dD along the tangents of (model, yaw), and ∂D/∂λ (compiled once per model shape)."""
    _, d_theta = jax.jvp(lambda m, y: _discriminant(m, y, lam, vectors), (model, yaw_deg),
                         tangents)
    _, d_lam = jax.jvp(lambda x: _discriminant(model, yaw_deg, x, vectors), (lam,),
                       (jnp.ones_like(lam),))
    return d_theta, d_lam


@jax.custom_jvp
def _coalescence(model: FEModel, yaw_deg):
    return jnp.asarray(coalescence_pair(model, *_concrete(model, yaw_deg))[0])


@_coalescence.defjvp
def _coalescence_jvp(primals, tangents):
    model, yaw_deg = primals
    lam, vectors = coalescence_pair(model, *_concrete(model, yaw_deg))
    lam_j = jnp.asarray(lam)
    d_theta, d_lam = _discriminant_derivatives(model, yaw_deg, lam_j,
                                               tuple(jnp.asarray(v) for v in vectors), tangents)
    return lam_j, -d_theta / d_lam


def coalescence_pressure(model: FEModel, yaw_deg: float = 0.0):
    """The undamped coalescence λ_c of the FE model (as `jaxflutter.lambda_coalescence`, 12
    modes tracked, polished to round-off), differentiable with respect to everything `model`
    depends on and to `yaw_deg`, through the pair's discriminant (see above). Eager: call it
    under `jax.grad`/`jax.jvp`, not `jit`.

    **Returns:** a JAX scalar.
    """
    return _coalescence(model, jnp.asarray(yaw_deg, dtype=float))
