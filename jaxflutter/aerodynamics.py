"""Quasi-steady first-order piston theory at flow yaw angle Λ (paper eq. 5–6).

Δp = −[λ (D110/a³)(w,x cos Λ + w,y sin Λ) + (g_a/ω0)(D110/a⁴) ∂w/∂t], g_a = √(λ C_a),
so the FE equations carry λ (D110/a³) A_a on the stiffness side, A_a = A_x cos Λ + A_y sin Λ,
and g_a (D110/(ω0 a⁴)) G on the damping side. Λ is measured from the x axis toward y (the flow
runs along (cos Λ, sin Λ)), the same sense as the ply angles of `jaxflutter.laminate`.
D110, ρh and a are the bare host panel's (`FEModel` stores them).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .assembly import FEModel


def aerodynamic_influence(model: FEModel, yaw_deg) -> Float[Array, "nb nb"]:
    """A_a = A_x cos Λ + A_y sin Λ (raw integrals, skew-symmetric after the BCs)."""
    t = jnp.deg2rad(yaw_deg)
    return model.ax * jnp.cos(t) + model.ay * jnp.sin(t)


def aerodynamic_stiffness(model: FEModel, lam, yaw_deg) -> Float[Array, "nb nb"]:
    """λ (D110/a³) A_a: the piston-theory stiffness, in force per length units."""
    return lam * model.d110 / model.a**3 * aerodynamic_influence(model, yaw_deg)


def aerodynamic_damping(model: FEModel, lam, ca) -> Float[Array, "nb nb"]:
    """g_a (D110/(ω0 a⁴)) G with g_a = √(λ C_a): the piston-theory damping matrix."""
    g_a = jnp.sqrt(lam * ca)
    return g_a * model.d110 / (model.omega0 * model.a**4) * model.damping


def aeroelastic_stiffness(model: FEModel, lam, yaw_deg) -> Float[Array, "nb nb"]:
    """K_b + λ (D110/a³) A_a, the paper's linear stiffness K_L (eq. 12), with K_b condensed
    over the in-plane DOF (`FEModel.linear_stiffness`)."""
    return model.linear_stiffness + aerodynamic_stiffness(model, lam, yaw_deg)
