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

import numpy as np

from .._checks import check_positive_integer
from ..cases import Case
from ..control import BRACKET_START, SWEEP_PHASES, ControlWeights, LambdaMaxNotFound
from ..design import DesignSpace, DesignWeights
from ..piezo import PatchLayout, layout_to_dict
from ..refine import RestGrowthRefinement, refine_by_rest_growth
from ..rom import modal_basis
from ._compare import layout_design_space
from ._lambda_max import RobustLambdaMaxStudy, robust_lambda_max_study, spillover_study
from ._patched import patched_reduced_model

#: λ/λ_cr at which the gain-norm layout's rest growth on the truth plant is scanned for the
#: default design λ: the first unstable one. From λ_max's first λ (`BRACKET_START`): the design
#: space needs a developed LCO to switch on from.
REST_SCAN = tuple(round(BRACKET_START + 0.1 * k, 1) for k in range(20))


@dataclasses.dataclass(frozen=True)
class RestGrowthDesign:
    """What `rest_growth_design` found: `lambda_cr` (FE, the gain-norm layout on),
    `rest_stable_limit` the largest λ/λ_cr of `REST_SCAN`, from the first, at which the
    gain-norm layout's loop is stable about rest on the plant (None: not even at the first;
    not scanned when `fraction` was given), `design_lambda`, `space` the design space there
    (truth plant included), `refinement` the swap search, `gain_norm_layout` and
    `designed_layout`; `judged` per layout ("gain_norm", "designed")
    its `RobustLambdaMaxStudy` on the plant, or the message of the `LambdaMaxNotFound` it
    raised (empty when not judged)."""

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
                "judged": judged, "inputs": self.inputs}


def rest_growth_design(case: Case, layout: PatchLayout | None = None, *,
                       actuator: str = "pzt5a", plant_basis: str = "aem:24",
                       weights: ControlWeights = ControlWeights(),
                       fraction: float | None = None, rounds: int = 8, moves: int = 12,
                       own_bases: bool = True,
                       judge_phases: int | None = SWEEP_PHASES) -> RestGrowthDesign:
    """Refine `layout` (default: the case's default layout for `actuator`) by swap moves that
    lower the rest growth of the loop of `weights` (designed on the case's basis) on the truth
    plant `plant_basis` of the patched panel, at `fraction` × λ_cr (default: the first λ/λ_cr
    of `REST_SCAN` at which the layout's loop is unstable about rest there); then judge both
    layouts by `robust_lambda_max_study` with `judge_phases` switch-on states on the plant
    (None: not judged). Mirror-symmetric moves where the case is. `rounds`, `moves`: the
    search's (`refine_by_rest_growth`); `own_bases`: each swap's growth with the controller's
    and the plant's bases recomputed on its own panel, as λ_max judges it (False: the start
    layout's bases, cheaper and biased for layouts far from it)."""
    check_positive_integer("rounds", rounds)
    check_positive_integer("moves", moves)
    if judge_phases is not None and (isinstance(judge_phases, bool)
                                     or not isinstance(judge_phases, int) or judge_phases < 1):
        raise ValueError(f"judge_phases must be a positive integer or None, got "
                         f"{judge_phases!r}")
    if fraction is not None and not (np.isfinite(fraction) and fraction > 0):
        raise ValueError(f"fraction must be a positive number, got {fraction!r}")
    yaw = float(case.yaw)
    patched = patched_reduced_model(case, layout, actuator)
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
    designed = space.layout(refinement.binary)
    judged = {}
    if judge_phases is not None:
        for name, on, known in (("gain_norm", patched.layout, patched),
                                ("designed", designed, None)):
            try:
                judged[name] = robust_lambda_max_study(
                    case, on, actuator=actuator, weights=weights, phases=judge_phases,
                    patched=known, lambda_cr=lambda_cr if known is not None else None,
                    plant_basis=plant_basis)
            except LambdaMaxNotFound as err:
                judged[name] = str(err)
    return RestGrowthDesign(case.name, plant_basis, weights, lambda_cr, limit, design_lambda,
                            space, refinement, patched.layout, designed, judged, case.inputs())
