"""The robust λ_max over a grid of controller weights, with the effort it costs.

The LQR weights enter only as Q = c_Q diag(ω̂, ω̂), R = c_R I (`jaxflutter.control.lqr_weights`):
scaling both scales the Riccati solution and leaves the gain unchanged, so the LQR depends on
c_R / c_Q alone and a grid over c_Q repeats one over c_R (kept as an axis so that a user's
c_Q is recorded, not assumed). c_e and the R_e regularisation ε weight the Kalman filter.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from .._checkpoint import load_json, save_json
from ..cases import Case
from ..control import SWEEP_PHASES, ControlWeights, LambdaMaxNotFound
from ..piezo import PatchLayout, layout_to_dict
from ._lambda_max import robust_lambda_max_study
from ._patched import patched_reduced_model

#: The default grid of `weights_study`: c_R (V⁻² per unit state weight, at c_Q = 1) and c_e
#: two decades either side of the truth-plant studies' c_R = 100, c_e = 1e3.
WEIGHT_GRID = {"c_q": (1.0,), "c_r": (1.0, 1e2, 1e4), "c_e": (1e1, 1e3, 1e5)}


@dataclasses.dataclass(frozen=True)
class WeightsStudy:
    """`rows`, one per weight set of the grid (c_Q, c_R, c_e, ε; `r_e_regularisation`):
    `lambda_max`, `ratio` (λ_max/λ_cr) and `lambda_fail` of `robust_lambda_max_study` on the
    plant, and at λ_max the largest demanded peak voltage `v_peak_demanded` (V) and control
    energy `control_energy` (∫ Σ_k V_k² dt from switch-on to the end of the judged window,
    V² s) over its switch-on runs; `error` the message of a `LambdaMaxNotFound` (the other
    fields None). `lambda_cr` FE, patches on; `plant_basis` the truth plant (None: the design
    model); `phases` K switch-on states per λ."""

    case: str
    plant_basis: str | None
    phases: int
    lambda_cr: float
    rows: tuple[dict, ...]
    inputs: dict

    def best(self) -> dict | None:
        """The row with the largest λ_max (of equal λ_max, the lowest peak voltage); None if
        no row has one."""
        found = [r for r in self.rows if r["lambda_max"] is not None]
        if not found:
            return None
        return max(found, key=lambda r: (r["lambda_max"], -r["v_peak_demanded"]))

    def to_dict(self) -> dict:
        return json.loads(json.dumps({**dataclasses.asdict(self), "best": self.best()}))


def _row(weights: ControlWeights, case, actuator, patched, lambda_cr, phases, plant_basis
         ) -> dict:
    row = {"c_q": weights.c_q, "c_r": weights.c_r, "c_e": weights.c_e,
           "r_e_regularisation": weights.r_e_regularisation, "lambda_max": None, "ratio": None,
           "lambda_fail": None, "v_peak_demanded": None, "control_energy": None,
           "error": None}
    try:
        record = robust_lambda_max_study(case, actuator=actuator, weights=weights,
                                         phases=phases, patched=patched, lambda_cr=lambda_cr,
                                         plant_basis=plant_basis).record
    except LambdaMaxNotFound as err:
        return {**row, "error": str(err)}
    best = next(p for p in record.points if p.lam == record.lambda_max)
    return {**row, "lambda_max": record.lambda_max, "ratio": record.ratio,
            "lambda_fail": record.lambda_fail, "v_peak_demanded": best.v_peak_demanded,
            "control_energy": best.control_energy}


def weights_study(case: Case, layout: PatchLayout | None = None, *, actuator: str = "pzt5a",
                  c_q=WEIGHT_GRID["c_q"], c_r=WEIGHT_GRID["c_r"], c_e=WEIGHT_GRID["c_e"],
                  r_e_regularisation: float = 1.0, plant_basis: str | None = "aem:24",
                  phases: int = SWEEP_PHASES, checkpoint: str | Path | None = None,
                  progress: bool = True) -> WeightsStudy:
    """`robust_lambda_max_study` of `layout` (default: the case's default layout for
    `actuator`) with the controller designed on the case's basis, acting on the truth plant
    `plant_basis` of the patched panel, at every weight set of the grid `c_q` × `c_r` × `c_e`
    (sequences of positive numbers; `r_e_regularisation` ε fixed). With `checkpoint`, each
    weight set is written as it finishes and a rerun resumes."""
    grid = {}
    for name, values in (("c_q", c_q), ("c_r", c_r), ("c_e", c_e)):
        values = tuple(float(v) for v in np.atleast_1d(np.asarray(values, dtype=float)))
        if not values or not all(np.isfinite(v) and v > 0 for v in values):
            raise ValueError(f"{name}: give one or more positive numbers, got {values!r}")
        grid[name] = values
    sets = [ControlWeights(c_q=q, c_r=r, c_e=e, r_e_regularisation=r_e_regularisation)
            for q, r, e in itertools.product(grid["c_q"], grid["c_r"], grid["c_e"])]
    patched = patched_reduced_model(case, layout, actuator)
    lambda_cr = float(patched.lambda_cr(case))
    key = json.dumps({"case": case.inputs(), "actuator": actuator, "plant": plant_basis,
                      "phases": phases, "r_e_regularisation": r_e_regularisation,
                      "grid": grid, "layout": layout_to_dict(patched.layout)},
                     sort_keys=True)
    path = None if checkpoint is None else Path(checkpoint)
    saved = None if path is None else load_json(path, key, "weights study", ("rows",))
    rows = [] if saved is None else saved["rows"]
    for weights in tqdm(sets[len(rows):], desc="weights", unit="set", disable=not progress,
                        initial=len(rows), total=len(sets)):
        rows.append(_row(weights, case, actuator, patched, lambda_cr, phases, plant_basis))
        if path is not None:
            save_json(path, {"key": key, "rows": rows})
    return WeightsStudy(case.name, plant_basis, phases, lambda_cr, tuple(rows), case.inputs())
