"""The λ_max study: the maximum flutter-free dynamic pressure of a patched case with control."""

from __future__ import annotations

import dataclasses

import numpy as np

from .._checks import check_positive, check_positive_integer
from ..cases import Case
from ..control import (
    SETTLE_PERIODS,
    SWEEP_PHASES,
    WINDOW_PERIODS,
    ControlWeights,
    LambdaMax,
    RobustLambdaMax,
    closed_loop_spectrum,
    controller_gain,
    lambda_max,
    robust_lambda_max,
)
from ..piezo import PatchLayout
from ._patched import PatchedModel, patched_reduced_model

#: Relative width of λ_max's bisection (`jaxflutter.control.lambda_max`).
BISECTION_RTOL = 5e-3


class _Figures:
    """λ_max and its ratio to λ_cr, from a λ_max study's `record`."""

    @property
    def lambda_max(self) -> float:
        return self.record.lambda_max

    @property
    def ratio(self) -> float:
        return self.record.ratio


@dataclasses.dataclass(frozen=True)
class LambdaMaxStudy(_Figures):
    """λ_max of the case named `case` with the patches of `patched`: `record` (the bracket,
    bisection and check runs, each with its outcome, `jaxflutter.control.LambdaMax`), `lambda_cr`
    (FE, patches on), `switch_on_phases`, `weights`, `settle_periods` (LCO periods after
    switch-on before the judged window) and the case's `inputs`."""

    case: str
    patched: PatchedModel
    record: LambdaMax
    lambda_cr: float
    switch_on_phases: int
    weights: ControlWeights
    inputs: dict
    settle_periods: float = SETTLE_PERIODS

    def to_dict(self) -> dict:
        r = self.record
        total = self.settle_periods + WINDOW_PERIODS
        return _summary(self, {"check": [run._asdict() for run in r.check],
                               "consistent": r.consistent,
                               "lambda_max_conservative": r.lambda_max_conservative},
                        f"W_max/h < 0.01 over the last {WINDOW_PERIODS:g} of {total:g} periods "
                        "of the developed LCO after switch-on",
                        {"switch_on_phases": self.switch_on_phases,
                         "settle_periods": self.settle_periods},
                        {"runs": [run._asdict() for run in r.runs]})


def _summary(study, before: dict, suppressed_if: str, choices: dict, after: dict) -> dict:
    """A λ_max study's plain fields: the case, λ_cr, λ_max and ratio, the record's own fields
    (`before`, `after` the choices), and the choices behind the figure."""
    r, layout, design = study.record, study.patched.layout, study.record.design_lam
    return {"case": study.case, "actuator": layout.material.name, "lambda_cr": study.lambda_cr,
            "lambda_max": r.lambda_max, "ratio": r.ratio, "lambda_fail": r.lambda_fail,
            **before,
            "choices": {"basis": study.inputs["basis"],
                        "controller": "redesigned at each lambda" if design is None
                        else f"fixed, designed at lambda {design:g}",
                        "v_max": float(layout.material.v_max), "suppressed_if": suppressed_if,
                        **choices, "area_fraction": layout.area_fraction,
                        "weights": dataclasses.asdict(study.weights),
                        "bisection_rtol": BISECTION_RTOL},
            **after, "inputs": study.inputs}


def lambda_max_study(case: Case, layout: PatchLayout | None = None, *, actuator: str = "pzt5a",
                     weights: ControlWeights = ControlWeights(), design_lam: float | None = None,
                     check_points: int = 0, switch_on_phases: int = 1,
                     patched: PatchedModel | None = None,
                     lambda_cr: float | None = None,
                     settle_periods: float = SETTLE_PERIODS) -> LambdaMaxStudy:
    """λ_cr with the patches of `layout` on (default: the case's, `patched_reduced_model`),
    λ_max and their ratio (`jaxflutter.control.lambda_max`): the controller redesigned at each
    λ, or fixed at `design_lam`; suppressed at a λ only if at every one of `switch_on_phases`
    switch-on phases of the developed LCO, judged over the `WINDOW_PERIODS` after
    `settle_periods` LCO periods from switch-on; checked by a vectorised sweep of
    `check_points` λ if > 0. `patched` and `lambda_cr` reuse what a caller already computed
    for this layout."""
    _check_design_lam(design_lam)
    if isinstance(check_points, bool) or not isinstance(check_points, int) or check_points < 0:
        raise ValueError(f"check_points must be a non-negative integer, got {check_points!r}")
    check_positive_integer("switch_on_phases", switch_on_phases)
    check_positive("settle_periods", settle_periods)
    patched, lambda_cr = _patched(case, layout, actuator, patched, lambda_cr)
    record = lambda_max(patched.rom, lambda_cr, v_max=float(patched.layout.material.v_max),
                        yaw_deg=float(case.yaw), ca=float(case.ca), weights=weights,
                        design_lam=design_lam, rtol=BISECTION_RTOL, check_points=check_points,
                        switch_on_phases=switch_on_phases, settle_periods=float(settle_periods))
    return LambdaMaxStudy(case.name, patched, record, float(lambda_cr), int(switch_on_phases),
                          weights, case.inputs(), float(settle_periods))


def _check_design_lam(design_lam) -> None:
    if design_lam is not None and not design_lam > 0:
        raise ValueError(f"design_lam must be positive, got {design_lam!r}")


def _patched(case, layout, actuator, patched, lambda_cr) -> tuple[PatchedModel, float]:
    """The patched reduced model and its FE λ_cr, unless the caller has them."""
    if patched is None:
        patched = patched_reduced_model(case, layout, actuator)
    return patched, float(patched.lambda_cr(case) if lambda_cr is None else lambda_cr)


@dataclasses.dataclass(frozen=True)
class RobustLambdaMaxStudy(_Figures):
    """λ_max of the case named `case` judged at K switch-on states per λ on sweeps
    (`jaxflutter.control.robust_lambda_max`): `record` (every λ tried with its pass rate and
    each run's outcome), `lambda_cr` (FE, patches on), `weights` and the case's `inputs`;
    `plant_basis` the basis of the truth plant the controller acted on (None: its own)."""

    case: str
    patched: PatchedModel
    record: RobustLambdaMax
    lambda_cr: float
    weights: ControlWeights
    inputs: dict
    plant_basis: str | None = None

    def to_dict(self) -> dict:
        ratio = self.record.decay_ratio
        rule = ("panel-wide W_max/h < 0.01 over the last 2 of 22 periods after switch-on"
                + ("" if ratio is None else f", or returning to rest there (unsaturated, "
                   f"amplitude <= {ratio:g} x the 2 periods before)")
                + ", at every one of the switch-on states")
        return _summary(self, {}, rule, {"switch_on_states": self.record.phases,
                                         "phase_offset": self.record.phase_offset,
                                         "decay_ratio": ratio,
                                         "plant": self.plant_basis or "the design model"},
                        {"points": self.record.to_dict()["points"]})


def robust_lambda_max_study(case: Case, layout: PatchLayout | None = None, *,
                            actuator: str = "pzt5a", weights: ControlWeights = ControlWeights(),
                            design_lam: float | None = None, phases: int = SWEEP_PHASES,
                            phase_offset: float = 0.0, patched: PatchedModel | None = None,
                            lambda_cr: float | None = None,
                            plant_basis: str | None = None) -> RobustLambdaMaxStudy:
    """λ_cr with the patches of `layout` on and λ_max judged at `phases` switch-on states per λ
    (`jaxflutter.control.robust_lambda_max`, refined to `BISECTION_RTOL`); otherwise as
    `lambda_max_study`. `plant_basis` (e.g. "nm:8x1,3"): the controller, designed on the case's
    basis as the paper does, acts on a truth plant, the patched panel in that basis."""
    _check_design_lam(design_lam)
    patched, lambda_cr = _patched(case, layout, actuator, patched, lambda_cr)
    plant = (None if plant_basis is None
             else patched.reduced_model(plant_basis, float(case.yaw)))
    record = robust_lambda_max(patched.rom, lambda_cr,
                               v_max=float(patched.layout.material.v_max),
                               yaw_deg=float(case.yaw), ca=float(case.ca), weights=weights,
                               design_lam=design_lam, phases=phases, phase_offset=phase_offset,
                               rtol=BISECTION_RTOL, plant=plant)
    return RobustLambdaMaxStudy(case.name, patched, record, lambda_cr, weights, case.inputs(),
                                plant_basis)


#: Truth plants of `spillover_study` (AEMs at the case's λ0 and yaw, on the patched panel).
SPILLOVER_PLANTS = ("aem:12", "aem:16", "aem:24")
#: λ/λ_cr at which `spillover_study` linearises the loop.
SPILLOVER_FRACTIONS = (0.5, 1.0, 1.1, 1.5, 2.0, 3.0)


@dataclasses.dataclass(frozen=True)
class SpilloverStudy:
    """The LQR + Kalman loop designed on the case's basis, linearised about rest
    (`jaxflutter.control.closed_loop_spectrum`), on the design model and on truth plants:
    `rest_growth[basis]` the largest real part (per unit τ) at each λ = fraction × `lambda_cr`
    (NaN where the design model has no stabilising LQR or Kalman gain); positive: no run can
    return to rest there. `rest_frequency[basis]`: |Im s| of that leading eigenvalue (rad per
    unit τ), beside `design_band`: the highest open-loop frequency of the design model at each
    λ — a leading eigenvalue far above it belongs to a mode the design model does not hold
    (spillover onto the truncated modes). `state_feedback_growth[basis]`: the same with the
    LQR gain fed the exact projection of the plant's state on the design basis (no filter;
    q_design = (Φ_Lᵀ M_b Φ_R)⁻¹ Φ_Lᵀ M_b Φ_plant q with the design basis's vectors): where it
    is positive the truncated model itself, not the estimator, limits the loop (the gain
    drives modes the design model does not hold, and they couple back). `basis` the design
    basis; `plants` the truth plants' bases."""

    case: str
    basis: str
    lambda_cr: float
    fractions: tuple[float, ...]
    plants: tuple[str, ...]
    rest_growth: dict
    weights: ControlWeights
    inputs: dict
    rest_frequency: dict = dataclasses.field(default_factory=dict)
    design_band: tuple[float, ...] = ()
    state_feedback_growth: dict = dataclasses.field(default_factory=dict)

    def limit(self, plant: str, state_feedback: bool = False) -> float | None:
        """The largest fraction, from the first, up to which the rest state is stable on
        `plant` (the basis, or the design `basis`), with the filter or (`state_feedback`)
        with the exact projected state; None if it is not stable at the first."""
        last = None
        growths = (self.state_feedback_growth if state_feedback else self.rest_growth)[plant]
        for fraction, growth in zip(self.fractions, growths):
            if not growth < 0:
                break
            last = fraction
        return last

    def to_dict(self) -> dict:
        return {"case": self.case, "basis": self.basis, "lambda_cr": self.lambda_cr,
                "fractions": list(self.fractions), "plants": list(self.plants),
                "rest_growth": {k: list(v) for k, v in self.rest_growth.items()},
                "rest_frequency": {k: list(v) for k, v in self.rest_frequency.items()},
                "design_band": list(self.design_band),
                "limits": {k: self.limit(k) for k in self.rest_growth},
                "state_feedback_growth": {k: list(v)
                                          for k, v in self.state_feedback_growth.items()},
                "state_feedback_limits": {k: self.limit(k, True)
                                          for k in self.state_feedback_growth},
                "weights": dataclasses.asdict(self.weights), "inputs": self.inputs}


def spillover_study(case: Case, layout: PatchLayout | None = None, *, actuator: str = "pzt5a",
                    plants: tuple[str, ...] = SPILLOVER_PLANTS,
                    fractions: tuple[float, ...] = SPILLOVER_FRACTIONS,
                    weights: ControlWeights = ControlWeights(),
                    patched: PatchedModel | None = None,
                    lambda_cr: float | None = None) -> SpilloverStudy:
    """Spillover of the controller designed on `case`'s basis (LQR at each λ, the steady
    Kalman gain): the growth rate of its loop linearised about rest on the design model and
    on truth plants in the bases `plants` of the same patched panel, with the filter and with
    exact state feedback (`SpilloverStudy`)."""
    if not fractions or any(not f > 0 for f in fractions):
        raise ValueError(f"fractions must be positive, got {fractions!r}")
    patched, lambda_cr = _patched(case, layout, actuator, patched, lambda_cr)
    yaw, ca = float(case.yaw), float(case.ca)
    truth = {basis: patched.reduced_model(basis, yaw) for basis in plants}
    growth = {key: [] for key in (case.basis, *plants)}
    frequency = {key: [] for key in growth}
    state_growth = {key: [] for key in growth}
    rom = patched.rom
    # The plant's state projected on the design coordinates (identity on the design model).
    design_of = {key: np.linalg.solve(
        np.asarray(patched.model.project("mass", rom.basis.left, rom.basis.right)),
        np.asarray(patched.model.project("mass", rom.basis.left, plant.basis.right)))
        for key, plant in truth.items()}
    design_of[case.basis] = np.eye(rom.size)
    band = []
    for fraction in fractions:
        lam = fraction * lambda_cr
        open_loop = np.linalg.eigvals(np.asarray(patched.rom.linear_state_matrix(lam, yaw, ca)))
        band.append(float(np.max(np.abs(open_loop.imag))))
        try:
            gain = controller_gain(rom, lam, yaw, ca, weights)
        except ValueError:  # no stabilising LQR gain on the design model
            gain = None
        for key in growth:
            plant = truth.get(key, rom)
            s = complex(np.nan, np.nan)
            if gain is not None:
                try:
                    s = complex(closed_loop_spectrum(rom, gain, lam, yaw, ca, weights=weights,
                                                     plant=truth.get(key))[0])
                except ValueError:  # no stabilising Kalman gain on the design model
                    pass
            growth[key].append(s.real)
            frequency[key].append(abs(s.imag))
            state_growth[key].append(float("nan") if gain is None else _state_feedback_growth(
                plant, np.asarray(gain), design_of[key], lam, yaw, ca))
    return SpilloverStudy(case.name, case.basis, float(lambda_cr), tuple(map(float, fractions)),
                          tuple(plants), growth, weights, case.inputs(), frequency, tuple(band),
                          state_growth)


def _state_feedback_growth(plant, gain, design_of, lam, yaw, ca) -> float:
    """max Re eig(A_p − B_p K diag(T, T)) with T (n, m) the plant-to-design coordinates."""
    coordinates = np.kron(np.eye(2), design_of)
    loop = (np.asarray(plant.linear_state_matrix(lam, yaw, ca))
            - np.asarray(plant.input_matrix()) @ gain @ coordinates)
    return float(np.max(np.linalg.eigvals(loop).real))
