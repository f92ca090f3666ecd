"""In-vacuo natural modes and the linear aeroelastic eigenvalues of an `FEModel`.

K_b below is `FEModel.linear_stiffness`, the bending stiffness with the in-plane DOF condensed
(K_b − K_bm K_m⁻¹ K_mb, which is K_b itself when B = 0).

- Natural modes (NMs): K_b φ = ω² M_b φ, mass-normalised (φᵀ M_b φ = 1), ω in rad/s.
- Aeroelastic eigenvalues, undamped: (K_b + λ (D110/a³) A_a) φ = ω² M_b φ; ω² is real below the
  first coalescence and becomes a complex pair above it.
- Aeroelastic eigenvalues, damped: s² M_b + s g_a (D110/(ω0 a⁴)) G + K_L = 0, s in rad/s;
  flutter onset is a real part crossing zero.

All problems are written in M_b-standard coordinates (M_b = L Lᵀ, y = Lᵀ x), so one code path
serves the full FE problem and its projection on a set of natural modes (where L = I).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jaxtyping import Array, Complex, Float

from . import sparse
from ._checks import check_finite, check_nonnegative
from .aerodynamics import aerodynamic_influence
from .assembly import FEModel, check_element_matrices


class NaturalModes(eqx.Module):
    """`frequencies_rad_s` (n,), ascending; `shapes` (nb, n) on the free bending DOF,
    mass-normalised."""

    frequencies_rad_s: Float[Array, " n"]
    shapes: Float[Array, "nb n"]


def generalized_eigh(K, M):
    """Eigenpairs of the symmetric-definite pencil K x = μ M x (μ ascending, xᵀ M x = 1)."""
    L = jnp.linalg.cholesky(M)
    tmp = jsl.solve_triangular(L, K, lower=True)
    S = jsl.solve_triangular(L, tmp.T, lower=True).T
    mu, Y = jnp.linalg.eigh(0.5 * (S + S.T))
    X = jsl.solve_triangular(L.T, Y, lower=False)
    return mu, X


@eqx.filter_jit
def _natural_modes(model: FEModel):
    mu, X = generalized_eigh(model.linear_stiffness, model.mass)
    return jnp.sqrt(jnp.clip(mu, 0.0)), X


def natural_modes(model: FEModel, n_modes: int | None = None, *,
                  dense: bool | None = None) -> NaturalModes:
    """The `n_modes` lowest in-vacuo modes (all when `None`). A few modes of a concrete model
    come from the sparse shift-invert solve (`jaxflutter.sparse.natural_modes`: cost grows with
    the mesh, a singular mass matrix allowed); all modes, a traced model (under `jit`/`grad`),
    a mesh too small for ARPACK (`n_modes` + 6 ≥ nb − 1) or `dense=True` take the dense Cholesky
    solve of the full pencil, O(nb³), which needs M_b positive definite."""
    if n_modes is not None and not 1 <= n_modes <= model.n_bending:
        raise ValueError(
            f"n_modes must be between 1 and the {model.n_bending} bending DOF, got {n_modes}")
    check_element_matrices(model)
    traced = any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(model))
    # The sparse solve asks for a margin of modes past n_modes: one from a degenerate pair
    # (a square panel's) must not be cut off, or missed and replaced by the next.
    computed = None if n_modes is None else n_modes + sparse.MODE_MARGIN
    sparse_possible = not traced and computed is not None and computed < model.n_bending - 1
    if dense is None:
        dense = not sparse_possible
    if not dense:
        if not sparse_possible:
            raise ValueError(
                "dense: the sparse solve needs a concrete model and fewer than nb - 1 - "
                f"{sparse.MODE_MARGIN} = {model.n_bending - 1 - sparse.MODE_MARGIN} modes, got "
                f"n_modes = {n_modes}")
        omega2, shapes = sparse.natural_modes(sparse.sparse_matrices(model), computed)
        return NaturalModes(jnp.sqrt(jnp.clip(jnp.asarray(omega2[:n_modes]), 0.0)),
                            jnp.asarray(shapes[:, :n_modes]))
    omega, X = _natural_modes(model)
    if not traced and not np.all(np.isfinite(np.asarray(omega))):
        raise ValueError("model.mass: the mass matrix is singular (a massless region?): the "
                         "dense solve needs it positive definite; the sparse one "
                         "(natural_modes with dense=False) does not")
    n = model.n_bending if n_modes is None else n_modes
    return NaturalModes(omega[:n], X[:, :n])


class StandardForm(eqx.Module):
    """The aeroelastic problem in M_b-standard coordinates at a fixed yaw angle:
    K̃(λ) = `stiffness` + λ `aero_stiffness`, C̃(λ) = √(λ C_a) `aero_damping`, M̃ = I.

    `to_physical` (nb, n) maps standard coordinates back to the free bending DOF.
    """

    stiffness: Float[Array, "n n"]
    aero_stiffness: Float[Array, "n n"]
    aero_damping: Float[Array, "n n"]
    to_physical: Float[Array, "nb n"]

    @property
    def size(self) -> int:
        return self.stiffness.shape[0]


def standard_form(model: FEModel, yaw_deg, basis: Float[Array, "nb n"] | None = None
                  ) -> StandardForm:
    """The problem in standard coordinates: exact (Cholesky of M_b) when `basis` is `None`, else
    projected on the M_b-orthonormal `basis` (e.g. natural mode shapes)."""
    check_finite("yaw", yaw_deg)
    aa = model.d110 / model.a**3 * aerodynamic_influence(model, yaw_deg)
    g = model.d110 / (model.omega0 * model.a**4) * model.damping
    if basis is None:
        L = jnp.linalg.cholesky(model.mass)
        T = jsl.solve_triangular(L.T, jnp.eye(L.shape[0]), lower=False)  # L⁻ᵀ
    else:
        T = basis

    def project(K):
        return T.T @ K @ T

    return StandardForm(project(model.linear_stiffness), project(aa), project(g), T)


@jax.jit
def omega_squared(form: StandardForm, lam) -> Complex[Array, " n"]:
    """Undamped aeroelastic eigenvalues ω² (rad²/s²) at `lam`, sorted by real part."""
    mu = jnp.linalg.eigvals(form.stiffness + lam * form.aero_stiffness)
    return mu[jnp.argsort(mu.real)]


@jax.jit
def damped_eigenvalues(form: StandardForm, lam, ca) -> Complex[Array, " 2n"]:
    """Damped aeroelastic eigenvalues s (rad/s) at `lam`, C_a = `ca`; sorted by imaginary
    part."""
    n = form.size
    K = form.stiffness + lam * form.aero_stiffness
    C = jnp.sqrt(lam * ca) * form.aero_damping
    top = jnp.concatenate([jnp.zeros((n, n)), jnp.eye(n)], axis=1)
    bottom = jnp.concatenate([-K, -C], axis=1)
    s = jnp.linalg.eigvals(jnp.concatenate([top, bottom], axis=0))
    return s[jnp.argsort(s.imag)]


def aeroelastic_eigenvalues(model: FEModel, lam, yaw_deg=0.0, ca=0.0) -> Complex[Array, " 2nb"]:
    """Damped aeroelastic eigenvalues s (rad/s) of the full FE problem at dynamic pressure
    `lam`, yaw `yaw_deg` (degrees), aerodynamic damping coefficient `ca`; sorted by imaginary
    part. With `ca = 0` they are ±i ω (ω² from `aeroelastic_frequencies_squared`)."""
    check_nonnegative("lam", lam)
    check_nonnegative("ca", ca)
    return damped_eigenvalues(standard_form(model, yaw_deg), lam, ca)


def aeroelastic_frequencies_squared(model: FEModel, lam, yaw_deg=0.0) -> Complex[Array, " nb"]:
    """Undamped aeroelastic eigenvalues ω² (rad²/s²) of the full FE problem, sorted by real
    part."""
    check_nonnegative("lam", lam)
    return omega_squared(standard_form(model, yaw_deg), lam)
