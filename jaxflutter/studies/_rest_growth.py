"""A layout designed by the truth loop's rest growth against the gain-norm layout it starts
from, both judged by the robust λ_max on the truth plant.

The controller (LQR + Kalman filter) is designed on the case's basis; the plant it acts on is
the patched panel in a larger basis (`plant_basis`). Where that loop is unstable about rest, no
switch-on state is suppressed, so a layout that moves the rest-stable limit up can raise
λ_max (`jaxflutter.refine.refine_by_rest_growth`). The design λ is just past the gain-norm
layout's rest-stable limit unless given. The search is linear, seconds a round; it judges each
swap and the robust λ_max each layout on its own bases (as a layout file is judged).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from .._checkpoint import load_json, save_json
from .._checks import check_positive_integer
from ..cases import Case
from ..control import (
    BRACKET_START,
    SWEEP_PHASES,
    TRUTH_PLANT_WEIGHTS,
    ControlWeights,
    LambdaMaxNotFound,
    RobustLambdaMax,
)
from ..design import DesignSpace, DesignWeights, OptimizeSettings, optimize_gains
from ..piezo import PatchLayout, layout_to_dict
from ..refine import RestGrowthRefinement, refine_by_rest_growth
from ..rom import modal_basis
from ._compare import layout_design_space
from ._lambda_max import RobustLambdaMaxStudy, _patched, robust_lambda_max_study, spillover_study
from ._pass_rate import (
    PASS_RATE_ABOVE,
    PassRateGains,
    PassRateStages,
    control_weights_from_dict,
    pass_rate_gains,
)
from ._patched import PatchedModel, patched_reduced_model

#: What `rest_growth_design` can tune the gains by (`gain_objective`).
GAIN_OBJECTIVES = ("rest-growth", "pass-rate")

#: λ/λ_cr at which the gain-norm layout's rest growth on the truth plant is scanned for the
#: default design λ: the first unstable one. From λ_max's first λ (`BRACKET_START`): the design
#: space needs a developed LCO to switch on from.
REST_SCAN = tuple(round(BRACKET_START + 0.1 * k, 1) for k in range(20))


@dataclasses.dataclass(frozen=True)
class RestGrowthGains:
    """What `rest_growth_gains` found: `weights` the tuned `ControlWeights` (the start's if no
    stage raised the limit), `start_limit` and `limit` the rest-stable limits (λ/λ_cr on
    `REST_SCAN`; None: unstable at the first) of the start's and the tuned weights, `stages`
    one dict per stage (its design λ/λ_cr, the weights it found, their limit and rest growth
    over `REST_SCAN`, its loss per Adam step, kept or not), `wall_s`."""

    weights: ControlWeights
    start_limit: float | None
    limit: float | None
    stages: list
    wall_s: float

    def to_dict(self) -> dict:
        return {"weights": dataclasses.asdict(self.weights), "start_limit": self.start_limit,
                "limit": self.limit, "stages": self.stages, "wall_s": self.wall_s}

    @classmethod
    def from_dict(cls, d: dict) -> RestGrowthGains:
        return cls(control_weights_from_dict(d["weights"]), d["start_limit"], d["limit"],
                   d["stages"], d["wall_s"])


def rest_growth_gains(case: Case, layout: PatchLayout | None = None, *, actuator: str = "pzt5a",
                      plant_basis: str = "aem:24",
                      weights: ControlWeights = TRUTH_PLANT_WEIGHTS, stages: int = 4,
                      steps: int = 20, learning_rate: float = 0.1,
                      patched: PatchedModel | None = None,
                      lambda_cr: float | None = None) -> RestGrowthGains:
    """Controller weights (c_R, per-mode weights, c_e; `jaxflutter.design.DesignWeights`) tuned
    at the fixed `layout` by the truth loop's rest growth, by continuation in λ: each stage
    runs `optimize_gains` (the rest growth alone, `steps` Adam steps at `learning_rate`) at the
    `REST_SCAN` λ just past the current weights' rest-stable limit on the plant `plant_basis`,
    from the current weights, and is kept if it raises the limit; the first that does not ends
    the search (at most `stages`). The gain counterpart of the swap search: where the rest
    state limits λ_max, a higher limit can raise it (`rest_growth_design(gain_stages=…)`
    judges that). No closed-loop run is made."""
    check_positive_integer("stages", stages)
    check_positive_integer("steps", steps)
    start_time = time.perf_counter()
    patched, lambda_cr = _patched(case, layout, actuator, patched, lambda_cr)
    yaw = float(case.yaw)
    plant = modal_basis(patched.model, plant_basis, yaw)

    def limit(w):
        scan = spillover_study(case, actuator=actuator, plants=(plant_basis,),
                               fractions=REST_SCAN, weights=w, patched=patched,
                               lambda_cr=lambda_cr)
        return scan.limit(plant_basis), [float(g) for g in scan.rest_growth[plant_basis]]

    start_limit, _ = limit(weights)
    best, best_limit = weights, start_limit
    current = DesignWeights.from_control_weights(weights, patched.rom.size)
    settings = OptimizeSettings(steps=steps, learning_rate=learning_rate, penalty=0.0,
                                cost_weight=0.0, residual_weight=0.0, rest_growth_weight=1.0)
    log = []
    for _ in range(stages):
        if best_limit == REST_SCAN[-1]:
            break
        fraction = (REST_SCAN[0] if best_limit is None
                    else REST_SCAN[REST_SCAN.index(best_limit) + 1])
        space, binary = layout_design_space(case, patched, [fraction * lambda_cr],
                                            reference=weights, plant_basis=plant)
        found = optimize_gains(space, binary.astype(float), settings, weights=current,
                               progress=False)
        tuned = found.weights.to_control_weights(weights)
        tuned_limit, growth = limit(tuned)
        kept = tuned_limit is not None and (best_limit is None or tuned_limit > best_limit)
        log.append({"design_fraction": fraction, "weights": dataclasses.asdict(tuned),
                    "limit": tuned_limit, "rest_growth": growth,
                    "loss": [h["loss"] for h in found.history], "stopped": found.stopped,
                    "kept": kept})
        if not kept:
            break
        best, best_limit, current = tuned, tuned_limit, found.weights
    return RestGrowthGains(best, start_limit, best_limit,
                           json.loads(json.dumps(log)), time.perf_counter() - start_time)


@dataclasses.dataclass(frozen=True)
class RestGrowthDesign:
    """What `rest_growth_design` found: `lambda_cr` (FE, the gain-norm layout on),
    `rest_stable_limit` the largest λ/λ_cr of `REST_SCAN`, from the first, at which the
    gain-norm layout's loop is stable about rest on the plant (None: not even at the first;
    not scanned when `fraction` was given), `design_lambda`, `space` the design space there
    (truth plant included), `refinement` the swap search, `gain_norm_layout` and
    `designed_layout`; `judged` per layout ("gain_norm", "designed"; with gains also
    "gain_norm_tuned", "designed_tuned": the layout with its tuned weights) its
    `RobustLambdaMaxStudy` on the plant, or the message of the `LambdaMaxNotFound` it raised
    (empty when not judged); `gains` per layout its `RestGrowthGains` or, by the pass rate,
    `PassRateStages` (empty without `gain_stages`); `wall_s` the seconds each stage took
    ("search", per judged layout, and "<layout>_gains"; a stage resumed from a checkpoint
    keeps its first run's)."""

    case: str
    plant_basis: str
    weights: ControlWeights
    lambda_cr: float
    rest_stable_limit: float | None
    design_lambda: float
    space: DesignSpace
    refinement: RestGrowthRefinement
    gain_norm_layout: PatchLayout
    designed_layout: PatchLayout
    judged: dict[str, RobustLambdaMaxStudy | str]
    inputs: dict
    wall_s: dict = dataclasses.field(default_factory=dict)
    gains: dict[str, RestGrowthGains | PassRateStages] = dataclasses.field(
        default_factory=dict)

    def to_dict(self) -> dict:
        judged = {}
        for name, study in self.judged.items():
            if isinstance(study, str):
                judged[name] = {"error": study}
                continue
            d = study.to_dict()
            best = next(p for p in study.record.points if p.lam == study.record.lambda_max)
            judged[name] = {**{k: d[k] for k in ("lambda_cr", "lambda_max", "ratio",
                                                  "lambda_fail")},
                            "v_peak_demanded_at_lambda_max": best.v_peak_demanded,
                            "control_energy_at_lambda_max": best.control_energy,
                            "switch_on_states": study.record.phases,
                            "points": d.get("points")}
        r = self.refinement
        before = np.asarray(self.gain_norm_layout.actuator_channel) >= 0
        after = np.asarray(self.designed_layout.actuator_channel) >= 0
        return {"case": self.case, "plant_basis": self.plant_basis,
                "weights": dataclasses.asdict(self.weights), "lambda_cr": self.lambda_cr,
                "rest_stable_limit": self.rest_stable_limit,
                "design_lambda": self.design_lambda,
                "rest_growth": {"gain_norm": r.start_growth, "designed": r.growth},
                "moved_elements": int(np.sum(before & ~after)),
                "history": r.history, "stopped": r.stopped,
                "gain_norm_layout": layout_to_dict(self.gain_norm_layout),
                "designed_layout": layout_to_dict(self.designed_layout),
                "judged": judged, "wall_s": self.wall_s, "inputs": self.inputs,
                "gains": {name: g.to_dict() for name, g in self.gains.items()}}


def rest_growth_design(case: Case, layout: PatchLayout | None = None, *,
                       actuator: str = "pzt5a", plant_basis: str = "aem:24",
                       weights: ControlWeights = TRUTH_PLANT_WEIGHTS,
                       fraction: float | None = None, rounds: int = 8, moves: int = 12,
                       own_bases: bool = True,
                       judge_phases: int | None = SWEEP_PHASES, gain_stages: int = 0,
                       gain_objective: str = "rest-growth",
                       checkpoint: str | Path | None = None) -> RestGrowthDesign:
    """Refine `layout` (default: the case's default layout for `actuator`) by swap moves that lower
    the rest growth of the loop of `weights` (default `TRUTH_PLANT_WEIGHTS`; designed on the
    case's basis) on the truth plant `plant_basis` of the patched panel, at `fraction` × λ_cr
    (default: the first λ/λ_cr of `REST_SCAN` at which the layout's loop is unstable about rest
    there); then judge both layouts by `robust_lambda_max_study` with `judge_phases` switch-on
    states on the plant (None: not judged). Mirror-symmetric moves where the case is. `rounds`,
    `moves`: the search's (`refine_by_rest_growth`); `own_bases`: each swap's growth with the
    controller's and the plant's bases recomputed on its own panel, as λ_max judges it (False:
    the start layout's bases, cheaper and biased for layouts far from it). `gain_stages` > 0:
    the gains too (`rest_growth_gains`, at most that many stages), tuned on each layout, and
    both layouts judged with their tuned weights as well ("gain_norm_tuned": gains alone;
    "designed_tuned": layout and gains). `gain_objective` "pass-rate": the gains tuned instead
    by the truth plant's soft pass rate (`pass_rate_gains`), each stage at `PASS_RATE_ABOVE` ×
    the layout's judged λ_max with the weights before it, from them, and judged
    ("<layout>_tuned" the first stage, "<layout>_tuned_k" the k-th); the stages go on while
    the judged λ_max rises (needs `judge_phases`). With `checkpoint` (a JSON file), the
    search, the tuned gains and each judged layout are written as they finish and a rerun with
    the same inputs resumes after the last (a pass-rate descent also from its own file beside
    it, every step)."""
    if gain_objective not in GAIN_OBJECTIVES:
        raise ValueError(f"gain_objective must be one of {', '.join(GAIN_OBJECTIVES)}, got "
                         f"{gain_objective!r}")
    if gain_objective == "pass-rate" and gain_stages and judge_phases is None:
        raise ValueError("gain_objective pass-rate: its design λ is past each layout's judged "
                         "λ_max; give judge_phases")
    check_positive_integer("rounds", rounds)
    check_positive_integer("moves", moves)
    if gain_stages != 0:
        check_positive_integer("gain_stages", gain_stages)
    if judge_phases is not None and (isinstance(judge_phases, bool)
                                     or not isinstance(judge_phases, int) or judge_phases < 1):
        raise ValueError(f"judge_phases must be a positive integer or None, got "
                         f"{judge_phases!r}")
    if fraction is not None and not (np.isfinite(fraction) and fraction > 0):
        raise ValueError(f"fraction must be a positive number, got {fraction!r}")
    yaw = float(case.yaw)
    patched = patched_reduced_model(case, layout, actuator)
    inputs = {"case": case.inputs(), "actuator": actuator, "plant": plant_basis,
              "weights": dataclasses.asdict(weights), "fraction": fraction, "rounds": rounds,
              "moves": moves, "own_bases": own_bases, "judge_phases": judge_phases,
              "layout": layout_to_dict(patched.layout)}
    if gain_stages:  # a run without gains keeps the key it always had
        inputs["gain_stages"] = gain_stages
        if gain_objective != "rest-growth":  # so does one by the rest growth
            inputs["gain_objective"] = gain_objective
    key = json.dumps(inputs, sort_keys=True)
    path = None if checkpoint is None else Path(checkpoint)
    saved = (None if path is None else load_json(path, key, "design run", ("search",)))
    saved = saved or {"key": key, "search": None, "judged": {}}
    saved.setdefault("gains", {})

    def save():
        if path is not None:
            save_json(path, saved)

    space = None

    if saved["search"] is None:
        saved["search"], space = _search(case, patched, actuator, plant_basis, weights,
                                         fraction, rounds, moves, own_bases)
        save()
    found = saved["search"]
    lambda_cr, limit = found["lambda_cr"], found["rest_stable_limit"]
    design_lambda = found["design_lambda"]
    if space is None:  # resumed: the design space of the search, rebuilt
        space, _ = layout_design_space(case, patched, [design_lambda], reference=weights,
                                       plant_basis=modal_basis(patched.model, plant_basis, yaw))
    refinement = RestGrowthRefinement(np.asarray(found["binary"], dtype=bool),
                                      *(found[k] for k in ("growth", "start_growth", "history",
                                                           "stopped")))
    designed = space.layout(refinement.binary)
    judged, wall, tuned = {}, {"search": found["wall_s"]}, {}
    # Each layout's patched model and FE λ_cr, kept once a judge or a tuning has built them.
    models = {"gain_norm": patched, "designed": None}
    crs = {"gain_norm": lambda_cr, "designed": None}
    layouts = {"gain_norm": patched.layout, "designed": designed}

    def judge(name, on, w, known, known_cr):
        if name not in saved["judged"]:
            start = time.perf_counter()
            try:
                study = robust_lambda_max_study(
                    case, on, actuator=actuator, weights=w, phases=judge_phases,
                    patched=known, lambda_cr=known_cr, plant_basis=plant_basis)
                entry = {"record": study.record.to_dict(), "lambda_cr": study.lambda_cr}
                known = study.patched  # the judge built the designed panel: keep it
            except LambdaMaxNotFound as err:
                entry = {"error": str(err)}
            saved["judged"][name] = {**entry, "wall_s": time.perf_counter() - start}
            save()
        entry = saved["judged"][name]
        wall[name] = entry["wall_s"]
        if "error" in entry:
            judged[name] = entry["error"]
            return known, known_cr
        known = known if known is not None else patched_reduced_model(case, on, actuator)
        judged[name] = RobustLambdaMaxStudy(
            case.name, known, RobustLambdaMax.from_dict(entry["record"]), entry["lambda_cr"],
            w, case.inputs(), plant_basis)
        return known, entry["lambda_cr"]

    if judge_phases is not None:
        for name in ("gain_norm", "designed"):
            models[name], crs[name] = judge(name, layouts[name], weights, models[name],
                                            crs[name])

    def by_pass_rate(name):  # the stages of `gain_objective="pass-rate"` on layout `name`
        if isinstance(judged[name], str):
            return  # no λ_max to design past
        stages = saved["gains"].setdefault(name, [])
        best, best_max, maxima = weights, judged[name].lambda_max, []
        for k in range(gain_stages):
            if k == len(stages):
                models[name], crs[name] = _patched(case, layouts[name], actuator,
                                                   models[name], crs[name])
                descent = (None if path is None  # the descent resumes from its own file
                           else path.with_name(f"{path.name}.{name}_{k + 1}.descent"))
                stages.append(pass_rate_gains(
                    case, design_lambda=PASS_RATE_ABOVE * best_max, actuator=actuator,
                    plant_basis=plant_basis, weights=best, reference=weights,
                    patched=models[name], checkpoint=descent).to_dict())
                save()
            stage = PassRateGains.from_dict(stages[k])
            label = f"{name}_tuned" + ("" if k == 0 else f"_{k + 1}")
            models[name], crs[name] = judge(label, layouts[name], stage.weights, models[name],
                                            crs[name])
            found = None if isinstance(judged[label], str) else judged[label].lambda_max
            maxima.append(found)
            if found is None or found <= best_max:
                break
            best, best_max = stage.weights, found
        tuned[name] = PassRateStages(best, tuple(PassRateGains.from_dict(g)
                                                 for g in stages[:len(maxima)]), tuple(maxima))
        wall[f"{name}_gains"] = tuned[name].wall_s

    for name in ("gain_norm", "designed") if gain_stages else ():
        if gain_objective == "pass-rate":
            by_pass_rate(name)
            continue
        if name not in saved["gains"]:
            models[name], crs[name] = _patched(case, layouts[name], actuator, models[name],
                                               crs[name])
            saved["gains"][name] = rest_growth_gains(
                case, actuator=actuator, plant_basis=plant_basis, weights=weights,
                stages=gain_stages, patched=models[name], lambda_cr=crs[name]).to_dict()
            save()
        tuned[name] = RestGrowthGains.from_dict(saved["gains"][name])
        wall[f"{name}_gains"] = tuned[name].wall_s
        if judge_phases is not None:
            judge(f"{name}_tuned", layouts[name], tuned[name].weights, models[name], crs[name])
    return RestGrowthDesign(case.name, plant_basis, weights, lambda_cr, limit, design_lambda,
                            space, refinement, patched.layout, designed, judged, case.inputs(),
                            wall, tuned)


def _search(case, patched, actuator, plant_basis, weights, fraction, rounds, moves,
            own_bases) -> tuple[dict, DesignSpace]:
    """`rest_growth_design`'s search stage as plain data (a checkpoint's: λ_cr, the
    rest-stable limit, the design λ, the refinement's fields and its wall time) and the
    design space it searched."""
    start_time = time.perf_counter()
    yaw = float(case.yaw)
    lambda_cr = float(patched.lambda_cr(case))
    limit = None
    if fraction is None:
        scan = spillover_study(case, actuator=actuator, plants=(plant_basis,),
                               fractions=REST_SCAN, weights=weights, patched=patched,
                               lambda_cr=lambda_cr)
        limit = scan.limit(plant_basis)
        if limit == REST_SCAN[-1]:
            raise ValueError(f"fraction: the layout's loop is stable about rest on the plant up "
                             f"to {limit:g} lambda_cr; give the design fraction")
        fraction = REST_SCAN[0] if limit is None else REST_SCAN[REST_SCAN.index(limit) + 1]
    design_lambda = float(fraction) * lambda_cr
    space, start = layout_design_space(case, patched, [design_lambda], reference=weights,
                                       plant_basis=modal_basis(patched.model, plant_basis, yaw))
    def bases_of(model):
        return modal_basis(model, case.basis, yaw), modal_basis(model, plant_basis, yaw)

    refinement = refine_by_rest_growth(
        space, start, DesignWeights.from_control_weights(weights, patched.rom.size),
        rounds=rounds, moves=moves, symmetric=case.mirror_symmetric,
        bases_of=bases_of if own_bases else None, progress=False)
    return json.loads(json.dumps({
        "lambda_cr": lambda_cr, "rest_stable_limit": limit, "design_lambda": design_lambda,
        "binary": np.asarray(refinement.binary, dtype=bool).tolist(),
        "growth": refinement.growth, "start_growth": refinement.start_growth,
        "history": refinement.history, "stopped": refinement.stopped,
        "wall_s": time.perf_counter() - start_time})), space
