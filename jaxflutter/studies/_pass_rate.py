"""Controller weights tuned by the truth plant's soft pass rate of the λ_max test, at a λ just
past the layout's robust λ_max.

Where a loop fails the λ_max test near λ_max because it suppresses too slowly inside the test's
horizon (`not_suppressed` runs, stable about rest, far from the voltage limit), neither the
rest growth nor the authority can see it. The soft pass rate (`jaxflutter.design.pass_score`
over K switch-on states) measures it directly: the λ_max rule's margin of each run through a
sigmoid, over the test's own horizon, on the plant the λ_max test judges.
"""

from __future__ import annotations

import dataclasses
import time

import jax.numpy as jnp
import numpy as np

from .._checks import check_positive, check_positive_integer
from ..cases import Case
from ..control import SETTLE_PERIODS, TRUTH_PLANT_WEIGHTS, WINDOW_PERIODS, ControlWeights
from ..design import (
    DesignSpace,
    DesignWeights,
    OptimizeSettings,
    descent_loss,
    design_plant_model,
    optimize_gains,
)
from ..piezo import PatchLayout
from ..rom import modal_basis
from ..simulate import lco_response
from ._compare import layout_design_space
from ._patched import PatchedModel, patched_reduced_model

#: The design λ of `rest_growth_design(gain_objective="pass-rate")` as a multiple of the judged
#: λ_max: just past it, where some of the K runs fail and the pass rate has a gradient; the
#: composite's gain-norm λ_max record (MFC, 12-AEM controller, 24-AEM plant, K = 8) has its
#: first failure 0.2 % above λ_max, and its soft pass rate at 1.022 × λ_max is 0.53 (K = 4).
PASS_RATE_ABOVE = 1.02

#: Switch-on states per design λ of the pass-rate descent (the judge uses `SWEEP_PHASES`).
PASS_RATE_PHASES = 4

#: Samples per LCO period of each run of the pass-rate descent (as `soft_pass_rate`'s).
SAMPLES_PER_PERIOD = 50


@dataclasses.dataclass(frozen=True)
class PassRateGains:
    """What `pass_rate_gains` found: `weights` the tuned `ControlWeights`, `start` the weights
    it started from, `design_lambda`, `phases` (K switch-on states), `duration` (τ) the
    horizon of each run (the λ_max test's: `SETTLE_PERIODS` + `WINDOW_PERIODS` periods of the
    plant's LCO at `design_lambda`), `start_rate` the soft pass rate of `start` (the descent's
    first loss, negated), `rate` that of `weights` (`jaxflutter.design.descent_loss`,
    negated: what the descent reached; `soft_pass_rate` on the plant gives the same), `loss`
    per Adam step, `stopped` (None, or why the descent ended early), `wall_s`."""

    weights: ControlWeights
    start: ControlWeights
    design_lambda: float
    phases: int
    duration: float
    start_rate: float
    rate: float
    loss: list
    stopped: str | None
    wall_s: float

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> PassRateGains:
        return cls(**{**d, "weights": control_weights_from_dict(d["weights"]),
                      "start": control_weights_from_dict(d["start"])})


def control_weights_from_dict(d: dict) -> ControlWeights:
    """`ControlWeights` from `dataclasses.asdict` of one, through JSON (lists for tuples)."""
    return ControlWeights(**{**d, "mode_weights": None if d.get("mode_weights") is None
                             else tuple(d["mode_weights"])})


def pass_rate_design_space(case: Case, patched: PatchedModel, design_lambda: float, *,
                           plant_basis: str = "aem:24",
                           weights: ControlWeights = TRUTH_PLANT_WEIGHTS,
                           phases: int = PASS_RATE_PHASES
                           ) -> tuple[DesignSpace, np.ndarray, float]:
    """The design space of `pass_rate_gains` (`layout_design_space` at `design_lambda` with
    the truth plant `plant_basis`, `phases` switch-on states, `weights` the reference), the
    layout's actuators (nelem,) bool, and the period (τ) of the plant's developed LCO there,
    which sets the λ_max test's horizon (`lambda_max_horizon`)."""
    plant = modal_basis(patched.model, plant_basis, float(case.yaw))
    space, binary = layout_design_space(case, patched, [design_lambda], reference=weights,
                                        plant_basis=plant, switch_on_phases=phases)
    rom = design_plant_model(space, jnp.asarray(binary, dtype=float))
    developed = lco_response(rom, design_lambda, float(case.yaw), float(case.ca))
    omega = float(developed.frequency_rad_s) / float(rom.omega0)
    if not (np.isfinite(omega) and omega > 0):
        raise ValueError(f"design_lambda: the open loop on the plant has no settled LCO at "
                         f"{design_lambda:g}; its period sets the λ_max test's horizon")
    return space, binary, 2 * np.pi / omega


def lambda_max_horizon(period: float) -> dict:
    """The λ_max test's horizon for an LCO of `period` (τ) as `OptimizeSettings` fields:
    `duration` `SETTLE_PERIODS` + `WINDOW_PERIODS` periods, `final_window` the last
    `WINDOW_PERIODS`, `SAMPLES_PER_PERIOD` samples a period."""
    return {"duration": (SETTLE_PERIODS + WINDOW_PERIODS) * period,
            "final_window": WINDOW_PERIODS * period,
            "samples": int(round(SAMPLES_PER_PERIOD * (SETTLE_PERIODS + WINDOW_PERIODS)))}


def pass_rate_gains(case: Case, layout: PatchLayout | None = None, *, design_lambda: float,
                    actuator: str = "pzt5a", plant_basis: str = "aem:24",
                    weights: ControlWeights = TRUTH_PLANT_WEIGHTS,
                    reference: ControlWeights | None = None,
                    phases: int = PASS_RATE_PHASES, steps: int = 6,
                    learning_rate: float = 0.1, patched: PatchedModel | None = None,
                    checkpoint=None) -> PassRateGains:
    """Controller weights (c_R, per-mode weights, c_e; `jaxflutter.design.DesignWeights`) at
    the fixed `layout` (default: the case's for `actuator`) that raise the truth plant's soft
    pass rate of the λ_max test at `design_lambda`: `optimize_gains` with the pass rate alone
    (`OptimizeSettings.pass_rate_weight`), `steps` Adam steps at `learning_rate` on the log
    weights from `weights`, the controller designed on the case's basis and acting on the
    plant `plant_basis` of the patched panel, switched on at `phases` states of the plant's
    developed LCO, each run the λ_max test's horizon. `checkpoint`: the descent's file (it
    resumes from it). `reference`: the design space's yardstick (`DesignSpace.reference`;
    default `weights`), whose ε and p0 the tuned weights keep; the pass rate does not depend on
    its c_R, c_e or mode weights, so the stages of one design give the same one and share one
    compiled descent. The tuned weights are not judged here: `rest_growth_design`
    (`gain_objective="pass-rate"`) judges them by the robust λ_max."""
    check_positive("design_lambda", design_lambda)
    check_positive_integer("phases", phases)
    check_positive_integer("steps", steps)
    check_positive("learning_rate", learning_rate)
    start_time = time.perf_counter()
    if patched is None:
        patched = patched_reduced_model(case, layout, actuator)
    reference = weights if reference is None else reference
    space, binary, period = pass_rate_design_space(case, patched, design_lambda,
                                                   plant_basis=plant_basis, weights=reference,
                                                   phases=phases)
    settings = OptimizeSettings(
        steps=steps, learning_rate=learning_rate, penalty=0.0, cost_weight=0.0,
        residual_weight=0.0, pass_rate_weight=1.0, **lambda_max_horizon(period))
    found = optimize_gains(space, binary.astype(float), settings,
                           weights=DesignWeights.from_control_weights(weights, patched.rom.size),
                           checkpoint=checkpoint, progress=False)
    rate = -descent_loss(space, binary.astype(float), found.weights, settings)
    loss = [h["loss"] for h in found.history]
    return PassRateGains(found.weights.to_control_weights(reference), weights,
                         float(design_lambda), phases, settings.duration,
                         -loss[0] if loss else float("nan"), rate, loss, found.stopped,
                         time.perf_counter() - start_time)


@dataclasses.dataclass(frozen=True)
class PassRateStages:
    """`rest_growth_design`'s pass-rate tuning of one layout (`gain_objective="pass-rate"`):
    `stages` each stage's `PassRateGains` (at `PASS_RATE_ABOVE` × the judged λ_max of the
    weights before it, from those weights), `lambda_max` each stage's judged robust λ_max
    (None: not found), `weights` those of the highest judged λ_max (the start's if no stage
    raised it; a stage that does not ends the tuning), `wall_s` the stages' descents."""

    weights: ControlWeights
    stages: tuple[PassRateGains, ...]
    lambda_max: tuple[float | None, ...]

    @property
    def wall_s(self) -> float:
        return float(sum(s.wall_s for s in self.stages))

    def to_dict(self) -> dict:
        return {"objective": "pass-rate", "weights": dataclasses.asdict(self.weights),
                "stages": [s.to_dict() for s in self.stages],
                "lambda_max": list(self.lambda_max), "wall_s": self.wall_s}
