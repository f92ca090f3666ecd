"""Ply stacks and classical laminated plate theory: Q̄, the A, B, D matrices and D110.

Strains and curvatures act in Voigt order (x, y, xy) with engineering shear strain; z runs from
the bottom face (−h/2) to the top face (+h/2) and plies are listed bottom to top.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._checks import check_finite, check_positive
from .materials import AbstractMaterial


def transformed_reduced_stiffness(Q: Float[Array, "3 3"], angle_deg) -> Float[Array, "3 3"]:
    """Q̄ of a lamina whose fibre axis is turned by `angle_deg` from x toward y.

    Jones, *Mechanics of Composite Materials*, eq. 2.84 (with m = cos θ, n = sin θ).
    """
    t = jnp.deg2rad(angle_deg)
    m, n = jnp.cos(t), jnp.sin(t)
    q11, q12, q22, q66 = Q[0, 0], Q[0, 1], Q[1, 1], Q[2, 2]
    m2, n2 = m * m, n * n
    qb11 = q11 * m2 * m2 + 2 * (q12 + 2 * q66) * m2 * n2 + q22 * n2 * n2
    qb22 = q11 * n2 * n2 + 2 * (q12 + 2 * q66) * m2 * n2 + q22 * m2 * m2
    qb12 = (q11 + q22 - 4 * q66) * m2 * n2 + q12 * (m2 * m2 + n2 * n2)
    qb66 = (q11 + q22 - 2 * q12 - 2 * q66) * m2 * n2 + q66 * (m2 * m2 + n2 * n2)
    qb16 = (q11 - q12 - 2 * q66) * m2 * m * n + (q12 - q22 + 2 * q66) * m * n2 * n
    qb26 = (q11 - q12 - 2 * q66) * m * n2 * n + (q12 - q22 + 2 * q66) * m2 * m * n
    return jnp.array([[qb11, qb12, qb16], [qb12, qb22, qb26], [qb16, qb26, qb66]])


class Ply(eqx.Module):
    """One ply: a material, a thickness and a fibre angle in degrees (x toward y)."""

    material: AbstractMaterial
    thickness: Float[Array, ""]
    angle: Float[Array, ""]

    def __init__(self, material: AbstractMaterial, thickness, angle=0.0):
        check_positive(f"ply thickness ({material.name})", thickness)
        check_finite(f"ply angle ({material.name})", angle)
        self.material = material
        self.thickness = jnp.asarray(thickness, dtype=float)
        self.angle = jnp.asarray(angle, dtype=float)


class Laminate(eqx.Module):
    """A stack of plies, bottom to top, centred on its own mid-plane."""

    plies: tuple[Ply, ...]

    def __init__(self, plies):
        plies = tuple(plies)
        if not plies:
            raise ValueError("plies: a laminate needs at least one ply")
        self.plies = plies

    @property
    def thickness(self) -> Float[Array, ""]:
        """Total thickness h."""
        return sum(p.thickness for p in self.plies)

    @property
    def mass_per_area(self) -> Float[Array, ""]:
        """ρh = Σ ρ_k t_k."""
        return sum(p.material.rho * p.thickness for p in self.plies)

    def interfaces(self) -> Float[Array, " nplies+1"]:
        """z of the ply interfaces, bottom (−h/2) to top (+h/2)."""
        t = jnp.stack([p.thickness for p in self.plies])
        z = jnp.concatenate([jnp.zeros(1), jnp.cumsum(t)])
        return z - 0.5 * z[-1]

    def abd(self, *, all_plies_at_zero: bool = False) -> tuple[Array, Array, Array]:
        """The extension A, coupling B and bending D matrices (each 3 × 3)."""
        z = self.interfaces()
        A = jnp.zeros((3, 3))
        B = jnp.zeros((3, 3))
        D = jnp.zeros((3, 3))
        for k, ply in enumerate(self.plies):
            angle = 0.0 if all_plies_at_zero else ply.angle
            qbar = transformed_reduced_stiffness(ply.material.reduced_stiffness(), angle)
            z0, z1 = z[k], z[k + 1]
            A = A + qbar * (z1 - z0)
            B = B + qbar * (z1**2 - z0**2) / 2.0
            D = D + qbar * (z1**3 - z0**3) / 3.0
        return A, B, D

    def _overlaps(self, z0, z1):
        """Per ply: the part of [z0, z1] inside it, as (lower, upper) (empty: lower = upper)."""
        z = self.interfaces()
        lower = jnp.clip(z0, z[:-1], z[1:])
        upper = jnp.clip(z1, z[:-1], z[1:])
        return lower, upper

    def abd_between(self, z0, z1) -> Float[Array, "6 6"]:
        """[[A, B], [B, D]] of the material of this stack lying in z ∈ [z0, z1] only (the part
        an embedded layer replaces)."""
        lower, upper = self._overlaps(z0, z1)
        out = jnp.zeros((6, 6))
        for k, ply in enumerate(self.plies):
            qbar = transformed_reduced_stiffness(ply.material.reduced_stiffness(), ply.angle)
            a, b = lower[k], upper[k]
            out = out + jnp.block([[qbar * (b - a), qbar * (b**2 - a**2) / 2],
                                   [qbar * (b**2 - a**2) / 2, qbar * (b**3 - a**3) / 3]])
        return out

    def mass_between(self, z0, z1) -> Float[Array, ""]:
        """Σ ρ_k × (thickness of ply k inside z ∈ [z0, z1])."""
        lower, upper = self._overlaps(z0, z1)
        return sum(p.material.rho * (upper[k] - lower[k]) for k, p in enumerate(self.plies))

    def abd_matrix(self) -> Float[Array, "6 6"]:
        """[[A, B], [B, D]] acting on (ε⁰, κ)."""
        A, B, D = self.abd()
        return jnp.block([[A, B], [B, D]])

    @property
    def d110(self) -> Float[Array, ""]:
        """D110: D11 of this stack with every ply turned to 0° (the paper's normalising
        stiffness; D for an isotropic plate)."""
        return self.abd(all_plies_at_zero=True)[2][0, 0]
