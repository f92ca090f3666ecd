"""How well a candidate design objective ranks layouts by their robust λ_max: the machinery
(`objective_correlation`), the layouts it is measured over (`correlation_layouts`), the
candidates on a truth plant (`candidate_objectives`) and the whole study for a case and its
gain-norm layout (`layout_correlation_study`)."""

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
from .._checks import check_nonnegative, check_positive, check_positive_integer
from ..cases import Case
from ..control import (
    BRACKET_START,
    SWEEP_GROWTH,
    SWEEP_PHASES,
    SWEEP_POINTS,
    TRUTH_PLANT_WEIGHTS,
    ControlWeights,
    LambdaMaxNotFound,
    closed_loop_spectrum,
    controller_gain,
    robust_lambda_max,
    suppression_margin,
)
from ..design import DesignSpace, design_plant_model, design_reduced_model, soft_pass_rate
from ..piezo import PatchLayout
from ..rom import ReducedModel, critical_pressure, modal_basis
from ._compare import layout_design_space
from ._lambda_max import SPILLOVER_PLANTS
from ._pass_rate import PASS_RATE_ABOVE, PASS_RATE_PHASES
from ._patched import patched_reduced_model


@dataclasses.dataclass(frozen=True)
class ObjectiveCorrelation:
    """Per layout (lists over `layouts`, each the elements on): `lambda_cr` of its reduced
    model, `lambda_max` (`robust_lambda_max`; None where it was not found, `errors` says why),
    and each objective's value (`values[name]`); `rank_correlation[name]` Spearman's ρ of the
    values against λ_max over the layouts with one, `p_value[name]` its two-sided p;
    `lambda_cr_rank_correlation`, `lambda_cr_p_value` the same of λ_cr (for scale: what the
    patches' passive effect alone ranks)."""

    layouts: tuple[tuple[int, ...], ...]
    lambda_cr: tuple[float, ...]
    lambda_max: tuple[float | None, ...]
    errors: tuple[str | None, ...]
    values: dict
    rank_correlation: dict
    p_value: dict
    settings: dict
    lambda_cr_rank_correlation: float = float("nan")
    lambda_cr_p_value: float = float("nan")

    def to_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))


def objective_correlation(space: DesignSpace, densities,
                          objectives: Mapping[str, Callable[[ReducedModel, float,
                                                             ReducedModel | None], float]], *,
                          phases: int = SWEEP_PHASES, points: int = SWEEP_POINTS,
                          growth: float = SWEEP_GROWTH, rtol: float = 5e-3,
                          models: Callable[[np.ndarray], tuple[ReducedModel,
                                                               ReducedModel | None,
                                                               float]] | None = None,
                          judged: Mapping[int, float] | None = None,
                          checkpoint: str | Path | None = None,
                          progress: bool = True) -> ObjectiveCorrelation:
    """Rank correlation of candidate objectives with the robust λ_max over layouts (0/1
    densities (B, nelem) of `space`): each layout's reduced model on the space's basis, its
    λ_cr, every `objectives[name](rom, lambda_cr, plant)` (a float; larger should mean a larger
    λ_max — a negative ρ says the opposite; NaN where it has no value, and then that layout
    is left out of that objective's ρ) and `robust_lambda_max` with the space's reference
    weights, V_max, first yaw and C_a (`phases`, `points`, `growth`, `rtol` as there). Where the
    space has a truth plant (`DesignSpace.plant_basis`), `plant` is the layout's
    (`design_plant_model`) and λ_max is judged on it; elsewhere `plant` is None. `models`:
    instead of those fixed-basis projections, a function of a layout's 0/1 densities that
    returns its (rom, plant or None, λ_cr), e.g. on the layout's own patched bases (a
    projection of another panel's modes can be unstable at λ = 0). A layout whose models
    cannot be built (a ValueError) is kept with its error, no λ_max and NaN values.
    `judged`: λ_max already judged, by layout index, with these settings and models (e.g. the
    reference layout's, judged first to set the candidates' λ): not judged again.
    With `checkpoint`, each layout is written as it finishes and a rerun resumes."""
    rho = np.atleast_2d(np.asarray(densities, dtype=float))
    names = sorted(objectives)
    yaw, ca = float(space.yaws[0]), float(space.ca)
    settings = {"phases": phases, "points": points, "growth": growth, "rtol": rtol,
                "objectives": names, "yaw": yaw, "ca": ca, "v_max": space.v_max,
                "plant_modes": (None if space.plant_basis is None
                                else int(space.plant_basis.right.shape[1])),
                "bases": "fixed" if models is None else "own"}
    key = json.dumps({**settings, "layouts": rho.tolist()}, sort_keys=True)
    path = None if checkpoint is None else Path(checkpoint)
    saved = None if path is None else load_json(path, key, "objective correlation", ("rows",))
    rows = [] if saved is None else saved["rows"]
    if models is None:
        build = jax.jit(lambda d: design_reduced_model(space, d))
        build_plant = (None if space.plant_basis is None
                       else jax.jit(lambda d: design_plant_model(space, d)))

        def models(density):
            rom = build(jnp.asarray(density))
            plant = None if build_plant is None else build_plant(jnp.asarray(density))
            return rom, plant, float(critical_pressure(rom, yaw, ca))

    judged = {} if judged is None else dict(judged)
    for index, density in tqdm(enumerate(rho[len(rows):], start=len(rows)),
                               desc="objective correlation", unit="layout",
                               disable=not progress, initial=len(rows), total=len(rho)):
        try:
            rom, plant, lambda_cr = models(density)
        except ValueError as err:  # e.g. a projected model unstable at λ = 0
            row = {"lambda_cr": float("nan"), "error": str(err), "lambda_max": None,
                   "values": {n: float("nan") for n in names}}
        else:
            row = {"lambda_cr": float(lambda_cr), "error": None,
                   "values": {n: float(objectives[n](rom, lambda_cr, plant)) for n in names}}
            try:
                row["lambda_max"] = judged[index] if index in judged else robust_lambda_max(
                    rom, lambda_cr, v_max=space.v_max, yaw_deg=yaw, ca=ca,
                    weights=space.reference, phases=phases, points=points, growth=growth,
                    rtol=rtol, plant=plant).lambda_max
            except LambdaMaxNotFound as err:
                row["lambda_max"], row["error"] = None, str(err)
        rows.append(row)
        if path is not None:
            save_json(path, {"key": key, "rows": rows})
    found = [k for k, r in enumerate(rows) if r["lambda_max"] is not None]
    correlation, p_value = {}, {}
    for n in names:
        ranked = [k for k in found if np.isfinite(rows[k]["values"][n])]
        correlation[n], p_value[n] = _spearman([rows[k]["values"][n] for k in ranked],
                                               [rows[k]["lambda_max"] for k in ranked])
    lambda_cr_correlation = _spearman([rows[k]["lambda_cr"] for k in found],
                                      [rows[k]["lambda_max"] for k in found])
    return ObjectiveCorrelation(
        tuple(tuple(np.flatnonzero(d > 0.5).tolist()) for d in rho),
        tuple(r["lambda_cr"] for r in rows), tuple(r["lambda_max"] for r in rows),
        tuple(r["error"] for r in rows), {n: [r["values"][n] for r in rows] for n in names},
        correlation, p_value, settings, *lambda_cr_correlation)


def _spearman(values, lambda_max) -> tuple[float, float]:
    """Spearman's ρ and its two-sided p; NaN for fewer than 3 pairs."""
    if len(values) < 3:
        return float("nan"), float("nan")
    result = spearmanr(values, lambda_max)
    return float(result.statistic), float(result.pvalue)


def correlation_layouts(space: DesignSpace, reference, *, random: int = 15,
                        perturbed: int = 15, max_swaps: int = 3, seed: int = 0) -> np.ndarray:
    """0/1 densities (1 + `random` + `perturbed`, nelem) over `space`'s candidates, all at
    the area and channel counts of `reference` (nelem,) 0/1: `reference` first; then
    `random` layouts, each channel's count of elements drawn at random among that channel's
    candidates; then `perturbed` ones, `reference` with k = 1, 2, …, `max_swaps` (cycling) of
    its elements each swapped for a candidate of the same channel that it lacks (NumPy
    generator of `seed`)."""
    check_nonnegative("random", random)
    check_nonnegative("perturbed", perturbed)
    check_positive_integer("max_swaps", max_swaps)
    ref = np.asarray(reference, dtype=float)
    channel = np.asarray(space.actuator_channel)
    if ref.shape != channel.shape or not np.all((ref == 0) | (ref == 1)):
        raise ValueError(f"reference must be 0/1 of shape {channel.shape}")
    if np.any((ref > 0) & (channel < 0)):
        raise ValueError("reference: an element is not an actuator candidate of the space")
    rng = np.random.default_rng(seed)
    layouts = [ref]
    for _ in range(random):
        d = np.zeros_like(ref)
        for c in range(space.n_actuators):
            count = int(np.sum((ref > 0) & (channel == c)))
            d[rng.choice(np.flatnonzero(channel == c), count, replace=False)] = 1.0
        layouts.append(d)
    chosen = np.flatnonzero(ref > 0)
    for k in range(perturbed):
        d = ref.copy()
        for e in rng.choice(chosen, min(k % max_swaps + 1, chosen.size), replace=False):
            free = np.flatnonzero((channel == channel[e]) & (ref == 0))
            if free.size:  # a channel whose candidates are all chosen keeps its element
                d[e], d[rng.choice(free)] = 0.0, 1.0
        layouts.append(d)
    return np.stack(layouts)


def candidate_objectives(lam: float, *, v_max: float, yaw_deg: float = 0.0, ca: float = 0.0,
                         weights: ControlWeights = TRUTH_PLANT_WEIGHTS,
                         phases: int = PASS_RATE_PHASES) -> dict:
    """The candidate design objectives at the design λ `lam`, as `objective_correlation`
    takes them (larger should mean a larger λ_max), for a space with a truth plant:

    - `soft_pass_rate`: `jaxflutter.design.soft_pass_rate` of `phases` switch-on states on the
      plant (the pass-rate descents' objective);
    - `rest_margin`: minus the rest growth, the largest real part of the LQR + Kalman loop
      linearised about rest on the plant (`closed_loop_spectrum`; the rest-growth designs'
      objective);
    - `suppression_margin`: the Riccati level-set margin of the design model's LQR loop
      (`jaxflutter.control.suppression_margin`; phase-free).

    Each with the controller `weights`; NaN where the loop has no stabilising gain."""
    check_positive("lam", lam)

    def soft(rom, lambda_cr, plant):
        return soft_pass_rate(rom, lam, yaw_deg, ca, v_max=v_max, weights=weights,
                              phases=phases, plant=plant).rate

    def rest(rom, lambda_cr, plant):
        try:
            gain = controller_gain(rom, lam, yaw_deg, ca, weights)
            return -float(closed_loop_spectrum(rom, gain, lam, yaw_deg, ca, weights=weights,
                                               plant=plant)[0].real)
        except ValueError:  # no stabilising LQR or Kalman gain
            return float("nan")

    def margin(rom, lambda_cr, plant):
        return float(suppression_margin(rom, lam, yaw_deg, ca, v_max=v_max,
                                        weights=weights).margin)

    return {"soft_pass_rate": soft, "rest_margin": rest, "suppression_margin": margin}


@dataclasses.dataclass(frozen=True)
class LayoutCorrelation:
    """`layout_correlation_study`: the `reference_lambda_max` of the reference layout (its
    first layout's), the `design_lambda` the candidates are evaluated at, the truth
    `plant_basis`, and the `correlation` over the layouts."""

    reference_lambda_max: float
    design_lambda: float
    plant_basis: str
    correlation: ObjectiveCorrelation

    def to_dict(self) -> dict:
        return {"reference_lambda_max": self.reference_lambda_max,
                "design_lambda": self.design_lambda, "plant_basis": self.plant_basis,
                "correlation": self.correlation.to_dict()}


def layout_correlation_study(case: Case, layout: PatchLayout, *,
                             plant_basis: str = SPILLOVER_PLANTS[0],
                             weights: ControlWeights = TRUTH_PLANT_WEIGHTS,
                             random: int = 15, perturbed: int = 15, max_swaps: int = 3,
                             above: float = PASS_RATE_ABOVE, phases: int = SWEEP_PHASES,
                             seed: int = 0, checkpoint: str | Path | None = None,
                             progress: bool = True) -> LayoutCorrelation:
    """How well each candidate objective ranks one case's layouts: the layouts of
    `correlation_layouts` (`layout`'s own first) over the design space around `layout`
    (`layout_design_space`: its candidates, channels, sensors and V_max), each on its own
    patched panel — the case's
    basis for the controller, `plant_basis` for the truth plant, its FE λ_cr — judged by the
    robust λ_max on that plant with `weights` and `phases` switch-on states, and the
    `candidate_objectives` at `above` × the reference layout's λ_max.
    With `checkpoint`, the reference's judge (`<stem>_reference.json` beside it) and each
    layout are written as they finish and a rerun resumes."""
    check_positive("above", above)
    patched = patched_reduced_model(case, layout)
    yaw = float(case.yaw)
    plant = modal_basis(patched.model, plant_basis, yaw)
    lambda_cr = patched.lambda_cr(case)
    space, reference = layout_design_space(case, patched, [BRACKET_START * lambda_cr],
                                           plant_basis=plant, reference=weights)
    path = None if checkpoint is None else Path(checkpoint)

    def own_bases(density):
        """The layout's own patched panel: the case's basis and the plant's, and its FE λ_cr
        (how the control study judges a layout)."""
        own = patched_reduced_model(case, space.layout(np.asarray(density) > 0.5))
        return own.rom, own.reduced_model(plant_basis, yaw), own.lambda_cr(case)

    judged = objective_correlation(
        space, reference[None].astype(float), {}, phases=phases, models=own_bases,
        progress=False,
        checkpoint=None if path is None else path.with_name(f"{path.stem}_reference.json"))
    if judged.lambda_max[0] is None:
        raise LambdaMaxNotFound(f"the reference layout has no robust λ_max on {plant_basis}: "
                                f"{judged.errors[0]}")
    design_lambda = above * judged.lambda_max[0]
    objectives = candidate_objectives(design_lambda, v_max=space.v_max, yaw_deg=yaw,
                                      ca=float(case.ca), weights=weights)
    layouts = correlation_layouts(space, reference, random=random, perturbed=perturbed,
                                  max_swaps=max_swaps, seed=seed)
    correlation = objective_correlation(space, layouts, objectives, phases=phases,
                                        models=own_bases, judged={0: judged.lambda_max[0]},
                                        checkpoint=path, progress=progress)
    return LayoutCorrelation(judged.lambda_max[0], design_lambda, plant_basis, correlation)
