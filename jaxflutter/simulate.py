"""Time integration of the reduced model: limit-cycle oscillations and their measures.

**Solver.** diffrax `Dopri8` (8th order, embedded 7th) with a PID step-size controller in the
max norm, rtol 1e-8, atol 1e-10 on the state (q̂, q̂') in τ = ω0 t. The LCO amplitude is a
property of the attractor, not of the phase, so these tolerances are tighter than the
amplitudes need (measured at λ = 800, 2 AEMs: W_max/h moves 1e-8 relative between rtol 1e-8 and
1e-10, 3e-7 at rtol 1e-6); an 8th-order method takes several times fewer steps than a
5th-order one at them. A batch of runs (`lco_batch`, `lco_sweep`) is one solve of the stacked
systems with shared steps, so every member takes as many steps as the most demanding one
(DESIGN.md).

**Measures** over the last window of the run (`LCOSettings.window`, in τ):

- `w_max_over_h`: max |w|/h at the first output point (default (0.75 a, 0.5 b));
  `w_max_over_h_panel`: max over a uniform grid on the whole panel (not half the peak-to-peak).
- `frequency_rad_s`: from the upward zero crossings of w at the output point.
- `participation` (eq. 23): max|q_r| / Σ_s max|q_s| over the window, a fraction.
- `outcome` (`jaxflutter.Outcome`): `flat` (the window's amplitude is below `flat_tolerance`),
  `lco` (the amplitude of the window's two halves agrees to `steady_rtol` and w crosses zero
  periodically), `not_periodic` (neither: a slow transient near λ_cr, or quasi-periodic/chaotic
  motion — run longer), or a failure: `diverged` (the state left `divergence_bound` or became
  non-finite), `max_steps_reached` (the solve stopped at `max_steps`: in a batch, every member
  that had not diverged by then), `solver_failed` (any other diffrax failure). Measures of a run
  that is not `lco` are not LCO results: the frequency is NaN for them, and all measures are NaN
  for a failure; `outcome_name` and the CLI report them as such.
"""

from __future__ import annotations

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Float

from ._checks import check_finite, check_finite_arrays, check_nonnegative, check_positive
from .outcome import Outcome, failure_error_if, outcome_from_diffrax, outcome_name
from .rom import ReducedModel


@dataclasses.dataclass(frozen=True)
class LCOSettings:
    """How an LCO run is made and judged (times in τ = ω0 t).

    `duration`: length of the run; `window`: the final stretch that is measured, sampled at
    `samples` points; `initial_deflection`: q̂ of mode 1 at τ = 0 (w/h ≈ this value, the modes'
    largest w being 1), the velocity is zero; `rtol`, `atol`, `max_steps`: the solver's;
    `closed_loop_rtol`, `closed_loop_atol`: the solver's after switch-on
    (`jaxflutter.control.closed_loop`), looser: its measure is a verdict at W/h < 0.01, not an
    LCO amplitude to 1e-8;
    `flat_tolerance`: W/h below which the panel counts as flat; `steady_rtol`: agreement of the
    two half-windows' amplitudes for a steady LCO; `divergence_bound`: max |q̂| beyond which the
    run is stopped as diverged.
    """

    duration: float = 60.0
    window: float = 6.0
    samples: int = 2048
    initial_deflection: float = 0.01
    rtol: float = 1e-8
    atol: float = 1e-10
    closed_loop_rtol: float = 1e-6
    closed_loop_atol: float = 1e-8
    max_steps: int = 200_000
    flat_tolerance: float = 1e-4
    steady_rtol: float = 2e-3
    divergence_bound: float = 1e3

    def __post_init__(self):
        for name in ("duration", "window", "rtol", "atol", "closed_loop_rtol",
                     "closed_loop_atol", "flat_tolerance", "steady_rtol", "divergence_bound",
                     "initial_deflection"):
            check_positive(name, getattr(self, name))
        if self.window > self.duration:
            raise ValueError(f"window ({self.window:g}) must not exceed duration "
                             f"({self.duration:g})")
        if int(self.samples) < 16 or int(self.max_steps) < 1:
            raise ValueError("samples must be at least 16 and max_steps positive")


class Trajectory(eqx.Module):
    """States at `ts` (τ): `q` (T, n) and `q_dot` (T, n) = dq̂/dτ; `success` whether the solve
    reached its end without leaving the divergence bound."""

    ts: Float[Array, " T"]
    q: Float[Array, "T n"]
    q_dot: Float[Array, "T n"]
    success: Array


class LCOResponse(eqx.Module):
    """Measures of one run (module docstring), with the measured window's trajectory.

    Scalars: `lam`, `yaw`, `w_max_over_h`, `w_max_over_h_panel`, `frequency_rad_s`, `outcome`
    (an `Outcome`); `participation` (n,); `window` the `Trajectory` of the last window, `w` (T,)
    w/h at the output point over it. Batched (`lco_batch`): a leading axis B on every field.
    """

    lam: Float[Array, ""]
    yaw: Float[Array, ""]
    w_max_over_h: Float[Array, ""]
    w_max_over_h_panel: Float[Array, ""]
    frequency_rad_s: Float[Array, ""]
    participation: Float[Array, " n"]
    outcome: Outcome
    window: Trajectory
    w: Float[Array, " T"]

    @property
    def outcome_name(self) -> str | list[str]:
        """`outcome_name(self.outcome)`: a str, or a list for a batch."""
        return outcome_name(self.outcome)

    @property
    def status_name(self) -> str | list[str]:
        """The same as `outcome_name` (the CLI's name for it)."""
        return outcome_name(self.outcome)


def _solve(rom: ReducedModel, x0: Float[Array, "B 2n"], ts: Float[Array, " T"], lams, yaws,
           ca, settings: LCOSettings):
    """One diffrax solve of the B stacked systems (vmapped vector field, shared steps).

    The step-size controller uses the max norm, so every member meets the tolerances. A member
    whose max |q̂| reaches the divergence bound is frozen there (its derivative set to zero), so
    it cannot stall the others. Returns the states at `ts` (T, B, 2n) (inf after the time where
    the solve stopped) and the solve's `diffrax.RESULTS`, shared by the members.
    """
    n = rom.size
    bound = settings.divergence_bound
    # Each member's linear matrices once, not at every stage of every step.
    # The cubic operator does not depend on the flight condition: one for all members.
    matrices = jax.vmap(rom.flight_matrices, in_axes=(0, 0, None),
                        out_axes=(0, 0, None))(lams, yaws, ca)
    field = jax.vmap(rom.derivative_at, in_axes=((0, 0, None), 0))

    def vector_field(t, x, matrices):
        alive = jnp.max(jnp.abs(x[:, :n]), axis=1) < bound
        return jnp.where(alive[:, None], field(matrices, x), 0.0)

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field), diffrax.Dopri8(), t0=0.0, t1=ts[-1], dt0=None,
        y0=x0, args=matrices, saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=settings.rtol, atol=settings.atol,
                                                  norm=optx.max_norm),
        max_steps=settings.max_steps, throw=False)
    return sol.ys, sol.result


def _member_failure(ys, result, bound, n) -> tuple[Array, Outcome]:
    """(T, 2n) states of one member and the solve's `result` → (failed, which failure): it
    failed unless it stayed finite and inside the bound in a successful solve; `diverged` where
    it reached the bound (where it is held, finite) or became non-finite in a successful solve,
    else the solve's own failure (`outcome_from_diffrax`)."""
    solved = result == diffrax.RESULTS.successful
    left = jnp.any(jnp.isfinite(ys[:, :n]) & (jnp.abs(ys[:, :n]) >= bound))
    blew_up = solved & ~jnp.all(jnp.isfinite(ys))
    failure = Outcome.where(left | blew_up, Outcome.diverged,
                            outcome_from_diffrax(result, Outcome.solver_failed))
    return left | blew_up | ~solved, failure


def simulate(rom: ReducedModel, x0: Float[Array, " 2n"], ts: Float[Array, " T"], lam,
             yaw_deg=0.0, ca=0.0, settings: LCOSettings = LCOSettings()) -> Trajectory:
    """Integrate the open-loop reduced model from state `x0` = (q̂, q̂') at τ = 0 and return the
    states at the increasing times `ts` (τ); `success` is False if the solver failed or max |q̂|
    reached `settings.divergence_bound` (the state is then held there). Compiled once per
    model shape, sample count and settings."""
    check_finite_arrays("rom", rom)
    return _simulate(rom, jnp.asarray(x0, dtype=float), jnp.asarray(ts, dtype=float),
                     *_floats(lam, yaw_deg, ca), settings)


def _floats(*values):
    """Numbers as float arrays: traced arguments of a compiled solve, so that a new λ, yaw or
    C_a reuses the compiled program (a Python float would be a static argument)."""
    return tuple(jnp.asarray(v, dtype=float) for v in values)


@eqx.filter_jit
def _simulate(rom, x0, ts, lam, yaw_deg, ca, settings):
    n = rom.size
    ys, result = _solve(rom, x0[None], ts, lam[None], yaw_deg[None], ca, settings)
    ys = ys[:, 0]
    failed, _ = _member_failure(ys, result, settings.divergence_bound, n)
    return Trajectory(ts, ys[:, :n], ys[:, n:], ~failed)


def lco_transient(rom: ReducedModel, lam, yaw_deg=0.0, ca=0.0,
                  settings: LCOSettings = LCOSettings(), samples: int = 8000) -> Trajectory:
    """The whole open-loop run that `lco_response` measures the end of (from
    `settings.initial_deflection` in mode 1), at `samples` times over [0, `settings.duration`]
    (τ): the history a figure shows."""
    x0 = jnp.zeros(2 * rom.size).at[0].set(settings.initial_deflection)
    return simulate(rom, x0, jnp.linspace(0.0, settings.duration, samples), lam, yaw_deg, ca,
                    settings)


def _zero_crossing_frequency(ts, w):
    """Mean angular frequency (per unit τ) from the upward zero crossings of w; NaN with fewer
    than two crossings."""
    up = (w[:-1] < 0) & (w[1:] >= 0)
    frac = w[:-1] / jnp.where(up, w[:-1] - w[1:], 1.0)
    t_cross = ts[:-1] + frac * (ts[1:] - ts[:-1])
    count = jnp.sum(up)
    first = jnp.min(jnp.where(up, t_cross, jnp.inf))
    last = jnp.max(jnp.where(up, t_cross, -jnp.inf))
    period = (last - first) / jnp.maximum(count - 1, 1)
    return jnp.where(count >= 2, 2 * jnp.pi / period, jnp.nan)


def _measure(rom: ReducedModel, ts, ys, result, lam, yaw, settings: LCOSettings) -> LCOResponse:
    """The measures of one member's window states `ys` (T, 2n)."""
    n = rom.size
    s = settings
    failed, failure = _member_failure(ys, result, s.divergence_bound, n)
    ys = jnp.where(failed, 0.0, ys)  # keep a diverged member's inf out of the maths
    q, q_dot = ys[:, :n], ys[:, n:]
    w = q @ rom.output[0]
    half = s.samples // 2
    amp_first, amp_second = jnp.max(jnp.abs(w[:half])), jnp.max(jnp.abs(w[half:]))
    amplitude = jnp.maximum(amp_first, amp_second)
    panel = jax.lax.map(lambda qt: jnp.max(jnp.abs(rom.panel_output @ qt)), q, batch_size=64)
    qmax = jnp.max(jnp.abs(q), axis=0)
    omega = _zero_crossing_frequency(ts, w)
    steady = jnp.abs(amp_second - amp_first) <= s.steady_rtol * amp_second
    settled = Outcome.where(
        jnp.max(jnp.abs(q)) < s.flat_tolerance, Outcome.flat,
        Outcome.where(steady & jnp.isfinite(omega), Outcome.lco, Outcome.not_periodic))
    outcome = Outcome.where(failed, failure, settled)
    nan = jnp.nan
    return LCOResponse(
        lam=lam, yaw=yaw,
        w_max_over_h=jnp.where(failed, nan, amplitude),
        w_max_over_h_panel=jnp.where(failed, nan, jnp.max(panel)),
        frequency_rad_s=jnp.where(outcome == Outcome.lco, omega * rom.omega0, nan),
        participation=jnp.where(failed, nan, qmax / jnp.maximum(jnp.sum(qmax), 1e-300)),
        outcome=outcome, window=Trajectory(ts, q, q_dot, ~failed), w=w)


def lco_batch(rom: ReducedModel, lams: Float[Array, " B"], yaws: Float[Array, " B"], ca=0.0,
              settings: LCOSettings = LCOSettings(), *, throw: bool = False) -> LCOResponse:
    """`lco_response` for B pairs (λ, yaw) at once: one solve of the stacked systems (a vmapped
    vector field with shared, max-norm-controlled steps — far cheaper on CPU than a vmapped
    solver, whose per-member step bookkeeping dominates for small models), then the measures
    vmapped over the members. Every field of the result gets a leading axis B. Compiled once
    per model shape, batch size and settings (λ, yaw and C_a are traced).
    `throw`: raise an `eqx.EquinoxRuntimeError` (a `RuntimeError`, also under jit) naming the
    outcome if any member failed (diverged, max_steps_reached, solver_failed); False (the
    default) returns every member's `outcome`."""
    check_finite_arrays("rom", rom)
    lams, yaws, ca = _floats(lams, yaws, ca)
    return _lco_batch(rom, lams, jnp.broadcast_to(yaws, lams.shape), ca, settings, throw)


@eqx.filter_jit
def _lco_batch(rom, lams, yaws, ca, settings, throw):
    n = rom.size
    s = settings
    ts = jnp.linspace(s.duration - s.window, s.duration, s.samples)
    x0 = jnp.zeros((lams.shape[0], 2 * n)).at[:, 0].set(s.initial_deflection)
    ys, result = _solve(rom, x0, ts, lams, yaws, ca, s)
    r = jax.vmap(_measure, in_axes=(None, None, 1, None, 0, 0, None))(
        rom, ts, ys, result, lams, yaws, s)
    return failure_error_if(r, r.outcome, "lco_batch") if throw else r


def lco_response(rom: ReducedModel, lam, yaw_deg=0.0, ca=0.0,
                 settings: LCOSettings = LCOSettings()) -> LCOResponse:
    """Run from a small deflection of mode 1 for `settings.duration` and measure the last window
    (module docstring). jit/grad friendly, compiled once per model shape and settings; for many
    λ use `lco_batch` or `jaxflutter.lco_sweep` rather than `vmap` of this function. Validate
    inputs with `check_lco_inputs` outside of traced code (`limit_cycle` does both)."""
    lam, yaw_deg = _floats(lam, yaw_deg)
    batch = lco_batch(rom, lam[None], yaw_deg[None], ca, settings)
    return jax.tree_util.tree_map(lambda v: v[0], batch)


def check_lco_inputs(lam, yaw_deg, ca) -> None:
    """One clear error for a bad λ, yaw or C_a (concrete values)."""
    check_nonnegative("lam", lam)
    check_finite("yaw", yaw_deg)
    check_nonnegative("ca", ca)


def limit_cycle(rom: ReducedModel, lam, yaw_deg=0.0, ca=0.0,
                settings: LCOSettings = LCOSettings()) -> LCOResponse:
    """`lco_response` with its inputs checked."""
    check_lco_inputs(lam, yaw_deg, ca)
    return lco_response(rom, lam, yaw_deg, ca, settings)
