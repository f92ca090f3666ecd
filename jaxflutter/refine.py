"""Binary refinement of an actuator layout: swap moves ranked by the closed-loop gradient and
judged by the phase-robust λ_max test itself.

**Why.** The continuous descent of `jaxflutter.design` lowers its objective at the design λ,
and rounding to a 0/1 layout can lose that gain. Near λ_max the worst switch-on phase leaves a
controlled amplitude W_max/h of the order of the λ_max threshold over a wide band of λ, so the
controlled amplitude at a λ just above λ_max is a continuous measure of how far a layout is
from suppressing there; this search works on that measure and on 0/1 layouts only (nothing is
lost to rounding).

**What it does** (`refine_layout`). Each round, at the test λ:

1. the gradient g = ∂L/∂ρ of the log-energy objective (`jaxflutter.design`, smooth
   saturation, fixed steps) at the current layout, from its own developed LCO at
   `gradient_phases` switch-on phases, over the λ_max rule's `SETTLE_PERIODS` +
   `WINDOW_PERIODS` periods;
2. swap moves (one actuator element off, one free candidate on; whole mirror pairs for a
   symmetric layout; no voltage channel may empty) ranked by the first-order change
   g_on − g_off. A swap moves densities by 1, far outside the range where the linearisation
   holds, so the ranking only proposes;
3. the current layout and the next `moves` ranked swaps (one vmapped solve) judged by the
   λ_max test (`layout_margin`: the layout's own LCO at the test λ, hard clip at V_max, the
   controller redesigned at λ, `phases` switch-on phases; the score is the worst phase's
   W_max/h over the judged window, a failed run scoring +∞);
4. the best swap is kept if it lowers the score and the swapped layout also passes the λ_max
   test at every guard λ (the caller's, e.g. λ_max's bracketing points, and each test λ the
   layout has passed) and, given `lambda_max_of`, its λ_max is no lower than the current
   layout's — else the next better one; if none is kept, the next `moves` of the
   same ranking are tried, and the search ends after `patience` batches without one kept.
   When the current layout suppresses at the test λ, the test λ grows by `lambda_growth`.

**Why guards and `lambda_max_of`.** λ_max is the first failure going up, and suppression is
not monotone in λ: a swap that suppresses at the test λ can fail below it, at a guard or at a
point λ_max's bisection probes that no guard covers (its bracketing points move with the
layout's λ_cr). Guards catch the first cheaply; only a λ_max per swap catches the second.

**Which basis.** The ranking gradient uses the design space's fixed (Ritz) basis; the λ_max
test judges each layout on its own basis when given `basis_of` (as `lambda-max` evaluates a
layout: the case's basis recomputed on the patched panel), since the basis can change the
model's open loop qualitatively: a layout judged on the fixed basis can suppress where its own
model diverges, and a layout's own basis can miss the flutter mode, "suppressing" with nothing
to suppress. A layout whose reduced model does not flutter at the λ judged therefore fails the
test (`LayoutMargin.flutters`), and `lambda_max` refuses such a boundary.

**By the rest growth** (`refine_by_rest_growth`). The same swap moves, ranked by the gradient of
the truth loop's rest growth (`jaxflutter.design.rest_growth`) and judged by its exact value: a
linear measure, seconds per round, that the 0/1 continuation of the descent can lose and a
swap search cannot. It sees spillover, not the saturated loop: check its layouts by λ_max.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from ._checkpoint import load_json, save_json
from ._checks import check_positive, check_positive_integer
from .control import (
    ROBUST_PHASES,
    SETTLE_PERIODS,
    WINDOW_PERIODS,
    controller_gain,
    suppression_run,
    switch_on_points,
)
from .design import (
    DesignSpace,
    DesignWeights,
    _checkpoint_key,
    _mirror,
    closed_loop_objectives,
    design_panel_model,
    design_plant_model,
    design_reduced_model,
    rest_growth,
)
from .rom import flutters
from .simulate import LCOSettings


@dataclasses.dataclass(frozen=True)
class RefineSettings:
    """`refine_layout`'s search (module docstring): `rounds` the most rounds (each one step of
    the test λ where the layout already suppresses, else one gradient and one batch); `moves`
    swaps judged per batch; `patience` batches without a better swap before the search ends;
    `phases` switch-on phases of the λ_max test; `gradient_phases` those the ranking gradient
    averages over; `lambda_growth` > 1 the test λ's factor once the layout suppresses there;
    `samples` of the gradient's closed-loop runs; `settings` the solver's."""

    rounds: int = 12
    moves: int = 8
    patience: int = 2
    phases: int = ROBUST_PHASES
    gradient_phases: int = 2
    lambda_growth: float = 1.03
    samples: int = 1500
    settings: LCOSettings = LCOSettings()

    def __post_init__(self):
        for name in ("rounds", "moves", "patience", "phases", "gradient_phases", "samples"):
            check_positive_integer(name, getattr(self, name))
        if not np.isfinite(self.lambda_growth) or self.lambda_growth <= 1.0:
            raise ValueError(f"lambda_growth must be > 1, got {self.lambda_growth!r}")


@dataclasses.dataclass(frozen=True)
class RefineResult:
    """`binary` (nelem,) bool the refined layout; `lam` the last test λ it was judged at;
    `score` its worst-phase W_max/h there; `history` one entry per round (test λ, the current
    score, the best swap's, the swap kept as [off elements, on elements] or None, the better
    swaps vetoed as [swap, the guard λ they failed at or the λ_max that was too low], the mean
    log energy of the ranking gradient, the current λ_max if `lambda_max_of` was given);
    `stopped` why the search ended before `rounds`, or None; `lambda_max` the refined layout's
    (`lambda_max_of` given) or None."""

    binary: np.ndarray
    lam: float
    score: float
    history: list
    stopped: str | None
    lambda_max: float | None = None


class LayoutMargin(eqx.Module):
    """The λ_max test of a batch of layouts at one λ (arrays over the batch): `suppressed`,
    `success`, `flutters` whether the layout's reduced model flutters there (linear open loop
    unstable; if not, the test is void: it counts as neither a success nor suppressed),
    `w_max_over_h_controlled` the worst switch-on phase's panel-wide W_max/h over the judged
    window, `v_peak_demanded` the largest demanded voltage."""

    suppressed: jax.Array
    success: jax.Array
    flutters: jax.Array
    w_max_over_h_controlled: jax.Array
    v_peak_demanded: jax.Array

    @property
    def score(self) -> np.ndarray:
        """W_max/h of the worst phase, +∞ for a failed run."""
        return np.where(np.asarray(self.success), np.asarray(self.w_max_over_h_controlled),
                        np.inf)


@eqx.filter_jit
def _margin_run(rom, lam, yaw, ca, reference, v_max, phases, settings) -> LayoutMargin:
    """One layout's λ_max test; module-level so every `layout_margin` and refinement of the
    same model structure shares one compiled executable (the arrays traced, the rest static)."""
    gain = controller_gain(rom, lam, yaw, ca, reference)
    r = suppression_run(rom, gain, lam, yaw, ca, v_max=v_max, weights=reference,
                        open_loop=settings, switch_on_phases=phases)
    unstable = flutters(rom, lam, yaw, ca)
    return LayoutMargin(r.suppressed & unstable, r.success & unstable, unstable,
                        r.w_max_over_h_panel_controlled, r.v_peak_demanded)


@eqx.filter_jit
def _margin_batch(roms, lam, yaw, ca, reference, v_max, phases, settings) -> LayoutMargin:
    """`_margin_run` of a batch of layouts' models (stacked), one vmapped solve."""
    return jax.vmap(lambda rom: _margin_run(rom, lam, yaw, ca, reference, v_max, phases,
                                            settings))(roms)


def _margin_function(space: DesignSpace, phases: int, settings: LCOSettings, basis_of=None):
    """`layout_margin` for `space` (closed over: its layout data stay concrete)."""
    def one(rom, lam):
        return _margin_run(rom, lam, space.yaws[0], space.ca, space.reference, space.v_max,
                           phases, settings)

    fixed = jax.jit(lambda rho: design_reduced_model(space, rho))
    roms = {}  # a layout's ROM, built once: a candidate is judged at several guard λ

    def rom_of(rho):
        key = np.asarray(rho).tobytes()
        if key not in roms:
            roms[key] = build(rho)
        return roms[key]

    def build(rho):
        if basis_of is None:
            return fixed(rho)
        basis = basis_of(design_panel_model(space, rho))
        return design_reduced_model(eqx.tree_at(lambda s: s.basis, space, basis), rho)

    def batch(densities, lam):
        if len(densities) == 1:
            return jax.tree_util.tree_map(lambda a: a[None], one(rom_of(densities[0]), lam))
        # Several layouts: one vmapped solve (2.0x faster than one at a time for 8 layouts,
        # 12 x 12, benchmarks/bench_batched_layouts.py), padded to a power of two so that a
        # refinement compiles it for few batch sizes.
        size = 1 << (len(densities) - 1).bit_length()
        roms = [rom_of(rho) for rho in densities]
        roms += roms[-1:] * (size - len(roms))
        stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *roms)
        runs = _margin_batch(stacked, lam, space.yaws[0], space.ca, space.reference,
                             space.v_max, phases, settings)
        return jax.tree_util.tree_map(lambda a: a[:len(densities)], runs)

    return batch


def layout_margin(space: DesignSpace, densities, lam: float, phases: int = ROBUST_PHASES,
                  settings: LCOSettings = LCOSettings(), basis_of=None) -> LayoutMargin:
    """The phase-robust λ_max test (`jaxflutter.control.suppression_run`) of each layout of
    `densities` (B, nelem) at `lam`, at the space's first yaw, with the space's reference
    weights and V_max (hard clip); on the space's fixed basis, or with `basis_of` (FE model →
    `ModalBasis`) on each layout's own (as λ_max is evaluated: the basis can change the
    model's open loop qualitatively — module docstring). Meant above the flutter boundary: a
    layout whose reduced model does not flutter at `lam` fails (its basis misses the flutter
    mode, or `lam` is below its boundary), as it would make λ_max void."""
    check_positive("lam", lam)
    check_positive_integer("phases", phases)
    rho = jnp.atleast_2d(jnp.asarray(densities, dtype=float))
    return _margin_function(space, phases, settings, basis_of)(rho, jnp.asarray(float(lam)))


def _gradient_function(space: DesignSpace, weights: DesignWeights, duration: float,
                       window: float, samples: int, settings: LCOSettings):
    """(x_on (m, 2n), λ, ρ) → ((mean log energy, all succeeded), ∂/∂ρ), the space's conditions
    replaced by λ at its first yaw from the switch-on states `x_on`."""
    def mean_log_energy(rho, x_on, lam):
        m = x_on.shape[0]
        at = eqx.tree_at(lambda s: (s.lams, s.yaws, s.x_on), space,
                         (jnp.full(m, lam), jnp.full(m, space.yaws[0]), x_on))
        o = closed_loop_objectives(at, rho, weights, duration=duration, final_window=window,
                                   samples=samples, settings=settings)
        return jnp.mean(o.log_energy), jnp.all(o.success)

    return jax.jit(jax.value_and_grad(mean_log_energy, has_aux=True))


def _ranking_gradient(space, weights, binary, lam, settings: RefineSettings):
    """`refine_layout`'s gradient, its horizon fixed once from the starting layout's LCO period
    at the first test λ (a new duration would recompile it)."""
    _, period, _ = switch_on_points(design_reduced_model(space, binary), lam,
                                    space.yaws[0], space.ca, settings.settings)
    period = float(period)
    return _gradient_function(space, weights, (SETTLE_PERIODS + WINDOW_PERIODS) * period,
                              WINDOW_PERIODS * period, settings.samples, settings.settings)


def _orbits(space: DesignSpace, symmetric: bool) -> list[tuple[int, ...]]:
    """The candidates grouped into what one move adds or removes: single elements, or mirror
    pairs (an element on the mirror line alone)."""
    mirror = _mirror(space) if symmetric else np.arange(space.candidates.size)
    seen, orbits = set(), []
    for e in np.flatnonzero(space.candidates):
        if e not in seen:
            orbit = tuple(sorted({int(e), int(mirror[e])}))
            seen.update(orbit)
            orbits.append(orbit)
    return orbits


def ranked_swaps(gradient, binary, channel, orbits) -> list[tuple[tuple, tuple]]:
    """Every swap (orbit off, orbit on) of equal size, ranked by the first-order change of the
    loss, Σ g(on) − Σ g(off), best first, leaving no voltage channel of the layout empty."""
    g = np.asarray(gradient, dtype=float)
    binary = np.asarray(binary, dtype=bool)
    channel = np.asarray(channel)
    counts = np.bincount(channel[binary], minlength=int(channel.max()) + 1)
    on = [o for o in orbits if binary[list(o)].all()]
    off = [o for o in orbits if not binary[list(o)].any()]
    swaps = []
    for a in on:
        for b in off:
            if len(a) != len(b):
                continue
            change = np.bincount(channel[list(b)], minlength=counts.size) - np.bincount(
                channel[list(a)], minlength=counts.size)
            if np.any((counts > 0) & (counts + change <= 0)):
                continue
            swaps.append((float(g[list(b)].sum() - g[list(a)].sum()), a, b))
    swaps.sort(key=lambda s: s[0])
    return [(a, b) for _, a, b in swaps]


def _checked_binary(space: DesignSpace, binary) -> np.ndarray:
    """A copy of the 0/1 layout `binary`, checked against the space's candidates."""
    current = np.asarray(binary, dtype=bool).copy()
    if current.shape != space.candidates.shape:
        raise ValueError(f"binary must have shape {space.candidates.shape}, got {current.shape}")
    if np.any(current & ~space.candidates):
        raise ValueError("binary: an actuator element is not an actuator candidate")
    return current


def _swapped(binary, off, on):
    out = binary.copy()
    out[list(off)], out[list(on)] = False, True
    return out


_FIELDS = ("binary", "lam", "judged", "score", "guards", "history", "lambda_max")


def _save(path, key, current, lam, judged, score, guards, history, lambda_max) -> None:
    if path is not None:
        save_json(path, {
            "key": key, "binary": current.astype(int).tolist(), "lam": lam, "judged": judged,
            "score": score, "guards": guards, "history": history, "lambda_max": lambda_max})


def _take(margin: LayoutMargin, k) -> LayoutMargin:
    return jax.tree_util.tree_map(lambda a: a[k], margin)


def refine_layout(space: DesignSpace, binary, lam: float,
                  settings: RefineSettings = RefineSettings(), *, symmetric: bool = False,
                  guards=(), basis_of=None, lambda_max_of=None,
                  weights: DesignWeights | None = None, checkpoint=None,
                  progress: bool = True) -> RefineResult:
    """Refine the 0/1 actuator layout `binary` (nelem,) by swap moves at the test λ `lam`
    (module docstring). Mirror-symmetric moves when `symmetric`. `guards`: λ below `lam` at
    which a swap is kept only if the swapped layout also passes the λ_max test (each test λ
    the layout has passed joins them). `basis_of` (FE model → `ModalBasis`): judge each layout
    on its own basis, as λ_max is evaluated (default: the space's fixed basis; the ranking
    gradient always uses it). `lambda_max_of` (0/1 layout → its λ_max): a swap that passes the
    guards is kept only if its λ_max is no lower than the current layout's (suppression is not
    monotone in λ, and λ_max's bisection probes points no guard covers; one λ_max per swap
    that passes the guards). `checkpoint`: a JSON file written (atomically) after every round;
    a rerun with the same inputs resumes from it, a file of another run is an error and a
    corrupt one is discarded with a warning."""
    check_positive("lam", lam)
    current = _checked_binary(space, binary)
    n = space.basis.right.shape[1]
    weights = (DesignWeights.from_control_weights(space.reference, n) if weights is None
               else weights)
    orbits = _orbits(space, symmetric)
    channel = np.asarray(space.actuator_channel)
    guards = sorted(float(g) for g in guards)
    for g in guards:
        check_positive("guards", g)
    key = _checkpoint_key(space, settings, {"kind": "refine", "lam": float(lam),
                                            "symmetric": symmetric, "guards": guards,
                                            "own_basis": basis_of is not None,
                                            "lambda_max_test": lambda_max_of is not None,
                                            "binary": current.astype(int).tolist()})
    lam = float(lam)
    first = (current.copy(), lam)
    current_max = None
    history, start = [], 0
    path = None if checkpoint is None else Path(checkpoint)
    old = None if path is None else load_json(path, key, "refinement", _FIELDS)
    if old is not None:
        current, lam, history = np.asarray(old["binary"], dtype=bool), old["lam"], old["history"]
        judged, score, guards, start = old["judged"], old["score"], old["guards"], len(history)
        current_max = old["lambda_max"]
    elif lambda_max_of is not None:
        current_max = float(lambda_max_of(current))
    gradient = None  # built at its first use: a finished checkpoint needs none
    margin_of = _margin_function(space, settings.phases, settings.settings, basis_of)
    stopped, ranking, offset, failures, judged_at = None, None, 0, 0, None
    value = float("nan")
    with tqdm(total=settings.rounds, initial=start, desc="refine layout", unit="round",
              disable=not progress) as bar:
        for step in range(start, settings.rounds):
            if judged_at is None:  # judge the current layout at this λ first
                judged_at = _take(margin_of(jnp.asarray(current[None], dtype=float),
                                            jnp.asarray(lam)), 0)
            if bool(judged_at.suppressed):  # already suppressed here: no swap, the next λ up
                history.append({"round": step, "lambda": lam, "score": float(judged_at.score),
                                "best_swap_score": None, "swap": None, "vetoed": [],
                                "log_energy": None, "lambda_max": current_max})
                judged, score = lam, float(judged_at.score)
                guards = sorted({*guards, lam})
                lam, ranking, failures, judged_at = lam * settings.lambda_growth, None, 0, None
                bar.update(1)
                _save(path, key, current, lam, judged, score, guards, history, current_max)
                continue
            if ranking is None:
                if gradient is None:
                    gradient = _ranking_gradient(space, weights, *first, settings)
                plant = design_plant_model(space, current)  # its LCO: the runs' start
                _, _, x_on = switch_on_points(plant, lam, space.yaws[0], space.ca,
                                              settings.settings, settings.gradient_phases)
                (value, ok), g = gradient(jnp.asarray(current, dtype=float), x_on,
                                          jnp.asarray(lam))
                if not (bool(ok) and np.all(np.isfinite(np.asarray(g)))):
                    stopped = (f"the gradient's closed loop failed at round {step} (lambda "
                               f"{lam:.1f}); the last layout is kept")
                    break
                ranking, offset = ranked_swaps(g, current, channel, orbits), 0
            batch = ranking[offset:offset + settings.moves]
            if not batch:
                stopped = f"no swap left to try at lambda {lam:.1f}"
                break
            swapped = [_swapped(current, a, b) for a, b in batch]
            margin = margin_of(jnp.asarray(np.stack(swapped), dtype=float), jnp.asarray(lam))
            scores = margin.score
            before = float(judged_at.score)
            kept, vetoed = None, []
            for k in np.argsort(scores):  # better swaps first, kept if they pass the guards
                if not scores[k] < before:
                    break
                failed = next((g for g in guards if not bool(
                    margin_of(jnp.asarray(swapped[k][None], dtype=float),
                              jnp.asarray(g)).suppressed[0])), None)
                swap_max = current_max
                if failed is None and lambda_max_of is not None:
                    swap_max = float(lambda_max_of(swapped[k]))
                    if not swap_max >= current_max:
                        failed = f"lambda_max {swap_max:.1f} < {current_max:.1f}"
                if failed is None:
                    current, judged_at, kept = swapped[k], _take(margin, int(k)), batch[k]
                    ranking, failures, current_max = None, 0, swap_max
                    break
                vetoed.append([[list(batch[k][0]), list(batch[k][1])], failed])
            if kept is None:
                offset, failures = offset + settings.moves, failures + 1
            history.append({"round": step, "lambda": lam, "score": before,
                            "best_swap_score": float(np.min(scores)),
                            "swap": None if kept is None else [list(kept[0]), list(kept[1])],
                            "vetoed": vetoed, "log_energy": float(value),
                            "lambda_max": current_max})
            judged, score = lam, float(judged_at.score)
            bar.update(1)
            _save(path, key, current, lam, judged, score, guards, history, current_max)
            if failures >= settings.patience:
                stopped = (f"no swap among the {offset} best ranked improves the score at lambda "
                           f"{lam:.1f}")
                break
    if not history:  # nothing judged yet (the first gradient failed)
        judged = lam
        score = float(margin_of(jnp.asarray(current[None], dtype=float),
                                jnp.asarray(lam)).score[0])
    return RefineResult(current, judged, score, history, stopped, current_max)


@dataclasses.dataclass(frozen=True)
class RestGrowthRefinement:
    """`refine_by_rest_growth`'s result: `binary` (nelem,) bool the refined layout; `growth`
    and `start_growth` its and the starting layout's worst rest growth over the space's
    conditions (per unit τ); `history` one entry per round (the current growth, the swap kept
    as [off elements, on elements] or None, the swaps judged as [off, on, their growth], NaN
    where no Kalman gain exists);
    `stopped` why the search ended before `rounds`, or None."""

    binary: np.ndarray
    growth: float
    start_growth: float
    history: list
    stopped: str | None


def refine_by_rest_growth(space: DesignSpace, binary, weights: DesignWeights | None = None, *,
                          rounds: int = 8, moves: int = 12, patience: int = 1,
                          symmetric: bool = False, bases_of=None,
                          progress: bool = True) -> RestGrowthRefinement:
    """Refine the 0/1 layout `binary` (nelem,) by swap moves that lower its worst rest growth
    over the space's conditions (`jaxflutter.design.rest_growth`: the LQR + Kalman loop of
    `weights`, default the space's reference, linearised about rest, on the space's truth
    plant where it has one). Each round ranks every swap (`ranked_swaps`, mirror pairs when
    `symmetric`) by the growth's gradient at the current layout, computes the exact growth of
    the next `moves` ranked swaps, and keeps the best if it is lower than the current one;
    after `patience` batches without one the search ends. `bases_of` (FE model → (design
    basis, plant basis)): each layout's growth on its own bases, as its λ_max is judged (the
    space's fixed bases are another panel's: a layout far from the start can look better on
    them than it is); default the space's. Linear and seconds per round (own bases: a basis
    pair per swap judged): no closed-loop run, so it does not see the saturated loop. A swap
    whose model has no stabilising Kalman gain, or whose bases `bases_of` cannot compute (a
    ValueError), counts as no improvement (growth NaN in the history). Raises if the starting
    layout has none."""
    for name, value in (("rounds", rounds), ("moves", moves), ("patience", patience)):
        check_positive_integer(name, value)
    current = _checked_binary(space, binary)
    n = space.basis.right.shape[1]
    weights = (DesignWeights.from_control_weights(space.reference, n) if weights is None
               else weights)

    def worst(rho, bases):  # the space's layout data stay concrete; the bases are traced
        at = eqx.tree_at(lambda s: (s.basis, s.plant_basis), space, bases,
                         is_leaf=lambda x: x is None)
        return jnp.max(rest_growth(at, rho, weights))

    growth_and_gradient = eqx.filter_jit(jax.value_and_grad(worst))
    growth = eqx.filter_jit(worst)

    def bases(binary):
        if bases_of is None:
            return space.basis, space.plant_basis
        return bases_of(design_panel_model(space, jnp.asarray(binary, dtype=float)))

    current_bases = bases(current)
    value, gradient = growth_and_gradient(jnp.asarray(current, dtype=float), current_bases)
    if not np.isfinite(float(value)):
        raise ValueError("binary: the starting layout's rest growth is undefined (no "
                         "stabilising Kalman gain at a condition of the space)")
    start = value = float(value)
    orbits, channel = _orbits(space, symmetric), np.asarray(space.actuator_channel)
    history, stopped = [], None
    for step in tqdm(range(rounds), desc="rest-growth swaps", unit="round",
                     disable=not progress):
        ranking = ranked_swaps(gradient, current, channel, orbits)
        best, judged = None, []
        for batch in range(patience):
            for off, on in ranking[batch * moves:(batch + 1) * moves]:
                swapped = _swapped(current, off, on)
                try:
                    own = bases(swapped)
                except ValueError:  # e.g. no AEMs at its λ0: the swap is not judged
                    own, g = None, float("nan")
                else:
                    g = float(growth(jnp.asarray(swapped, dtype=float), own))
                judged.append([list(off), list(on), g])
                if np.isfinite(g) and (best is None or g < best[0]):
                    best = (g, swapped, off, on, own)
            if best is not None and best[0] < value:
                break
        kept = best is not None and best[0] < value
        history.append({"round": step, "growth": value,
                        "swap": [list(best[2]), list(best[3])] if kept else None,
                        "judged": judged})
        if not kept:
            stopped = (f"no swap among the {len(judged)} best ranked lowers the rest growth "
                       f"{value:.4g}")
            break
        value, current, current_bases = best[0], best[1], best[4]
        gradient = growth_and_gradient(jnp.asarray(current, dtype=float), current_bases)[1]
    return RestGrowthRefinement(current, value, start, history, stopped)
