"""Von Kármán nonlinearity of an `FEModel`: strain energy, internal force and tangent by
autodiff, exact static condensation of the in-plane DOF, and the exact polynomial coefficients
of the condensed force in a modal basis.

The panel's strain energy U(W_b, W_m) is the sum of `element_strain_energy` over the mesh. The
force is ∂U/∂W and the tangent ∂²U/∂W² — nothing is hand-coded (no K1, K2, N1, N2 matrices).

Static condensation (in-plane inertia neglected, as in the paper): ε_m⁰ is linear in W_m, so U
is exactly quadratic in W_m with Hessian K_m; its minimiser for given W_b is
W_m*(W_b) = −K_m⁻¹ g(W_b), g = ∂U/∂W_m at W_m = 0 = K_mb W_b (B ≠ 0) + the membrane force of the
von Kármán strains (quadratic in W_b). By the envelope theorem the condensed force is
∂U/∂W_b evaluated at (W_b, W_m*).

With W_b = Φ_R q, the projected force Φ_Lᵀ F(Φ_R q) is a polynomial of degree 3 in q (the
energy has degree ≤ 4 in W_b): linear, quadratic (only when B ≠ 0) and cubic terms, whose
coefficient tensors are its Taylor coefficients at q = 0, computed exactly by forward-mode
autodiff.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .assembly import FEModel
from .element import element_strain_energy

_element_energies = jax.vmap(element_strain_energy, in_axes=(None, 0, 0, 0))


def strain_energy(model: FEModel, w_b: Float[Array, " nb"], w_m: Float[Array, " nm"]
                  ) -> Float[Array, ""]:
    """Von Kármán strain energy of the panel for free bending `w_b` and in-plane `w_m` DOF."""
    nx, ny = model.mesh
    full_b = model.expand_bending(w_b)
    full_m = jnp.zeros(2 * (nx + 1) * (ny + 1), dtype=w_m.dtype).at[model.free_inplane].set(w_m)
    return jnp.sum(_element_energies(model.basis, model.element_abd,
                                     full_b[model.element_bending_dofs],
                                     full_m[model.element_inplane_dofs]))


@eqx.filter_jit
def internal_force(model: FEModel, w_b, w_m) -> tuple[Array, Array]:
    """(∂U/∂W_b, ∂U/∂W_m): the nonlinear internal force on the free DOF."""
    return jax.grad(strain_energy, argnums=(1, 2))(model, w_b, w_m)


@eqx.filter_jit
def tangent_stiffness(model: FEModel, w_b, w_m) -> Float[Array, "nb+nm nb+nm"]:
    """∂²U/∂W² on the free DOF ordered (W_b, W_m) — dense, meant for small meshes and checks."""
    nb = w_b.shape[0]

    def energy(w):
        return strain_energy(model, w[:nb], w[nb:])

    return jax.hessian(energy)(jnp.concatenate([w_b, w_m]))


def inplane_response(model: FEModel, w_b: Float[Array, " nb"]) -> Float[Array, " nm"]:
    """W_m*(W_b): the in-plane DOF that minimise the energy for given bending DOF (exact)."""
    zeros = jnp.zeros(model.n_inplane, dtype=w_b.dtype)
    g = jax.grad(strain_energy, argnums=2)(model, w_b, zeros)
    return -jnp.linalg.solve(model.membrane, g)


def condensed_energy(model: FEModel, w_b) -> Float[Array, ""]:
    """U(W_b, W_m*(W_b))."""
    return strain_energy(model, w_b, inplane_response(model, w_b))


@eqx.filter_jit
def condensed_force(model: FEModel, w_b) -> Float[Array, " nb"]:
    """The bending internal force with the in-plane DOF condensed: linear (K_b, and the
    −K_bm K_m⁻¹ K_mb coupling when B ≠ 0) plus the von Kármán terms. Equal to
    ∂U/∂W_b at (W_b, W_m*) (envelope theorem) and to the gradient of `condensed_energy`;
    W_m* stays inside the derivative, so its own derivatives of every order are exact."""
    return jax.grad(strain_energy, argnums=1)(model, w_b, inplane_response(model, w_b))


class ModalStiffness(eqx.Module):
    """Coefficients of the projected condensed force in modal coordinates q:

    f_r(q) = Σ_s `linear`[r, s] q_s + Σ_st `quadratic`[r, s, t] q_s q_t
             + Σ_stu `cubic`[r, s, t, u] q_s q_t q_u,

    symmetric in the trailing indices. `quadratic` vanishes when B = 0.
    """

    linear: Float[Array, "n n"]
    quadratic: Float[Array, "n n n"]
    cubic: Float[Array, "n n n n"]

    def __call__(self, q: Float[Array, " n"]) -> Float[Array, " n"]:
        return (self.linear @ q + jnp.einsum("rst,s,t->r", self.quadratic, q, q)
                + jnp.einsum("rstu,s,t,u->r", self.cubic, q, q, q))


@eqx.filter_jit
def modal_stiffness(model: FEModel, right: Float[Array, "nb n"],
                    left: Float[Array, "nb n"] | None = None) -> ModalStiffness:
    """The exact polynomial coefficients of Φ_Lᵀ F(Φ_R q) (Galerkin when `left` is `None`).

    **Arguments:** `right` (nb, n) and `left` (nb, n) modal matrices on the free bending DOF.
    **Returns:** a `ModalStiffness` whose `__call__` evaluates the projected force.
    """
    left = right if left is None else left
    n = right.shape[1]

    def f(q):
        return left.T @ condensed_force(model, right @ q)

    q0 = jnp.zeros(n, dtype=right.dtype)
    linear = jax.jacfwd(f)(q0)
    quadratic = 0.5 * jax.jacfwd(jax.jacfwd(f))(q0)
    cubic = jax.jacfwd(jax.jacfwd(jax.jacfwd(f)))(q0) / 6.0
    return ModalStiffness(linear, quadratic, cubic)
