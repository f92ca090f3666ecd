"""LQR state feedback with an extended Kalman–Bucy filter on the sensor charges, voltage
saturation, and the closed-loop suppression run (paper section III, eqs. 24–36, Fig. 5).

**Units and time scale.** Everything runs in the reduced model's units (`jaxflutter.rom`):
state X = (q̂, q̂') with q̂ = q/h, time τ = ω0 t, voltages U in volts, sensor charges Y = C X in
the charge units of the piezoelectric constants. The weights of eqs. 38–39 are written with
separate constants (with one c for both, as printed, c cancels from the gain; DESIGN.md):

- LQR: Q = c_Q diag(ω̂_r, ω̂_r), R = c_R I, with ω̂_r = ω_r/ω0 the basis frequencies (the
  paper's ρh is 1 in these units: the modal mass matrix is the identity).
- EKF: Q_e = c_e I (process noise intensity on X), R_e = C Cᵀ + ε tr(C Cᵀ)/s I (the paper's
  C Cᵀ, regularised by `r_e_regularisation` ε so that it stays invertible; with at most as many
  sensor channels as modes C Cᵀ is already regular and ε only guards round-off).

**EKF** (eqs. 31–36): dX̂/dτ = f(X̂, U) + K_e (Y − C X̂), dP_e/dτ = F P_e + P_e Fᵀ −
P_e Cᵀ R_e⁻¹ C P_e + Q_e, K_e = P_e Cᵀ R_e⁻¹, F = ∂f/∂X at X̂ from `jax.jacfwd` of the
nonlinear reduced dynamics with U held fixed. Initial estimate X̂ = 0 (the controller knows
nothing of the LCO when switched on), P_e(0) = `p0` I.

**Closed loop** (Fig. 5): an open-loop run to the developed LCO, then — one diffrax solve —
plant + EKF + Riccati ODE with U = −K X̂ applied clipped at ±V_max (hard clip; `smooth=True`
uses V_max tanh(U/V_max) for gradients). Demanded and applied voltages are both reported.

**Noise** (optional, seeded: `ClosedLoopNoise`): process noise on the plant's modal
accelerations, dq̂'/dτ += σ_p w_p(τ), and measurement noise on the sensor charges the filter
sees, Y = C X + σ_m L w_m(τ) with L Lᵀ = R_e, where w_p, w_m approximate unit-intensity white
noise by independent N(0, 1/Δτ) samples every Δτ, linearly interpolated (band-limited to about
π/Δτ rad per unit τ; the default Δτ = 0.01 puts that at four times the LCO frequency of
`isotropic-ss` at λ = 1400, and the residual RMS no longer changes from Δτ = 0.02 down; the
solver steps on the sample grid, so each step sees a smooth input). σ_m = 1 is the
measurement noise the filter's R_e assumes; σ_p² = c_e that its Q_e assumes on the velocity
states. The ODE stays deterministic for a given seed, so the adaptive solver and its gradients
apply unchanged.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from typing import NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from ._checks import (
    check_finite_arrays,
    check_nonnegative,
    check_positive,
    check_positive_integer,
)
from .outcome import (
    Outcome,
    is_failure,
    outcome_from_diffrax,
    outcome_index,
    outcome_name,
    raise_failures,
)
from .riccati import lqr_gain_and_status, solve_continuous_are
from .rom import ReducedModel, flutters
from .simulate import LCOSettings, Trajectory, _floats, lco_response

#: Flatness threshold of a suppressed response (W_max/h over the final window; DESIGN.md).
SUPPRESSED_TOLERANCE = 0.01
#: ρ Δτ of `closed_loop(fixed_step=True)`: Dopri8's stability interval on the negative real
#: axis reaches about −5.3 (|R(−5)| = 0.69, |R(−6)| = 5.3); at 2, |R| = 0.14: each step damps them.
STABLE_STEP_FRACTION = 2.0


@dataclasses.dataclass(frozen=True)
class ControlWeights:
    """c_Q, c_R (LQR), c_e (EKF process noise), the R_e regularisation ε and the initial
    covariance p0 (module docstring). The default c_R/c_Q = 1e-4 (V⁻² per unit state weight)
    makes the demanded peak voltage a few times V_max on `isotropic-ss` at λ = 1400 with the
    default PZT5A layout, so the clip is active, as in the paper's Fig. 5; much smaller values
    give gains so large that the filter/plant loop becomes too stiff for the explicit solver
    (reported as a failed run, never as a number). With R_e = C Cᵀ the measurement weight is of
    the order of the signal itself; c_e = 1e3 makes the filter converge from X̂ = 0 to < 1 %
    within about three LCO cycles at λ = 800 (c_e = 1: some 25 cycles) while the loop at
    λ = 1400 is flat (W/h < 0.01) after about 8 cycles; c_e = 1e4 converges faster still but
    makes the demanded voltage ten times larger and the suppression four times slower.
    These reasons are the design model's: on a truth plant with more AEMs the loop's rest
    state spills over into the unmodelled modes (`jaxflutter.studies.spillover_study`).
    `mode_weights`: None, or one positive factor per mode r of the reduced model multiplying
    its state weights ω̂_r (what `jaxflutter.design.optimize_gains` tunes;
    `DesignWeights.to_control_weights`)."""

    c_q: float = 1.0
    c_r: float = 1e-4
    c_e: float = 1e3
    r_e_regularisation: float = 1e-9
    p0: float = 1.0
    mode_weights: tuple[float, ...] | None = None

    def __post_init__(self):
        for name in ("c_q", "c_r", "c_e", "p0"):
            check_positive(name, getattr(self, name))
        check_nonnegative("r_e_regularisation", self.r_e_regularisation)
        if self.mode_weights is not None and not isinstance(self.mode_weights, jax.core.Tracer):
            weights = tuple(float(w) for w in np.ravel(np.asarray(self.mode_weights)))
            if not weights:
                raise ValueError("mode_weights: empty; give one factor per mode, or None")
            check_positive("mode_weights", np.asarray(weights))
            # A tuple: hashable, as `DesignSpace.reference` (a static field) must be.
            object.__setattr__(self, "mode_weights", weights)


#: The weights of a controller designed on a reduced model and judged on a truth plant (the
#: defaults of `jaxflutter.studies.rest_growth_design` and of the CLI's `design` and
#: `lambda-max --plant`): c_R = 100, c_e = 1e3, ε = 1. Why, from `weights_study` of the
#: `isotropic-ss` layout placed by the gain norms (PZT5A, 12-AEM controller, 24-AEM plant,
#: K = 4; docs/conventions.md): λ_max/λ_cr 1.98 here against 1.95 at c_R = 1e4 or c_e = 10, and
#: none at c_R = 1 or c_e = 1e5 (the loop is unstable about rest from 1.1 λ_cr: the gain or
#: the filter is fast enough to drive the modes the controller does not hold). The demanded
#: peak at λ_max is 34 V of V_max = 820 V: spillover, not the clip, limits these loops.
#: ControlWeights()'s c_R = 1e-4 is unstable about rest on every truth plant measured.
TRUTH_PLANT_WEIGHTS = ControlWeights(c_r=100.0, c_e=1e3, r_e_regularisation=1.0)


def _weights_fields(weights: ControlWeights, size: int) -> tuple:
    """The fields of `weights` as float arrays for a compiled solve on a reduced model of
    `size` modes (`ControlWeights(*fields)` rebuilds it inside): traced arguments, as `_floats`
    makes λ, so that other weights (a tuned controller's, a weights grid's) reuse the compiled
    program. `mode_weights` None is `size` factors 1 (the same Q to the bit), so that weights
    with and without per-mode factors share it too."""
    *scalars, modes = (getattr(weights, f.name) for f in dataclasses.fields(weights))
    return (*_floats(*scalars), jnp.ones(size) if modes is None
            else jnp.asarray(modes, dtype=float))


def lqr_weights(rom: ReducedModel, weights: ControlWeights = ControlWeights()):
    """(Q, R) of eq. 38 in the reduced model's units (module docstring)."""
    w = rom.basis.frequencies_rad_s / rom.omega0
    if weights.mode_weights is not None:
        if len(weights.mode_weights) != w.shape[0]:
            raise ValueError(f"mode_weights: {len(weights.mode_weights)} factors for a reduced "
                             f"model of {w.shape[0]} modes")
        w = w * jnp.asarray(weights.mode_weights)
    Q = weights.c_q * jnp.diag(jnp.concatenate([w, w]))
    R = weights.c_r * jnp.eye(rom.actuation.shape[1])
    return Q, R


def controller_gain(rom: ReducedModel, lam, yaw_deg=0.0, ca=0.0,
                    weights: ControlWeights = ControlWeights()) -> Float[Array, "k 2n"]:
    """The LQR gain K (volts per unit state) designed on the linear model at `lam`; compiled
    once per model shape and weights. A ValueError if no stabilising gain exists (an unstable
    mode the actuators cannot reach); under a trace, an equinox runtime error."""
    check_finite_arrays("rom", rom)
    if rom.actuation.shape[1] == 0:
        raise ValueError("the reduced model has no actuators: build it with actuator_coupling")
    gain, ok = _controller_gain(rom, *_floats(lam, yaw_deg, ca), _weights_fields(weights, rom.size))
    if isinstance(ok, jax.core.Tracer):
        return eqx.error_if(gain, ~ok, "(A, B) is not stabilisable: no stabilising gain")
    if not bool(ok):
        raise ValueError(f"(A, B) is not stabilisable at lam = {float(lam):g}: an unstable "
                         "mode the actuators cannot reach")
    return gain


@eqx.filter_jit
def _controller_gain(rom, lam, yaw_deg, ca, weights):
    Q, R = lqr_weights(rom, ControlWeights(*weights))
    return lqr_gain_and_status(rom.linear_state_matrix(lam, yaw_deg, ca), rom.input_matrix(),
                               Q, R)


def _gain_or_none(rom, lam, yaw_deg, ca, weights: ControlWeights):
    """(K, ok) for a sweep that redesigns per λ (traced): a λ without a stabilising gain is
    that sweep point's `not_stabilisable`, not an error for the whole batch; K is zeroed
    there so the (void) run stays finite."""
    Q, R = lqr_weights(rom, weights)
    K, ok = lqr_gain_and_status(rom.linear_state_matrix(lam, yaw_deg, ca), rom.input_matrix(),
                                Q, R)
    return jnp.where(ok, K, 0.0), ok


def kalman_weights(rom: ReducedModel, weights: ControlWeights = ControlWeights()):
    """(Q_e, R_e) of eq. 39 (module docstring)."""
    C = rom.output_matrix()
    if C.shape[0] == 0:
        raise ValueError("the reduced model has no sensors: build it with sensor_coupling")
    cc = C @ C.T
    s = cc.shape[0]
    R_e = cc + weights.r_e_regularisation * jnp.trace(cc) / s * jnp.eye(s)
    return weights.c_e * jnp.eye(C.shape[1]), R_e


def kalman_gain(rom: ReducedModel, lam, yaw_deg=0.0, ca=0.0,
                weights: ControlWeights = ControlWeights()) -> Float[Array, "2n s"]:
    """The steady-state Kalman–Bucy gain L = P Cᵀ R_e⁻¹ of eq. 39's weights on the linear model
    at `lam` (P from the filter's algebraic Riccati equation, the dual of the LQR one): the gain
    the EKF converges to near rest. A ValueError if (A, C) is not detectable; under a trace,
    an equinox runtime error."""
    check_finite_arrays("rom", rom)
    gain, ok = _kalman_gain(rom, *_floats(lam, yaw_deg, ca), _weights_fields(weights, rom.size))
    if isinstance(ok, jax.core.Tracer):
        return eqx.error_if(gain, ~ok, "(A, C) is not detectable")
    if not bool(ok):
        raise ValueError("(A, C) is not detectable: an unstable mode the sensors do not see")
    return gain


@eqx.filter_jit
def _kalman_gain(rom, lam, yaw_deg, ca, weights):
    Q_e, R_e = kalman_weights(rom, ControlWeights(*weights))
    dual, ok = lqr_gain_and_status(rom.linear_state_matrix(lam, yaw_deg, ca).T,
                                   rom.output_matrix().T, Q_e, R_e)
    return dual.T, ok


def closed_loop_spectrum(rom: ReducedModel, gain: Float[Array, "k 2n"], lam, yaw_deg=0.0,
                         ca=0.0, *, weights: ControlWeights = ControlWeights(),
                         plant: ReducedModel | None = None) -> Array:
    """Eigenvalues (2m + 2n,), complex, largest real part first, of the LQR + Kalman loop
    linearised about rest: plant x' = A_p x − B_p K x̂, estimate x̂' = A x̂ − B K x̂ +
    L (C_p x − C x̂), with `gain` K and the steady-state `kalman_gain` L designed on `rom`, and
    the truth `plant` (default `rom`: then, by the separation principle, the eigenvalues of
    A − B K and of A − L C). Near rest the voltage is below V_max, so the clip is inactive.
    A positive real part (per unit τ) means the loop cannot return to rest at `lam`: the
    saturated loop then settles on a motion of its own, however small the LCO it starts from
    (spillover, where the plant is not the design model)."""
    if plant is not None:
        check_truth_plant(rom, plant)
    L = kalman_gain(rom, lam, yaw_deg, ca, weights)
    return _closed_loop_spectrum(rom, jnp.asarray(gain, dtype=float), L,
                                 *_floats(lam, yaw_deg, ca), rom if plant is None else plant)


@eqx.filter_jit
def _closed_loop_spectrum(rom, gain, L, lam, yaw_deg, ca, plant):
    A, B, C = rom.linear_state_matrix(lam, yaw_deg, ca), rom.input_matrix(), rom.output_matrix()
    loop = jnp.block([
        [plant.linear_state_matrix(lam, yaw_deg, ca), -plant.input_matrix() @ gain],
        [L @ plant.output_matrix(), A - B @ gain - L @ C]])
    eigenvalues = jnp.linalg.eigvals(loop)
    return eigenvalues[jnp.argsort(-eigenvalues.real)]


class SuppressionMargin(NamedTuple):
    """`suppression_margin`: `margin` = `level` / `extent`; `level` c* the largest c for which
    the LQR voltage stays within ±V_max on the whole ellipsoid xᵀ P x ≤ c (P the Riccati
    solution at λ; inside it the clip is inactive and V = xᵀ P x decreases along the linear
    loop, so the linear loop recovers from every state in it); `extent` the largest xᵀ P x of
    the developed open-loop motion over its window; `outcome` the open loop's."""

    margin: Array
    level: Array
    extent: Array
    outcome: Outcome


def suppression_margin(rom: ReducedModel, lam, yaw_deg=0.0, ca=0.0, *, v_max,
                       weights: ControlWeights = ControlWeights(),
                       open_loop: LCOSettings = LCOSettings()) -> SuppressionMargin:
    """A phase-free margin of the saturated LQR loop at `lam` (a candidate design objective):
    the largest level set of the Riccati metric xᵀ P x on which the demanded voltage stays
    within `v_max`, c* = V_max² / maxᵢ kᵢ P⁻¹ kᵢᵀ (kᵢ the rows of K = R⁻¹ Bᵀ P), against the
    developed LCO's extent in that metric (`SuppressionMargin`). A margin ≥ 1 puts every
    switch-on state of the motion inside the region the linear loop with full-state feedback
    recovers from unsaturated; it says nothing of the cubic forces or the estimator, and is
    far below 1 wherever the loop suppresses only by working saturated — its use is to rank
    layouts and weights, which has to be measured. Compiled once per model shape and
    settings."""
    check_finite_arrays("rom", rom)
    check_positive("v_max", v_max)
    if rom.actuation.shape[1] == 0:
        raise ValueError("the reduced model has no actuators: build it with actuator_coupling")
    return _suppression_margin(rom, *_floats(lam, yaw_deg, ca, v_max),
                               _weights_fields(weights, rom.size), open_loop)


@eqx.filter_jit
def _suppression_margin(rom, lam, yaw_deg, ca, v_max, weights, open_loop):
    Q, R = lqr_weights(rom, ControlWeights(*weights))
    A, B = rom.linear_state_matrix(lam, yaw_deg, ca), rom.input_matrix()
    P = solve_continuous_are(A, B, Q, R)
    K = jnp.linalg.solve(R, B.T @ P)
    # max of (kᵢ x)² over xᵀ P x ≤ c is c kᵢ P⁻¹ kᵢᵀ.
    level = v_max ** 2 / jnp.max(jnp.sum(K * jnp.linalg.solve(P, K.T).T, axis=1))
    developed = lco_response(rom, lam, yaw_deg, ca, open_loop)
    x = jnp.concatenate([developed.window.q, developed.window.q_dot], axis=1)
    extent = jnp.max(jnp.einsum("ti,ij,tj->t", x, P, x))
    return SuppressionMargin(level / extent, level, extent, developed.outcome)


@eqx.filter_jit
def _rest_growth(rom, plant, lam, design_lam, yaw_deg, ca, weights):
    """The leading real part of `closed_loop_spectrum` at `lam` with the gain designed at
    `design_lam`, NaN where either Riccati equation has no stabilising solution."""
    gain, stabilisable = _gain_or_none(rom, design_lam, yaw_deg, ca, ControlWeights(*weights))
    L, detectable = _kalman_gain(rom, lam, yaw_deg, ca, weights)
    growth = _closed_loop_spectrum(rom, gain, L, lam, yaw_deg, ca, plant)[0].real
    return jnp.where(stabilisable & detectable, growth, jnp.nan)


class ClosedLoopNoise(eqx.Module):
    """Seeded process and measurement noise for `closed_loop` (module docstring): `seed` (int)
    or a `jax.random` key, `process` σ_p ≥ 0 (modal acceleration, per √τ), `measurement`
    σ_m ≥ 0 (in units of the filter's R_e), `interval` Δτ > 0 between samples."""

    key: Array
    process: Float[Array, ""]
    measurement: Float[Array, ""]
    interval: float = eqx.field(static=True)

    def __init__(self, seed, process=0.0, measurement=0.0, interval: float = 0.01):
        check_nonnegative("noise.process", process)
        check_nonnegative("noise.measurement", measurement)
        check_positive("noise.interval", interval)
        self.key = jax.random.key(seed) if isinstance(seed, int) else seed
        self.process = jnp.asarray(process, dtype=float)
        self.measurement = jnp.asarray(measurement, dtype=float)
        self.interval = float(interval)

    def samples(self, duration: float, n_modes: int, R_e) -> tuple[Array, Array]:
        """The sample times (N,) and the noise (N, n_modes + s): process, then measurement."""
        count = int(np.ceil(duration / self.interval)) + 1
        ts = jnp.arange(count) * self.interval
        key_p, key_m = jax.random.split(self.key)
        scale = 1.0 / np.sqrt(self.interval)
        w_p = self.process * scale * jax.random.normal(key_p, (count, n_modes))
        L = jnp.linalg.cholesky(R_e)
        w_m = self.measurement * scale * jax.random.normal(key_m, (count, R_e.shape[0])) @ L.T
        return ts, jnp.concatenate([w_p, w_m], axis=1)


def _saturate(u, v_max, smooth):
    return v_max * jnp.tanh(u / v_max) if smooth else jnp.clip(u, -v_max, v_max)


class ClosedLoopResponse(eqx.Module):
    """A suppression run. Arrays over the closed-loop samples `ts` (τ, from switch-on):
    `q`, `q_dot` (T, n) plant, `q_estimate` (T, n) EKF, `voltage_demanded`,
    `voltage_applied` (T, k), `w` (T,) w/h at the output point. Scalars:
    `w_max_over_h_open_loop` (the developed LCO before switch-on), `w_max_over_h_controlled`
    (max |w|/h over the final `settle_window`), `w_max_over_h_panel_controlled` (the same over
    the panel's output grid, `rom.panel_output`),
    `v_peak` (applied), `v_peak_demanded`, `estimation_error` (relative state error at the end),
    `outcome` (an `Outcome`): `suppressed` (controlled amplitude below `SUPPRESSED_TOLERANCE`),
    `not_suppressed`, or a failure: `open_loop_diverged` (or the open loop's `max_steps_reached`
    / `solver_failed`: no developed LCO to switch on from), `diverged` (the plant or the
    estimate reached the open-loop divergence bound, where the run is stopped, or became
    non-finite), `max_steps_reached`, `solver_failed`. `suppressed` and `success` (no failure)
    are the booleans of `outcome`."""

    ts: Float[Array, " T"]
    q: Float[Array, "T n"]
    q_dot: Float[Array, "T n"]
    q_estimate: Float[Array, "T n"]
    voltage_demanded: Float[Array, "T k"]
    voltage_applied: Float[Array, "T k"]
    w: Float[Array, " T"]
    w_max_over_h_open_loop: Float[Array, ""]
    w_max_over_h_controlled: Float[Array, ""]
    w_max_over_h_panel_controlled: Float[Array, ""]
    v_peak: Float[Array, ""]
    v_peak_demanded: Float[Array, ""]
    estimation_error: Float[Array, ""]
    suppressed: Array
    success: Array
    outcome: Outcome

    @property
    def outcome_name(self) -> str | list[str]:
        """`outcome_name(self.outcome)`: a str, or a list for a batch."""
        return outcome_name(self.outcome)

    def control_energy(self, omega0) -> Float[Array, ""]:
        """The actuation effort ∫ Σ_k V_k² dt over the run (V² s): the applied voltages'
        squares summed over the channels, trapezoid on the samples `ts` (τ = ω0 t, so
        dt = dτ / `omega0`, rad/s)."""
        power = jnp.sum(self.voltage_applied**2, axis=-1)
        return jnp.sum(0.5 * (power[1:] + power[:-1]) * jnp.diff(self.ts)) / omega0


def closed_loop(rom: ReducedModel, gain: Float[Array, "k 2n"], lam, yaw_deg=0.0, ca=0.0, *,
                v_max, weights: ControlWeights = ControlWeights(), duration: float = 10.0,
                settle_window: float = 2.0, samples: int = 4000,
                open_loop: LCOSettings = LCOSettings(), smooth: bool = False,
                x_on: Float[Array, " 2n"] | None = None,
                noise: ClosedLoopNoise | None = None, solver=None,
                fixed_step: bool | float = False,
                plant: ReducedModel | None = None) -> ClosedLoopResponse:
    """Develop the LCO open loop (`open_loop` settings), switch the LQR + EKF controller on and
    run `duration` (τ) closed loop; `x_on` overrides the switch-on state (e.g. a stored one for
    gradient studies); `noise` adds seeded process and measurement noise from switch-on.
    `plant`: the panel the controller acts on, where it is not `rom` (a truth plant: a larger
    basis of the same patched FE model, `check_truth_plant`). The LQR gain and the EKF stay on
    `rom`, as designed; the open loop, the sensors' charges and every measure are the plant's
    (`q`, `q_dot` in its coordinates, `q_estimate` in `rom`'s, `estimation_error` on the
    panel's deflection).
    `solver`: a diffrax solver, default `Dopri8` (fastest forward), adaptive at
    `open_loop.closed_loop_rtol` and `closed_loop_atol` (`LCOSettings`). The high-gain LQR makes the
    loop stiff (closed-loop poles near −3e4 in τ on the 12 × 12 isotropic panel), and the
    adaptive controller then steps at the explicit stability limit, where the error control
    lets a parasitic stiff component grow from round-off to the tolerance: the solution is
    accurate but the derivative of the computed solution is unbounded. `fixed_step=True` (what
    `jaxflutter.design` differentiates) steps instead at a constant Δτ = `STABLE_STEP_FRACTION`
    / ρ, ρ the spectral radius of the loop's Jacobian at switch-on (no derivative through Δτ),
    well inside the stability region, where every component is damped and the discrete
    tangent is the (bounded) linearisation of a stable map; a number f instead of True steps at
    Δτ = f / ρ. The step is checked against the solver's stability region along the run
    (`STEP_CHECKS` states): where it amplifies a damped mode the outcome is `step_unstable`.
    Measures as in `ClosedLoopResponse`. Compiled once per model shape and static options (λ,
    yaw, C_a, `v_max` and the weights are traced; `duration` is traced where it is an array)."""
    check_finite_arrays("rom", rom)
    check_finite_arrays("gain", gain)
    check_positive("v_max", v_max)
    check_positive("duration", duration)
    check_positive("settle_window", settle_window)
    if not isinstance(settle_window, jax.core.Tracer) and settle_window > duration:
        raise ValueError(f"settle_window ({settle_window:g}) exceeds duration ({duration:g})")
    if not isinstance(fixed_step, bool):
        check_positive("fixed_step", fixed_step)
    if fixed_step and noise is not None:
        raise ValueError("fixed_step: not available with noise (the noise grid sets steps)")
    if plant is not None:
        check_truth_plant(rom, plant)
    return _closed_loop(rom, gain, *_floats(lam, yaw_deg, ca, v_max),
                        _weights_fields(weights, rom.size), duration, settle_window, samples,
                        open_loop, smooth, x_on, noise, solver, fixed_step, plant)


def check_truth_plant(rom: ReducedModel, plant: ReducedModel) -> None:
    """A ValueError unless `plant` can stand for the panel `rom` was designed on: the same
    actuator channels and sensors, time and length scales (ω0, h) and output grid."""
    check_finite_arrays("plant", plant)
    for name, ours, theirs in (("actuator channels", rom.actuation.shape[1],
                                plant.actuation.shape[1]),
                               ("sensors", rom.sensing.shape[0], plant.sensing.shape[0]),
                               ("output grid points", rom.panel_output.shape[0],
                                plant.panel_output.shape[0])):
        if ours != theirs:
            raise ValueError(f"plant: {theirs} {name}, the reduced model has {ours}: build "
                             "both from the same patched FE model")
    for name in ("omega0", "h"):
        if isinstance(getattr(plant, name), jax.core.Tracer):
            continue  # under a trace: checked by the caller's eager call
        a, b = float(getattr(rom, name)), float(getattr(plant, name))
        if abs(a - b) > 1e-12 * abs(a):
            raise ValueError(f"plant: {name} = {b:g}, the reduced model's is {a:g}: build both "
                             "from the same FE model")


@eqx.filter_jit
def _closed_loop(rom, gain, lam, yaw_deg, ca, v_max, weights, duration, settle_window,
                 samples, open_loop, smooth, x_on, noise, solver, fixed_step, truth=None):
    weights = ControlWeights(*weights)
    truth = rom if truth is None else truth
    n, n_plant = rom.size, truth.size
    open_outcome = None
    if x_on is None:
        developed = lco_response(truth, lam, yaw_deg, ca, open_loop)
        x_on = jnp.concatenate([developed.window.q[-1], developed.window.q_dot[-1]])
        w_open = developed.w_max_over_h
        open_outcome = developed.outcome
    else:
        w_open = jnp.nan
    C, C_plant = rom.output_matrix(), truth.output_matrix()
    Q_e, R_e = kalman_weights(rom, weights)
    R_e_inv = jnp.linalg.inv(R_e)
    m = 2 * n

    matrices = rom.flight_matrices(lam, yaw_deg, ca)
    plant_matrices = truth.flight_matrices(lam, yaw_deg, ca)

    def model(x, u):  # the controller's model (the EKF's prediction)
        return rom.derivative_at(matrices, x, u)

    def plant(x, u):
        return truth.derivative_at(plant_matrices, x, u)

    controller = diffrax.PIDController(rtol=open_loop.closed_loop_rtol,
                                       atol=open_loop.closed_loop_atol, norm=optx.max_norm)
    if noise is None:
        def disturbance(t):
            return jnp.zeros(n_plant), jnp.zeros(C.shape[0])
    else:
        noise_ts, noise_values = noise.samples(duration, n_plant, R_e)
        path = diffrax.LinearInterpolation(noise_ts, noise_values)
        controller = diffrax.ClipStepSizeController(controller, step_ts=noise_ts)

        def disturbance(t):
            d = path.evaluate(t)
            return d[:n_plant], d[n_plant:]

    bound = open_loop.divergence_bound

    def inside(y):  # not `diverging`: the deflections within the bound, nothing blown up
        x, xh, P = y
        return ((jnp.max(jnp.abs(x[:n_plant])) <= bound) & (jnp.max(jnp.abs(xh[:n])) <= bound)
                & (jnp.max(jnp.array([jnp.max(jnp.abs(v)) for v in y])) <= BLOWN_UP))

    def field(t, y, args):
        # A state past the divergence bound is held there until `diverging` stops the run: no
        # stage of the last step is inf, whose 0 × inf would make the derivative of every
        # earlier sample NaN. Inside, the field is exact.
        alive = inside(y)
        x, xh, P = (jnp.where(alive, v, 0.0) for v in y)
        u = _saturate(-gain @ xh, v_max, smooth)
        F = jax.jacfwd(model)(xh, u)
        K_e = P @ C.T @ R_e_inv
        w_p, w_m = disturbance(t)
        dx = plant(x, u) + jnp.concatenate([jnp.zeros(n_plant), w_p])
        dxh = model(xh, u) + K_e @ (C_plant @ x + w_m - C @ xh)
        dP = F @ P + P @ F.T - K_e @ C @ P + Q_e
        return tuple(jnp.where(alive, v, 0.0) for v in (dx, dxh, 0.5 * (dP + dP.T)))

    def diverging(t, y, args, **kwargs):  # stop a run that blows up instead of crawling on
        return ~inside(y)

    y0 = (x_on, jnp.zeros(m), weights.p0 * jnp.eye(m))
    ts = jnp.linspace(0.0, duration, samples)
    dt0 = None
    solver = diffrax.Dopri8() if solver is None else solver
    if fixed_step:
        y_flat, unflatten = jax.flatten_util.ravel_pytree(jax.lax.stop_gradient(y0))

        def loop_jacobian(y):  # of the flattened (plant, estimate, covariance) field
            return jax.lax.stop_gradient(jax.jacfwd(lambda v: jax.flatten_util.ravel_pytree(
                field(0.0, unflatten(v), None))[0])(y))

        radius = jnp.max(jnp.abs(jnp.linalg.eigvals(loop_jacobian(y_flat))))
        fraction = STABLE_STEP_FRACTION if fixed_step is True else float(fixed_step)
        dt0 = fraction / radius
        controller = diffrax.ConstantStepSize()
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field), solver, 0.0, duration, dt0, y0,
        saveat=diffrax.SaveAt(ts=ts), stepsize_controller=controller,
        event=diffrax.Event(diverging), max_steps=open_loop.max_steps, throw=False)
    x, xh, _ = sol.ys
    demanded = _product(xh, -gain.T)
    applied = _saturate(demanded, v_max, smooth)
    w = _product(x[:, :n_plant], truth.output[0])
    settle = ts >= duration - settle_window
    controlled = jnp.max(jnp.where(settle, jnp.abs(w), 0.0))
    # By sample (as the LCO's measure): the (T, grid) deflections at once would cost memory
    # per vmapped run.
    panel_t = jax.lax.map(lambda q: jnp.max(jnp.abs(truth.panel_output @ q)), x[:, :n_plant],
                          batch_size=64)
    panel = jnp.max(jnp.where(settle, panel_t, 0.0))
    if truth is rom:
        err = jnp.linalg.norm(x[-1] - xh[-1]) / jnp.maximum(jnp.linalg.norm(x[-1]), 1e-300)
    else:  # different coordinates: compare the deflections over the output grid
        deflection = truth.panel_output @ x[-1, :n_plant]
        err = (jnp.linalg.norm(deflection - rom.panel_output @ xh[-1, :n])
               / jnp.maximum(jnp.linalg.norm(deflection), 1e-300))
    finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(xh))
    judged = Outcome.where(controlled < SUPPRESSED_TOLERANCE, Outcome.suppressed,
                           Outcome.not_suppressed)
    outcome = outcome_from_diffrax(sol.result, Outcome.where(finite, judged, Outcome.diverged))
    if fixed_step:
        unstable = _step_amplifies_damped_modes(solver, loop_jacobian, sol.ys, dt0)
        outcome = Outcome.where(unstable, Outcome.step_unstable, outcome)
    if open_outcome is not None:
        outcome = _after_open_loop(open_outcome, outcome)
    suppressed, success = _flags(outcome)
    return ClosedLoopResponse(
        ts=ts, q=x[:, :n_plant], q_dot=x[:, n_plant:], q_estimate=xh[:, :n],
        voltage_demanded=demanded,
        voltage_applied=applied, w=w, w_max_over_h_open_loop=w_open,
        w_max_over_h_controlled=controlled, w_max_over_h_panel_controlled=panel,
        v_peak=jnp.max(jnp.abs(applied)),
        v_peak_demanded=jnp.max(jnp.abs(demanded)), estimation_error=err,
        suppressed=suppressed, success=success, outcome=outcome)


#: A closed-loop state value (a velocity, a covariance entry) beyond which the run has blown
#: up: far past any a run within the divergence bound reaches, far below overflow of the
#: field's products (a covariance squared).
BLOWN_UP = 1e100


def _product(states, matrix):
    """states @ matrix, whose derivative in `matrix` is finite where a run stopped at the
    divergence bound (its later samples are not finite): there the product's own value is kept
    but no derivative flows to `matrix` (0 × inf would make it NaN, e.g. the gain's derivative
    of a pass score that ignores those samples)."""
    finite = jnp.all(jnp.isfinite(states), axis=-1)
    kept = jnp.where(finite[:, None], states, 0.0) @ matrix
    finite = finite if kept.ndim == 1 else finite[:, None]
    return jnp.where(finite, kept, states @ jax.lax.stop_gradient(matrix))


#: Saved states of a fixed-step run at which the step is checked against the solver's stability
#: region (`_step_amplifies_damped_modes`).
STEP_CHECKS = 32


def _stability_function(solver) -> np.ndarray | None:
    """Coefficients (ascending powers) of an explicit Runge–Kutta method's stability polynomial
    R(z) = 1 + z bᵀ(I − zA)⁻¹ 𝟙 = Σ_k bᵀA^(k−1)𝟙 z^k; None for another kind of solver."""
    tableau = getattr(solver, "tableau", None)
    if tableau is None or getattr(tableau, "a_diagonal", None) is not None:
        return None
    stages = len(tableau.c) + 1
    a = np.zeros((stages, stages))
    for i, row in enumerate(tableau.a_lower):
        a[i + 1, : len(row)] = row
    b, v, coefficients = np.asarray(tableau.b_sol), np.ones(stages), [1.0]
    for _ in range(stages):
        coefficients.append(float(b @ v))
        v = a @ v
    return np.asarray(coefficients)


def _step_amplifies_damped_modes(solver, loop_jacobian, ys, dt) -> Array:
    """Whether the fixed step Δτ = `dt` takes a damped mode of the loop (Re μ < 0, μ an
    eigenvalue of the loop's Jacobian) outside the solver's stability region, |R(μ Δτ)| > 1, at
    any of `STEP_CHECKS` saved states: there the computed response is no longer the ODE's
    (the step was chosen at switch-on, and the Jacobian moves with the state)."""
    coefficients = _stability_function(solver)
    if coefficients is None:
        return jnp.asarray(False)
    flat = jax.vmap(lambda *y: jax.flatten_util.ravel_pytree(y)[0])(*ys)
    rows = np.unique(np.linspace(0, flat.shape[0] - 1, STEP_CHECKS).astype(int))
    states = flat[rows]
    finite = jnp.all(jnp.isfinite(states), axis=1)
    mu = jax.vmap(lambda y: jnp.linalg.eigvals(loop_jacobian(y)))(
        jnp.where(finite[:, None], states, 0.0))
    growth = jnp.abs(jnp.polyval(jnp.asarray(coefficients[::-1]), mu * dt))
    return jnp.any(finite[:, None] & (mu.real < 0) & (growth > 1 + 1e-6))


def _flags(outcome: Outcome) -> tuple[Array, Array]:
    """(`suppressed`, `success`) of a closed-loop `outcome`: suppressed, and no failure."""
    return outcome == Outcome.suppressed, ~is_failure(outcome)


def _after_open_loop(open_loop: Outcome, closed: Outcome) -> Outcome:
    """The closed loop's outcome, unless the open loop before switch-on failed (diverged:
    `open_loop_diverged`; its solver failed: that failure)."""
    failed = Outcome.where(open_loop == Outcome.diverged, Outcome.open_loop_diverged, open_loop)
    return Outcome.where(is_failure(open_loop), failed, closed)


def _severity(outcome: Outcome) -> Array:
    """2 for a failure, 1 for `not_suppressed`, 0 for `suppressed` (any batch shape)."""
    return jnp.where(is_failure(outcome), 2, jnp.where(outcome == Outcome.suppressed, 0, 1))


class LambdaMaxRun(NamedTuple):
    """One closed-loop run of `lambda_max`'s bracketing and bisection (W_max/h panel-wide)."""

    lam: float
    suppressed: bool
    w_max_over_h_controlled: float
    v_peak_demanded: float
    outcome: str


class LambdaMaxCheck(NamedTuple):
    """One point of `lambda_max`'s vectorised check."""

    lam: float
    suppressed: bool
    outcome: str


@dataclasses.dataclass(frozen=True)
class LambdaMax:
    """The maximum flutter-free dynamic pressure and how it was found: `lambda_max` (the
    largest λ found suppressed; the next bracket point `lambda_fail` was not), `lambda_cr` (with
    the patches), `ratio`, `redesigned` (controller redesigned at each λ, else fixed at
    `design_lam`), `runs` (`LambdaMaxRun`s: λ, suppressed, W/h controlled, demanded peak V,
    outcome name — why a run was not suppressed), and the vectorised check `check`
    (`LambdaMaxCheck`s: λ, suppressed, outcome name) with `consistent`: every checked λ ≤
    `lambda_max` suppressed and every λ ≥ `lambda_fail` not (None when no check was run), and
    `lambda_max_conservative`: the largest checked λ below the sweep's first failure (capped at
    `lambda_max`; None without a check) — the figure to quote where the boundary is ragged."""

    lambda_max: float
    lambda_fail: float
    lambda_cr: float
    ratio: float
    redesigned: bool
    design_lam: float | None
    runs: tuple[LambdaMaxRun, ...]
    check: tuple[LambdaMaxCheck, ...] = ()
    consistent: bool | None = None
    lambda_max_conservative: float | None = None

    def to_dict(self) -> dict:
        """Plain (JSON-ready) fields; `runs` and `check` as lists of dicts by field name."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["runs"] = [r._asdict() for r in self.runs]
        out["check"] = [c._asdict() for c in self.check]
        return out


#: λ_max's bracketing (DESIGN.md): from `BRACKET_START` × λ_cr upward by × `BRACKET_GROWTH`.
BRACKET_START = 1.1
BRACKET_GROWTH = 1.25


def suppression_boundary(suppressed, lam_start: float, *, growth: float = BRACKET_GROWTH,
                         rtol: float = 5e-3, lam_limit: float = 1e5):
    """The largest λ ≥ `lam_start` with `suppressed(λ)` True, for a predicate that is True up to
    a boundary and False beyond: bracket by multiplying λ by `growth`, then bisect to `rtol`.
    Returns (lam_ok, lam_fail, calls); `lam_ok` = None if `lam_start` itself fails."""
    check_positive("lam_start", lam_start)
    calls = []

    def test(lam):
        ok = bool(suppressed(lam))
        calls.append((float(lam), ok))
        return ok

    if not test(lam_start):
        return None, float(lam_start), calls
    lo, hi = float(lam_start), float(lam_start) * growth
    while test(hi):
        lo, hi = hi, hi * growth
        if hi > lam_limit:
            raise ValueError(f"still suppressed at lam_limit = {lam_limit:g}")
    while hi - lo > rtol * lo:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if test(mid) else (lo, mid)
    return lo, hi, calls


#: The λ_max suppression rule (DESIGN.md): after switch-on the loop runs SETTLE_PERIODS +
#: WINDOW_PERIODS periods of the developed open-loop LCO, and is suppressed if the panel-wide
#: W_max/h < 0.01 over the last WINDOW_PERIODS, or if it is returning to rest (DECAY_RATIO).
SETTLE_PERIODS = 20.0
WINDOW_PERIODS = 2.0
#: `suppression_run` and `robust_lambda_max` count a run as suppressed also where it is still
#: above 0.01 but returning to rest: actuators unsaturated over the final window (the loop
#: is then the stable linear LQR + EKF one) and the amplitude there at most DECAY_RATIO ×
#: that of the window before. Why: the closed loop decays by only about 11 % per LCO period (2-AEM
#: isotropic panel, PZT5A), so after 22 periods the residual sits at 0.009–0.012 over
#: λ = 950–1150 and the threshold alone judged the decay rate, not suppression (its λ_max moved
#: 3.2 % with the switch-on phases); runs that fail keep a saturated LCO (ratio ≈ 1). Any
#: decrease of the unsaturated loop is a return to rest; the margin below 1 is for the sampled
#: maxima. λ_max (that panel, K = 8) is 2915.88 for 0.9 and 0.97 alike; 0.8, the loop's own
#: decay over two periods near λ = 1000, gives back the threshold rule's 1016.44.
DECAY_RATIO = 0.9
#: Switch-on phases of the phase-robust λ_max the reports give beside the defined one
#: (`suppression_run(switch_on_phases=…)`).
ROBUST_PHASES = 4


def phase_states(window: Trajectory, period, phases: int, offset=0.0
                 ) -> Float[Array, "phases 2n"]:
    """States (q̂, q̂') of a developed LCO's `window` at `phases` phases evenly spaced over its
    last `period` (τ): the last sample and j/`phases` periods before it (nearest sample), all
    moved back by `offset` (a fraction of their spacing: 0.5 falls halfway between)."""
    dt = window.ts[1] - window.ts[0]
    shift = jnp.round((jnp.arange(phases) + offset) * period / phases / dt).astype(int)
    last = window.ts.shape[0] - 1 - jnp.clip(shift, 0, window.ts.shape[0] - 1)
    return jnp.concatenate([window.q[last], window.q_dot[last]], axis=1)


def switch_on_points(rom: ReducedModel, lam, yaw_deg=0.0, ca=0.0,
                     open_loop: LCOSettings = LCOSettings(), phases: int = 1, offset=0.0):
    """(developed LCO response, period τ, states (phases, 2n)): where the λ_max test switches
    the controller on — the developed open-loop LCO at `phases` phases of its last period
    (`phase_states`, moved by `offset`). The period is the LCO's, or — where the open-loop
    response is not a settled LCO — that of the most unstable linear mode at λ."""
    developed = lco_response(rom, lam, yaw_deg, ca, open_loop)
    eig = jnp.linalg.eigvals(rom.linear_state_matrix(lam, yaw_deg, ca))
    linear = jnp.abs(jnp.imag(eig[jnp.argmax(jnp.real(eig))]))
    omega = developed.frequency_rad_s / rom.omega0
    period = 2 * jnp.pi / jnp.where(jnp.isfinite(omega), omega, linear)
    return developed, period, phase_states(developed.window, period, phases, offset)


def suppression_run(rom: ReducedModel, gain, lam, yaw_deg=0.0, ca=0.0, *, v_max,
                    weights: ControlWeights = ControlWeights(),
                    settle_periods: float = SETTLE_PERIODS,
                    window_periods: float = WINDOW_PERIODS, samples: int = 4000,
                    open_loop: LCOSettings = LCOSettings(),
                    switch_on_phases: int = 1,
                    decay_ratio: float | None = DECAY_RATIO) -> ClosedLoopResponse:
    """One λ_max test: develop the open-loop LCO, switch on, run `settle_periods` +
    `window_periods` LCO periods and judge the last `window_periods`: suppressed where the
    panel-wide W_max/h (the output grid's maximum) is below `SUPPRESSED_TOLERANCE` there or,
    with `decay_ratio` (default `DECAY_RATIO`; None: the threshold alone), the loop is
    returning to rest (`_decaying`); the switch-on states and the period are
    `switch_on_points`'.
    `switch_on_phases` k > 1: switch on at k phases of the developed LCO, evenly spaced over
    its last period (the states at the window's end and j/k periods before it, nearest
    sample), all runs vmapped; suppressed only if every one is, and the response returned is
    the worst one's (a failure before `not_suppressed` before `suppressed`, then the largest
    controlled amplitude; `v_peak_demanded` the largest of all). Near λ_max whether a run is
    suppressed can depend on the phase at which the controller is switched on. The outcome is
    `open_loop_diverged` (or the open loop's solver failure) where the open loop failed.
    Compiled once per model shape and static options."""
    check_finite_arrays("rom", rom)
    check_positive_integer("switch_on_phases", switch_on_phases)
    check_positive("v_max", v_max)
    _check_decay_ratio(decay_ratio)
    return _suppression_run(rom, gain, *_floats(lam, yaw_deg, ca, v_max),
                            _weights_fields(weights, rom.size), settle_periods, window_periods,
                            samples, open_loop, switch_on_phases, decay_ratio)


def _check_decay_ratio(decay_ratio) -> None:
    if decay_ratio is not None and not 0.0 < decay_ratio < 1.0:
        raise ValueError(f"decay_ratio must lie in (0, 1) or be None, got {decay_ratio!r}")


def _judged(r: ClosedLoopResponse, window, v_max, decay_ratio) -> ClosedLoopResponse:
    """`r` with its verdict made by the λ_max rule: panel-wide W_max/h below
    `SUPPRESSED_TOLERANCE` over the final `window` (τ), or (with `decay_ratio`) returning to
    rest (`_decaying`); a failed run keeps its failure."""
    passed = r.w_max_over_h_panel_controlled < SUPPRESSED_TOLERANCE
    if decay_ratio is not None:
        passed = passed | _decaying(r, window, v_max, decay_ratio)
    judged = Outcome.where(passed, Outcome.suppressed, Outcome.not_suppressed)
    outcome = Outcome.where(is_failure(r.outcome), r.outcome, judged)
    return eqx.tree_at(lambda c: (c.suppressed, c.success, c.outcome), r,
                       (*_flags(outcome), outcome))


@eqx.filter_jit
def _suppression_run(rom, gain, lam, yaw_deg, ca, v_max, weights, settle_periods,
                     window_periods, samples, open_loop, switch_on_phases, decay_ratio):
    weights = ControlWeights(*weights)
    developed, period, x_on = switch_on_points(rom, lam, yaw_deg, ca, open_loop,
                                               switch_on_phases)

    def run(x):
        r = closed_loop(rom, gain, lam, yaw_deg, ca, v_max=v_max, weights=weights,
                        duration=(settle_periods + window_periods) * period,
                        settle_window=window_periods * period, samples=samples,
                        open_loop=open_loop, x_on=x)
        return _judged(r, window_periods * period, v_max, decay_ratio)

    if switch_on_phases == 1:  # the defined λ_max test: one run, no batch axis
        r = run(x_on[0])
    else:
        runs = jax.vmap(run)(x_on)
        severity = _severity(runs.outcome)
        amplitude = jnp.where(jnp.isnan(runs.w_max_over_h_panel_controlled), jnp.inf,
                              runs.w_max_over_h_panel_controlled)
        worst = jnp.argmax(jnp.where(severity == jnp.max(severity), amplitude, -jnp.inf))
        r = jax.tree_util.tree_map(lambda a: a[worst], runs)
        r = eqx.tree_at(lambda c: c.v_peak_demanded, r, jnp.max(runs.v_peak_demanded))
    outcome = _after_open_loop(developed.outcome, r.outcome)
    return eqx.tree_at(lambda c: (c.w_max_over_h_open_loop, c.suppressed, c.success, c.outcome),
                       r, (developed.w_max_over_h, *_flags(outcome), outcome))



class SuppressionSweep(eqx.Module):
    """Closed-loop runs at many λ (arrays over λ): `lams`, `suppressed`, `success`, `outcome`
    (an `Outcome` of batch shape (m,)), `w_max_over_h_open_loop`, `w_max_over_h_controlled`,
    `v_peak_demanded`."""

    lams: Float[Array, " m"]
    suppressed: Array
    success: Array
    outcome: Outcome
    w_max_over_h_open_loop: Float[Array, " m"]
    w_max_over_h_controlled: Float[Array, " m"]
    v_peak_demanded: Float[Array, " m"]


@eqx.filter_jit
def _sweep(rom, lams, design_lam, yaw_deg, ca, weights, v_max, run_options):
    def one(lam):
        gain = controller_gain(rom, lam if design_lam is None else design_lam, yaw_deg, ca,
                               weights)
        r = suppression_run(rom, gain, lam, yaw_deg, ca, v_max=v_max, weights=weights,
                            **dict(run_options))
        return (r.suppressed, r.success, r.outcome, r.w_max_over_h_open_loop,
                r.w_max_over_h_controlled, r.v_peak_demanded)

    return jax.vmap(one)(lams)


def suppression_sweep(rom: ReducedModel, lams, *, v_max: float, yaw_deg: float = 0.0,
                      ca: float = 0.0, weights: ControlWeights = ControlWeights(),
                      design_lam: float | None = None, throw: bool = False,
                      **run_options) -> SuppressionSweep:
    """The `suppression_run` of `lambda_max` at every λ of `lams` at once (one vmapped solve):
    the controller redesigned at each λ, or fixed at `design_lam`. `throw`: raise a
    `RuntimeError` naming each λ whose run failed and its outcome (`not_suppressed` is no
    failure); False (the default) returns every run's `outcome`."""
    lams = jnp.atleast_1d(jnp.asarray(lams, dtype=float))
    check_positive("lams", lams)
    check_positive("v_max", v_max)
    design = None if design_lam is None else jnp.asarray(float(design_lam))
    out = SuppressionSweep(lams, *_sweep(rom, lams, design, yaw_deg, ca, weights, v_max,
                                         tuple(sorted(run_options.items()))))
    if throw:
        raise_failures(out.outcome, np.asarray(lams), "suppression_sweep")
    return out


def lambda_max(rom: ReducedModel, lambda_cr: float, *, v_max: float, yaw_deg: float = 0.0,
               ca: float = 0.0, weights: ControlWeights = ControlWeights(),
               design_lam: float | None = None, start: float = BRACKET_START,
               rtol: float = 5e-3,
               check_points: int = 0, **run_options) -> LambdaMax:
    """λ_max (DESIGN.md): at each λ, develop the open-loop LCO, switch LQR + EKF on, clip at
    `v_max`, and call the run suppressed if the panel-wide W_max/h < 0.01 over the last
    `WINDOW_PERIODS` after `SETTLE_PERIODS` LCO periods or it is returning to rest (and the
    solver finished; `suppression_run`). The
    controller is redesigned at each λ, or fixed at `design_lam` if given. Bracketing from
    `start` × λ_cr upward by ×1.25, then bisection to `rtol`; with `check_points` > 0 the
    boundary is checked by a vectorised sweep (`suppression_sweep`) at that many λ evenly from
    `start` × λ_cr to 1.2 × the first failing λ.
    `run_options` go to `suppression_run` (settle_periods, window_periods, samples, …).
    A ValueError if nothing is suppressed at the first point, or if the reduced model's open
    loop does not flutter at the λ_max found (its basis misses the FE model's flutter mode)."""
    runs = []
    fixed = None if design_lam is None else controller_gain(rom, jnp.asarray(float(design_lam)),
                                                       yaw_deg, ca, weights)

    def suppressed(lam):
        lam_a = jnp.asarray(float(lam))
        gain = fixed if fixed is not None else controller_gain(rom, lam_a, yaw_deg, ca, weights)
        r = suppression_run(rom, gain, lam_a, yaw_deg, ca, v_max=v_max, weights=weights,
                                 **run_options)
        ok = bool(r.suppressed)
        runs.append(LambdaMaxRun(float(lam), ok, float(r.w_max_over_h_panel_controlled),
                                 float(r.v_peak_demanded), outcome_name(r.outcome)))
        return ok

    lo, hi, _ = suppression_boundary(suppressed, start * lambda_cr, rtol=rtol)
    if lo is None:
        raise ValueError(f"not suppressed even at {start:g} x lambda_cr = {start * lambda_cr:g}")
    if not bool(flutters(rom, lo, yaw_deg, ca)):
        # Nothing fluttered to be suppressed: a basis that misses the flutter mode (the FE
        # model flutters from lambda_cr), never a suppression boundary.
        raise ValueError(f"the reduced model does not flutter at lambda_max = {lo:g} (the FE "
                         f"model's lambda_cr = {lambda_cr:g}): its basis misses the flutter "
                         "mode; choose a larger basis")
    check, consistent, conservative = (), None, None
    if check_points > 0:
        lams = np.linspace(start * lambda_cr, 1.2 * hi, int(check_points))
        sweep = suppression_sweep(rom, lams, v_max=v_max, yaw_deg=yaw_deg, ca=ca,
                                  weights=weights, design_lam=design_lam, **run_options)
        ok = np.asarray(sweep.suppressed)
        check = tuple(LambdaMaxCheck(float(a), bool(b), name)
                      for a, b, name in zip(lams, ok, outcome_name(sweep.outcome)))
        consistent = bool(np.all(ok[lams <= lo]) and not np.any(ok[lams >= hi]))
        first_fail = int(np.argmin(ok)) if not np.all(ok) else ok.size
        conservative = (min(lo, float(lams[first_fail - 1])) if first_fail > 0
                        else None)
    return LambdaMax(lo, hi, float(lambda_cr), lo / lambda_cr, design_lam is None,
                     design_lam, tuple(runs), check, consistent, conservative)


# --- λ_max on a sweep of switch-on states -----------------------------------------------------

#: Defaults of `robust_lambda_max`: switch-on states per λ, λ per batched sweep, and the ratio of
#: neighbouring sweep λ.
SWEEP_PHASES = 8
SWEEP_POINTS = 24
SWEEP_GROWTH = 1.05
#: λ a continuation sweep of `robust_lambda_max` runs past its first failure (the pass rate's
#: record above the boundary); the λ further up fail anyway and are the costliest runs (a run
#: blowing up stiffens as it grows).
SWEEP_PAST_FAILURE = 4


class SweepPoint(NamedTuple):
    """One λ of `robust_lambda_max`'s sweeps: the fraction of its switch-on runs suppressed, the
    worst controlled W/h over the panel (NaN if a run failed), the largest demanded peak V,
    each run's outcome name, and `rest_growth`: the largest real part (per unit τ) of the loop
    linearised about rest on the plant the runs used (`closed_loop_spectrum`; NaN where no
    stabilising LQR gain or Kalman gain exists). A λ with `rest_growth` ≥ 0 is not suppressed
    whatever its switch-on state; its runs are not made (outcomes `rest_unstable`, pass rate
    0, W/h and V NaN). `control_energy`: the largest of the runs' ∫ Σ_k V_k² dt (V² s, from
    switch-on to the end of the judged window: `ClosedLoopResponse.control_energy`; NaN if a
    run failed)."""

    lam: float
    pass_rate: float
    w_max_over_h_panel_controlled: float
    v_peak_demanded: float
    outcomes: tuple[str, ...]
    rest_growth: float = float("nan")
    control_energy: float = float("nan")


class LambdaMaxNotFound(ValueError):
    """`robust_lambda_max` found no λ_max (not suppressed at the first λ, suppressed up to the
    last sweep, or a plant that does not flutter there). `points`: every λ it tried, as in
    `RobustLambdaMax.points`, so that the runs made are not lost with the error."""

    def __init__(self, message: str, points: tuple = ()):
        super().__init__(message)
        self.points = tuple(points)


@dataclasses.dataclass(frozen=True)
class RobustLambdaMax:
    """λ_max judged at `phases` switch-on states per λ (`robust_lambda_max`): `lambda_max` the
    last λ below the first failure at which every run is suppressed, `lambda_fail` that first
    failure (at most `rtol` above), `lambda_cr`, `ratio`, and every λ tried (`points`, sorted):
    its pass rate and each run's outcome — a ragged boundary shows as pass rates between 0
    and 1 rather than being averaged away."""

    lambda_max: float
    lambda_fail: float
    lambda_cr: float
    ratio: float
    phases: int
    phase_offset: float
    redesigned: bool
    design_lam: float | None
    points: tuple[SweepPoint, ...]
    decay_ratio: float | None = DECAY_RATIO

    def to_dict(self) -> dict:
        """Plain (JSON-ready) fields; `points` as a list of dicts by field name."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["points"] = [p._asdict() for p in self.points]
        return out

    @classmethod
    def from_dict(cls, data: dict) -> RobustLambdaMax:
        """`to_dict`'s output (e.g. read back from JSON) as a `RobustLambdaMax`."""
        points = tuple(SweepPoint(**{**p, "outcomes": tuple(p["outcomes"])})
                       for p in data["points"])
        return cls(**{**data, "points": points})


def _decaying(r: ClosedLoopResponse, window, v_max, ratio) -> Array:
    """Whether a closed-loop run is returning to rest: over its final `window` (τ) the
    actuators are not saturated (the loop is the stable linear LQR + EKF one) and the
    amplitude at the output point is at most `ratio` × that of the window before."""
    final = r.ts >= r.ts[-1] - window
    before = (r.ts >= r.ts[-1] - 2 * window) & ~final
    a_end = jnp.max(jnp.where(final, jnp.abs(r.w), 0.0))
    a_before = jnp.max(jnp.where(before, jnp.abs(r.w), 0.0))
    demanded = jnp.max(jnp.where(final[:, None], jnp.abs(r.voltage_demanded), 0.0))
    return (demanded < v_max) & (a_end <= ratio * a_before)


@eqx.filter_jit
def _switch_on_sweep(rom, lams, active, design_lam, yaw_deg, ca, weights, v_max, phases,
                     offset, run_options, plant=None, batch=1):
    """Outcomes (m, phases), controlled W/h, demanded peaks and control energies of the closed
    loop switched on at `phases` states of the developed open loop (of `plant`, default
    `rom`), at every λ of `lams` where `active` (m,) is True (elsewhere the outputs are
    placeholders: outcome `not_stabilisable`, NaN).

    The λ are run `batch` at a time (a divisor of m, `_lambdas_per_batch`; `lax.map`), each
    batch's λ × `phases` runs as one vmapped solve; a batch with no active λ is skipped, and
    in a batch an inactive λ repeats an active one (a cheap run, where its own, e.g. unstable
    about rest, may be the batch's slowest). A vmapped adaptive solve steps every member until
    the slowest is done, and the runs of a sweep differ several times in steps (a run blowing
    up stiffens as it grows), so one batch charges every λ the steps of the worst; but a batch
    of small models is cheap per member, and there the solver loop's fixed cost per step
    dominates."""
    weights = ControlWeights(*weights)
    truth = rom if plant is None else plant
    options = dict(run_options)
    open_loop = options.pop("open_loop", LCOSettings())
    settle = options.pop("settle_periods", SETTLE_PERIODS)
    window = options.pop("window_periods", WINDOW_PERIODS)
    decay_ratio = options.pop("decay_ratio")

    def one(lam):
        gain, stabilisable = _gain_or_none(rom, lam if design_lam is None else design_lam,
                                           yaw_deg, ca, weights)
        developed, period, x_on = switch_on_points(truth, lam, yaw_deg, ca, open_loop, phases,
                                                   offset)

        def run(x):
            r = closed_loop(rom, gain, lam, yaw_deg, ca, v_max=v_max, weights=weights,
                            duration=(settle + window) * period, settle_window=window * period,
                            open_loop=open_loop, x_on=x, plant=plant, **options)
            r = _judged(r, window * period, v_max, decay_ratio)
            outcome = Outcome.where(stabilisable, _after_open_loop(developed.outcome, r.outcome),
                                    Outcome.not_stabilisable)
            panel = r.w_max_over_h_panel_controlled
            failed = is_failure(outcome)
            return (outcome, jnp.where(failed, jnp.nan, panel), r.v_peak_demanded,
                    jnp.where(failed, jnp.nan, r.control_energy(rom.omega0)))

        return jax.vmap(run)(x_on)

    def skipped(lam):
        nan = jnp.full(phases, jnp.nan)
        return jax.vmap(lambda _: Outcome.not_stabilisable)(nan), nan, nan, nan

    def block(args):
        lams, active = args
        lams = jnp.where(active, lams, lams[jnp.argmax(active)])
        return jax.lax.cond(jnp.any(active), jax.vmap(one), jax.vmap(skipped), lams)

    outcome, *values = jax.tree_util.tree_map(
        lambda x: x.reshape(lams.shape[0], *x.shape[2:]),
        jax.lax.map(block, (lams.reshape(-1, batch), active.reshape(-1, batch))))
    index = outcome_index(Outcome.not_stabilisable)
    return (jax.tree_util.tree_map(lambda i: jnp.where(active[:, None], i, index), outcome),
            *(jnp.where(active[:, None], v, jnp.nan) for v in values))


#: The state values (plant, estimate, covariance, per run) one vmapped batch of
#: `_switch_on_sweep` holds at most. Measured on 2 cores with two other jobs running
#: (`benchmarks/bench_judge.py`): the 2-AEM loop (24 values a run, 12 λ × 8) was 2.9× faster
#: in one batch than λ by λ; the 12-AEM controller on the 24-AEM plant (648 a run, 3 λ × 2)
#: 2.4× faster λ by λ.
JUDGE_BATCH_VALUES = 4096


def _lambdas_per_batch(rom: ReducedModel, plant: ReducedModel, m: int, phases: int) -> int:
    """The largest divisor of `m` (λ per sweep) whose batch of λ × `phases` runs holds at most
    `JUDGE_BATCH_VALUES` state values (at least 1)."""
    n, n_plant = rom.size, plant.size
    fit = JUDGE_BATCH_VALUES // (phases * (2 * n_plant + 2 * n + 4 * n * n))
    return max(b for b in range(1, m + 1) if m % b == 0 and b <= max(fit, 1))


def robust_lambda_max(rom: ReducedModel, lambda_cr: float, *, v_max: float,
                      yaw_deg: float = 0.0, ca: float = 0.0,
                      weights: ControlWeights = ControlWeights(),
                      design_lam: float | None = None, phases: int = SWEEP_PHASES,
                      phase_offset: float = 0.0, points: int = SWEEP_POINTS,
                      start: float = BRACKET_START, growth: float = SWEEP_GROWTH,
                      rtol: float = 5e-3, max_sweeps: int = 8,
                      decay_ratio: float | None = DECAY_RATIO,
                      plant: ReducedModel | None = None,
                      **run_options) -> RobustLambdaMax:
    """λ_max from sweeps, not from a bisection on one switch-on state (whose verdict near the
    boundary moves with the phase at which the controller is switched on).

    At every λ the controller is switched on at `phases` states of the developed open-loop
    motion (`switch_on_points`: phases over the LCO's last period, or instants over one period
    of the most unstable linear mode where the motion is not periodic; moved by `phase_offset`
    of their spacing) and each run is judged as in `suppression_run` but panel-wide (max |w|/h
    over the output grid < 0.01 in the final window) or, with `decay_ratio` (default
    `DECAY_RATIO`; None: the threshold alone), returning to rest (unsaturated over the final
    window, amplitude at most `decay_ratio` × the window before's); a λ counts as suppressed
    only if all are, and only if the loop linearised about rest on the plant is stable
    (`closed_loop_spectrum`): where it is not, the rest state cannot be held — a run may still
    look flat when the growing mode starts at zero, e.g. a y-antisymmetric truth-plant mode
    under a symmetric layout — and that λ's runs are not made but recorded `rest_unstable`.
    The sweep: `points` λ from `start` × λ_cr, each `growth` times the last, one vmapped
    solve of points × phases runs, continued from its end until a λ fails (at most
    `max_sweeps`; a continuation stops `SWEEP_PAST_FAILURE` λ past its first failure). λ_max
    is the last suppressed λ below the first failure; the pair is then refined by sweeps of
    the fewest λ between them (at most `points`; the same compiled solve) that space them
    within `rtol`, until they are within `rtol`. `run_options`: `samples`,
    `settle_periods`, `window_periods`, `open_loop` (`closed_loop`'s). `plant`: a truth
    plant the controller designed on `rom` acts on (`closed_loop`): the open-loop motion, the
    switch-on states and every verdict are its own.
    A `LambdaMaxNotFound` (a ValueError, carrying the λ tried) if the first λ fails, if every
    λ up to the last sweep is suppressed, or if the plant does not flutter at λ_max."""
    check_positive_integer("phases", phases)
    check_positive_integer("points", points)
    check_positive_integer("max_sweeps", max_sweeps)
    check_positive("lambda_cr", lambda_cr)
    check_positive("v_max", v_max)
    check_positive("rtol", rtol)
    if not growth > 1.0:
        raise ValueError(f"growth must exceed 1, got {growth!r}")
    if rom.actuation.shape[1] == 0:
        raise ValueError("the reduced model has no actuators: build it with actuator_coupling")
    if plant is not None:
        check_truth_plant(rom, plant)
    design = None if design_lam is None else jnp.asarray(float(design_lam))
    _check_decay_ratio(decay_ratio)
    options = tuple(sorted({**run_options, "decay_ratio": decay_ratio}.items()))
    tried: dict[float, SweepPoint] = {}
    truth = rom if plant is None else plant

    def sweep(lams):
        # At most `points` λ, padded to `points` with inactive ones: every sweep is the one
        # compiled solve, and a padded λ is not run.
        lams = [float(lam) for lam in lams]
        growth = [rest_growth(lam) for lam in lams]
        # A λ whose loop is unstable about rest is not run (NaN, no gain, is left to the runs,
        # which say `not_stabilisable`).
        unstable = [g >= 0.0 for g in growth]
        if not all(unstable):
            pad = points - len(lams)
            outcome, w, v, e = _switch_on_sweep(
                rom, jnp.asarray(lams + lams[-1:] * pad),
                jnp.asarray([not bad for bad in unstable] + [False] * pad), design,
                *_floats(yaw_deg, ca), _weights_fields(weights, rom.size), *_floats(v_max), phases,
                float(phase_offset), options, plant, batch=batch)
            names = np.asarray(outcome_name(outcome), dtype=object).reshape(points, phases)
            w, v, e = np.asarray(w), np.asarray(v), np.asarray(e)
        for k, lam in enumerate(lams):
            if unstable[k]:
                tried[float(lam)] = SweepPoint(float(lam), 0.0, float("nan"), float("nan"),
                                               ("rest_unstable",) * phases, growth[k],
                                               float("nan"))
                continue
            passed = names[k] == "suppressed"
            tried[float(lam)] = SweepPoint(float(lam), float(passed.mean()),
                                           float(np.max(w[k])), float(np.max(v[k])),
                                           tuple(names[k]), growth[k], float(np.max(e[k])))

    def rest_growth(lam):
        return float(_rest_growth(rom, truth,
                                  *_floats(lam, lam if design_lam is None else design_lam,
                                           yaw_deg, ca), _weights_fields(weights, rom.size)))

    def record():
        return tuple(tried[lam] for lam in sorted(tried))

    def bracket():
        lams = sorted(tried)
        fails = [lam for lam in lams if tried[lam].pass_rate < 1.0]
        if not fails:
            return lams[-1], None
        below = [lam for lam in lams if lam < fails[0]]
        return (below[-1] if below else None), fails[0]

    first = start * float(lambda_cr)
    batch = _lambdas_per_batch(rom, truth, points, phases)
    chunk = batch * -(-SWEEP_PAST_FAILURE // batch)  # whole batches, ≥ SWEEP_PAST_FAILURE λ
    for index in range(max_sweeps):
        lams = first * growth ** np.arange(points)
        if index == 0:
            sweep(lams)
        else:  # continued in chunks, up to SWEEP_PAST_FAILURE λ past its first failure
            for k in range(0, points, chunk):
                sweep(lams[k:k + chunk])
                failed = [j for j, lam in enumerate(lams[:k + chunk])
                          if tried[float(lam)].pass_rate < 1.0]
                if failed and min(k + chunk, points) - 1 - failed[0] >= SWEEP_PAST_FAILURE:
                    break
        lo, hi = bracket()
        if hi is not None:
            break
        first = lo * growth
    else:
        raise LambdaMaxNotFound(f"suppressed at every λ up to {max(tried):g} "
                                f"({max(tried) / lambda_cr:.3g} lambda_cr): raise max_sweeps",
                                record())
    if lo is None:
        point = tried[min(tried)]
        outcomes = collections.Counter(point.outcomes)
        raise LambdaMaxNotFound(
            f"not suppressed at every switch-on state even at {start:g} x lambda_cr = "
            f"{first:g} (outcomes there: "
            + ", ".join(f"{name} x {k}" for name, k in sorted(outcomes.items()))
            + f"; the loop linearised about rest grows at {point.rest_growth:.3g} per unit "
            "tau)", record())
    while hi - lo > rtol * lo:
        # The fewest λ that space the bracket geometrically within rtol (at most `points`).
        count = min(points, max(1, int(math.log(hi / lo) / math.log1p(rtol))))
        sweep(lo * (hi / lo) ** (np.arange(1, count + 1) / (count + 1)))
        lo, hi = bracket()
    if not bool(flutters(truth, lo, yaw_deg, ca)):
        raise LambdaMaxNotFound(f"the reduced model does not flutter at lambda_max = {lo:g} "
                                f"(the FE model's lambda_cr = {lambda_cr:g}): its basis misses "
                                "the flutter mode; choose a larger basis", record())
    return RobustLambdaMax(lo, hi, float(lambda_cr), lo / float(lambda_cr), phases,
                           float(phase_offset), design_lam is None,
                           None if design_lam is None else float(design_lam), record(),
                           decay_ratio)
