"""The Bogner–Fox–Schmit C¹ rectangle: 16 bending DOF and 8 bilinear in-plane DOF.

Local node order (counter-clockwise from the element's lower-left corner, x along the element's
first side): (0, 0), (a_e, 0), (a_e, b_e), (0, b_e). Bending DOF per node: (w, w,x, w,y, w,xy);
in-plane DOF per node: (u, v). Element matrices are computed for one element from its laminate
stiffness and mass per area, and `jax.vmap`ped over the mesh by `jaxflutter.assembly`.

Strains follow the paper's eq. (1): ε = ε_m⁰ + ε_b⁰ + z κ with ε_m⁰ = (u,x, v,y, u,y + v,x),
ε_b⁰ = ½ (w,x², w,y², 2 w,x w,y) (von Kármán) and κ = −(w,xx, w,yy, 2 w,xy).

Quadrature: the bicubic w has w,x of degree (2, 3) in (x, y), so the membrane energy's quartic
term A11 w,x⁴ / 8 has degree (8, 12); an n-point Gauss rule is exact to degree 2n − 1, hence the
default 7 × 7 rule integrates every term of the element's (nonlinear) strain energy exactly. The
linear matrices need only 4 × 4 but share the rule, so one set of basis tables serves all.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

#: Gauss order (points per direction) that integrates the von Kármán energy exactly.
DEFAULT_QUADRATURE_ORDER = 7


def _hermite(xi, length):
    """Cubic Hermite functions on [0, 1] for (value at 0, slope at 0, value at 1, slope at 1);
    slopes are per unit physical length."""
    return jnp.stack([
        1.0 - 3.0 * xi**2 + 2.0 * xi**3,
        length * (xi - 2.0 * xi**2 + xi**3),
        3.0 * xi**2 - 2.0 * xi**3,
        length * (-(xi**2) + xi**3),
    ])


_NODES = ((0, 0), (1, 0), (1, 1), (0, 1))


def bending_shape_functions(x, y, ae, be) -> Float[Array, "16"]:
    """The 16 BFS shape functions at the element-local point (x, y) ∈ [0, ae] × [0, be]."""
    hx = _hermite(x / ae, ae)
    hy = _hermite(y / be, be)
    out = []
    for i, j in _NODES:
        vx, sx = hx[2 * i], hx[2 * i + 1]
        vy, sy = hy[2 * j], hy[2 * j + 1]
        out += [vx * vy, sx * vy, vx * sy, sx * sy]
    return jnp.stack(out)


def inplane_shape_functions(x, y, ae, be) -> Float[Array, "4"]:
    """Bilinear shape functions of the four nodes for u and v."""
    xi, eta = x / ae, y / be
    return jnp.stack([(1 - xi) * (1 - eta), xi * (1 - eta), xi * eta, (1 - xi) * eta])


@jax.jit
def _basis_tables(ae, be, unit_points, unit_weights):
    def w(p):
        return bending_shape_functions(p[0], p[1], ae, be)

    def grad_w(p):
        return jax.jacfwd(w)(p).T  # (2, 16)

    def hess_w(p):
        h = jax.hessian(w)(p)  # (16, 2, 2)
        return jnp.stack([h[:, 0, 0], h[:, 1, 1], h[:, 0, 1]])

    def membrane_b(p):
        dn = jax.jacfwd(lambda q: inplane_shape_functions(q[0], q[1], ae, be))(p)  # (4, 2)
        bm = jnp.zeros((3, 8))
        bm = bm.at[0, 0::2].set(dn[:, 0])  # u,x
        bm = bm.at[1, 1::2].set(dn[:, 1])  # v,y
        bm = bm.at[2, 0::2].set(dn[:, 1])  # u,y
        bm = bm.at[2, 1::2].set(dn[:, 0])  # + v,x
        return bm

    pts = unit_points * jnp.stack([ae, be])[None, :]
    weights = unit_weights * ae * be
    return (jax.vmap(w)(pts), jax.vmap(grad_w)(pts), jax.vmap(hess_w)(pts),
            jax.vmap(membrane_b)(pts), weights, pts)


class ElementBasis(eqx.Module):
    """Shape-function tables of one a_e × b_e element at its Gauss points (shared by all
    elements of a uniform mesh).

    Shapes: `N` (nq, 16); `dN` (nq, 2, 16) = (∂x, ∂y); `d2N` (nq, 3, 16) = (∂xx, ∂yy, ∂xy);
    `Bm` (nq, 3, 8) membrane strain–displacement; `weights` (nq,) including the area Jacobian;
    `points` (nq, 2) element-local coordinates.
    """

    N: Float[Array, "nq 16"]
    dN: Float[Array, "nq 2 16"]
    d2N: Float[Array, "nq 3 16"]
    Bm: Float[Array, "nq 3 8"]
    weights: Float[Array, " nq"]
    points: Float[Array, "nq 2"]
    ae: Float[Array, ""]
    be: Float[Array, ""]

    def __init__(self, ae, be, order: int = DEFAULT_QUADRATURE_ORDER):
        g, wg = np.polynomial.legendre.leggauss(order)
        g = 0.5 * (g + 1.0)
        wg = 0.5 * wg
        gx, gy = np.meshgrid(g, g, indexing="ij")
        wx, wy = np.meshgrid(wg, wg, indexing="ij")
        unit_points = np.stack([gx.ravel(), gy.ravel()], axis=1)
        unit_weights = (wx * wy).ravel()
        self.ae = jnp.asarray(ae, dtype=float)
        self.be = jnp.asarray(be, dtype=float)
        (self.N, self.dN, self.d2N, self.Bm, self.weights, self.points) = _basis_tables(
            self.ae, self.be, jnp.asarray(unit_points), jnp.asarray(unit_weights))

    @property
    def Bk(self) -> Float[Array, "nq 3 16"]:
        """Curvature–displacement tables: κ = −(w,xx, w,yy, 2 w,xy) = Bk · w_b."""
        return -self.d2N * jnp.array([1.0, 1.0, 2.0])[None, :, None]


class ElementMatrices(eqx.Module):
    """Linear matrices of one element (unconstrained, local DOF order).

    - `mass` (16, 16): ∫ ρh Nᵀ N dA (no rotary inertia).
    - `bending` (16, 16): ∫ Bkᵀ D Bk dA.
    - `membrane` (8, 8): ∫ Bmᵀ A Bm dA.
    - `coupling` (16, 8): ∫ Bkᵀ B Bm dA (bending rows, in-plane columns; zero when B = 0).
    """

    mass: Float[Array, "16 16"]
    bending: Float[Array, "16 16"]
    membrane: Float[Array, "8 8"]
    coupling: Float[Array, "16 8"]


class StiffnessIntegrals(eqx.Module):
    """The element integrals that the linear matrices are linear combinations of (one set per
    element size): `bending` (3, 3, 16, 16) = ∫ Bk_aᵀ Bk_b dA, `membrane` (3, 3, 8, 8) = ∫ Bm_aᵀ
    Bm_b dA, `coupling` (3, 3, 16, 8) = ∫ Bk_aᵀ Bm_b dA and `mass` (16, 16) = ∫ Nᵀ N dA, so that
    ∫ Bkᵀ D Bk dA = Σ_ab D_ab bending[a, b] — the quadrature is done once, not per element."""

    bending: Float[Array, "3 3 16 16"]
    membrane: Float[Array, "3 3 8 8"]
    coupling: Float[Array, "3 3 16 8"]
    mass: Float[Array, "16 16"]

    def __init__(self, basis: ElementBasis):
        w, Bk, Bm, N = basis.weights, basis.Bk, basis.Bm, basis.N
        self.bending = jnp.einsum("q,qai,qbj->abij", w, Bk, Bk)
        self.membrane = jnp.einsum("q,qai,qbj->abij", w, Bm, Bm)
        self.coupling = jnp.einsum("q,qai,qbj->abij", w, Bk, Bm)
        self.mass = jnp.einsum("q,qi,qj->ij", w, N, N)

    def matrices(self, abd: Float[Array, "*batch 6 6"], rho_h) -> ElementMatrices:
        """Element matrices for laminate stiffness `abd` ([[A, B], [B, D]]) and mass per area
        `rho_h`, batched over leading axes."""
        A, B, D = abd[..., :3, :3], abd[..., :3, 3:], abd[..., 3:, 3:]
        return ElementMatrices(
            jnp.einsum("...,ij->...ij", jnp.asarray(rho_h, dtype=float), self.mass),
            jnp.einsum("...ab,abij->...ij", D, self.bending),
            jnp.einsum("...ab,abij->...ij", A, self.membrane),
            jnp.einsum("...ab,abij->...ij", B, self.coupling))


def element_matrices(basis: ElementBasis, abd: Float[Array, "6 6"], rho_h) -> ElementMatrices:
    """The linear element matrices for laminate stiffness `abd` ([[A, B], [B, D]]) and mass per
    area `rho_h`."""
    return StiffnessIntegrals(basis).matrices(abd, rho_h)


class AerodynamicMatrices(eqx.Module):
    """Piston-theory element matrices (geometry only, the same for every element):
    `ax` = ∫ Nᵀ N,x dA, `ay` = ∫ Nᵀ N,y dA, `damping` (the paper's G) = ∫ Nᵀ N dA."""

    ax: Float[Array, "16 16"]
    ay: Float[Array, "16 16"]
    damping: Float[Array, "16 16"]


def aerodynamic_matrices(basis: ElementBasis) -> AerodynamicMatrices:
    w, N, dN = basis.weights, basis.N, basis.dN
    ax = jnp.einsum("q,qi,qj->ij", w, N, dN[:, 0])
    ay = jnp.einsum("q,qi,qj->ij", w, N, dN[:, 1])
    g = jnp.einsum("q,qi,qj->ij", w, N, N)
    return AerodynamicMatrices(ax, ay, g)


def element_strain_energy(basis: ElementBasis, abd: Float[Array, "6 6"],
                          w_b: Float[Array, "16"], w_m: Float[Array, "8"]) -> Float[Array, ""]:
    """Von Kármán strain energy ½ ∫ (ε⁰, κ)ᵀ [[A, B], [B, D]] (ε⁰, κ) dA of one element.

    Its Hessian at zero is the linear stiffness ([[bending, coupling], [couplingᵀ, membrane]]);
    its gradient is the element's nonlinear internal force.
    """
    grad_w = jnp.einsum("qai,i->qa", basis.dN, w_b)  # (nq, 2): w,x, w,y
    eps_m = jnp.einsum("qai,i->qa", basis.Bm, w_m)
    eps_b = 0.5 * jnp.stack(
        [grad_w[:, 0] ** 2, grad_w[:, 1] ** 2, 2.0 * grad_w[:, 0] * grad_w[:, 1]], axis=1)
    kappa = jnp.einsum("qai,i->qa", basis.Bk, w_b)
    strain = jnp.concatenate([eps_m + eps_b, kappa], axis=1)  # (nq, 6)
    return 0.5 * jnp.einsum("q,qa,ab,qb->", basis.weights, strain, abd, strain)
