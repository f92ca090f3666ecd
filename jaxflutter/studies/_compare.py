"""Gradient-designed actuator layouts against the gain-norm (NFCG/NKFEG) layout of a case.

Both layouts have the same area, sensors, channel count and V_max. The gain-norm layout comes
from `placement_study`; the design (`jaxflutter.design`) starts from it relaxed to densities,
optimises the actuator densities at fractions of its λ_max (beyond λ_max the saturated loop of
the starting layout diverges and the objective is undefined) and rounds them to a 0/1 layout;
an optional swap refinement (`jaxflutter.refine`) follows. Both layouts are then judged the
same way: λ_max with one switch-on and phase-robust, and one closed-loop run at the design λ.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._checks import check_nonnegative, check_positive_integer
from ..cases import Case
from ..control import (
    BRACKET_GROWTH,
    BRACKET_START,
    ROBUST_PHASES,
    SETTLE_PERIODS,
    WINDOW_PERIODS,
)
from ..design import (
    DesignSpace,
    OptimizationResult,
    OptimizeSettings,
    design_space,
    optimize_layout,
)
from ..piezo import layout_to_dict, patch_layout
from ..refine import RefineSettings, layout_margin, refine_layout
from ..rom import modal_basis
from ..simulate import lco_batch
from ._common import finite_or_none
from ._control import ControlStudy, control_study
from ._lambda_max import LambdaMaxStudy, lambda_max_study
from ._patched import PatchedModel, check_actuator, patched_reduced_model
from ._placement import PlacementStudy, placement_study

#: The design objectives `compare_layouts` offers (`design_settings`).
OBJECTIVES = ("cost", "log-energy")


def design_settings(rom, lams, yaw: float, ca: float, steps: int, objective: str = "cost",
                    ramp_continuation: bool = False) -> OptimizeSettings:
    """`OptimizeSettings` of an `objective`: "cost", the normalised LQR cost plus the residual
    RMS w/h over 2 τ; or "log-energy", the mean log energy over the λ_max rule's horizon,
    `SETTLE_PERIODS` + `WINDOW_PERIODS` periods of the open-loop LCO of `rom` (the longest
    among the design λ `lams`)."""
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    if objective == "cost":
        return OptimizeSettings(steps=steps, ramp_continuation=ramp_continuation)
    developed = lco_batch(rom, np.asarray(lams, dtype=float), np.full(len(lams), yaw), ca)
    omega = np.asarray(developed.frequency_rad_s) / float(rom.omega0)
    if not np.all(np.isfinite(omega) & (omega > 0)):
        raise ValueError("objective log-energy: the open loop has no settled LCO at a design "
                         f"lambda ({', '.join(f'{x:.1f}' for x in lams)}); its period sets the "
                         "horizon")
    period = float(np.max(2 * np.pi / omega))
    # A smaller step than the cost's: along the gradient the log energy leaves its
    # linearisation beyond |Δρ| ≈ 0.1, and Adam's first step moves every candidate density by
    # the learning rate.
    return OptimizeSettings(steps=steps, learning_rate=0.02,
                            ramp_continuation=ramp_continuation, cost_weight=0.0,
                            residual_weight=0.0, log_energy_weight=1.0,
                            duration=(SETTLE_PERIODS + WINDOW_PERIODS) * period,
                            final_window=WINDOW_PERIODS * period)


def refine_start(scores, maxima, reference: float) -> int:
    """Which start layout the refinement takes: the best (lowest) score at the test λ among
    those whose phase-robust λ_max (`maxima`, if given) is at least `reference` (the gain-norm
    layout's, so the refined layout is never below it); ties to the later one (the gain-norm
    layout comes last), so a start scoring no better than it is not taken."""
    scores = np.nan_to_num(np.asarray(scores, dtype=float), nan=np.inf)
    eligible = np.ones(len(scores), dtype=bool) if maxima is None else (
        np.asarray(maxima, dtype=float) >= reference)
    if not eligible.any():
        raise ValueError("refinement: no start layout reaches the reference lambda_max")
    best = np.min(scores[eligible])
    return int(np.flatnonzero(eligible & (scores == best))[-1])


@dataclasses.dataclass(frozen=True)
class LayoutComparison:
    """What `compare_layouts` found. Studies: `placement` (the gain-norm layout), `gain_norm`
    and `optimized` (λ_max, one switch-on), `gain_norm_robust` and `optimized_robust`
    (`ROBUST_PHASES` switch-on phases; None: the layout has none), `at_design` (the closed
    loop of each layout at the first design λ). Design: `space`, `descent` (the
    `OptimizationResult`), `binary` (nelem,) the 0/1 layout kept, `refine` the swap
    refinement's record (None without one), `settings`; `design_lambdas`; inputs `area`,
    `steps`, `actuation_ramp`, `objective`, `switch_on_phases`, `swap_rounds`."""

    case: str
    area: float
    steps: int
    placement: PlacementStudy
    gain_norm: LambdaMaxStudy
    optimized: LambdaMaxStudy
    gain_norm_robust: LambdaMaxStudy
    optimized_robust: LambdaMaxStudy
    at_design: dict[str, ControlStudy]
    space: DesignSpace
    descent: OptimizationResult
    binary: np.ndarray
    refine: dict | None
    settings: OptimizeSettings
    design_lambdas: tuple[float, ...]
    actuation_ramp: float
    objective: str
    switch_on_phases: int
    swap_rounds: int
    inputs: dict

    def to_dict(self) -> dict:
        at_design = {name: {k: d[k] for k in ("w_max_over_h_controlled", "v_peak",
                                             "v_peak_demanded", "control_energy", "status")}
                     for name, d in ((n, s.to_dict()) for n, s in self.at_design.items())}
        layout = layout_to_dict(self.optimized.patched.layout)
        return {
            "case": self.case, "actuator": self.placement.layout.material.name,
            "area": self.area, "steps": self.steps,
            "lambda_max_optimized": self.optimized.lambda_max,
            "lambda_max_gain_norm": self.gain_norm.lambda_max,
            "lambda_max_optimized_robust": self.optimized_robust.lambda_max,
            "lambda_max_gain_norm_robust": self.gain_norm_robust.lambda_max,
            "robust_phases": ROBUST_PHASES, "switch_on_phases": self.switch_on_phases,
            "lambda_cr_optimized": self.optimized.lambda_cr,
            "lambda_cr_gain_norm": self.gain_norm.lambda_cr,
            "design_lambda": self.design_lambdas[0], "design_lambdas": list(self.design_lambdas),
            "at_design_lambda": at_design,
            "lambda_max_runs": {k: getattr(self, k).to_dict()["runs"] for k in (
                "gain_norm", "optimized", "gain_norm_robust", "optimized_robust")},
            "actuator_elements": int(np.sum(
                np.asarray(self.gain_norm.patched.layout.actuator_channel) >= 0)),
            "channels": {"gain_norm": self.gain_norm.patched.layout.n_actuators,
                         "optimized": len(layout["actuators"])},  # may empty on rounding
            "sensor_elements": int(self.space.sensors.covered.sum()),
            "symmetric": self.placement.symmetric,
            "history": self.descent.history, "stopped": self.descent.stopped, "layout": layout,
            "gain_norm_layout": layout_to_dict(self.placement.layout),
            "settings": repr(self.settings), "actuation_ramp": self.actuation_ramp,
            "ramp_continuation": self.settings.ramp_continuation, "objective": self.objective,
            "swap_rounds": self.swap_rounds, "refine": self.refine, "inputs": self.inputs}


def layout_design_space(case: Case, patched: PatchedModel, lams, **kwargs
                        ) -> tuple[DesignSpace, np.ndarray]:
    """The design space around the layout of `patched` at the design λ `lams` and the case's
    yaw and C_a, and the layout's actuators (nelem,) bool: its sensors, material, fibre angle
    and embedding kept; every other element a candidate on the channel of the nearest
    actuator (so the layout keeps its channels exactly and a design has as many); the fixed
    basis `patched.rom.basis` (the layout's 0/1 densities give `patched.rom` itself).
    `kwargs` go to `jaxflutter.design.design_space` (e.g. `plant_basis`, `reference`)."""
    layout = patched.layout
    nx, ny = case.panel.mesh
    sensors = patch_layout((nx, ny), layout.material, [],
                           [[tuple(p) for p in g] for g in layout_to_dict(layout)["sensors"]],
                           float(layout.fibre_angle), embedded_depth=layout.embedded_depth)
    gain_norm_channel = np.asarray(layout.actuator_channel)
    act = gain_norm_channel >= 0
    e = np.arange(nx * ny)
    centres = np.stack([e % nx, e // nx], axis=1)
    nearest = np.argmin(np.linalg.norm(centres[:, None] - centres[act][None], axis=2), axis=1)
    channel = gain_norm_channel[act][nearest]
    channel[sensors.covered] = -1
    space = design_space(case.panel, patched.rom.basis, layout.material, channel, sensors,
                         lams, float(case.yaw), float(case.ca), initial_density=act.astype(float),
                         fibre_angle=float(layout.fibre_angle), **kwargs)
    return space, act


def compare_layouts(case: Case, actuator: str, area: float, steps: int, *,
                    settings: OptimizeSettings | None = None, optimizer=None,
                    actuation_ramp: float = 0.0, ramp_continuation: bool = False,
                    design_fractions: tuple[float, ...] = (0.9,), objective: str = "cost",
                    switch_on_phases: int = 1, swap_rounds: int = 0,
                    checkpoint: str | None = None, progress: bool = False) -> LayoutComparison:
    """Gradient-designed actuators against the NFCG/NKFEG layout of `case` for the fraction
    `area` of the panel (module docstring).

    **Arguments:**
    - `actuator`: "pzt5a" or "mfc"; `steps`: descent steps.
    - `settings`: the descent's `OptimizeSettings` (default: `design_settings(objective)`,
      with `ramp_continuation`); `optimizer`: an `optax.GradientTransformation` (default Adam
      at the settings' learning rate, `jaxflutter.design.optimize_layout`).
    - `actuation_ramp`: RAMP q of the actuation's density interpolation.
    - `design_fractions`: the design λ as fractions of the gain-norm λ_max (several: one layout
      for all, the objective their mean; the closed loops are compared at the first).
    - `switch_on_phases`: the objective averaged over that many switch-on phases of each design
      λ's LCO.
    - `swap_rounds` N > 0: then refine the 0/1 layout by up to N rounds of gradient-ranked swaps
      judged by the phase-robust λ_max test at `RefineSettings.lambda_growth` × the gain-norm
      layout's phase-robust λ_max, from whichever of the rounded descent layout and the
      gain-norm layout scores better there (`refine_start`); a swap is kept only if the
      phase-robust λ_max does not fall.
    - `checkpoint`: a file the descent writes every step and resumes from (the refinement
      writes `checkpoint + ".refine.json"`); None writes nothing. `progress`: progress bars.

    Mirror-symmetric layouts where the case is (`Case.mirror_symmetric`).
    """
    check_actuator(actuator)
    check_positive_integer("steps", steps)
    if not 0.0 < area < 1.0:
        raise ValueError(f"area must lie in (0, 1), got {area!r}")
    check_nonnegative("actuation_ramp", actuation_ramp)
    fractions = np.atleast_1d(np.asarray(design_fractions, dtype=float))
    if fractions.size == 0 or not np.all((fractions > 0) & np.isfinite(fractions)):
        raise ValueError(f"design_fractions must be positive numbers, got {design_fractions!r}")
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    check_positive_integer("switch_on_phases", switch_on_phases)
    if isinstance(swap_rounds, bool) or not isinstance(swap_rounds, int) or swap_rounds < 0:
        raise ValueError(f"swap_rounds must be a non-negative integer, got {swap_rounds!r}")
    symmetric = case.mirror_symmetric
    yaw, ca = float(case.yaw), float(case.ca)

    placed = placement_study(case, actuator, area, symmetric=symmetric)
    patched = patched_reduced_model(case, placed.layout)
    lambda_cr = patched.lambda_cr(case)
    gain_norm = lambda_max_study(case, patched=patched, lambda_cr=lambda_cr)
    lams = fractions * gain_norm.lambda_max
    lam = float(lams[0])
    if settings is None:
        settings = design_settings(patched.rom, lams, yaw, ca, steps, objective,
                                   ramp_continuation)
    space, act = layout_design_space(case, patched, lams, actuation_ramp=actuation_ramp,
                                     switch_on_phases=switch_on_phases)
    nx, ny = case.panel.mesh
    initial = np.where(space.candidates, 0.7 * act + 0.3 * act.sum() / space.candidates.sum(),
                       0.0)
    descent = optimize_layout(space, act.sum() / (nx * ny), settings, initial=initial,
                              symmetric=symmetric, checkpoint=checkpoint, progress=progress,
                              optimizer=optimizer)
    gain_norm_robust = lambda_max_study(case, patched=patched, lambda_cr=lambda_cr,
                                        switch_on_phases=ROBUST_PHASES)

    # Phase-robust λ_max studies by layout (None: it has none), each computed once: the
    # refinement asks for its starts and swaps, the final evaluation for the layout kept.
    known = {act.tobytes(): gain_norm_robust}

    def robust_study(binary) -> LambdaMaxStudy | None:
        key = np.asarray(binary, dtype=bool).tobytes()
        if key not in known:
            try:
                known[key] = lambda_max_study(case, space.layout(binary),
                                              switch_on_phases=ROBUST_PHASES)
            except ValueError:  # not suppressed at the first point, or nothing flutters
                known[key] = None
        return known[key]

    def robust_lambda_max(binary) -> float:
        study = robust_study(binary)
        return -np.inf if study is None else study.lambda_max

    binary, refined = descent.binary, None
    if swap_rounds:
        refined = _refine(case, space, {"descent": descent.binary, "gain_norm": act},
                          gain_norm_robust.lambda_max, lambda_cr, swap_rounds, symmetric,
                          None if checkpoint is None else f"{checkpoint}.refine.json",
                          progress, robust_lambda_max)
        binary = np.asarray(refined.pop("binary"))
    optimized_robust = robust_study(binary)
    if optimized_robust is None:  # its own λ_max run raises the error that says why
        optimized_robust = lambda_max_study(case, space.layout(binary),
                                            switch_on_phases=ROBUST_PHASES)
    optimized_patched = optimized_robust.patched
    optimized = lambda_max_study(case, patched=optimized_patched,
                                 lambda_cr=optimized_robust.lambda_cr)
    at_design = {"gain_norm": control_study(case, lam, patched=patched),
                 "optimized": control_study(case, lam, patched=optimized_patched)}
    return LayoutComparison(
        case.name, float(area), int(steps), placed, gain_norm, optimized, gain_norm_robust,
        optimized_robust, at_design, space, descent, np.asarray(binary, dtype=bool), refined,
        settings, tuple(float(x) for x in lams), float(actuation_ramp), objective,
        int(switch_on_phases), int(swap_rounds), case.inputs())


def _refine(case: Case, space, starts: dict, lambda_max_robust: float, lambda_cr: float,
            rounds: int, symmetric: bool, checkpoint, progress: bool,
            lambda_max_of=None) -> dict:
    """The swap refinement (`jaxflutter.refine`) from the better-scoring of the `starts`
    layouts at `lambda_growth` × `lambda_max_robust` among those whose `lambda_max_of` reaches
    `lambda_max_robust` (`refine_start`), guarded at λ_max's bracketing points below it (from
    `lambda_cr`: a layout failing at one of them has its λ_max there, whatever it does higher
    up), each layout judged on its own basis (the case's), a swap kept only if `lambda_max_of`
    (0/1 layout → its phase-robust λ_max) does not fall; a plain-data record."""

    def basis_of(model):
        return modal_basis(model, case.basis, float(case.yaw))

    settings = RefineSettings(rounds=rounds)
    lam = settings.lambda_growth * lambda_max_robust
    guards = BRACKET_START * lambda_cr * BRACKET_GROWTH ** np.arange(64)
    guards = guards[guards < lam].tolist()
    names = list(starts)
    scores = layout_margin(space, np.stack([starts[k] for k in names]).astype(float), lam,
                           settings.phases, settings.settings, basis_of).score
    maxima = (None if lambda_max_of is None
              else [float(lambda_max_of(starts[k])) for k in names])
    start = names[refine_start(scores, maxima, lambda_max_robust)]
    r = refine_layout(space, starts[start], lam, settings, symmetric=symmetric, guards=guards,
                      basis_of=basis_of, lambda_max_of=lambda_max_of, checkpoint=checkpoint,
                      progress=progress)
    return {"binary": r.binary.tolist(), "start": start, "lambda_test": lam, "guards": guards,
            "start_scores": {k: finite_or_none(v) for k, v in zip(names, scores)},
            "start_lambda_max": None if maxima is None else dict(zip(names, maxima)),
            "lambda": r.lam, "score": finite_or_none(r.score), "history": r.history,
            "stopped": r.stopped, "settings": repr(settings), "lambda_max": r.lambda_max,
            "changed_elements": int(np.sum(r.binary != starts[start]))}
