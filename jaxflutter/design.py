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

- `density` (nelem,) ∈ [0, 1]: actuator patch density on each candidate element (mass and
  stiffness scale with ρ, actuation with ρ or, with `actuation_ramp` q > 0, with the RAMP
  interpolation ρ / (1 + q (1 − ρ)) — a part-density patch then weighs more than it actuates,
  which steers the descent toward 0/1 layouts; non-candidates are ignored; sensor elements
  always carry their patches);
- `DesignWeights`: log c_R (c_Q = 1: only the ratio matters), per-mode state weights (positive,
  through their logs; mode r weighs q̂_r and q̂'_r by ω̂_r × exp(log_mode_weights_r)), and
  log c_e (the EKF's process-noise intensity).

**Objectives** (`closed_loop_objectives`, per condition, from the stored switch-on state,
smooth saturation V_max tanh(U/V_max)): the LQR-type cost ∫ (XᵀQ₀X + UᵀR₀U) dτ over the horizon
with the *reference* weights Q₀ = diag(ω̂, ω̂), R₀ = c_R,ref I (so changing the weights changes
the controller, not the yardstick), the residual amplitude (RMS of w/h over the final window),
the peak applied voltage (a smooth maximum, the 16-norm over samples and channels), the
mean log energy ⟨ln(E(τ)/E(0) + ε)⟩ over the horizon, E = XᵀQ₀X, ε = `ENERGY_FLOOR`, and the
pass score (`pass_score`: the λ_max rule's margin through a sigmoid; its mean over switch-on
phases is the soft pass rate, `soft_pass_rate`). With a truth plant (`DesignSpace.plant_basis`)
the controller is designed on the fixed basis and every run and objective is the plant's: the
design model alone does not see the loop's spillover into the modes it leaves out. Without a
run: the rest growth (`rest_growth`), the largest real part of the loop linearised about rest,
on the plant — phase-free and cheap, it says whether any run can return to rest at λ.

**Why the log energy.** λ_max is decided by *how fast* the saturated loop suppresses the LCO,
judged after a fixed settle time. The LQR cost is dominated by the first, saturated periods,
and the residual at a fixed time is a step function of the design where the loop captures the
LCO abruptly; the time average of ln E is smooth in both regimes — for an exponential decay
e^{−2στ} it is linear in the decay rate σ, for a capture at τ_c it is linear in τ_c — and the
floor ε stops it rewarding amplitudes far below the λ_max threshold.

**Why the switch-on state is stored.** The phase of a long open-loop transient is not a design
variable, and differentiating through a long limit cycle mostly measures that phase: every
gradient run starts from the same state (the developed LCO of the initial design at each
condition, `switch_on_states`).

**Solver and adjoint.** The high-gain LQR makes the loop stiff. An adaptive explicit solver
then steps at its stability limit, where the error control lets a parasitic stiff component
grow from round-off to the tolerance: the solution is accurate, its computed derivative is
not. Implicit solvers (`Kvaerno5`, chord or full Newton) reject most steps on the stiff
velocity feedback and run out of steps. So the design runs step at a constant Δτ = 2/ρ
(`closed_loop(fixed_step=True)`, ρ the spectral radius of the loop's Jacobian at switch-on, no
derivative through Δτ): inside Dopri8's stability interval every component is damped and the
discrete tangent is bounded. The adjoint is diffrax's `RecursiveCheckpointAdjoint`
(discretise-then-optimise, binomial checkpointing: memory grows like the log of the steps);
`BacksolveAdjoint` is not used, since integrating the strongly damped loop backwards in time is
unstable.

**Optimisers.** `optimize_layout` and `optimize_gains` take any `optax.GradientTransformation`
(default Adam at `OptimizeSettings.learning_rate`); the 0/1 penalty and the RAMP continuation
are `optax` schedules of the step (`OptimizeSettings.schedules`).
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float, Int
from tqdm.auto import tqdm

from ._checks import check_nonnegative, check_positive, check_positive_integer
from .assembly import Panel
from .control import (
    DECAY_RATIO,
    SETTLE_PERIODS,
    SUPPRESSED_TOLERANCE,
    SWEEP_PHASES,
    WINDOW_PERIODS,
    ControlWeights,
    _closed_loop_spectrum,
    _gain_or_none,
    _kalman_gain,
    _weights_fields,
    closed_loop,
    lqr_weights,
    phase_states,
    switch_on_points,
)
from .materials import Piezoelectric
from .outcome import outcome_name
from .piezo import (
    PatchLayout,
    actuator_coupling,
    assemble_with_patches,
    channel_array,
    patch_layout,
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
        modes = (jnp.zeros(n_modes) if weights.mode_weights is None
                 else jnp.log(jnp.asarray(weights.mode_weights)))
        return cls(jnp.log(jnp.asarray(weights.c_r / weights.c_q)), modes,
                   jnp.log(jnp.asarray(weights.c_e)))

    def to_control_weights(self, reference: ControlWeights = ControlWeights()
                           ) -> ControlWeights:
        """The same controller as `ControlWeights` (c_Q = 1, per-mode `mode_weights`), for
        `jaxflutter.control` (e.g. `robust_lambda_max`); ε and p0 from `reference`."""
        return ControlWeights(c_q=1.0, c_r=float(jnp.exp(self.log_c_r)),
                              c_e=float(jnp.exp(self.log_c_e)),
                              r_e_regularisation=reference.r_e_regularisation,
                              p0=reference.p0,
                              mode_weights=tuple(np.exp(np.asarray(self.log_mode_weights))))


class DesignSpace(eqx.Module):
    """What the design varies over and what it holds (module docstring).

    `panel`, `material`, `fibre_angle`; `actuator_channel` (nelem,) the voltage channel of every
    actuator candidate (−1: not a candidate); `sensors` a fixed `PatchLayout` of sensors only;
    `basis` the fixed reduced-order basis; `lams`, `yaws` (m,) the flight conditions, `ca`;
    `x_on` (m, 2n) their stored switch-on states; `v_max`; `reference` the `ControlWeights`
    whose c_R is the yardstick R₀ and whose ε, p0 the EKF uses; `actuation_ramp` the RAMP
    parameter q of the actuation's density interpolation (0: linear); `plant_basis` None, or
    the larger fixed basis of a truth plant (`design_plant_model`): the controller is still
    designed on `basis`, but the runs' open loop, switch-on states (then (m, 2 n_plant)),
    sensors and every objective are the plant's.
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
    actuation_ramp: float = eqx.field(static=True, default=0.0)
    plant_basis: ModalBasis | None = None

    @property
    def candidates(self) -> np.ndarray:
        """Boolean (nelem,): elements that may carry an actuator (a JAX array where the
        channels are traced: `_value_and_grad`)."""
        return channel_array(self.actuator_channel) >= 0

    def layout(self, binary) -> PatchLayout:
        """The 0/1 actuator layout `binary` (nelem,) as a `PatchLayout`: the chosen candidates
        with patches on their `actuator_channel`, the channels left empty dropped (the others
        renumbered in order), and the space's fixed sensors; what
        `jaxflutter.piezo.layout_from_dict` makes of its `layout_to_dict`."""
        chosen = np.asarray(binary)
        nelem = self.actuator_channel.shape[0]
        if chosen.shape != (nelem,):
            raise ValueError(f"binary must have shape ({nelem},), got {chosen.shape}")
        if not np.all((chosen == 0) | (chosen == 1)):
            raise ValueError("binary: a layout is 0/1 (or boolean) per element")
        chosen = chosen.astype(bool)
        if np.any(chosen & ~self.candidates):
            raise ValueError("binary: an actuator element is not an actuator candidate: "
                             f"{np.flatnonzero(chosen & ~self.candidates).tolist()}")
        if not chosen.any():
            raise ValueError("binary: the layout has no actuator")
        nx = self.sensors.mesh[0]
        channel = np.asarray(self.actuator_channel)
        sensor = np.asarray(self.sensors.sensor_channel)

        def groups(on, channels, count):
            return [[(int(e % nx), int(e // nx)) for e in np.flatnonzero(on & (channels == c))]
                    for c in range(count)]

        actuators = [g for g in groups(chosen, channel, self.n_actuators) if g]
        sensors = groups(sensor >= 0, sensor, self.sensors.n_sensors)
        return patch_layout(self.sensors.mesh, self.material, actuators, sensors,
                            float(self.fibre_angle),
                            embedded_depth=self.sensors.embedded_depth)


def actuator_layout(space: DesignSpace, density) -> PatchLayout:
    """The actuator candidates at `density` (non-candidates get 0) as a `PatchLayout`."""
    rho = jnp.where(jnp.asarray(space.candidates), jnp.asarray(density, dtype=float), 0.0)
    return PatchLayout(space.material, space.fibre_angle, rho, space.actuator_channel,
                       jnp.full_like(space.actuator_channel, -1), space.sensors.mesh,
                       space.n_actuators, 0, space.sensors.embedded_depth)


def design_panel_model(space: DesignSpace, density):
    """The FE model of the panel with the actuators at `density` and the fixed sensors."""
    actuators = actuator_layout(space, density)
    sensed = jnp.where(jnp.asarray(space.sensors.covered), space.sensors.density, 0.0)
    total = PatchLayout(space.material, space.fibre_angle,
                        jnp.clip(actuators.density + sensed, 0.0, 1.0),
                        space.actuator_channel, space.sensors.sensor_channel,
                        space.sensors.mesh, space.n_actuators, space.sensors.n_sensors,
                        space.sensors.embedded_depth)
    return assemble_with_patches(space.panel, total)


def design_reduced_model(space: DesignSpace, density, actuation_ramp=None) -> ReducedModel:
    """The patched panel at `density` (actuators) plus the fixed sensors, projected on the
    fixed basis, with its actuation and sensing. Differentiable in `density`. `actuation_ramp`
    overrides `space.actuation_ramp` (it may be traced: a continuation schedule)."""
    return _projected(space, density, (space.basis,), actuation_ramp)[0]


def design_plant_model(space: DesignSpace, density, actuation_ramp=None) -> ReducedModel:
    """The panel the controller acts on: as `design_reduced_model`, on the space's
    `plant_basis` (the design model itself where it has none)."""
    basis = space.basis if space.plant_basis is None else space.plant_basis
    return _projected(space, density, (basis,), actuation_ramp)[0]


def _projected(space: DesignSpace, density, bases, actuation_ramp) -> list[ReducedModel]:
    """The patched panel at `density`, assembled once, projected on each of `bases`."""
    actuators = actuator_layout(space, density)
    model = design_panel_model(space, density)
    q = space.actuation_ramp if actuation_ramp is None else actuation_ramp
    authority = eqx.tree_at(lambda a: a.density, actuators,
                            actuators.density / (1.0 + q * (1.0 - actuators.density)))
    actuation = actuator_coupling(model, authority)
    sensing = sensor_coupling(model, space.sensors)
    return [reduced_model(model, basis, actuator_coupling=actuation, sensor_coupling=sensing)
            for basis in bases]


def design_gain(rom: ReducedModel, weights: DesignWeights, lam, yaw_deg, ca):
    """The LQR gain at (λ, yaw) with the design weights."""
    w = rom.basis.frequencies_rad_s / rom.omega0 * jnp.exp(weights.log_mode_weights)
    Q = jnp.diag(jnp.concatenate([w, w]))
    R = jnp.exp(weights.log_c_r) * jnp.eye(rom.actuation.shape[1])
    return lqr_gain(rom.linear_state_matrix(lam, yaw_deg, ca), rom.input_matrix(), Q, R)


#: The floor ε of the log-energy objective, relative to the switch-on energy: amplitudes below
#: 1/1000 of the LCO's count as suppressed (the λ_max rule, W/h < 0.01, is 1/160–1/260 of the
#: LCOs it is applied to on the paper's panels).
ENERGY_FLOOR = 1e-6


#: The soft pass score's temperature (`pass_score`), in units of ln amplitude: the score goes
#: from 0.27 to 0.73 as the run's margin to the λ_max rule moves by 2 × 0.25, a factor 1.65.
PASS_TEMPERATURE = 0.25


def _soft_max(x, sharpness: float = 16.0):
    """A smooth max of |x| over all its entries, the `sharpness`-norm (as the peak voltage's);
    finite, with a finite derivative, where x is all zero."""
    return (jnp.sum(jnp.abs(x) ** sharpness) + 1e-300) ** (1 / sharpness)


def pass_score(rom: ReducedModel, r, window, v_max, bound,
               temperature: float = PASS_TEMPERATURE):
    """A smooth pass/fail score in (0, 1) of one closed-loop run `r` by the λ_max rule
    (`jaxflutter.control`: suppressed if the panel-wide W_max/h over the final `window` (τ) is
    below `SUPPRESSED_TOLERANCE`, or if it is returning to rest — unsaturated there and the
    output point's amplitude at most `DECAY_RATIO` × the window before's): σ(m / `temperature`)
    with the rule's margin in ln amplitude, m = max(ln(tolerance / A_panel),
    min(ln(DECAY_RATIO A_before / A_end), ln(V_max / V_demanded))), smooth maxima for the
    maxima over samples. A run stopped at the divergence `bound` (its later samples are not
    finite) has m = ln tolerance − the mean over the run of ln A_panel, clipped to
    [tolerance / 1000, `bound`], the samples after the stop counted at the bound: a smooth
    score that still falls with the time to the divergence, so a design can climb where every
    run fails."""
    finite = jnp.all(jnp.isfinite(r.q), axis=1)
    q = jnp.where(finite[:, None], r.q, 0.0)  # no inf in the derivative's path
    w = jnp.where(finite, r.w, 0.0)
    demanded = jnp.where(finite[:, None], r.voltage_demanded, 0.0)
    panel = jnp.max(jnp.abs(q @ rom.panel_output.T), axis=1)
    final = r.ts >= r.ts[-1] - window
    before = (r.ts >= r.ts[-1] - 2 * window) & ~final
    a_panel = _soft_max(jnp.where(final, panel, 0.0))
    a_end = _soft_max(jnp.where(final, w, 0.0))
    a_before = _soft_max(jnp.where(before, w, 0.0))
    v_end = _soft_max(jnp.where(final[:, None], demanded, 0.0))
    margin = jnp.maximum(jnp.log(SUPPRESSED_TOLERANCE / a_panel),
                         jnp.minimum(jnp.log(DECAY_RATIO * a_before / a_end),
                                     jnp.log(v_max / v_end)))
    floor = 1e-3 * SUPPRESSED_TOLERANCE  # the deflection passes through 0 twice a period
    capped = jnp.where(finite, jnp.log(jnp.clip(panel, floor, bound)), jnp.log(bound))
    diverged = jnp.log(SUPPRESSED_TOLERANCE) - jnp.mean(capped)
    return jax.nn.sigmoid(jnp.where(jnp.all(finite), margin, diverged) / temperature)


class Objectives(eqx.Module):
    """Per condition (m,): `cost` ∫(XᵀQ₀X + UᵀR₀U)dτ, `residual` RMS w/h over the final
    window, `v_peak` smooth peak applied voltage, `log_energy` the mean over the samples of
    ln(E/E(0) + `ENERGY_FLOOR`), E = XᵀQ₀X; `pass_score` the run's smooth pass score
    (`pass_score`, capped at the open loop's divergence bound); `success` the solver
    finished."""

    cost: Float[Array, " m"]
    residual: Float[Array, " m"]
    v_peak: Float[Array, " m"]
    log_energy: Float[Array, " m"]
    pass_score: Float[Array, " m"]
    success: Array


def closed_loop_objectives(space: DesignSpace, density, weights: DesignWeights, *,
                           duration: float = 5.0, final_window: float = 1.0,
                           samples: int = 2000, settings: LCOSettings = LCOSettings(),
                           actuation_ramp=None) -> Objectives:
    """The objectives of the module docstring at every condition of `space` (vmapped), from
    the stored switch-on states, with the smooth saturation (`actuation_ramp` as in
    `design_reduced_model`), on the space's truth plant where it has one (`plant_basis`: the
    objectives are then the plant's, Q₀ from its frequencies)."""
    if space.plant_basis is None:
        rom, truth = design_reduced_model(space, density, actuation_ramp), None
    else:  # one assembly of the patched panel for both
        rom, truth = _projected(space, density, (space.basis, space.plant_basis),
                                actuation_ramp)
    measured = rom if truth is None else truth
    ref = space.reference
    Q0, _ = lqr_weights(measured, ControlWeights(c_q=1.0, c_r=ref.c_r))
    ekf = ControlWeights(c_q=1.0, c_r=ref.c_r, c_e=jnp.exp(weights.log_c_e),
                         r_e_regularisation=ref.r_e_regularisation, p0=ref.p0)

    def one(lam, yaw, x_on):
        gain = design_gain(rom, weights, lam, yaw, space.ca)
        r = closed_loop(rom, gain, lam, yaw, space.ca, v_max=space.v_max, weights=ekf,
                        duration=duration, settle_window=final_window, samples=samples,
                        open_loop=settings, smooth=True, x_on=x_on, fixed_step=True,
                        plant=truth)
        x = jnp.concatenate([r.q, r.q_dot], axis=1)
        u = r.voltage_applied
        energy = jnp.einsum("ti,ij,tj->t", x, Q0, x)
        cost = jnp.trapezoid(energy + ref.c_r * jnp.sum(u**2, axis=1), r.ts)
        log_energy = jnp.mean(jnp.log(energy / (x_on @ Q0 @ x_on) + ENERGY_FLOOR))
        late = r.ts >= duration - final_window
        residual = jnp.sqrt(jnp.sum(jnp.where(late, r.w**2, 0.0)) / jnp.sum(late))
        v_peak = jnp.sum(jnp.abs(u / space.v_max) ** 16) ** (1 / 16) * space.v_max
        score = pass_score(measured, r, final_window, space.v_max, settings.divergence_bound)
        return cost, residual, v_peak, log_energy, score, r.success

    return Objectives(*jax.vmap(one)(space.lams, space.yaws, space.x_on))


def rest_growth(space: DesignSpace, density, weights: DesignWeights, *,
                actuation_ramp=None) -> Float[Array, " m"]:
    """The rest growth at every condition (λ, yaw) of `space` (m,): the largest real part, per
    unit τ, of the LQR + Kalman loop linearised about rest (`jaxflutter.closed_loop_spectrum`)
    — the LQR gain of `weights` and the steady Kalman gain of their c_e, both designed on the
    space's basis — acting on the space's truth plant where it has one (`plant_basis`), else
    on the design model. Negative: the loop returns to rest from small states; positive: no
    run can, whatever the saturation does further out. No closed-loop run is made.
    Differentiable in the densities and the weights where the leading eigenvalue is simple;
    NaN where the design model has no stabilising Kalman gain."""
    if space.plant_basis is None:
        rom = design_reduced_model(space, density, actuation_ramp)
        plant = rom
    else:
        rom, plant = _projected(space, density, (space.basis, space.plant_basis),
                                actuation_ramp)
    ref = space.reference
    kalman = _weights_fields(ControlWeights(
        c_q=1.0, c_r=ref.c_r, c_e=jnp.exp(weights.log_c_e),
        r_e_regularisation=ref.r_e_regularisation, p0=ref.p0), rom.size)

    def one(lam, yaw):
        gain = design_gain(rom, weights, lam, yaw, space.ca)
        L, detectable = _kalman_gain(rom, lam, yaw, space.ca, kalman)
        leading = _closed_loop_spectrum(rom, gain, L, lam, yaw, space.ca, plant)[0].real
        return jnp.where(detectable, leading, jnp.nan)

    return jax.vmap(one)(space.lams, space.yaws)


class SoftPassRate(NamedTuple):
    """`rate` the mean of `scores` (K,), the runs' `pass_score`s from K switch-on states;
    `outcomes` (K,) their `Outcome` names (the run's own verdict at the fixed step, for
    reference); `duration` (τ) the horizon."""

    rate: float
    scores: np.ndarray
    outcomes: tuple[str, ...]
    duration: float


def soft_pass_rate(rom: ReducedModel, lam, yaw_deg=0.0, ca=0.0, *, v_max,
                   weights: ControlWeights = ControlWeights(), phases: int = SWEEP_PHASES,
                   settle_periods: float = SETTLE_PERIODS,
                   window_periods: float = WINDOW_PERIODS, samples_per_period: int = 50,
                   open_loop: LCOSettings = LCOSettings(),
                   temperature: float = PASS_TEMPERATURE,
                   plant: ReducedModel | None = None) -> SoftPassRate:
    """A smooth pass rate of the λ_max test at `lam`: the mean of `pass_score` over the closed
    loop switched on at `phases` states of the developed open-loop motion
    (`switch_on_points`), each run as long as the λ_max test's (`settle_periods` +
    `window_periods` periods) with the LQR gain at `lam` and the weights,
    the smooth saturation and the fixed step `jaxflutter.design` differentiates, so that the
    rate moves smoothly with the design where every run fails (a diverging run's score falls
    with its time to the divergence bound). Not the λ_max verdict (`robust_lambda_max`): a
    smooth stand-in for a design to climb. `plant`: a truth plant the controller designed on
    `rom` acts on (`closed_loop`): the open loop, the switch-on states and the scores are its
    own."""
    check_positive_integer("phases", phases)
    check_positive_integer("samples_per_period", samples_per_period)
    check_positive("v_max", v_max)
    check_positive("temperature", temperature)
    samples = int(round(samples_per_period * (settle_periods + window_periods)))
    scores, outcome, duration = _soft_pass_rate(
        rom, *(jnp.asarray(float(v)) for v in (lam, yaw_deg, ca, v_max)),
        _weights_fields(weights, rom.size), phases,
        float(settle_periods), float(window_periods), samples, open_loop, float(temperature),
        plant)
    return SoftPassRate(float(jnp.mean(scores)), np.asarray(scores),
                        tuple(outcome_name(outcome)), float(duration))


@eqx.filter_jit
def _soft_pass_rate(rom, lam, yaw_deg, ca, v_max, weights, phases, settle_periods,
                    window_periods, samples, open_loop, temperature, plant):
    weights = ControlWeights(*weights)  # traced: other weights reuse the compiled program
    truth = rom if plant is None else plant
    _, period, x_on = switch_on_points(truth, lam, yaw_deg, ca, open_loop, phases)
    gain = _gain_or_none(rom, lam, yaw_deg, ca, weights)[0]
    duration = (settle_periods + window_periods) * period

    def run(x):
        r = closed_loop(rom, gain, lam, yaw_deg, ca, v_max=v_max, weights=weights,
                        duration=duration, settle_window=window_periods * period,
                        samples=samples, open_loop=open_loop, smooth=True, x_on=x,
                        fixed_step=True, plant=plant)
        return (pass_score(truth, r, window_periods * period, v_max,
                           open_loop.divergence_bound, temperature), r.outcome)

    scores, outcome = jax.vmap(run)(x_on)
    return scores, outcome, duration


def switch_on_states(rom: ReducedModel, lams, yaws, ca, settings: LCOSettings = LCOSettings(),
                     phases: int = 1) -> Float[Array, "m 2n"]:
    """The developed open-loop LCO state at each (λ, yaw): the stored switch-on states of a
    `DesignSpace`. `phases` k: k states per condition, evenly spaced over the LCO's last period
    (`phase_states`; (m k, 2n), condition-major), the first the window's last sample."""
    r = lco_batch(rom, jnp.asarray(lams, dtype=float), jnp.asarray(yaws, dtype=float), ca,
                  settings)
    if phases == 1:
        return jnp.concatenate([r.window.q[:, -1], r.window.q_dot[:, -1]], axis=1)
    omega = np.asarray(r.frequency_rad_s) / float(rom.omega0)
    if not np.all(np.isfinite(omega)):
        raise ValueError("phases: the open loop has no settled LCO at a design condition "
                         f"(lambda {np.asarray(lams)[~np.isfinite(omega)]}), no period to "
                         "space switch-on phases over")
    states = jax.vmap(lambda w, p: phase_states(w, p, phases))(r.window, 2 * np.pi / omega)
    return states.reshape(-1, states.shape[-1])


def design_space(panel: Panel, basis: ModalBasis, material: Piezoelectric,
                 actuator_channel, sensors: PatchLayout, lams, yaws=0.0, ca=0.0, *,
                 initial_density=None, fibre_angle: float = 0.0,
                 reference: ControlWeights = ControlWeights(),
                 settings: LCOSettings = LCOSettings(),
                 actuation_ramp: float = 0.0, switch_on_phases: int = 1,
                 plant_basis: ModalBasis | None = None) -> DesignSpace:
    """A `DesignSpace` with its switch-on states computed on the initial design
    (`initial_density`, default: 0.5 on every candidate) at every (λ, yaw); `actuation_ramp`
    q ≥ 0 of the actuation's density interpolation (`DesignSpace`). `switch_on_phases` k: each
    (λ, yaw) becomes k conditions switched on at k phases of its LCO (`switch_on_states`), so
    the objective is averaged over the switch-on phase (near λ_max whether the loop suppresses
    can depend on it). `plant_basis`: a truth plant's basis (`DesignSpace`); the switch-on
    states are then its LCO's."""
    check_nonnegative("actuation_ramp", actuation_ramp)
    check_positive_integer("switch_on_phases", switch_on_phases)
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
    flight = (lams, yaws)
    lams, yaws = (np.repeat(a, switch_on_phases) for a in flight)
    n_act = int(channel.max()) + 1
    space = DesignSpace(panel, material, jnp.asarray(fibre_angle, dtype=float),
                        jnp.asarray(channel), sensors, basis, jnp.asarray(lams),
                        jnp.asarray(yaws), jnp.asarray(float(ca)),
                        jnp.zeros((lams.size, 2 * basis.right.shape[1])),
                        float(material.v_max), n_act, reference, float(actuation_ramp),
                        plant_basis)
    density = (np.where(channel >= 0, 0.5, 0.0) if initial_density is None
               else np.asarray(initial_density, dtype=float))
    rom = design_plant_model(space, jnp.asarray(density))
    x_on = switch_on_states(rom, *flight, float(ca), settings, switch_on_phases)
    return eqx.tree_at(lambda s: s.x_on, space, x_on)


def project_to_budget(theta, budget: float, mask=None, iterations: int = 60):
    """The Euclidean projection of `theta` onto {ρ ∈ [0, 1]ⁿ : Σ ρ = budget} (on the `mask`
    entries; the others are set to 0): ρ = clip(θ − μ, 0, 1) with μ found by bisection."""
    theta = jnp.asarray(theta, dtype=float)
    mask = jnp.ones_like(theta, dtype=bool) if mask is None else jnp.asarray(mask)

    def total(mu):
        return jnp.sum(jnp.where(mask, jnp.clip(theta - mu, 0.0, 1.0), 0.0))

    lo, hi = jnp.min(theta) - 1.0, jnp.max(theta)

    def body(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        over = total(mid) > budget
        return jnp.where(over, mid, lo), jnp.where(over, hi, mid)

    lo, hi = jax.lax.fori_loop(0, iterations, body, (lo, hi))
    return jnp.where(mask, jnp.clip(theta - 0.5 * (lo + hi), 0.0, 1.0), 0.0)


def linear_continuation(final: float, steps: int) -> optax.Schedule:
    """The optax schedule rising linearly from 0 at step 0 to `final` at step `steps` − 1, then
    held: `optax.linear_schedule(0, final, steps − 1)`, written as final × step / (steps − 1)
    so that its values are those of the descent's continuation to the last bit (optax's form
    rounds differently)."""
    span = max(int(steps) - 1, 1)

    def schedule(count):
        return final * (jnp.minimum(count, span) / span)

    return schedule


#: The loss weights of measures that need a finished run (a failed run makes the loss NaN).
FINISHED_RUN_WEIGHTS = ("cost_weight", "residual_weight", "voltage_weight", "log_energy_weight")


@dataclasses.dataclass(frozen=True)
class OptimizeSettings:
    """Gradient descent on the closed-loop objectives (the optimiser: `optimize_layout`'s
    `optimizer`, by default optax Adam at `learning_rate`).

    `steps`, `learning_rate`; `penalty` the weight of the 0/1 penalty Σρ(1−ρ)/budget at the
    last step (continuation: it grows linearly from 0, pushing the densities toward a binary
    layout); the loss is `cost_weight` × the mean normalised cost Σ J_m/J_m(initial) /m +
    `residual_weight` × the mean residual RMS w/h + `voltage_weight` × the mean peak voltage /
    V_max + `log_energy_weight` × the mean log energy (`Objectives`; the suppression-speed
    objective, see the module docstring) − `pass_rate_weight` × the mean `pass_score` (the soft
    pass rate over the conditions; with it alone a run that diverges is scored, not a NaN)
    + `rest_growth_weight` × the mean `rest_growth` (on the truth plant where the space has one;
    with it alone no closed-loop run is made);
    `duration`, `final_window` (τ) and `samples` of each closed-loop run; `settings` the solver
    tolerances (`LCOSettings.rtol`, `atol`, `max_steps`); `ramp_continuation`: grow the RAMP q
    of the actuation linearly from 0 at the first step to the space's `actuation_ramp` at the
    last, as the penalty (layouts: start from the physical linear model, end steering to 0/1).
    `penalty_schedule`, `ramp_schedule`: optax schedules (step → value, e.g.
    `optax.linear_schedule`, `optax.join_schedules`) of the penalty weight and of the RAMP q
    that replace those continuations (`schedules`).
    """

    steps: int = 30
    learning_rate: float = 0.05
    penalty: float = 0.5
    cost_weight: float = 1.0
    residual_weight: float = 1.0
    voltage_weight: float = 0.0
    log_energy_weight: float = 0.0
    pass_rate_weight: float = 0.0
    rest_growth_weight: float = 0.0
    duration: float = 2.0
    final_window: float = 0.5
    samples: int = 800
    settings: LCOSettings = LCOSettings()
    ramp_continuation: bool = False
    penalty_schedule: optax.Schedule | None = None
    ramp_schedule: optax.Schedule | None = None

    def __post_init__(self):
        check_positive_integer("steps", self.steps)
        check_positive("learning_rate", self.learning_rate)
        weights = (*FINISHED_RUN_WEIGHTS, "pass_rate_weight", "rest_growth_weight")
        for name in ("penalty", *weights):
            check_nonnegative(name, getattr(self, name))
        if not any(getattr(self, name) > 0 for name in weights):
            raise ValueError(f"OptimizeSettings: one of {', '.join(weights)} must be positive")
        check_positive("duration", self.duration)
        check_positive("final_window", self.final_window)
        for name in ("penalty_schedule", "ramp_schedule"):
            if getattr(self, name) is not None and not callable(getattr(self, name)):
                raise ValueError(f"{name} must be an optax schedule (step -> value) or None, "
                                 f"got {getattr(self, name)!r}")

    def schedules(self, actuation_ramp: float = 0.0) -> tuple[optax.Schedule, optax.Schedule]:
        """(penalty weight β, RAMP q) as optax schedules of the step, for a space whose
        `actuation_ramp` is the one given: `penalty_schedule`, else `linear_continuation` from 0
        to `penalty`; `ramp_schedule`, else `actuation_ramp` held (or, with
        `ramp_continuation`, `linear_continuation` from 0 to it)."""
        penalty = (linear_continuation(self.penalty, self.steps)
                   if self.penalty_schedule is None else self.penalty_schedule)
        if self.ramp_schedule is not None:
            ramp = self.ramp_schedule
        elif self.ramp_continuation:
            ramp = linear_continuation(actuation_ramp, self.steps)
        else:
            ramp = optax.constant_schedule(actuation_ramp)
        return penalty, ramp

    def continuation(self, actuation_ramp: float = 0.0) -> list[tuple[float, float]]:
        """(β, q) at each step (`schedules`); a value that is negative or not finite is a
        `ValueError`."""
        values = []
        for (name, schedule) in zip(("penalty_schedule", "ramp_schedule"),
                                    self.schedules(actuation_ramp), strict=True):
            v = [float(schedule(step)) for step in range(self.steps)]
            bad = [k for k, x in enumerate(v) if not (np.isfinite(x) and x >= 0.0)]
            if bad:
                raise ValueError(f"{name}: its value at step {bad[0]} is {v[bad[0]]!r}; the "
                                 "penalty weight and the RAMP q must be finite and >= 0")
            values.append(v)
        return list(zip(*values, strict=True))


@dataclasses.dataclass(frozen=True)
class OptimizationResult:
    """What a design run found: `density` (nelem,) the final continuous densities, `binary`
    (nelem,) bool the layout kept (the `budget` highest densities), `weights` the
    `DesignWeights`, `history` (step, loss, mean normalised cost, mean residual, mean log
    energy) per step,
    `stopped` None or why the run ended early (the last good design is kept)."""

    density: np.ndarray
    binary: np.ndarray
    weights: DesignWeights
    history: list
    stopped: str | None
    budget: int


class _Loss(eqx.Module):
    """The descent's loss (`_loss_function`) as a pytree: the space, the initial design's costs
    and the runs' horizon are its arrays, the objectives' weights its static fields, so that
    one compiled gradient (`_value_and_grad`) serves every space of the same shapes and every
    horizon — the stages of a continuation, the layouts of a study. Called as
    loss(density, weights, penalty_weight, actuation_ramp) → (scalar, (mean cost ratio, mean
    residual, mean log energy))."""

    space: DesignSpace
    reference_cost: Float[Array, " m"] | None
    duration: Float[Array, ""]
    final_window: Float[Array, ""]
    samples: int = eqx.field(static=True)
    open_loop: LCOSettings = eqx.field(static=True)
    cost_weight: float = eqx.field(static=True)
    residual_weight: float = eqx.field(static=True)
    voltage_weight: float = eqx.field(static=True)
    log_energy_weight: float = eqx.field(static=True)
    pass_rate_weight: float = eqx.field(static=True)
    rest_growth_weight: float = eqx.field(static=True)

    @property
    def finished_only(self) -> bool:
        """Whether a term measures a finished run (the loss is NaN where a run fails)."""
        return any(getattr(self, name) > 0 for name in FINISHED_RUN_WEIGHTS)

    def __call__(self, density, weights, beta, ramp):
        space = self.space
        value, measures = 0.0, (jnp.nan, jnp.nan, jnp.nan)
        if self.finished_only or self.pass_rate_weight > 0:
            o = closed_loop_objectives(space, density, weights, duration=self.duration,
                                       final_window=self.final_window, samples=self.samples,
                                       settings=self.open_loop, actuation_ramp=ramp)
            cost = (jnp.nan if self.reference_cost is None
                    else jnp.mean(o.cost / self.reference_cost))
            measures = cost, jnp.mean(o.residual), jnp.mean(o.log_energy)
            terms = ((self.cost_weight, cost), (self.residual_weight, measures[1]),
                     (self.voltage_weight, jnp.mean(o.v_peak) / space.v_max),
                     (self.log_energy_weight, measures[2]))
            value = sum(weight * term for weight, term in terms if weight > 0)
            if self.finished_only:  # measures of a finished run
                value = jnp.where(jnp.all(o.success), value, jnp.nan)
            value = value - self.pass_rate_weight * jnp.mean(o.pass_score)
        if self.rest_growth_weight > 0:
            value = value + self.rest_growth_weight * jnp.mean(
                rest_growth(space, density, weights, actuation_ramp=ramp))
        cand = jnp.asarray(space.candidates)
        binary = jnp.sum(jnp.where(cand, density * (1 - density), 0.0))
        value = value + beta * binary / jnp.maximum(jnp.sum(jnp.where(cand, density, 0.0)), 1.0)
        return value, measures


def _loss_function(space: DesignSpace, settings: OptimizeSettings, density0, weights0) -> _Loss:
    """The loss of `settings` on `space` (`_Loss`), the cost normalised by that of the initial
    design (`density0`, `weights0`, the space's own ramp), whose closed loop must succeed; the
    initial design is run only where a term measures a finished run (the cost ratio is
    otherwise NaN); with the rest growth alone no run is made (and the three measures are
    NaN)."""
    loss = _Loss(space, None, jnp.asarray(float(settings.duration)),
                 jnp.asarray(float(settings.final_window)), settings.samples, settings.settings,
                 *(float(getattr(settings, name)) for name in
                   (*FINISHED_RUN_WEIGHTS, "pass_rate_weight", "rest_growth_weight")))
    if loss.finished_only:
        reference = closed_loop_objectives(space, density0, weights0,
                                           duration=settings.duration,
                                           final_window=settings.final_window,
                                           samples=settings.samples, settings=settings.settings)
        if not bool(jnp.all(reference.success)):
            raise ValueError("the initial design's closed loop fails; change the conditions "
                             "or the settings")
        loss = eqx.tree_at(lambda f: f.reference_cost, loss, reference.cost,
                           is_leaf=lambda x: x is None)
    return loss


class _ByValue:
    """A pytree's non-float part as a hashable static argument: equal (and of equal hash) to
    another of the same structure and values, the integer arrays compared by content (the
    channels the projections index by must stay concrete under the trace)."""

    def __init__(self, tree):
        self.tree = tree
        self._leaves, self._treedef = jax.tree_util.tree_flatten(tree)
        self._hash = hash((self._treedef, tuple(
            (np.shape(v), str(np.asarray(v).dtype), np.asarray(v).tobytes())
            if eqx.is_array(v) else v for v in self._leaves)))

    def __hash__(self):
        return self._hash

    def __eq__(self, other):
        return (isinstance(other, _ByValue) and self._treedef == other._treedef
                and all(np.array_equal(a, b) if eqx.is_array(a) else a == b
                        for a, b in zip(self._leaves, other._leaves, strict=True)))


def _value_and_grad(loss, kind: str, params, fixed, beta, ramp):
    """`jax.value_and_grad` (with the loss's measures as aux) of `loss` in `params`: `kind`
    "layout" the densities (`fixed` the weights), "gains" the weights (`fixed` the densities),
    "design" both, as (densities, weights). The loss's float arrays, its horizon, its bases
    and the space's actuator channels are traced arguments, the rest static by value (the
    panel's dimensions and index sets, the sensors, which the projections read as numbers), so
    one compiled program serves every space of the same shapes, panel and sensors — the
    layouts of a design, the stages of a continuation (`_Loss`)."""
    spec = jax.tree_util.tree_map(lambda v: eqx.is_inexact_array(v) and np.ndim(v) > 0, loss)
    if isinstance(loss, _Loss):
        def traced(f):
            s = f.space
            return (f.duration, f.final_window, s.actuator_channel, s.basis,
                    *(() if s.plant_basis is None else (s.plant_basis,)))

        spec = eqx.tree_at(traced, spec,
                           replace_fn=lambda node: jax.tree_util.tree_map(lambda _: True, node))
    floats, rest = eqx.partition(loss, spec)
    # Strongly typed, as an optimiser's updates are: a weak-typed start (a Python float through
    # jnp.log) would compile the gradient a second time at a descent's second step.
    params, fixed = jax.tree_util.tree_map(
        lambda x: jnp.asarray(x, dtype=jnp.result_type(x)), (params, fixed))
    return _compiled_value_and_grad(floats, _ByValue(rest), kind, params, fixed, beta, ramp)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _compiled_value_and_grad(floats, rest: _ByValue, kind: str, params, fixed, beta, ramp):
    loss = eqx.combine(floats, rest.tree)

    def value(p):
        density, weights = {"layout": (p, fixed), "gains": (fixed, p), "design": p}[kind]
        return loss(density, weights, beta, ramp)

    return jax.value_and_grad(value, has_aux=True)(params)


def _mirror(space: DesignSpace) -> np.ndarray:
    nx, ny = space.sensors.mesh
    e = np.arange(nx * ny)
    return (ny - 1 - e // nx) * nx + e % nx


def _checkpoint_key(space, settings, extra) -> str:
    from .sweep import _fingerprint

    static = {"actuation_ramp": space.actuation_ramp, "v_max": space.v_max,
              "reference": repr(space.reference)}  # not among the arrays fingerprinted
    if isinstance(settings, OptimizeSettings):  # a schedule is a function: keyed by its values
        static["continuation"] = settings.continuation(space.actuation_ramp)
        settings = dataclasses.replace(settings, penalty_schedule=None, ramp_schedule=None)
    return _fingerprint(space, 0.0, settings.settings,
                        {"settings": repr(settings), **static, **extra})


def _default_optimizer(settings: OptimizeSettings) -> optax.GradientTransformation:
    return optax.adam(settings.learning_rate)


def _optimizer_key(optimizer: optax.GradientTransformation | None, settings, params) -> str:
    """What identifies `optimizer` (None: the default) in a checkpoint key: the first two
    updates it makes from `params` on a fixed probe gradient (a transformation is functions,
    with no stable repr)."""
    optimizer = optax.with_extra_args_support(
        _default_optimizer(settings) if optimizer is None else optimizer)
    state = optimizer.init(params)
    probe = jax.tree_util.tree_map(
        lambda p: jnp.cos(1.0 + jnp.arange(jnp.size(p))).reshape(jnp.shape(p)), params)
    seen = []
    for _ in range(2):
        updates, state = optimizer.update(probe, state, params, value=jnp.asarray(1.0))
        seen += [f"{float(v):.10g}" for leaf in jax.tree_util.tree_leaves(updates)
                 for v in np.ravel(np.asarray(leaf))]
    return ",".join(seen)


def _descend(value_and_grad, params, project, settings: OptimizeSettings, checkpoint, key,
             progress: bool, desc: str, ramp_final: float = 0.0,
             optimizer: optax.GradientTransformation | None = None):
    """`optimizer` (default: Adam at `settings.learning_rate`) on `params` (a pytree),
    `project` after each step, the penalty weight and the RAMP q from `settings.schedules`;
    checkpointed and resumable. `value_and_grad(params, penalty_weight, actuation_ramp)`; the
    optimiser's `update` also gets the loss as `value` (`optax.GradientTransformationExtraArgs`,
    e.g. `optax.contrib.reduce_on_plateau`)."""
    from ._checkpoint import load_tree, save_tree

    optimizer = optax.with_extra_args_support(
        _default_optimizer(settings) if optimizer is None else optimizer)
    continuation = settings.continuation(ramp_final)
    state = optimizer.init(params)
    history, start, stopped = [], 0, None
    path = None if checkpoint is None else Path(checkpoint)
    restored = None if path is None else load_tree(path, key, (params, state), "design run")
    if restored is not None:
        header, (params, state) = restored
        start, history = int(header["step"]), list(header["history"])
    good = params
    with tqdm(total=settings.steps, initial=start, desc=desc, unit="step",
              disable=not progress) as bar:
        for step in range(start, settings.steps):
            beta, ramp = continuation[step]
            (value, (cost, residual, log_energy)), grads = value_and_grad(
                params, jnp.asarray(beta), jnp.asarray(ramp))  # traced: one compile
            finite = bool(jnp.isfinite(value)) and all(
                bool(jnp.all(jnp.isfinite(g))) for g in jax.tree_util.tree_leaves(grads))
            if not finite:
                stopped = (f"the loss or its gradient became NaN at step {step} "
                           f"({_nan_cause(settings)}); the last good design is kept")
                params = good
                break
            good = params
            history.append({"step": step, "loss": float(value), "cost": float(cost),
                            "residual": float(residual), "log_energy": float(log_energy)})
            updates, state = optimizer.update(grads, state, params, value=value)
            params = project(optax.apply_updates(params, updates))
            bar.update(1)
            if path is not None:
                save_tree(path, {"key": key, "step": step + 1, "history": history},
                          (params, state))
    return params, history, stopped


def _nan_cause(settings: OptimizeSettings) -> str:
    """What can make `_loss_function` NaN under `settings`, for the message that stops a run."""
    causes = []
    if any(getattr(settings, name) > 0 for name in FINISHED_RUN_WEIGHTS):
        causes.append("a closed-loop run failed")
    if settings.rest_growth_weight > 0:
        causes.append("the rest growth has no stabilising Kalman gain: the Kalman Riccati "
                      "equation of the design model has no stabilising solution at a condition")
    return " or ".join(causes) or "a closed-loop run's pass score"


def _check_budget(space: DesignSpace, area_fraction) -> int:
    nelem = space.actuator_channel.shape[0]
    if not np.isfinite(area_fraction) or not 0.0 < float(area_fraction) < 1.0:
        raise ValueError(f"area budget must lie in (0, 1), got {area_fraction!r}")
    budget = int(round(float(area_fraction) * nelem))
    if budget < 1:
        raise ValueError(f"area budget {area_fraction:g} is smaller than one element")
    if budget > int(space.candidates.sum()):
        raise ValueError(f"area budget of {budget} elements exceeds the "
                         f"{int(space.candidates.sum())} actuator candidates")
    return budget


def binary_layout(space: DesignSpace, density, budget: int, symmetric: bool = False
                  ) -> np.ndarray:
    """The `budget` candidates of highest density (whole mirror pairs when `symmetric`)."""
    from .placement import select_elements

    score = np.where(space.candidates, np.asarray(density, dtype=float), -np.inf)
    nelem = score.size
    chosen = select_elements(score, space.sensors.mesh, budget / nelem, symmetric,
                             exclude=np.flatnonzero(~space.candidates))
    out = np.zeros(nelem, dtype=bool)
    out[chosen] = True
    return out


def optimize_layout(space: DesignSpace, area_fraction: float,
                    settings: OptimizeSettings = OptimizeSettings(), *,
                    weights: DesignWeights | None = None, initial=None, symmetric: bool = False,
                    checkpoint=None, progress: bool = True,
                    optimizer: optax.GradientTransformation | None = None
                    ) -> OptimizationResult:
    """Actuator densities minimising the closed-loop loss (`OptimizeSettings`) at every
    condition of `space`, under the area budget round(`area_fraction` × nelem) elements
    (projected gradient: ρ ← Π(ρ + update), Π the projection on {ρ ∈ [0, 1], Σρ = budget}),
    with continuation toward 0/1; mirror-symmetric about y = b/2 on request. `initial`
    (nelem,) densities (default: the budget spread evenly over the candidates). `optimizer`:
    the optax transformation making the updates (default: `optax.adam(settings.learning_rate)`).
    `checkpoint`: a file written (atomically) after every step; a rerun with the same inputs
    resumes from it, a file of another run is an error and a corrupt one is discarded with a
    warning. The controller weights stay at `weights` (default: the space's reference);
    `optimize_design` tunes them with the layout."""
    return _optimize_layout(space, area_fraction, settings, weights, initial, symmetric,
                            checkpoint, progress, optimizer, tune_gains=False)


def optimize_design(space: DesignSpace, area_fraction: float,
                    settings: OptimizeSettings = OptimizeSettings(), *,
                    weights: DesignWeights | None = None, initial=None, symmetric: bool = False,
                    checkpoint=None, progress: bool = True,
                    optimizer: optax.GradientTransformation | None = None
                    ) -> OptimizationResult:
    """Layout and gains together: the densities (as `optimize_layout`, with its budget,
    projection and continuation) and the controller weights (as `optimize_gains`: log c_R,
    per-mode weights, log c_e, starting from `weights`) descend on one loss, with one
    optimiser over both (`optimizer` gets the pytree (densities, `DesignWeights`); use
    `optax.multi_transform` for separate rates). Arguments as `optimize_layout`."""
    return _optimize_layout(space, area_fraction, settings, weights, initial, symmetric,
                            checkpoint, progress, optimizer, tune_gains=True)


def _optimize_layout(space, area_fraction, settings, weights, initial, symmetric, checkpoint,
                     progress, optimizer, tune_gains: bool) -> OptimizationResult:
    budget = _check_budget(space, area_fraction)
    if symmetric and space.sensors.mesh[1] % 2 == 0 and budget % 2:
        raise ValueError(f"area budget: a mirror-symmetric layout needs an even number of "
                         f"elements, got {budget}")
    n = space.basis.right.shape[1]
    weights = (DesignWeights.from_control_weights(space.reference, n) if weights is None
               else weights)
    mask = jnp.asarray(space.candidates)
    mirror = _mirror(space)

    def project_density(rho):
        if symmetric:
            rho = 0.5 * (rho + rho[mirror])
        return project_to_budget(rho, float(budget), mask)

    rho0 = (jnp.where(mask, budget / float(space.candidates.sum()), 0.0) if initial is None
            else project_density(jnp.asarray(initial, dtype=float)))
    loss = _loss_function(space, settings, rho0, weights)
    if tune_gains:
        params = (rho0, weights)

        def grad(p, beta, q):
            return _value_and_grad(loss, "design", p, None, beta, q)

        def project(p):
            return project_density(p[0]), p[1]
    else:
        params, project = rho0, project_density

        def grad(rho, beta, q):
            return _value_and_grad(loss, "layout", rho, weights, beta, q)
    key = _checkpoint_key(space, settings, {
        "area": float(area_fraction), "symmetric": symmetric,
        "kind": "design" if tune_gains else "layout", "initial": np.asarray(rho0).tolist(),
        "weights": [np.asarray(w).tolist() for w in jax.tree_util.tree_leaves(weights)],
        "optimizer": _optimizer_key(optimizer, settings, params)})
    params, history, stopped = _descend(grad, params, project, settings, checkpoint, key,
                                        progress, "optimize design" if tune_gains
                                        else "optimize layout", space.actuation_ramp,
                                        optimizer)
    rho, weights = params if tune_gains else (params, weights)
    return OptimizationResult(np.asarray(rho), binary_layout(space, rho, budget, symmetric),
                              weights, history, stopped, budget)


def descent_loss(space: DesignSpace, density, weights: DesignWeights,
                 settings: OptimizeSettings, initial: tuple | None = None) -> float:
    """The loss the descents of `settings` minimise (`OptimizeSettings`), at the layout
    `density` (nelem,) and the controller `weights`, with no penalty and the space's RAMP q —
    e.g. the design a descent ended on, which its history (the loss before each step) does not
    hold. `initial` (densities, weights): the design the cost is normalised by (default this
    one). By the descents' own compiled program."""
    rho = jnp.asarray(density, dtype=float)
    loss = _loss_function(space, settings, *((rho, weights) if initial is None else initial))
    (value, _), _ = _value_and_grad(loss, "gains", weights, rho, jnp.zeros(()),
                                    jnp.asarray(float(space.actuation_ramp)))
    return float(value)


def optimize_gains(space: DesignSpace, density, settings: OptimizeSettings = OptimizeSettings(),
                   *, weights: DesignWeights | None = None, checkpoint=None,
                   progress: bool = True,
                   optimizer: optax.GradientTransformation | None = None
                   ) -> OptimizationResult:
    """Controller weights (log c_R, per-mode weights, log c_e) minimising the closed-loop loss
    at a fixed layout `density` (nelem,) (no penalty, the space's RAMP q); `optimizer` and
    `checkpoint` as in `optimize_layout`."""
    n = space.basis.right.shape[1]
    weights = (DesignWeights.from_control_weights(space.reference, n) if weights is None
               else weights)
    rho = jnp.asarray(density, dtype=float)
    loss = _loss_function(space, settings, rho, weights)
    ramp = jnp.asarray(float(space.actuation_ramp))

    def grad(w, beta, q):  # the layout is fixed: no penalty, the space's ramp
        return _value_and_grad(loss, "gains", w, rho, jnp.zeros(()), ramp)
    key = _checkpoint_key(space, settings, {
        "kind": "gains", "density": np.asarray(rho).tolist(),
        "optimizer": _optimizer_key(optimizer, settings, weights)})
    weights, history, stopped = _descend(grad, weights, lambda w: w, settings, checkpoint, key,
                                         progress, "optimize gains", optimizer=optimizer)
    binary = np.asarray(rho) > 0.5
    return OptimizationResult(np.asarray(rho), binary, weights, history, stopped,
                              int(binary.sum()))
