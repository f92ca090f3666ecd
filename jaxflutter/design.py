"""Differentiable design: gradients of closed-loop objectives with respect to per-element patch
densities and the controller's weights, through the patched FE model, the reduced model, the
Riccati solve and the closed-loop simulation.

**What is differentiated.** A `DesignSpace` fixes everything that is not a design variable:
the panel, the piezoelectric material, which elements may carry an actuator and on which voltage
channel (`actuator_channel`, −1 for none), a fixed sensor layout, the flight conditions
(λ, yaw) and their stored switch-on states, and a reduced-order basis held fixed (a Ritz basis:
the patched panel's matrices and couplings are projected on it, so the basis itself carries no
derivative — re-computing it on the final binary layout is part of the final evaluation). The
design variables are

- `density` (nelem,) ∈ [0, 1]: actuator patch density on each candidate element (mass,
  stiffness and actuation scale with it; non-candidates are ignored; sensor elements always
  carry their patches);
- `DesignWeights`: log c_R (c_Q = 1: only the ratio matters), per-mode state weights (positive,
  through their logs; mode r weighs q̂_r and q̂'_r by ω̂_r × exp(log_mode_weights_r)), and
  log c_e (the EKF's process-noise intensity).

**Objectives** (`closed_loop_objectives`, per condition, from the stored switch-on state,
smooth saturation V_max tanh(U/V_max)): the LQR-type cost ∫ (XᵀQ₀X + UᵀR₀U) dτ over the horizon
with the *reference* weights Q₀ = diag(ω̂, ω̂), R₀ = c_R,ref I (so changing the weights changes
the controller, not the yardstick), the residual amplitude (RMS of w/h over the final window),
and the peak applied voltage (a smooth maximum, the 16-norm over samples and channels).

**Why the switch-on state is stored.** The phase of a long open-loop transient is not a design
variable, and differentiating through τ = 60 of a limit cycle mostly measures that phase: every
gradient run starts from the same state (the developed LCO of the initial design at each
condition, `switch_on_states`).

**Solver and adjoint.** The EKF makes the closed loop stiff (Dopri8 needs ~10⁴ steps per unit
τ, limited by stability, not accuracy). Through such steps the derivative of the computed
solution is unbounded — reverse mode through Dopri8 returned 1e7–1e20 where central differences
give 0.36 — so the design objectives use the implicit `Kvaerno5` (L-stable; at rtol 1e-8 fewer
steps than Dopri8 and gradients matching central differences to 1e-6). The adjoint is diffrax's
`RecursiveCheckpointAdjoint` (discretise-then-optimise, binomial checkpointing: memory grows
like the log of the steps). `BacksolveAdjoint` is not used: the switched-on loop is strongly
damped, so integrating it backwards in time is unstable.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ._checks import check_positive
from .assembly import Panel
from .control import ControlWeights, closed_loop, lqr_weights
from .materials import Piezoelectric
from .piezo import (
    PatchLayout,
    actuator_coupling,
    assemble_with_patches,
    sensor_coupling,
)
from .riccati import lqr_gain
from .rom import ModalBasis, ReducedModel, reduced_model
from .simulate import LCOSettings, lco_batch


class DesignWeights(eqx.Module):
    """Controller weights as design variables (module docstring): `log_c_r` (), 
    `log_mode_weights` (n,), `log_c_e` ()."""

    log_c_r: Float[Array, ""]
    log_mode_weights: Float[Array, " n"]
    log_c_e: Float[Array, ""]

    @classmethod
    def from_control_weights(cls, weights: ControlWeights, n_modes: int) -> DesignWeights:
        """The `ControlWeights` c_R/c_Q and c_e with unit per-mode weights."""
        return cls(jnp.log(jnp.asarray(weights.c_r / weights.c_q)), jnp.zeros(n_modes),
                   jnp.log(jnp.asarray(weights.c_e)))


class DesignSpace(eqx.Module):
    """What the design varies over and what it holds (module docstring).

    `panel`, `material`, `fibre_angle`; `actuator_channel` (nelem,) the voltage channel of every
    actuator candidate (−1: not a candidate); `sensors` a fixed `PatchLayout` of sensors only;
    `basis` the fixed reduced-order basis; `lams`, `yaws` (m,) the flight conditions, `ca`;
    `x_on` (m, 2n) their stored switch-on states; `v_max`; `reference` the `ControlWeights`
    whose c_R is the yardstick R₀ and whose ε, p0 the EKF uses.
    """

    panel: Panel
    material: Piezoelectric
    fibre_angle: Float[Array, ""]
    actuator_channel: Int[Array, " nelem"]
    sensors: PatchLayout
    basis: ModalBasis
    lams: Float[Array, " m"]
    yaws: Float[Array, " m"]
    ca: Float[Array, ""]
    x_on: Float[Array, "m 2n"]
    v_max: float = eqx.field(static=True)
    n_actuators: int = eqx.field(static=True)
    reference: ControlWeights = eqx.field(static=True)

    @property
    def candidates(self) -> np.ndarray:
        """Boolean (nelem,): elements that may carry an actuator."""
        return np.asarray(self.actuator_channel) >= 0


def actuator_layout(space: DesignSpace, density) -> PatchLayout:
    """The actuator candidates at `density` (non-candidates get 0) as a `PatchLayout`."""
    rho = jnp.where(jnp.asarray(space.candidates), jnp.asarray(density, dtype=float), 0.0)
    return PatchLayout(space.material, space.fibre_angle, rho, space.actuator_channel,
                       jnp.full_like(space.actuator_channel, -1), space.sensors.mesh,
                       space.n_actuators, 0, space.sensors.embedded_depth)


def design_reduced_model(space: DesignSpace, density) -> ReducedModel:
    """The patched panel at `density` (actuators) plus the fixed sensors, projected on the
    fixed basis, with its actuation and sensing. Differentiable in `density`."""
    actuators = actuator_layout(space, density)
    sensed = jnp.where(jnp.asarray(space.sensors.covered), space.sensors.density, 0.0)
    total = PatchLayout(space.material, space.fibre_angle,
                        jnp.clip(actuators.density + sensed, 0.0, 1.0),
                        space.actuator_channel, space.sensors.sensor_channel,
                        space.sensors.mesh, space.n_actuators, space.sensors.n_sensors,
                        space.sensors.embedded_depth)
    model = assemble_with_patches(space.panel, total)
    return reduced_model(model, space.basis, actuator_coupling=actuator_coupling(model, actuators),
                         sensor_coupling=sensor_coupling(model, space.sensors))


def design_gain(rom: ReducedModel, weights: DesignWeights, lam, yaw_deg, ca):
    """The LQR gain at (λ, yaw) with the design weights."""
    w = rom.basis.frequencies_rad_s / rom.omega0 * jnp.exp(weights.log_mode_weights)
    Q = jnp.diag(jnp.concatenate([w, w]))
    R = jnp.exp(weights.log_c_r) * jnp.eye(rom.actuation.shape[1])
    return lqr_gain(rom.linear_state_matrix(lam, yaw_deg, ca), rom.input_matrix(), Q, R)


class Objectives(eqx.Module):
    """Per condition (m,): `cost` ∫(XᵀQ₀X + UᵀR₀U)dτ, `residual` RMS w/h over the final
    window, `v_peak` smooth peak applied voltage; `success` the solver finished."""

    cost: Float[Array, " m"]
    residual: Float[Array, " m"]
    v_peak: Float[Array, " m"]
    success: Array


def closed_loop_objectives(space: DesignSpace, density, weights: DesignWeights, *,
                           duration: float = 5.0, final_window: float = 1.0,
                           samples: int = 2000, settings: LCOSettings = LCOSettings()
                           ) -> Objectives:
    """The objectives of the module docstring at every condition of `space` (vmapped), from
    the stored switch-on states, with the smooth saturation."""
    rom = design_reduced_model(space, density)
    ref = space.reference
    Q0, _ = lqr_weights(rom, ControlWeights(c_q=1.0, c_r=ref.c_r))
    ekf = ControlWeights(c_q=1.0, c_r=ref.c_r, c_e=jnp.exp(weights.log_c_e),
                         r_e_regularisation=ref.r_e_regularisation, p0=ref.p0)

    def one(lam, yaw, x_on):
        gain = design_gain(rom, weights, lam, yaw, space.ca)
        r = closed_loop(rom, gain, lam, yaw, space.ca, v_max=space.v_max, weights=ekf,
                        duration=duration, settle_window=final_window, samples=samples,
                        open_loop=settings, smooth=True, x_on=x_on, solver=diffrax.Kvaerno5())
        x = jnp.concatenate([r.q, r.q_dot], axis=1)
        u = r.voltage_applied
        integrand = jnp.einsum("ti,ij,tj->t", x, Q0, x) + ref.c_r * jnp.sum(u**2, axis=1)
        cost = jnp.trapezoid(integrand, r.ts)
        late = r.ts >= duration - final_window
        residual = jnp.sqrt(jnp.sum(jnp.where(late, r.w**2, 0.0)) / jnp.sum(late))
        v_peak = jnp.sum(jnp.abs(u / space.v_max) ** 16) ** (1 / 16) * space.v_max
        return cost, residual, v_peak, r.success

    return Objectives(*jax.vmap(one)(space.lams, space.yaws, space.x_on))


def switch_on_states(rom: ReducedModel, lams, yaws, ca, settings: LCOSettings = LCOSettings()
                     ) -> Float[Array, "m 2n"]:
    """The developed open-loop LCO state (last sample of the window) at each (λ, yaw): the
    stored switch-on states of a `DesignSpace`."""
    r = lco_batch(rom, jnp.asarray(lams, dtype=float), jnp.asarray(yaws, dtype=float), ca,
                  settings)
    return jnp.concatenate([r.window.q[:, -1], r.window.q_dot[:, -1]], axis=1)


def design_space(panel: Panel, basis: ModalBasis, material: Piezoelectric,
                 actuator_channel, sensors: PatchLayout, lams, yaws=0.0, ca=0.0, *,
                 initial_density=None, fibre_angle: float = 0.0,
                 reference: ControlWeights = ControlWeights(),
                 settings: LCOSettings = LCOSettings()) -> DesignSpace:
    """A `DesignSpace` with its switch-on states computed on the initial design
    (`initial_density`, default: 0.5 on every candidate) at every (λ, yaw)."""
    channel = np.asarray(actuator_channel, dtype=int)
    nelem = panel.mesh[0] * panel.mesh[1]
    if channel.shape != (nelem,):
        raise ValueError(f"actuator_channel must have shape ({nelem},), got {channel.shape}")
    if not np.any(channel >= 0):
        raise ValueError("actuator_channel: no element is an actuator candidate")
    if sensors.n_sensors == 0:
        raise ValueError("sensors: the sensor layout has no sensor channel")
    if np.any(np.asarray(sensors.actuator_channel) >= 0):
        raise ValueError("sensors: the fixed sensor layout must not carry actuators")
    if np.any((channel >= 0) & sensors.covered):
        raise ValueError("actuator_channel: an actuator candidate is also a sensor element")
    lams = np.atleast_1d(np.asarray(lams, dtype=float))
    yaws = np.broadcast_to(np.asarray(yaws, dtype=float), lams.shape)
    check_positive("lams", lams)
    n_act = int(channel.max()) + 1
    space = DesignSpace(panel, material, jnp.asarray(fibre_angle, dtype=float),
                        jnp.asarray(channel), sensors, basis, jnp.asarray(lams),
                        jnp.asarray(yaws), jnp.asarray(float(ca)),
                        jnp.zeros((lams.size, 2 * basis.right.shape[1])),
                        float(material.v_max), n_act, reference)
    density = (np.where(channel >= 0, 0.5, 0.0) if initial_density is None
               else np.asarray(initial_density, dtype=float))
    rom = design_reduced_model(space, jnp.asarray(density))
    x_on = switch_on_states(rom, lams, yaws, float(ca), settings)
    return eqx.tree_at(lambda s: s.x_on, space, x_on)
