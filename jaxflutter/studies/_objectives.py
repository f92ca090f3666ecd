"""How well a candidate design objective ranks layouts by their robust λ_max."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Mapping
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import spearmanr
from tqdm.auto import tqdm

from .._checkpoint import load_json, save_json
from ..control import (
    SWEEP_GROWTH,
    SWEEP_PHASES,
    SWEEP_POINTS,
    LambdaMaxNotFound,
    robust_lambda_max,
)
from ..design import DesignSpace, design_plant_model, design_reduced_model
from ..rom import ReducedModel, critical_pressure


@dataclasses.dataclass(frozen=True)
class ObjectiveCorrelation:
    """Per layout (lists over `layouts`, each the elements on): `lambda_cr` of its reduced
    model, `lambda_max` (`robust_lambda_max`; None where it was not found, `errors` says why),
    and each objective's value (`values[name]`); `rank_correlation[name]` Spearman's ρ of the
    values against λ_max over the layouts with one, `p_value[name]` its two-sided p."""

    layouts: tuple[tuple[int, ...], ...]
    lambda_cr: tuple[float, ...]
    lambda_max: tuple[float | None, ...]
    errors: tuple[str | None, ...]
    values: dict
    rank_correlation: dict
    p_value: dict
    settings: dict

    def to_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))


def objective_correlation(space: DesignSpace, densities,
                          objectives: Mapping[str, Callable[[ReducedModel, float,
                                                             ReducedModel | None], float]], *,
                          phases: int = SWEEP_PHASES, points: int = SWEEP_POINTS,
                          growth: float = SWEEP_GROWTH, rtol: float = 5e-3,
                          checkpoint: str | Path | None = None,
                          progress: bool = True) -> ObjectiveCorrelation:
    """Rank correlation of candidate objectives with the robust λ_max over layouts (0/1
    densities (B, nelem) of `space`): each layout's reduced model on the space's basis, its
    λ_cr, every `objectives[name](rom, lambda_cr, plant)` (a float; larger should mean a larger
    λ_max — a negative ρ says the opposite) and `robust_lambda_max` with the space's reference
    weights, V_max, first yaw and C_a (`phases`, `points`, `growth`, `rtol` as there). Where the
    space has a truth plant (`DesignSpace.plant_basis`), `plant` is the layout's
    (`design_plant_model`) and λ_max is judged on it; elsewhere `plant` is None.
    With `checkpoint`, each layout is written as it finishes and a rerun resumes."""
    rho = np.atleast_2d(np.asarray(densities, dtype=float))
    names = sorted(objectives)
    yaw, ca = float(space.yaws[0]), float(space.ca)
    settings = {"phases": phases, "points": points, "growth": growth, "rtol": rtol,
                "objectives": names, "yaw": yaw, "ca": ca, "v_max": space.v_max,
                "plant_modes": (None if space.plant_basis is None
                                else int(space.plant_basis.right.shape[1]))}
    key = json.dumps({**settings, "layouts": rho.tolist()}, sort_keys=True)
    path = None if checkpoint is None else Path(checkpoint)
    saved = None if path is None else load_json(path, key, "objective correlation", ("rows",))
    rows = [] if saved is None else saved["rows"]
    build = jax.jit(lambda d: design_reduced_model(space, d))
    build_plant = (None if space.plant_basis is None
                   else jax.jit(lambda d: design_plant_model(space, d)))
    for density in tqdm(rho[len(rows):], desc="objective correlation", unit="layout",
                        disable=not progress, initial=len(rows), total=len(rho)):
        rom = build(jnp.asarray(density))
        plant = None if build_plant is None else build_plant(jnp.asarray(density))
        lambda_cr = float(critical_pressure(rom, yaw, ca))
        row = {"lambda_cr": lambda_cr, "error": None,
               "values": {n: float(objectives[n](rom, lambda_cr, plant)) for n in names}}
        try:
            row["lambda_max"] = robust_lambda_max(
                rom, lambda_cr, v_max=space.v_max, yaw_deg=yaw, ca=ca, weights=space.reference,
                phases=phases, points=points, growth=growth, rtol=rtol, plant=plant).lambda_max
        except LambdaMaxNotFound as err:
            row["lambda_max"], row["error"] = None, str(err)
        rows.append(row)
        if path is not None:
            save_json(path, {"key": key, "rows": rows})
    found = [k for k, r in enumerate(rows) if r["lambda_max"] is not None]
    correlation, p_value = {}, {}
    for n in names:
        if len(found) < 3:
            correlation[n] = p_value[n] = float("nan")
            continue
        result = spearmanr([rows[k]["values"][n] for k in found],
                           [rows[k]["lambda_max"] for k in found])
        correlation[n], p_value[n] = float(result.statistic), float(result.pvalue)
    return ObjectiveCorrelation(
        tuple(tuple(np.flatnonzero(d > 0.5).tolist()) for d in rho),
        tuple(r["lambda_cr"] for r in rows), tuple(r["lambda_max"] for r in rows),
        tuple(r["error"] for r in rows), {n: [r["values"][n] for r in rows] for n in names},
        correlation, p_value, settings)
