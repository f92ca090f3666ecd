"""`jaxflutter reproduce`: the paper's study on the built-in cases → a folder with a summary.

- Linear: the first six in-vacuo frequencies and both flutter boundaries of the three cases
  (and the composite at Λ = +60°, the yawed preset's other sign, not in quick), beside the
  paper's numbers where it gives them.
- Nonlinear, `isotropic-ss` (paper Figs. 1–3, Table 1): W_max/h vs λ from 550 to 1400 with
  2 AEMs, the paper's 6 × 1 NMs, 6 AEMs and a converged NM basis (the 8 lowest modes of the
  y-half-wave families n = 1 and 3, within 0.5 % of 24 modes with n = 5 added; not in
  `quick`); the modal participation of 6 AEMs and 6 NMs at W_max/h = 0.57 and 1.07 (Table 1);
  the first AEM against the LCO shape at λ = 800 (Fig. 1) and the LCO at λ = 800 (Fig. 3).
- With `all_cases`: the NM-basis convergence study of `isotropic-ss` behind the reference, and
  `composite-clamped` at Λ = 0 (6 AEMs) and Λ = 60° (the 7-AEM multi-yaw basis) against a
  converged NM basis (25 lowest modes) across λ; the control study of all the paper's cases.
- Beyond the paper (`DESIGN_ROWS`: `isotropic-ss` at Λ = 0 and 60°, the composite at Λ = 0
  and −60°): with `design`, layouts and gains designed against the truth plant beside the
  NFCG/NKFEG layout; with `correlation`, how well each candidate design objective ranks
  layouts by the truth plant's λ_max.

Everything is written to `summary.md`, `summary.json` and PNG figures in the output folder.
"""

from __future__ import annotations

import dataclasses
import json
import re
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ._checkpoint import load_result, save_result
from .assembly import assemble
from .cases import CASES, case_layout, is_multi_yaw_basis, load_case, multi_yaw_basis
from .control import (
    BRACKET_START,
    SETTLE_PERIODS,
    SWEEP_GROWTH,
    SWEEP_PHASES,
    SWEEP_POINTS,
    TRUTH_PLANT_WEIGHTS,
    WINDOW_PERIODS,
    ControlWeights,
)
from .flutter import flutter_boundary
from .io import atomic_write_text, read_layout, write_layout
from .outcome import Outcome, outcome_name
from .piezo import assemble_with_patches, layout_from_dict, shuffled_layouts
from .rom import (
    aeroelastic_modes,
    critical_pressure,
    modal_basis,
    natural_mode_basis,
    reduced_model,
)
from .simulate import LCOSettings, lco_transient, limit_cycle
from .studies import (
    BISECTION_RTOL,
    PASS_RATE_ABOVE,
    PASS_RATE_PHASES,
    SPILLOVER_FRACTIONS,
    SPILLOVER_PLANTS,
    control_study,
    flutter_study,
    lambda_max_study,
    layout_correlation_study,
    patch_effect_study,
    patched_reduced_model,
    placement_study,
    rest_growth_design,
    robust_lambda_max_study,
    spillover_study,
)
from .sweep import lco_sweep

#: The paper's bare-panel figures (λ_cr of the bare isotropic panel; the composite λ_cr values
#: in the paper, 243/275/480, are with piezo patches on and come with the control issues).
PAPER = {
    "isotropic-ss": {"lambda_cr": 512.0},
    "composite-clamped": {},
    "composite-clamped-yaw": {},
}


#: Paper Table 1: modal participation (%) of q11 … q61 at W_max/h = 0.57 and 1.07.
PAPER_TABLE1 = {
    (0.57, "AEM"): (63.93, 34.83, 0.91, 0.21, 0.08, 0.04),
    (0.57, "NM"): (42.12, 38.91, 11.2, 4.81, 1.93, 1.03),
    (1.07, "AEM"): (67.32, 29.43, 1.51, 1.16, 0.44, 0.14),
    (1.07, "NM"): (30.12, 49.96, 11.53, 6.21, 0.80, 1.38),
}
#: The converged NM reference of the isotropic study (see the module docstring).
ISOTROPIC_REFERENCE = "nm:8x1,3"
#: The NM reference of the composite study (at least 25 modes: the converged comparison).
COMPOSITE_REFERENCE = "nm:25"


def _fmt(v, spec=".4f"):
    return "—" if v is None or not np.isfinite(v) else format(float(v), spec)


def _lam_for_amplitude(rom, sweep, target, yaw, ca, settings, tol=1e-3):
    """The λ at which the LCO amplitude W_max/h equals `target`, to |W_max/h − target| < `tol`.

    Past a supercritical Hopf bifurcation W² grows about linearly with λ, so each step takes
    the root of λ(W²) interpolated (quadratic) through the three runs nearest the target —
    the sweep's first, then the new single runs — kept inside the sweep's bracket.
    """
    ok = np.asarray(sweep.outcome == Outcome.lco)
    lam, amp = list(sweep.lam[ok]), list(sweep.w_max_over_h[ok])
    above = np.flatnonzero(np.asarray(amp) >= target)
    if above.size == 0 or above[0] == 0:
        raise RuntimeError(f"the sweep does not bracket W_max/h = {target}")
    lo, hi = lam[above[0] - 1], lam[above[0]]
    for _ in range(30):
        near = np.argsort(np.abs(np.asarray(amp) - target))[:3]
        fit = np.polyfit(np.asarray(amp)[near] ** 2, np.asarray(lam)[near], near.size - 1)
        guess = float(np.polyval(fit, target**2))
        if not lo < guess < hi:  # a poor fit: fall back to the bracket's midpoint
            guess = 0.5 * (lo + hi)
        r = limit_cycle(rom, guess, yaw, ca, settings)
        w = float(r.w_max_over_h)
        if abs(w - target) < tol:
            return guess, r
        lo, hi = (guess, hi) if w < target else (lo, guess)
        lam.append(guess)
        amp.append(w)
    raise RuntimeError(f"no λ with W_max/h = {target} found to {tol}")


def _cached(out: Path, name: str, key: dict, compute):
    """`compute()` (a JSON-able result), cached in `<out>/<name>.json` for the inputs `key`:
    a rerun of `--all` with the same inputs reuses it (its figures are already in `out`)."""
    saved = out / f"{name}.json"
    cached = load_result(saved, key)
    if cached is not None:
        return cached
    result = compute()
    save_result(saved, key, result)
    return load_result(saved, key)  # as a rerun reads it: the same types either way


def _isotropic_lco_study(out: Path, quick: bool, lam_c: float) -> tuple[dict, list[str]]:
    """Figs. 1–3 and Table 1 for `isotropic-ss` (module docstring)."""
    from .plotting import plot_lco, plot_mode_vs_lco, plot_sweep

    case = load_case("isotropic-ss")
    if quick:
        case = case.replace(mesh=(8, 8))
    yaw, ca = float(case.yaw), float(case.ca)
    model = assemble(case.panel)
    settings = LCOSettings()
    lams = np.linspace(550.0, 1400.0, 4 if quick else 18)  # default: steps of 50
    ref_lams = lams[1::4]  # 600, 800, …, 1400: the large reference basis is slow
    bases = {
        "2 AEMs": aeroelastic_modes(model, 2, yaw, lambda_coalescence=lam_c),
        "6 × 1 NMs": natural_mode_basis(model, 6, families=1),
        "6 AEMs": aeroelastic_modes(model, 6, yaw, families=1, lambda_coalescence=lam_c),
    }
    if not quick:  # 16 modes with high-frequency members: minutes, not for the quick run
        bases[f"converged NMs ({ISOTROPIC_REFERENCE})"] = modal_basis(model, ISOTROPIC_REFERENCE)
    roms, sweeps = {}, {}
    for label, basis in tqdm(bases.items(), desc="isotropic-ss LCO sweeps", unit="basis"):
        roms[label] = reduced_model(model, basis)
        grid = ref_lams if label.startswith("converged") else lams
        sweeps[label] = lco_sweep(roms[label], grid, yaw, ca, settings, progress=False)
    plot_sweep(sweeps, out / "fig2_lco_amplitude.png",
               f"isotropic-ss ({case.panel.mesh[0]}×{case.panel.mesh[1]}): LCO amplitude "
               "(paper Fig. 2)")

    # Table 1: participation at the λ where each 6-mode basis gives W_max/h = 0.57 and 1.07.
    table1 = []
    for target in (0.57, 1.07):
        for kind, label in (("AEM", "6 AEMs"), ("NM", "6 × 1 NMs")):
            lam_t, r = _lam_for_amplitude(roms[label], sweeps[label], target, yaw, ca, settings)
            table1.append({"target": target, "basis": kind, "lam": lam_t,
                           "w_max_over_h": float(r.w_max_over_h), "status": r.status_name,
                           "participation": [float(p) for p in r.participation],
                           "paper": list(PAPER_TABLE1[(target, kind)])})

    # Figs. 1 and 3 at λ = 800 with 2 AEMs.
    rom2 = roms["2 AEMs"]
    r800 = limit_cycle(rom2, 800.0, yaw, ca, settings)
    plot_mode_vs_lco(model, rom2, r800, out / "fig1_aem_vs_lco.png")
    # How alike the first AEM and the LCO shape at its largest deflection are (Fig. 1), as a
    # mass-weighted modal assurance criterion (1 = the same shape).
    peak = int(np.argmax(np.abs(np.asarray(r800.w))))
    lco_shape = rom2.shapes() @ r800.window.q[peak]
    aem1 = rom2.shapes()[:, 0]
    mac = float((aem1 @ model.mass @ lco_shape) ** 2
                / ((aem1 @ model.mass @ aem1) * (lco_shape @ model.mass @ lco_shape)))
    history = lco_transient(rom2, 800.0, yaw, ca, settings)
    plot_lco(rom2, history, r800, out / "fig3_lco_800.png",
             f"isotropic-ss, 2 AEMs, λ = 800: W_max/h = {float(r800.w_max_over_h):.4f}")

    labels = list(sweeps)
    lines = [
        "", "## isotropic-ss: LCO amplitude W_max/h vs λ (paper Fig. 2)", "",
        f"Mesh {case.panel.mesh[0]}×{case.panel.mesh[1]}, Λ = {yaw:g}°, C_a = {ca:g}; AEMs at "
        f"λ0 = 0.9 × λ_coalescence = {0.9 * lam_c:.2f}; W_max/h at (0.75 a, 0.5 b) over the last "
        f"τ = {settings.window:g} of a run of τ = {settings.duration:g} from w/h = "
        f"{settings.initial_deflection:g} in mode 1; Dopri8, rtol {settings.rtol:g}. The paper "
        "reports that 2 AEMs agree with its 6 × 1 NMs; its curve is a figure, not a table.",
        "Figures: `fig2_lco_amplitude.png`, `fig1_aem_vs_lco.png`, `fig3_lco_800.png`. At "
        f"λ = 800 (2 AEMs): W_max/h = {float(r800.w_max_over_h):.4f}, LCO frequency "
        f"{float(r800.frequency_rad_s):.2f} rad/s; the LCO shape at its largest deflection and "
        f"the first AEM have a mass-weighted MAC of {mac:.4f} (Fig. 1).", "",
        "| λ | " + " | ".join(labels) + " |", "| --- |" + " --- |" * len(labels)]
    for k, lam in enumerate(lams):
        cells = []
        for label in labels:
            sw = sweeps[label]
            hit = np.flatnonzero(np.isclose(sw.lam, lam))
            name = outcome_name(sw.outcome)[hit[0]] if hit.size else ""
            cells.append(_fmt(sw.w_max_over_h[hit[0]]) + ("" if name == "lco" else f" ({name})")
                         if hit.size else "")
        lines.append(f"| {lam:.1f} | " + " | ".join(cells) + " |")
    lines += ["", "## isotropic-ss: modal participation, % (paper Table 1)", "",
              "Each 6-mode basis at the λ where its own W_max/h reaches the target. Modes are "
              "scaled to a largest w of 1 (paper eq. 14); participation is eq. 23.", "",
              "| W_max/h | basis | λ | q11 | q21 | q31 | q41 | q51 | q61 |",
              "| --- | --- | --- |" + " --- |" * 6]
    for row in table1:
        lines.append(f"| {row['w_max_over_h']:.3f} | {row['basis']} (ours) | {row['lam']:.1f} | "
                     + " | ".join(f"{100 * p:.2f}" for p in row["participation"]) + " |")
        lines.append(f"| {row['target']} | {row['basis']} (paper) | — | "
                     + " | ".join(f"{p:.2f}" for p in row["paper"]) + " |")
    data = {"mesh": list(case.panel.mesh), "lambda0": 0.9 * lam_c,
            "sweeps": {label: sw.rows() for label, sw in sweeps.items()},
            "table1": table1, "lco_800": {"w_max_over_h": float(r800.w_max_over_h),
                                          "frequency_rad_s": float(r800.frequency_rad_s),
                                          "mac_aem1_lco_shape": mac}}
    return data, lines


#: NM bases of the isotropic convergence study (`--all`), smallest first.
CONVERGENCE_BASES = ("nm:6x1", "nm:8x1", "nm:10x1", "nm:6x1,3", "nm:8x1,3", "nm:6x1,3,5",
                     "nm:8x1,3,5")
#: Its bases in quick mode: an 8 × 8 mesh resolves at most 8 x half-waves (nm:10x1 is refused
#: there as dependent).
QUICK_CONVERGENCE_BASES = ("nm:6x1", "nm:8x1", "nm:6x1,3")


def _isotropic_convergence_study(quick: bool) -> tuple[dict, list[str]]:
    """W_max/h at λ = 600, 1000, 1400 for growing NM bases: which modes converge the LCO."""
    case = load_case("isotropic-ss")
    if quick:
        case = case.replace(mesh=(8, 8))
    model = assemble(case.panel)
    lams = np.array([600.0, 1000.0, 1400.0])
    specs = QUICK_CONVERGENCE_BASES if quick else CONVERGENCE_BASES
    rows = {}
    for spec in tqdm(specs, desc="NM convergence", unit="basis"):
        rom = reduced_model(model, modal_basis(model, spec))
        rows[spec] = lco_sweep(rom, lams, float(case.yaw), float(case.ca), progress=False)
    last = rows[specs[-1]].w_max_over_h
    lines = ["", "## isotropic-ss: NM basis convergence (W_max/h)", "",
             f"Mesh {case.panel.mesh[0]}×{case.panel.mesh[1]}; `nm:MxF` = the M lowest modes of "
             "each y-half-wave family (listed, or 1…F); the even families are not excited at "
             f"Λ = 0. Differences are against the largest basis, {specs[-1]}.", "",
             "| basis | modes | " + " | ".join(f"λ = {v:g}" for v in lams) + " |",
             "| --- | --- |" + " --- |" * lams.size]
    for spec, res in rows.items():
        cells = [f"{a:.4f} ({100 * (a / b - 1):+.2f} %)" for a, b in zip(res.w_max_over_h, last)]
        lines.append(f"| {spec} | {res.participation.shape[1]} | " + " | ".join(cells) + " |")
    return {spec: res.rows() for spec, res in rows.items()}, lines


def _composite_lco_study(out: Path, quick: bool) -> tuple[dict, list[str]]:
    """`composite-clamped` at Λ = 0 (6 AEMs) and 60° (7 multi-yaw AEMs) against a converged NM
    basis across λ."""
    from .plotting import plot_sweep

    data, lines = {}, ["", "## composite-clamped: LCO amplitude, AEMs vs a converged NM basis",
                       ""]
    settings = LCOSettings()
    for yaw, spec in ((0.0, "aem:6"), (-60.0, multi_yaw_basis(-60.0, span=True))):
        case = load_case("composite-clamped").replace(yaw=yaw)
        if quick:
            case = case.replace(mesh=(8, 8))
        model = assemble(case.panel)
        ref_spec = "nm:16" if quick else COMPOSITE_REFERENCE
        roms = {spec: reduced_model(model, modal_basis(model, spec, yaw)),
                ref_spec: reduced_model(model, modal_basis(model, ref_spec))}
        lcr = critical_pressure(roms[ref_spec], yaw, float(case.ca))
        lams = lcr * np.linspace(1.1, 2.5, 4 if quick else 6)
        sweeps = {label: lco_sweep(rom, lams, yaw, float(case.ca), settings)
                  for label, rom in roms.items()}
        plot_sweep(sweeps, out / f"composite_yaw{yaw:g}_lco_amplitude.png",
                   f"composite-clamped, Λ = {yaw:g}°")
        a, r = sweeps[spec], sweeps[ref_spec]
        err = a.w_max_over_h / r.w_max_over_h - 1
        lines += [f"Λ = {yaw:g}° (mesh {case.panel.mesh[0]}×{case.panel.mesh[1]}; λ_cr of the NM "
                  f"reference {lcr:.2f}):", "",
                  f"| λ | {spec} | {ref_spec} | difference |", "| --- | --- | --- | --- |"]
        for k, lam in enumerate(lams):
            lines.append(f"| {lam:.1f} | {_fmt(a.w_max_over_h[k])} ({a.status_names()[k]}) | "
                         f"{_fmt(r.w_max_over_h[k])} ({r.status_names()[k]}) | "
                         f"{_fmt(100 * err[k], '+.2f')} % |")
        lines.append("")
        data[f"yaw{yaw:g}"] = {"basis": spec, "reference": ref_spec, "lambda_cr_reference": lcr,
                               "sweeps": {k: v.rows() for k, v in sweeps.items()}}
    return data, lines


#: The paper's control results: (case, actuator) → (area, λ_cr with patches, λ_max, ratio).
PAPER_CONTROL = {
    ("isotropic-ss", "pzt5a"): (0.153, 612.0, 1551.0, 2.54),
    ("composite-clamped", "pzt5a"): (0.174, 243.0, 550.0, 2.26),
    ("composite-clamped", "mfc"): (0.174, 275.0, 710.0, 2.61),
    ("composite-clamped-yaw", "mfc"): (0.174, 480.0, 805.0, 1.68),
}
#: The rows of the control study: (case, actuator, yaw override, basis override, in default
#: mode). The yawed case runs at both signs of Λ (DESIGN.md: the paper fixes neither; its
#: λ_cr = 480 with patches matches our Λ = −60°, the preset's), the isotropic one also on
#: 6 AEMs (the 2-AEM λ_max against a converged basis).
CONTROL_ROWS = (
    ("isotropic-ss", "pzt5a", None, None, True),
    ("isotropic-ss", "pzt5a", None, "aem:6", False),
    ("composite-clamped", "pzt5a", None, None, False),
    ("composite-clamped", "mfc", None, None, False),
    ("composite-clamped-yaw", "mfc", 60.0, None, False),
    ("composite-clamped-yaw", "mfc", -60.0, None, False),
)
#: The basis of the patched yawed panel: the paper's multi-yaw set (2@0, 2@90, 1@22.5, 1@45,
#: 1@67.5) is numerically dependent on the MFC-patched panel (condition 5e9: its first AEMs
#: barely change with yaw there), so the 7 AEMs of the patched panel at the flight yaw are used.
PATCHED_YAW_BASIS = "aem:7"
#: Points of the vectorised check of each bisected λ_max.
CHECK_POINTS = 8
#: The closed loop's solver tolerances (`LCOSettings`), in the cache key of every row with
#: closed-loop runs: a row computed at other tolerances is recomputed.
_CLOSED_LOOP_TOLERANCES = [LCOSettings().closed_loop_rtol, LCOSettings().closed_loop_atol]
#: The truth plant of the control study's robust λ_max: 12 AEMs of the patched panel at the
#: case's λ0 and yaw (their FE λ_cr within 5e-5 of the FE model's, docs/conventions.md).
TRUTH_PLANT = SPILLOVER_PLANTS[0]


def _lock(path: Path, wait: bool):
    """An exclusive lock on `path` (the open file; closing it unlocks), or None if another
    process holds it and not `wait`. The lock goes with its process: a killed one leaves none
    behind. Without `fcntl` (not POSIX) every lock is granted."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - POSIX only
        return open(path, "a")
    handle = open(path, "a")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
    except BlockingIOError:
        handle.close()
        return None
    return handle


def _each_claimed(out: Path, items, tag):
    """Each of `items` once, held under an exclusive lock on `<out>/<tag(item)>.lock` while the
    caller works on it: first those no other process holds, without waiting; then, waiting,
    those another process is computing (the caller then finds their cached results). Several
    processes on one `out` thus share the items instead of repeating them."""
    pending = list(items)
    while pending:
        for item in pending:
            handle = _lock(out / f"{tag(item)}.lock", wait=False)
            if handle is not None:
                break
        else:
            item = pending[0]
            handle = _lock(out / f"{tag(item)}.lock", wait=True)
        try:
            yield item
        finally:
            handle.close()
        pending.remove(item)


def _control_row_tag(row) -> str:
    name, actuator, yaw, basis, _ = row
    return _control_tag(name, actuator, yaw, basis)


def _control_rows(out: Path, rows, checks=(), progress: bool = True) -> dict:
    """`_control_case` of each of `rows` (`CONTROL_ROWS`' form), then `_yaw_check` of each of
    `checks` (`YAW_CHECKS`' form), shared with any other process computing them into `out`
    (`_each_claimed`): a process with no row left to claim takes a check instead of waiting."""
    data = {}
    items = [("row", row) for row in rows] + [("check", check) for check in checks]
    for kind, item in tqdm(_each_claimed(out, items, _item_tag), total=len(items),
                           desc="placement and lambda_max", unit="case", disable=not progress):
        if kind == "check":
            data[_item_tag((kind, item))] = _yaw_check(out, *item)
            continue
        name, actuator, yaw, basis, _ = item
        data[_control_row_tag(item)] = _control_case(
            out, name, actuator, PAPER_CONTROL[(name, actuator)][0], yaw, basis)
    return {_item_tag(item): data[_item_tag(item)] for item in items}


def _item_tag(item) -> str:
    """The cache and lock name of a `_control_rows` item: a row's tag, a check's key."""
    kind, value = item
    return _control_row_tag(value) if kind == "row" else _yaw_check_key(*value)


def _control_worker(out: Path, all_cases: bool, cpu: int | None, design: bool = False,
                    correlation: bool = False) -> None:
    """A helper process of `reproduce(jobs=…)`: pinned to `cpu` before JAX starts (the XLA:CPU
    hang, docs/xla-cpu-lapack-deadlock.md), it computes the control rows no other process has
    claimed, into `out`'s cache; then so the design and correlation rows (`_beyond_rows`)."""
    import os

    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    _control_rows(out, _selected_rows(all_cases), YAW_CHECKS if all_cases else (),
                  progress=False)
    _beyond_rows(out, _beyond_items(design, correlation), progress=False)


def _selected_rows(all_cases: bool) -> list:
    """The `CONTROL_ROWS` a run computes: all with `all_cases`, else the default-mode ones."""
    return [r for r in CONTROL_ROWS if all_cases or r[4]]


def _control_tag(name, actuator, yaw=None, basis=None) -> str:
    tag = f"{name}_{actuator}"
    if yaw is not None:
        tag += f"_yaw{yaw:g}"
    if basis is not None:
        tag += "_" + basis.replace(":", "").replace(",", "_").replace("@", "at")
    return tag


def _control_case(out: Path, name: str, actuator: str, area: float, yaw: float | None = None,
                  basis: str | None = None) -> dict:
    """Placement at `area` → layout file and maps; λ_cr bare and patched; λ_max with the
    controller redesigned at each λ: by the paper's procedure (bracketing and bisection from
    one switch-on phase, checked by a sweep), robust (`robust_lambda_max_study`: sweeps with
    `SWEEP_PHASES` switch-on states per λ) on the design model and on the truth plant
    `TRUTH_PLANT`, and with one gain fixed at the paper-procedure λ_max; the suppression
    history there; the spillover of the controller onto truth plants (`spillover_study`);
    the experiments behind the differences from the paper: λ_cr split into the patches' mass
    and stiffness (`patch_effect_study`) for this layout and the case's default one, λ_cr of
    `SHUFFLED_LAYOUTS` random placements of its patches, and the paper's procedure on the
    default layout, at `PAPER_WEIGHT_VARIANTS` and judged after `PAPER_SETTLE_PERIODS`.
    `yaw`, `basis` override the case's. The result is written to `<tag>.json` and reused by a
    rerun with the same inputs; each stage's is written as it ends (`<tag>_<stage>.json`, with
    its wall time, `result["wall_s"]`), so an interrupted `--all` run loses at most the stage
    it was in."""
    from .plotting import plot_control, plot_pass_rate, plot_placement

    case = load_case(name)
    if yaw is not None:
        case = case.replace(yaw=yaw)
    if basis is not None:
        case = case.replace(basis=basis)
    elif is_multi_yaw_basis(case.basis):
        case = case.replace(basis=PATCHED_YAW_BASIS)
    tag = _control_tag(name, actuator, yaw, basis)
    key = {"case": case.inputs(), "actuator": actuator, "area": area,
           "check_points": CHECK_POINTS, "sweep_phases": SWEEP_PHASES,
           "truth_plant": TRUTH_PLANT, "rest_stable_rule": True,
           "truth_plant_weights": dataclasses.asdict(TRUTH_PLANT_WEIGHTS),
           "closed_loop_tolerances": _CLOSED_LOOP_TOLERANCES,
           "spillover": {"plants": list(SPILLOVER_PLANTS),
                         "fractions": list(SPILLOVER_FRACTIONS)}}
    # The inputs of the experiment stages only (`DIFFERENCE_EXPERIMENTS`): changing one
    # recomputes the stages it feeds and the row, not the others.
    experiments = {name: value() for name, value in DIFFERENCE_EXPERIMENTS.items()}
    saved = out / f"{tag}.json"
    cached = load_result(saved, {**key, "experiments": experiments})
    # A row cached before a stage was added resumes at that stage (the others are cached).
    if cached is not None and set(CONTROL_STAGES) <= set(cached.get("wall_s", {})):
        return cached
    wall = {}

    def stage(name, compute):
        """`compute()`, cached in `<tag>_<name>.json` under the row's key (and the stage's
        own experiment inputs) with its wall time: a killed row resumes at its first
        unfinished stage."""
        def timed():
            start = time.perf_counter()
            value = compute()
            return {"result": value, "wall_s": time.perf_counter() - start}

        stage_key = key if name not in experiments else {**key, name: experiments[name]}
        done = _cached(out, f"{tag}_{name}", stage_key, timed)
        wall[name] = done["wall_s"]
        return done["result"]

    def place():
        # Mirror symmetry about y = b/2 where the case has it (`Case.mirror_symmetric`).
        placed = placement_study(case, actuator, area)
        write_layout(out / f"{tag}_layout.toml", placed.layout)
        plot_placement(case.panel.mesh, placed.nfcg, placed.nkfeg, placed.layout,
                       out / f"{tag}_placement.png",
                       f"{case.name}, {actuator}, design λ = {placed.design_lam:.0f}")
        placement = placed.to_dict()
        return {k: placement[k] for k in ("design_lam", "area_fraction", "elements",
                                          "symmetric", "layout")}

    placement = stage("placement", place)
    # The layout as the stage's JSON holds it, so a resumed row acts on the same patches.
    layout = layout_from_dict(placement["layout"], case.panel.mesh, actuator)
    bare = stage("lambda_cr_bare", lambda: float(flutter_boundary(
        assemble(case.panel), float(case.yaw), float(case.ca)).lambda_cr))
    patched = patched_reduced_model(case, layout)
    lambda_cr = patched.lambda_cr(case)
    redesigned = stage("redesigned", lambda: lambda_max_study(
        case, patched=patched, lambda_cr=lambda_cr, check_points=CHECK_POINTS).to_dict())

    def robust(plant, suffix, weights):
        try:
            study = robust_lambda_max_study(case, patched=patched, lambda_cr=lambda_cr,
                                            plant_basis=plant, weights=weights)
        except ValueError as err:  # e.g. not suppressed at every state at the first λ
            return {"error": str(err), "plant": plant or "the design model",
                    "weights": dataclasses.asdict(weights),
                    "points": [p._asdict() for p in getattr(err, "points", ())]}
        plot_pass_rate(study.record, out / f"{tag}_pass_rate_{suffix}.png",
                       f"{case.name}, {actuator}, plant: {plant or case.basis}"
                       + (", truth-plant weights" if suffix == "truth_weights" else ""))
        return study.to_dict()

    # The paper's weights on both plants, and the truth-plant weights on the truth plant (the
    # paper's c_R = 1e-4 destabilises the rest state of every truth plant measured).
    judged = {suffix: stage(f"robust_{suffix}", lambda p=plant, s=suffix, w=weights:
                            robust(p, s, w))
              for plant, suffix, weights in ((None, "design", ControlWeights()),
                                             (TRUTH_PLANT, "truth", ControlWeights()),
                                             (TRUTH_PLANT, "truth_weights",
                                              TRUTH_PLANT_WEIGHTS))}

    def fixed_gain():
        try:
            return lambda_max_study(case, patched=patched, lambda_cr=lambda_cr,
                                    design_lam=redesigned["lambda_max"]).to_dict()
        except ValueError as err:  # the fixed gain fails already at the bracket start
            return {"error": str(err)}

    fixed = stage("fixed", fixed_gain)
    spillover = stage("spillover", lambda: spillover_study(
        case, patched=patched, lambda_cr=lambda_cr).to_dict())

    def suppression_history():
        run = control_study(case, redesigned["lambda_max"], patched=patched)
        plot_control(run.response, run.v_max, out / f"{tag}_suppression.png",
                     f"{case.name}, {actuator}, λ = {run.lam:g}: {run.outcome}")
        history = run.to_dict()
        return {k: history[k] for k in ("lam", "w_max_over_h_open_loop",
                                        "w_max_over_h_controlled", "v_peak",
                                        "v_peak_demanded", "status")}

    history = stage("history", suppression_history)

    # The experiments behind the differences from the paper (`_differences_lines`).
    default = case_layout(case, actuator)
    patch_effect = stage("patch_effect", lambda: {
        "placed": patch_effect_study(case, layout).to_dict(),
        "default": patch_effect_study(case, default).to_dict()})

    def paper_procedure(patched_model, weights=ControlWeights(), settle=SETTLE_PERIODS):
        try:
            return lambda_max_study(case, patched=patched_model, weights=weights,
                                    settle_periods=settle).to_dict()
        except ValueError as err:  # not suppressed at the bracket's start
            return {"error": str(err), "weights": dataclasses.asdict(weights),
                    "settle_periods": settle}

    default_layout = stage("default_layout", lambda: paper_procedure(
        patched_reduced_model(case, default)))
    paper_weights = stage("paper_weights", lambda: [
        paper_procedure(patched, weights) for weights in PAPER_WEIGHT_VARIANTS])
    paper_horizons = stage("paper_horizons", lambda: [
        paper_procedure(patched, settle=settle) for settle in PAPER_SETTLE_PERIODS])

    def patched_lambda_cr(given):
        return float(flutter_boundary(assemble_with_patches(case.panel, given),
                                      float(case.yaw), float(case.ca)).lambda_cr)

    def shuffled():
        found = {"lambda_cr": [], "errors": []}
        for moved in shuffled_layouts(layout, SHUFFLED_LAYOUTS):
            try:
                found["lambda_cr"].append(patched_lambda_cr(moved))
            except RuntimeError as err:  # no boundary found (or confirmed) for this layout
                found["errors"].append(str(err))
        return found

    shuffled_lambda_cr = stage("shuffled_layouts", shuffled)

    def mounted():
        """λ_cr of both layouts bonded on the faces and embedded at `PATCH_DEPTHS` (the
        composite cases; the isotropic one is bonded, as the paper's)."""
        if case.patch_depth is None:
            return None
        return {label: [patched_lambda_cr(dataclasses.replace(given, embedded_depth=depth))
                        for depth in PATCH_DEPTHS]
                for label, given in (("placed", layout), ("default", default))}

    patch_depths = stage("patch_depths", mounted)
    result = {"placement": placement, "lambda_cr_bare": bare, "redesigned": redesigned,
              "robust": judged["design"], "truth": judged["truth"],
              "truth_weights": judged["truth_weights"], "fixed": fixed,
              "spillover": spillover, "history": history, "patch_effect": patch_effect,
              "default_layout": default_layout, "paper_weights": paper_weights,
              "paper_horizons": paper_horizons, "shuffled_lambda_cr": shuffled_lambda_cr,
              "patch_depths": patch_depths, "wall_s": wall}
    save_result(saved, {**key, "experiments": experiments}, result)
    return result


#: The stages of a control row (`_control_case`), in the order they run.
CONTROL_STAGES = ("placement", "lambda_cr_bare", "redesigned", "robust_design", "robust_truth",
                  "robust_truth_weights", "fixed", "spillover", "history", "patch_effect",
                  "default_layout", "paper_weights", "paper_horizons", "shuffled_layouts",
                  "patch_depths")
#: The weights of the paper's procedure besides the default (c_R = 1e-4): eq. 38–39 write
#: Q, R and Q_e with one constant c whose value the paper does not give. c_R over five decades
#: at c_Q = 1, c_e = 1e3, and the one-constant form at c = 1 and 1e5 (c_Q = c_R = c_e = c;
#: c_R = 1 above is that form at c = 1e3, the LQR depending on c_R / c_Q alone): c_e over the
#: decades of `jaxflutter.studies.WEIGHT_GRID`.
PAPER_WEIGHT_VARIANTS = (ControlWeights(c_r=1e-5), ControlWeights(c_r=1e-3),
                         ControlWeights(c_r=1e-2), ControlWeights(c_r=0.1),
                         ControlWeights(c_r=1.0), ControlWeights(c_r=1.0, c_e=1.0),
                         ControlWeights(c_r=1.0, c_e=1e5))
#: The paper's procedure judged sooner after switch-on: LCO periods before the judged window
#: (ours `SETTLE_PERIODS`). The paper says only that the LCO "is then completely suppressed
#: after several input cycles" (its Fig. 5).
PAPER_SETTLE_PERIODS = (4.0, 10.0)
#: Random placements of each row's patches (`shuffled_layouts`, seed 0) whose patched λ_cr
#: show how far the layout alone moves it.
SHUFFLED_LAYOUTS = 24
#: Mountings of the composite cases' patch layers whose λ_cr the summary sets beside the
#: paper's (it says "embedded into composite plates", not how deep): bonded on the faces
#: (None), and embedded 0 (ours, `COMPOSITE_EMBEDDED_DEPTH`), 0.0035, 0.007 (the outer/middle
#: ply interface) and 0.015 in (the deepest two 0.009 in layers fit in 0.048 in) below each face.
PATCH_DEPTHS = (None, 0.0, 0.0035, 0.007, 0.015)
#: The inputs of each experiment stage of a control row, in its stage's cache key.
DIFFERENCE_EXPERIMENTS = {
    "paper_weights": lambda: [dataclasses.asdict(w) for w in PAPER_WEIGHT_VARIANTS],
    "paper_horizons": lambda: list(PAPER_SETTLE_PERIODS),
    "shuffled_layouts": lambda: {"count": SHUFFLED_LAYOUTS, "seed": 0},
    "patch_depths": lambda: list(PATCH_DEPTHS)}


def _stage_times(rows, data) -> list[str]:
    """The wall time (min) of each control row's stages, as each was computed (a row resumed
    over several runs sums its stages' own times; — for a row cached before they were kept)."""
    lines = ["", "Wall time of each row's stages (min; compile included, each on the machine "
             "and load it ran on):", "",
             "| case | actuator | yaw | basis | " + " | ".join(CONTROL_STAGES) + " | total |",
             "|" + " --- |" * (len(CONTROL_STAGES) + 5)]
    for row in rows:
        name, actuator = row[:2]
        d = data[_control_row_tag(row)]
        wall = d.get("wall_s", {})
        cells = [_fmt(wall[s] / 60 if s in wall else None, ".1f") for s in CONTROL_STAGES]
        total = sum(wall.values()) / 60 if len(wall) == len(CONTROL_STAGES) else None
        lines.append(f"| {name} | {actuator} | {d['redesigned']['inputs']['yaw']:g} | "
                     f"{d['redesigned']['inputs']['basis']} | " + " | ".join(cells)
                     + f" | {_fmt(total, '.1f')} |")
    return lines


def _outcome_counts(outcomes) -> str:
    """"a × 3, b × 5" of a list of outcome names, in order of first appearance."""
    names = list(dict.fromkeys(outcomes))
    return ", ".join(f"{n} × {list(outcomes).count(n)}" for n in names)


def _span(label: str, values, paper, spec: str = ".2f", rtol: float = 0.0,
          rounding: float = 0.0) -> str | None:
    """"label: min…max against paper (inside/outside)" of the `values` that are not None,
    inside if within `rtol` (relative) of the span and `rounding` (the paper figure's half
    last digit); None without a paper figure or values."""
    values = [v for v in values if v is not None]
    if paper is None or not values:
        return None
    lo, hi = min(values), max(values)
    inside = lo * (1 - rtol) - rounding <= paper <= hi * (1 + rtol) + rounding
    where = "inside" if inside else "outside"
    return f"{label}: {lo:{spec}}…{hi:{spec}} against {paper:g} ({where})"


def _differences_lines(rows, data) -> list[str]:
    """The summary's account of each difference from the paper (`PAPER_CONTROL`) with the
    experiments behind it: the patched λ_cr, λ_max on the design model, and the truth plant."""
    if not rows:
        return []
    return (["", "### Differences from the paper, and the experiments behind them", "",
             "The paper's yaw Λ is our −Λ (`composite-clamped-yaw`): its Λ = 60° figures are set "
             "beside our −60° row only."] + _patched_lambda_cr_lines(rows, data)
            + _design_model_lines(rows, data) + _truth_plant_lines(rows, data))


def _row_labels(rows, data):
    """(case name, actuator, row data, yaw, basis, paper λ_cr, paper ratio) of each control
    row; the paper's figures None where they do not concern it (the paper's yaw is our −Λ:
    none for a positive yaw)."""
    for name, actuator, yaw, basis, _ in rows:
        d = data[_control_tag(name, actuator, yaw, basis)]
        yaw_, basis_ = d["redesigned"]["inputs"]["yaw"], d["redesigned"]["inputs"]["basis"]
        paper = PAPER_CONTROL[(name, actuator)] if yaw_ <= 0 else (None,) * 4
        yield name, actuator, d, yaw_, basis_, paper[1], paper[3]


def _patched_lambda_cr_lines(rows, data) -> list[str]:
    """The patched λ_cr against the paper's: each row's `patch_effect`, `shuffled_layouts` and
    `patch_depths` stages."""
    lines = ["", "#### λ_cr with the patches on", "",
             "λ_cr of each row's panel (FE, its yaw and C_a) bare, with only the patches' mass "
             "(the host's stiffness kept), only their stiffness (the host's mass kept) and both "
             "(`jaxflutter.studies.patch_effect_study`), for the row's NFCG layout and for the "
             "case's default layout (`jaxflutter.cases.default_layout`) of the same area; and "
             f"λ_cr of {SHUFFLED_LAYOUTS} random placements of the NFCG layout's patches "
             "(`jaxflutter.shuffled_layouts`, seed 0: the same patches, channels and sensors on "
             "other elements; min…max, median). The composite cases' patches are embedded at "
             "the faces (`jaxflutter.cases.COMPOSITE_EMBEDDED_DEPTH`).", "",
             "| case | actuator | yaw | basis | layout | area | bare | mass only | "
             "stiffness only | both | paper |", "|" + " --- |" * 11]
    spans, mass_moves = {}, []
    for name, actuator, d, yaw_, basis_, paper, _ in _row_labels(rows, data):
        paper_cell = _fmt(paper, "g") if paper else "—"
        both = spans.setdefault((name, actuator, yaw_), (paper, []))[1]
        for which, label in (("placed", "NFCG"), ("default", "default")):
            e = d["patch_effect"][which]
            mass_moves.append(e["mass"] / e["bare"] - 1)
            both.append(e["both"])
            lines.append(f"| {name} | {actuator} | {yaw_:g} | {basis_} | {label} | "
                         f"{e['area_fraction']:.3f} | {e['bare']:.1f} | {e['mass']:.1f} | "
                         f"{e['stiffness']:.1f} | {e['both']:.1f} | {paper_cell} |")
        moved = d["shuffled_lambda_cr"]
        both += moved["lambda_cr"]
        failed = f", {len(moved['errors'])} without a boundary" if moved["errors"] else ""
        lines.append(f"| {name} | {actuator} | {yaw_:g} | {basis_} | NFCG's patches placed at "
                     f"random ×{len(moved['lambda_cr'])}{failed} | "
                     f"{d['patch_effect']['placed']['area_fraction']:.3f} | "
                     f"{d['patch_effect']['placed']['bare']:.1f} | | | "
                     f"{min(moved['lambda_cr']):.1f}…{max(moved['lambda_cr']):.1f} (median "
                     f"{np.median(moved['lambda_cr']):.1f}) | {paper_cell} |")
    verdicts = [_span(f"{n}, {a}, Λ = {y:g}°", v, p, ".1f")
                for (n, a, y), (p, v) in spans.items()]
    lines += ["", f"The patches' mass alone moves λ_cr by {100 * min(mass_moves):+.0f} % to "
              f"{100 * max(mass_moves):+.0f} % on the two layouts, by where it sits: at equal "
              "area the patched λ_cr is set by the layout, which the paper gives only as "
              "figures (its Figs. 4, 6, 8, 11). Our patched λ_cr over all the layouts above "
              "against the paper's: " + "; ".join(v for v in verdicts if v) + "."]
    mounted = [row for row in _row_labels(rows, data) if row[2].get("patch_depths")]
    if mounted:
        labels = ["bonded" if d is None else f"{d:g} in" for d in PATCH_DEPTHS]
        lines += ["", "The composite cases' mounting, which the paper does not give (\"embedded "
                  "into composite plates\"): λ_cr with both layouts bonded on the faces and "
                  "embedded at depths below each face (ours 0).", "",
                  "| case | actuator | yaw | layout | " + " | ".join(labels) + " | paper |",
                  "|" + " --- |" * (5 + len(labels))]
        depth_verdicts = []
        for name, actuator, d, yaw_, _, paper, _ in mounted:
            for which, label in (("placed", "NFCG"), ("default", "default")):
                values = d["patch_depths"][which]
                lines.append(f"| {name} | {actuator} | {yaw_:g} | {label} | " + " | ".join(
                    f"{v:.1f}" for v in values) + f" | {_fmt(paper, 'g') if paper else '—'} |")
                depth_verdicts.append(_span(f"{name}, {actuator}, Λ = {yaw_:g}°, {label}",
                                            values, paper, ".1f"))
        lines += ["", "Over the mountings: " + "; ".join(v for v in depth_verdicts if v)
                  + "."]
    return lines


def _design_model_lines(rows, data) -> list[str]:
    """The paper's procedure on the design model against the paper's ratio: each row's
    `paper_weights`, `paper_horizons` and `default_layout` stages."""
    heads = [f"c_R = {w.c_r:g}" + (f", c_e = {w.c_e:g}" if w.c_e != ControlWeights().c_e
                                    else "") for w in PAPER_WEIGHT_VARIANTS]
    columns = [heads[0], f"c_R = {ControlWeights().c_r:g} (ours)", *heads[1:],
               *(f"judged after {k:g}" for k in PAPER_SETTLE_PERIODS), "default layout"]
    lines = ["", "#### λ_max/λ_cr on the design model: the weights, the judged horizon and "
             "the layout", "",
              "The paper's procedure (one switch-on phase, bracketing and bisection, the design "
              "model) with what the paper leaves free. The weights: eq. 38–39 write Q, R and "
              "Q_e with one constant c and give no value; c_R at c_Q = 1, c_e = 1e3 "
              f"(ours c_R = {ControlWeights().c_r:g}); c_R = 1 is the one-constant form at "
              "c = 1e3, c_R = 1 with c_e = 1 or 1e5 that form at c = 1 or 1e5 (the LQR depends "
              "on c_R / c_Q alone). The "
              "horizon: the paper says only that the LCO is \"completely suppressed after "
              f"several input cycles\"; ours judges the last {WINDOW_PERIODS:g} of "
              f"{SETTLE_PERIODS + WINDOW_PERIODS:g} LCO periods after switch-on, the columns "
              f"\"judged after k\" the {WINDOW_PERIODS:g} after k (our weights). The layout: "
              "our weights and horizon on the case's default layout (its own λ_cr). — [k]: no "
              "λ_max, for the reason listed under the table.", "",
              "| case | actuator | yaw | basis | " + " | ".join(columns) + " | paper |",
              "|" + " --- |" * (5 + len(columns))]
    weights_spans, horizon_spans, notes = [], [], []
    for name, actuator, d, yaw_, basis_, _, paper in _row_labels(rows, data):
        r = d["redesigned"]
        runs = [d["paper_weights"][0], r, *d["paper_weights"][1:], *d["paper_horizons"],
                d["default_layout"]]
        cells = []
        for column, x in zip(columns, runs):
            if "error" in x:
                notes.append(f"- [{len(notes) + 1}] {name}, {actuator}, Λ = {yaw_:g}°, "
                             f"{basis_}, {column}: {x['error']}")
                cells.append(f"— [{len(notes)}]")
            else:
                cells.append(f"{x['ratio']:.2f}" + (f" (λ_cr {x['lambda_cr']:.1f})"
                                                     if column == columns[-1] else ""))
        ratios = [x.get("ratio") for x in runs]
        by_weights = ratios[:len(heads) + 1]
        by_horizon = ratios[len(heads) + 1:-1]
        label = f"{name}, {actuator}, Λ = {yaw_:g}°, {basis_}"
        # Within λ_max's bisection width and the paper's rounding (ratios to 0.01) is inside.
        weights_spans.append(_span(label, by_weights, paper, rtol=BISECTION_RTOL,
                                   rounding=0.005))
        horizon_spans.append(_span(label, [*by_horizon, r["ratio"]], paper,
                                   rtol=BISECTION_RTOL, rounding=0.005))
        lines.append(f"| {name} | {actuator} | {yaw_:g} | {basis_} | " + " | ".join(cells)
                     + f" | {_fmt(paper, 'g') if paper else '—'} |")
    if notes:
        lines += ["", *notes]
    lines += ["", "Over the weights, the ratio on the design model spans: "
              + "; ".join(v for v in weights_spans if v) + ". Over the horizons "
              f"({', '.join(f'{k:g}' for k in PAPER_SETTLE_PERIODS)} and our "
              f"{SETTLE_PERIODS:g} periods): " + "; ".join(v for v in horizon_spans if v)
              + f" (inside: within λ_max's bisection width, {100 * BISECTION_RTOL:g} %, and "
              "the paper's rounding to 0.01). Where the paper's ratio lies inside a span, what "
              "the paper leaves unstated can account for the difference; no value is the "
              "paper's, so none is chosen to match."]
    return lines


def _truth_plant_lines(rows, data) -> list[str]:
    """The design model's robust λ_max beside the truth plant's, with the design model's first
    failure and the truth loop's rest growth (each row's robust records and spillover)."""
    k = list(SPILLOVER_FRACTIONS).index(BRACKET_START)
    lines = ["", "#### The truth plant", "",
              "The paper judges λ_max on the model the controller was designed on. The same "
              f"controllers on the converged patched panel ({TRUTH_PLANT}; robust λ_max, "
              f"{SWEEP_PHASES} switch-on states): the first failure's outcomes on the design "
              "model, the growth rate (per unit τ) of the truth loop linearised about rest at "
              f"{BRACKET_START:g} λ_cr with the filter's estimate and with the exact "
              "state (the spillover table), and λ_max/λ_cr with the truth-plant weights.", "",
              "| case | actuator | yaw | basis | design model | its first failure | "
              f"truth plant, our weights | rest growth at {BRACKET_START:g} λ_cr "
              "(estimate / exact state) | truth plant, truth-plant weights | paper |",
              "|" + " --- |" * 10]

    def ratio(x):
        return "none found" if "error" in x else f"{x['ratio']:.2f}"

    for name, actuator, d, yaw_, basis_, _, paper in _row_labels(rows, data):
        robust = d["robust"]
        first = ("—" if "error" in robust else _outcome_counts(next(
            p["outcomes"] for p in robust["points"] if p["lam"] == robust["lambda_fail"])))
        spill = d["spillover"]
        growth = spill["rest_growth"].get(TRUTH_PLANT, [np.nan] * (k + 1))[k]
        exact = spill.get("state_feedback_growth", {}).get(TRUTH_PLANT, [np.nan] * (k + 1))[k]
        lines.append(f"| {name} | {actuator} | {yaw_:g} | {basis_} | {ratio(robust)} | {first} "
                     f"| {ratio(d['truth'])} | {growth:+.3g} / {exact:+.3g} | "
                     f"{ratio(d['truth_weights'])} | {_fmt(paper, 'g') if paper else '—'} |")
    lines += ["", "A positive rest growth with the estimate and a negative one with the exact "
              "state: the filter, built on the truncated model, drives the modes it lacks "
              "(spillover); positive with both: the truncated model's gain itself fails. "
              "`open_loop_diverged` at the first failure: the design model's own open loop "
              "diverges there instead of settling to an LCO, so the design-model λ_max is a "
              "bound set by the model, not by the controller."]
    return lines


def _robustness_basis(yaw_deg: float) -> str:
    """The basis of the yaw-robustness check (paper Fig. 13): the paper's multi-yaw AEM set on
    the side of `yaw_deg`, as its span on the patched panel (`span_basis`: one of its seven
    directions is dependent there)."""
    return multi_yaw_basis(yaw_deg, span=True)


#: c_R of the Fig. 13 check besides the default (`ControlWeights`): the paper gives no weight
#: constants, and whether a gain designed at one yaw stabilises the flutter mode of another
#: depends on them.
ROBUSTNESS_C_R = (1e-3, 1e-2)


def _yaw_robustness(out: Path, layout_file: Path, yaw_design: float, yaw_test: float,
                    lam: float = 600.0) -> dict:
    """Paper Fig. 13: the layout designed at `yaw_design` at `yaw_test` and λ = 600, on one
    basis for both yaws (`_robustness_basis`), with the LQR gain designed at `yaw_design` and
    kept unchanged (the headline; the EKF's model is at the yaw it runs at), and — to separate
    the gain from the layout — redesigned at `yaw_test`; and the unchanged controller at its
    own yaw; with the default weights (the headline) and with each c_R of `ROBUSTNESS_C_R`.
    Each run is made on the design model and on the truth plant `TRUTH_PLANT` at the yaw it
    runs at, and reports the largest real part of its loop linearised about rest
    (`closed_loop_spectrum`: LQR + steady Kalman gain; positive: no saturation explains a
    failure, the linear loop itself is unstable)."""
    from .control import closed_loop, closed_loop_spectrum, controller_gain
    from .plotting import plot_control

    case = load_case("composite-clamped-yaw").replace(yaw=yaw_design,
                                                      basis=_robustness_basis(yaw_design))
    patched = patched_reduced_model(case, read_layout(layout_file, case.panel.mesh, "mfc"))
    layout, rom = patched.layout, patched.rom
    truth = {y: patched.reduced_model(TRUTH_PLANT, y) for y in (yaw_design, yaw_test)}
    v_max, ca = float(layout.material.v_max), float(case.ca)

    def run(gain, run_yaw, weights, plant):
        r = closed_loop(rom, gain, lam, run_yaw, ca, v_max=v_max, weights=weights, plant=plant)
        try:
            growth = float(closed_loop_spectrum(rom, gain, lam, run_yaw, ca, weights=weights,
                                                plant=plant)[0].real)
        except ValueError:  # no stabilising Kalman gain at this yaw
            growth = float("nan")
        return r, {"status": r.outcome_name,
                   "w_max_over_h_open_loop": float(r.w_max_over_h_open_loop),
                   "w_max_over_h_controlled": float(r.w_max_over_h_controlled),
                   "v_peak": float(r.v_peak), "v_peak_demanded": float(r.v_peak_demanded),
                   "linear_max_real": growth}

    by_weight = {}
    for weights in (ControlWeights(), *(ControlWeights(c_r=c) for c in ROBUSTNESS_C_R)):
        gains = {y: controller_gain(rom, lam, y, ca, weights) for y in (yaw_design, yaw_test)}
        runs = {}
        for key, gain_yaw, run_yaw in (("unchanged", yaw_design, yaw_test),
                                       ("redesigned", yaw_test, yaw_test),
                                       ("at_design_yaw", yaw_design, yaw_design)):
            r, runs[key] = run(gains[gain_yaw], run_yaw, weights, None)
            runs[key]["gain_yaw"], runs[key]["yaw"] = gain_yaw, run_yaw
            _, runs[key]["truth_plant"] = run(gains[gain_yaw], run_yaw, weights, truth[run_yaw])
            if key == "unchanged" and weights == ControlWeights():
                plot_control(r, v_max, out / f"composite_yaw{yaw_test:g}_with_yaw"
                             f"{yaw_design:g}_controller.png", f"Λ = {yaw_design:g}° "
                             f"controller at Λ = {yaw_test:g}°, λ = {lam:g}: {r.outcome_name}")
        by_weight[weights.c_r] = runs
    runs = by_weight[ControlWeights().c_r]
    return {"lam": lam, "yaw_design": yaw_design, "yaw_test": yaw_test,
            "basis": case.basis, "basis_size": rom.size,
            **runs["unchanged"], "truth_plant": TRUTH_PLANT, "runs": runs,
            "runs_by_c_r": {f"{c:g}": v for c, v in by_weight.items()}}


#: The yaw-robustness checks of `--all` (paper Fig. 13): (the yaw the yawed composite's MFC
#: row designs its layout and controller at, the yaw they are tried at).
YAW_CHECKS = ((60.0, 15.0), (-60.0, -15.0))


def _yaw_check_key(yaw_design: float, yaw_test: float) -> str:
    return f"yaw{yaw_test:g}_with_yaw{yaw_design:g}_controller"


def _yaw_check(out: Path, yaw_design: float, yaw_test: float) -> dict:
    """`_yaw_robustness` of the layout the `yaw_design` row placed, cached in `out` under its
    inputs; if that row's placement is not written yet (another process is running the row),
    after the row."""
    tag = _control_tag("composite-clamped-yaw", "mfc", yaw_design)
    layout_file = out / f"{tag}_layout.toml"
    if not layout_file.exists():
        _lock(out / f"{tag}.lock", wait=True).close()
    return _cached(
        out, _yaw_check_key(yaw_design, yaw_test),
        {"layout": layout_file.read_text() if layout_file.exists() else None,
         "yaw_design": yaw_design, "yaw_test": yaw_test, "c_r": list(ROBUSTNESS_C_R),
         "basis": _robustness_basis(yaw_design), "truth_plant": TRUTH_PLANT,
         "closed_loop_tolerances": _CLOSED_LOOP_TOLERANCES},
        lambda: _yaw_robustness(out, layout_file, yaw_design, yaw_test))


def _control_study(out: Path, all_cases: bool) -> tuple[dict, list[str]]:
    """λ_max/λ_cr of the paper's cases (`CONTROL_ROWS`; the default-mode rows unless
    `all_cases`)."""
    rows = _selected_rows(all_cases)
    data = _control_rows(out, rows, YAW_CHECKS if all_cases else ())
    lines = ["", "## Active control: placement and λ_max", "",
             "NFCG/NKFEG placement (design λ = 1.5 λ_coalescence of the bare panel, 2/3 of the "
             "area to actuators, two channels each; mirror-symmetric about y = b/2 for the "
             "isotropic panel, not for the ±40° laminate, which lacks that symmetry); LQR "
             "(c_Q = 1, c_R = 1e-4) + EKF (c_e = 1e3, X̂(0) = 0); open-loop LCO developed over "
             f"τ = 60, then 22 of its periods closed loop (Dopri8, rtol "
             f"{LCOSettings().closed_loop_rtol:g}); suppressed if W_max/h < 0.01 over the "
             "last 2; V clipped at V_max (PZT5A 820 V, MFC 2000 V); λ_max by bracketing (×1.25 "
             f"from 1.1 λ_cr) and bisection (0.5 %), checked by a vectorised sweep of "
             f"{CHECK_POINTS} λ; λ_cr with the patches on (FE, 12 lowest AEMs). Bases: the "
             "case's (2 AEMs isotropic, 6 AEMs composite) computed on the patched panel; the "
             f"yawed panel uses {PATCHED_YAW_BASIS} at its yaw (the paper's multi-yaw set is "
             "numerically dependent on the patched panel).",
             "", "| case | actuator | yaw | basis | area | λ_cr bare | λ_cr patched | λ_max "
             "(paper's procedure) | λ_max/λ_cr | sweep consistent (conservative λ_max) | "
             f"λ_max robust, design model | λ_max robust, truth plant {TRUTH_PLANT} | "
             f"λ_max robust, truth plant {TRUTH_PLANT}, truth-plant weights | "
             "λ_max fixed gain | paper area, λ_cr, λ_max, ratio |",
             "|" + " --- |" * 15]
    failures = []
    for name, actuator, yaw, basis, _ in rows:
        d = data[_control_tag(name, actuator, yaw, basis)]
        r, f = d["redesigned"], d["fixed"]
        paper = PAPER_CONTROL[(name, actuator)]
        fixed = ("—" if "error" in f else f"{f['lambda_max']:.1f} ({f['ratio']:.2f})")
        robust = []
        for which in ("robust", "truth", "truth_weights"):
            x = d[which]
            if "error" in x:
                weights = " (truth-plant weights)" if which == "truth_weights" else ""
                failures.append(f"- {name}, {actuator}, Λ = {r['inputs']['yaw']:g}°, basis "
                                f"{r['inputs']['basis']}, plant {x['plant']}{weights}: "
                                f"{x['error']}")
                robust.append(f"failed [{len(failures)}]")
            else:
                robust.append(f"{x['lambda_max']:.1f} ({x['ratio']:.2f})")
        lines.append(f"| {name} | {actuator} | {r['inputs']['yaw']:g} | "
                     f"{r['inputs']['basis']} | {d['placement']['area_fraction']:.3f} | "
                     f"{d['lambda_cr_bare']:.1f} | "
                     f"{r['lambda_cr']:.1f} | {r['lambda_max']:.1f} | {r['ratio']:.2f} | "
                     f"{r['consistent']} ({_fmt(r.get('lambda_max_conservative'), '.1f')}) | "
                     f"{robust[0]} | {robust[1]} | {robust[2]} | {fixed} | "
                     f"{paper[0]:.3f}, {paper[1]:g}, "
                     f"{paper[2]:g}, {paper[3]:g} |")
    if failures:
        lines += ["", "Robust λ_max not found:", "", *failures]
    lines += ["", "The paper's procedure: the controller switched on at one phase of the "
              "developed LCO, λ_max by bracketing and bisection. Robust "
              f"(`jaxflutter.robust_lambda_max`): sweeps of {SWEEP_POINTS} λ from "
              f"{BRACKET_START:g} λ_cr (× {SWEEP_GROWTH:g} each), "
              f"{SWEEP_PHASES} switch-on states per λ over the developed motion, a λ suppressed "
              "only if every run is (panel-wide W_max/h < 0.01 over the last 2 periods, or "
              "returning to rest unsaturated), λ_max the last such λ below the first failure, "
              "refined to 0.5 %; each λ's pass rate in `<tag>_pass_rate_<plant>.png` and the "
              "JSON. On the truth plant the controller designed on the row's basis acts on the "
              f"patched panel in {TRUTH_PLANT} at the same λ0 and yaw: its open loop, switch-on "
              "states, sensor charges and verdicts; with the paper's weights, and with the "
              "truth-plant weights (`jaxflutter.control.TRUTH_PLANT_WEIGHTS`: c_Q = "
              f"{TRUTH_PLANT_WEIGHTS.c_q:g}, c_R = {TRUTH_PLANT_WEIGHTS.c_r:g}, c_e = "
              f"{TRUTH_PLANT_WEIGHTS.c_e:g}, ε = {TRUTH_PLANT_WEIGHTS.r_e_regularisation:g}; "
              "c_R = 1e-4 makes the loop unstable about rest on every truth plant measured). "
              "The fixed gain is designed once at the paper-procedure λ_max and kept for every "
              "λ. A sweep that is not consistent found the suppression boundary ragged (a λ "
              "below λ_max failing or one above it passing): the closed loop near the boundary "
              "depends on the switch-on state. Figures: `<tag>_placement.png` (maps and "
              "layout), `<tag>_suppression.png` (the run at λ_max, as paper Fig. 5)."]
    lines += _stage_times(rows, data)
    lines += ["", "### Spillover: the same controllers on truth plants", "",
              "The controller of each row (LQR at each λ and the steady Kalman gain, on the "
              "row's basis) with its loop linearised about rest, on the design model and on "
              "truth plants of the same patched panel (more AEMs at the same λ0 and yaw): the "
              "largest real part of the loop's eigenvalues per unit τ "
              "(`jaxflutter.closed_loop_spectrum`); positive: the rest state is unstable, so "
              "no run can return to it, whatever the saturation does further out; where positive, "
              "the frequency |Im s| of that eigenvalue follows (rad per unit τ), and the design "
              "model's row gives its band (its highest open-loop frequency at that λ): an "
              "unstable eigenvalue above the band is a truncated mode the controller "
              "destabilises through the actuators and sensors (spillover). A plant's "
              "\"exact state\" row feeds the LQR gain the plant's state projected on the "
              "design basis instead of the filter's estimate: positive there, the truncated "
              "model itself fails, not the estimator. — : no "
              "stabilising LQR or Kalman gain on the design model.", "",
              "| case | actuator | plant | " + " | ".join(f"{f:g} λ_cr" for f in
                                                        SPILLOVER_FRACTIONS) + " |",
              "| --- | --- | --- |" + " --- |" * len(SPILLOVER_FRACTIONS)]
    for name, actuator, yaw, basis, _ in rows:
        spill = data[_control_tag(name, actuator, yaw, basis)]["spillover"]
        band = spill.get("design_band")
        for plant, growth in spill["rest_growth"].items():
            design = plant == spill["basis"]
            label = f"{plant} (design)" if design else plant
            frequency = spill.get("rest_frequency", {}).get(plant)
            cells = []
            for k, g in enumerate(growth):
                cell = "—" if not np.isfinite(g) else f"{g:+.3g}"
                if design and band:
                    cell += f" (band {band[k]:.0f})"
                elif frequency and np.isfinite(g) and g > 0:
                    cell += f" at {frequency[k]:.0f}"
                cells.append(cell)
            lines.append(f"| {name} | {actuator} | {label} | " + " | ".join(cells) + " |")
            # Rows cached before the exact-state growth was computed have none.
            exact = spill.get("state_feedback_growth", {}).get(plant)
            if exact is not None and not design:
                lines.append(f"| {name} | {actuator} | {plant}, exact state | " + " | ".join(
                    "—" if not np.isfinite(g) else f"{g:+.3g}" for g in exact) + " |")
    if all_cases:
        for yaw_design, yaw_test in YAW_CHECKS:
            y = data[_yaw_check_key(yaw_design, yaw_test)]
            lines += ["", f"Paper Fig. 13: the Λ = {yaw_design:g}° layout at "
                      f"Λ = {yaw_test:g}°, λ = {y['lam']:g}, basis {y['basis']} "
                      f"({y['basis_size']} modes on the patched panel: one basis for both "
                      f"yaws, as the paper's; less accurate at Λ = {yaw_design:g}° than the "
                      f"{PATCHED_YAW_BASIS.split(':')[1]} AEMs at the flight yaw of the λ_max "
                      "table), on that basis and on the truth plant "
                      f"{TRUTH_PLANT} at the yaw of the run (the controller's LQR gain "
                      "and EKF on the basis; the EKF's model at the yaw of the run), W_max/h "
                      "open loop → closed loop:"]
            labels = {"unchanged": f"Λ = {yaw_design:g}° controller, unchanged, at "
                                   f"Λ = {yaw_test:g}° (the paper's check)",
                      "redesigned": f"controller redesigned at Λ = {yaw_test:g}°",
                      "at_design_yaw": f"Λ = {yaw_design:g}° controller at its own yaw"}
            for i, (c_r, runs) in enumerate(y["runs_by_c_r"].items()):
                lines.append(f"- c_R = {c_r}" + (" (the default)" if i == 0 else "") + ":")
                for k, label in labels.items():
                    # The truth plant is the cache key's `TRUTH_PLANT` (rows cached before
                    # this fix hold the headline's truth-plant run under "truth_plant").
                    for plant, r in ((y["basis"], runs[k]),
                                     (TRUTH_PLANT, runs[k]["truth_plant"])):
                        lines.append(f"  - {label}, plant {plant}: "
                                     f"{_fmt(r['w_max_over_h_open_loop'])} → "
                                     f"{_fmt(r['w_max_over_h_controlled'], '.2e')} "
                                     f"({r['status']}), peak voltage {_fmt(r['v_peak'], '.0f')} "
                                     f"V (demanded {_fmt(r['v_peak_demanded'], '.0f')} V); loop "
                                     "linearised about rest: max Re s "
                                     f"{_fmt(r['linear_max_real'], '.3g')}.")
    lines += _differences_lines(rows, data)
    return data, lines


#: The rows of the design comparison (`--design`) and of the objective correlation
#: (`--correlation`): (case, actuator, yaw override, the controller's basis override). The
#: isotropic rows use 6 AEMs: every 2-AEM controller measured is unstable about rest on the
#: truth plant (the control study's aem:2 row), so it would leave no λ_max to compare.
DESIGN_ROWS = (
    ("isotropic-ss", "pzt5a", None, "aem:6"),
    ("isotropic-ss", "pzt5a", 60.0, "aem:6"),
    ("composite-clamped", "mfc", None, None),
    ("composite-clamped-yaw", "mfc", -60.0, None),
)
CORRELATION_ROWS = DESIGN_ROWS
#: Continuation stages of the gains' tuning in each design row (`rest_growth_gains`' own
#: default; the tuning stops at the first stage that does not raise the rest-stable limit).
DESIGN_GAIN_STAGES = 4
#: What each design row tunes its gains by (`rest_growth_design(gain_objective=…)`): the
#: candidate that ranks that case's layouts best in the correlation table (`--correlation`,
#: docs/results.md) — the rest growth, but the soft pass rate for the composite at Λ = 0
#: (ρ 0.82 against the rest margin's 0.77), whose gain-norm λ_max (1.57 λ_cr) is also below
#: its rest-stable limit (1.7), so the rest state is not what limits it.
DESIGN_GAIN_OBJECTIVES = {("composite-clamped", "mfc", None, None): "pass-rate"}


def _beyond_case(name: str, yaw: float | None, basis: str | None):
    """The case of a `DESIGN_ROWS` row: the yaw and the controller's basis overridden, the
    yawed composite on `PATCHED_YAW_BASIS` as in the control study."""
    case = load_case(name)
    if yaw is not None:
        case = case.replace(yaw=yaw)
    if basis is not None:
        return case.replace(basis=basis)
    if is_multi_yaw_basis(case.basis):
        return case.replace(basis=PATCHED_YAW_BASIS)
    return case


def _design_case(out: Path, name: str, actuator: str, yaw: float | None,
                 basis: str | None) -> dict:
    """One row of the design table: `rest_growth_design` of the NFCG/NKFEG layout at the
    paper's area on the truth plant `TRUTH_PLANT` with `TRUTH_PLANT_WEIGHTS` — the layout by
    swaps, the gains (`DESIGN_GAIN_STAGES`, by `DESIGN_GAIN_OBJECTIVES`), both — each judged
    by the robust λ_max there; cached in `design_<tag>.json`, checkpointed in
    `design_<tag>_checkpoint.json`."""
    case = _beyond_case(name, yaw, basis)
    tag = f"design_{_control_tag(name, actuator, yaw, basis)}"
    area = PAPER_CONTROL[(name, actuator)][0]
    objective = DESIGN_GAIN_OBJECTIVES.get((name, actuator, yaw, basis), "rest-growth")
    key = {"case": case.inputs(), "actuator": actuator, "area": area, "plant": TRUTH_PLANT,
           "weights": dataclasses.asdict(TRUTH_PLANT_WEIGHTS),
           "gain_stages": DESIGN_GAIN_STAGES, "sweep_phases": SWEEP_PHASES,
           "closed_loop_tolerances": _CLOSED_LOOP_TOLERANCES}
    if objective != "rest-growth":  # a row by the rest growth keeps the key it had
        key["gain_objective"] = objective

    def compute():
        start = time.perf_counter()
        placed = placement_study(case, actuator, area)
        try:
            study = rest_growth_design(
                case, placed.layout, actuator=actuator, plant_basis=TRUTH_PLANT,
                weights=TRUTH_PLANT_WEIGHTS, gain_stages=DESIGN_GAIN_STAGES,
                gain_objective=objective, checkpoint=out / f"{tag}_checkpoint.json")
        except ValueError as err:  # e.g. the gain-norm layout has no λ_max on the plant
            return {"error": str(err), "inputs": case.inputs()}
        write_layout(out / f"{tag}_layout.toml", study.designed_layout)
        return {**study.to_dict(), "total_wall_s": time.perf_counter() - start}

    return _cached(out, tag, json.loads(json.dumps(key)), compute)


def _beyond_items(design: bool, correlation: bool) -> list:
    """The design and correlation rows a run computes, as `_beyond_rows` items."""
    return ([("design", row) for row in DESIGN_ROWS] if design else []) + (
        [("correlation", row) for row in CORRELATION_ROWS] if correlation else [])


def _beyond_tag(item) -> str:
    """The cache and lock name of a `_beyond_rows` item (`design_<tag>`, `correlation_<tag>`)."""
    kind, row = item
    return f"{kind}_{_control_tag(*row)}"


def _beyond_rows(out: Path, items, progress: bool = True) -> dict:
    """`_design_case` or `_correlation_case` of each of `items` (`_beyond_items`' form), shared
    with any other process computing them into `out` (`_each_claimed`), in their order."""
    data = {}
    for item in tqdm(_each_claimed(out, items, _beyond_tag), total=len(items),
                     desc="beyond the paper", unit="case", disable=not progress or not items):
        kind, row = item
        data[_beyond_tag(item)] = (_design_case if kind == "design" else _correlation_case)(
            out, *row)
    return {_beyond_tag(item): data[_beyond_tag(item)] for item in items}


def _design_study(out: Path) -> tuple[dict, list[str]]:
    """The design table: per `DESIGN_ROWS` row, the truth plant's robust λ_max of the
    gain-norm layout against the designed layout, the tuned gains and both."""
    data = _beyond_rows(out, _beyond_items(design=True, correlation=False))
    designs = (("designed", "layout"), ("gain_norm_tuned", "gains"),
               ("designed_tuned", "layout and gains"))
    lines = ["", "## Beyond the paper: layouts and gains designed against the truth plant", "",
             "Per case: the gain-norm (NFCG/NKFEG) layout at the paper's area; the layout "
             "refined by swap moves that lower the rest growth of the loop on the truth plant "
             f"{TRUTH_PLANT} just past the gain-norm layout's rest-stable limit (each swap on "
             "its own patched panel; `jaxflutter.studies.rest_growth_design`); the controller "
             "weights (c_R, per-mode weights, c_e) tuned on each layout by continuation in λ "
             f"(at most {DESIGN_GAIN_STAGES} stages), by the same rest growth "
             "(`rest_growth_gains`) or by the truth plant's soft pass rate just past each "
             "stage's judged λ_max (`pass_rate_gains`; the best stage's λ_max), whichever "
             "ranks the case's layouts better in the correlation table below "
             "(`DESIGN_GAIN_OBJECTIVES`); all at the gain-norm layout's area, channels, "
             "sensors and "
             f"V_max, from the truth-plant weights. Each judged by the robust λ_max "
             f"({SWEEP_PHASES} switch-on states) on its own patched panel's {TRUTH_PLANT}. "
             "Demanded peak voltage and control energy at each λ_max; the wall time of the "
             "search, the gains and the judges on one core (as first run, if resumed).", "",
             "| case | yaw | controller | λ_cr | rest-stable limit (λ/λ_cr) | λ_max gain-norm | "
             "gains tuned by | "
             + " | ".join(f"λ_max {label} (change)" for _, label in designs)
             + " | V peak demanded / control energy at λ_max: gain-norm → best | wall min |",
             "| --- |" + " --- |" * 11]
    for (name, actuator, yaw, basis), r in zip(DESIGN_ROWS, data.values()):
        if "error" in r:
            lines.append(f"| {name} | {r['inputs']['yaw']:g} | {r['inputs']['basis']} | "
                         f"failed: {r['error']} |" + " |" * 8)
            continue
        judged = r["judged"]
        base = judged["gain_norm"]
        if "error" in base:
            lines.append(f"| {name} | {r['inputs']['yaw']:g} | "
                         f"{r['inputs']['basis']} | {r['lambda_cr']:.1f} | "
                         f"{_fmt(r['rest_stable_limit'], 'g')} | failed: {base['error']} |"
                         + " |" * 6)
            continue

        def cell(j):
            if j is None:
                return "—"
            if "error" in j:
                return f"failed: {j['error']}"
            return f"{j['lambda_max']:.1f} ({j['lambda_max'] / base['lambda_max'] - 1:+.1%})"

        # By the pass rate each gains stage is judged ("<layout>_tuned", "…_tuned_2", …, on
        # while λ_max rises): the design's is the best of them.
        stages = {k: [v for n, v in judged.items() if n == k or re.fullmatch(rf"{k}_\d+", n)]
                  for k, _ in designs}
        chosen = {k: max((v for v in vs if "error" not in v), key=lambda v: v["lambda_max"],
                         default=vs[0] if vs else None) for k, vs in stages.items()}
        found = [j for j in chosen.values() if j is not None and "error" not in j]
        best = max(found, key=lambda j: j["lambda_max"], default=base)
        objective = DESIGN_GAIN_OBJECTIVES.get((name, actuator, yaw, basis), "rest-growth")
        lines.append(
            f"| {name} | {r['inputs']['yaw']:g} | {r['inputs']['basis']} | "
            f"{r['lambda_cr']:.1f} | {_fmt(r['rest_stable_limit'], 'g')} | "
            f"{base['lambda_max']:.1f} | {objective} | "
            + " | ".join(cell(chosen[k]) for k, _ in designs)
            + f" | {base['v_peak_demanded_at_lambda_max']:.0f} V / "
            f"{_fmt(base['control_energy_at_lambda_max'], '.3g')} → "
            f"{best['v_peak_demanded_at_lambda_max']:.0f} V / "
            f"{_fmt(best['control_energy_at_lambda_max'], '.3g')} | "
            f"{sum(r['wall_s'].values()) / 60:.1f} |")
    return data, lines


#: Random and perturbed (1–3 swaps) layouts per row, besides the gain-norm one.
CORRELATION_LAYOUTS = (15, 15)


def _correlation_case(out: Path, name: str, actuator: str, yaw: float | None,
                      basis: str | None) -> dict:
    """`layout_correlation_study` of one `CORRELATION_ROWS` row around its NFCG/NKFEG layout at
    the paper's area, judged on `TRUTH_PLANT` with `TRUTH_PLANT_WEIGHTS`: cached in
    `correlation_<tag>.json`, each layout checkpointed as it ends
    (`correlation_<tag>_layouts.json`), so an interrupted run resumes at its next layout."""
    case = _beyond_case(name, yaw, basis)
    tag = f"correlation_{_control_tag(name, actuator, yaw, basis)}"
    area = PAPER_CONTROL[(name, actuator)][0]
    random, perturbed = CORRELATION_LAYOUTS
    key = {"case": case.inputs(), "actuator": actuator, "area": area, "plant": TRUTH_PLANT,
           "weights": dataclasses.asdict(TRUTH_PLANT_WEIGHTS), "layouts": [random, perturbed],
           "sweep_phases": SWEEP_PHASES, "closed_loop_tolerances": _CLOSED_LOOP_TOLERANCES}

    def compute():
        start = time.perf_counter()
        placed = placement_study(case, actuator, area)
        try:
            study = layout_correlation_study(
                case, placed.layout, plant_basis=TRUTH_PLANT, weights=TRUTH_PLANT_WEIGHTS,
                random=random, perturbed=perturbed, checkpoint=out / f"{tag}_layouts.json")
        except ValueError as err:  # e.g. the gain-norm layout has no λ_max on the plant
            return {"error": str(err), "inputs": case.inputs()}
        return {**study.to_dict(), "inputs": case.inputs(), "actuator": actuator,
                "wall_s": time.perf_counter() - start}

    return _cached(out, tag, json.loads(json.dumps(key)), compute)


def _correlation_study(out: Path) -> tuple[dict, list[str]]:
    """The correlation table: per `CORRELATION_ROWS` row, Spearman's ρ of each candidate
    design objective against the truth plant's robust λ_max over the layouts."""
    data = _beyond_rows(out, _beyond_items(design=False, correlation=True))
    random, perturbed = CORRELATION_LAYOUTS
    names = ("soft_pass_rate", "rest_margin", "suppression_margin")
    lines = ["", "## Beyond the paper: which design objective ranks layouts by λ_max", "",
             f"Per case: the gain-norm (NFCG/NKFEG) layout at the paper's area, {random} random "
             f"layouts and {perturbed} perturbed ones (1, 2 or 3 of its elements swapped), all "
             "with its area, channels (each channel's element count), sensors and V_max "
             "(`jaxflutter.studies.layout_correlation_study`). Each is judged on its own "
             "patched panel, as the control study judges a layout: the robust λ_max "
             f"({SWEEP_PHASES} switch-on states) on its truth plant {TRUTH_PLANT}, the "
             "controller designed on the case's basis (6 AEMs for the isotropic panel), the "
             "truth-plant weights, its FE λ_cr. The candidates are "
             f"evaluated at {PASS_RATE_ABOVE:g} × the gain-norm layout's λ_max (where the "
             "pass-rate design descends): the truth plant's soft pass rate "
             f"({PASS_RATE_PHASES} switch-on states), minus its rest growth (the loop "
             "linearised about rest on the plant), and the design model's Riccati "
             "suppression margin. Spearman's ρ against λ_max over the layouts with one "
             "(p, two-sided, in brackets); λ_cr of the layout for scale.", "",
             "| case | yaw | controller | layouts with λ_max | λ_max: gain-norm (range) | "
             "design λ | ρ soft pass rate | ρ rest margin | ρ suppression margin | ρ λ_cr |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for (name, actuator, yaw, basis), r in zip(CORRELATION_ROWS, data.values()):
        if "error" in r:
            lines.append(f"| {name} | {r['inputs']['yaw']:g} | {r['inputs']['basis']} | — | "
                         f"failed: {r['error']} | | | | | |")
            continue
        c = r["correlation"]
        found = [v for v in c["lambda_max"] if v is not None]

        def rho(value, p):
            return f"{_fmt(value, '+.2f')} ({_fmt(p, '.1g')})"

        lines.append(
            f"| {name} | {r['inputs']['yaw']:g} | {r['inputs']['basis']} | "
            f"{len(found)} of {len(c['lambda_max'])} | {r['reference_lambda_max']:.1f} "
            f"({min(found):.1f}–{max(found):.1f}) | {r['design_lambda']:.1f} | "
            + " | ".join(rho(c["rank_correlation"][n], c["p_value"][n]) for n in names)
            + f" | {rho(c['lambda_cr_rank_correlation'], c['lambda_cr_p_value'])} |")
    return data, lines


def _start_helpers(out: Path, all_cases: bool, jobs: int, design: bool = False,
                   correlation: bool = False) -> list:
    """`jobs` − 1 helper processes (`_control_worker`), each pinned to a CPU of this process's
    set after the first (cycling if there are fewer CPUs than jobs); then this process pinned
    to the first (the XLA:CPU hang: one CPU a process; it takes hold of JAX's threads only if
    JAX has not started them yet, as in the CLI)."""
    import multiprocessing
    import os

    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    context = multiprocessing.get_context("spawn")  # a fresh JAX in each, not a fork of ours
    helpers = []
    for k in range(1, jobs):
        cpu = cpus[k % len(cpus)] if len(cpus) > 1 else None
        helper = context.Process(target=_control_worker,
                                 args=(out, all_cases, cpu, design, correlation), daemon=True)
        helper.start()
        helpers.append(helper)
    if len(cpus) > 1:
        os.sched_setaffinity(0, {cpus[0]})
    return helpers


def reproduce(out: Path, *, quick: bool = False, all_cases: bool = False,
              design: bool = False, correlation: bool = False,
              docs: str | Path | None = None, jobs: int = 1) -> dict:
    """Run the study and write `summary.md`, `summary.json` and figures into `out`; with
    `docs`, the summary also to that file (the project's `docs/results.md`, its published
    results, is written this way and never by hand).

    `quick` uses 8 × 8 meshes and fewer λ; otherwise each case's own (12 × 12). The linear study
    runs for all three cases in either mode; `all_cases` adds the convergence and composite
    LCO studies, every control row and Fig. 13. `design` adds the layout and gain design
    against the truth plant (`DESIGN_ROWS`, beyond the paper; about 5 min a row on one core,
    each row cached and checkpointed); `correlation` the objective correlation
    (`CORRELATION_ROWS`, about 20 min a row on one core, cached per layout); neither with
    `quick`.

    `jobs` > 1 starts `jobs` − 1 helper processes that compute the control rows (the longest
    part), then the design and correlation rows, while this process runs the rest, each
    process pinned to one CPU (`_start_helpers`); the rows are shared by file locks in `out`,
    so this process then takes those still unclaimed and waits for the others.
    """
    if quick and design:
        raise ValueError("design: the design comparison runs on the cases' own meshes, not "
                         "with quick")
    if quick and correlation:
        raise ValueError("correlation: the objective correlation runs on the cases' own "
                         "meshes, not with quick")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be a positive integer, got {jobs!r}")
    out.mkdir(parents=True, exist_ok=True)
    helpers = _start_helpers(out, all_cases, jobs, design, correlation) if not quick else []
    rows = []
    runs = [(name, None) for name in CASES]
    if not quick:  # the other sign of the yawed case (DESIGN.md: show both signs once)
        runs.append(("composite-clamped-yaw", 60.0))
    for name, yaw in tqdm(runs, desc="flutter boundaries", unit="case"):
        case = load_case(name)
        if quick:
            case = case.replace(mesh=(8, 8))
        if yaw is not None:
            case = case.replace(yaw=yaw)
        rows.append(flutter_study(case).to_dict())
    lines = [
        "# jaxflutter reproduce — summary",
        "",
        f"Mode: {'quick (8 × 8 meshes)' if quick else 'default (each case its own mesh)'}.",
        "Boundaries concern the 12 lowest aeroelastic modes (see `jaxflutter.flutter`).",
        "Yaw Λ is measured from x toward y, the same sense as the ply angles.",
        "",
        "| case | mesh | yaw (deg) | C_a | λ_coalescence (modes) | ω_coal (rad/s) | λ_cr (modes) "
        "| paper λ_cr (bare) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        i = r["inputs"]
        paper = PAPER.get(r["case"], {}).get("lambda_cr") if i["yaw"] >= 0 else None
        lines.append(
            f"| {r['case']} | {i['mesh'][0]}×{i['mesh'][1]} | {i['yaw']:g} | {i['ca']:g} | "
            f"{r['lambda_coalescence']:.2f} {tuple(r['coalescence_modes'])} | "
            f"{r['coalescence_omega_rad_s']:.2f} | {r['lambda_cr']:.2f} "
            f"{tuple(r['cr_modes'])} | {paper if paper is not None else '—'} |")
    lines += ["", "## In-vacuo frequencies (rad/s)", "",
              "| case | ω1 | ω2 | ω3 | ω4 | ω5 | ω6 |", "| --- |" + " --- |" * 6]
    seen = set()
    for r in rows:
        if r["case"] in seen:
            continue
        seen.add(r["case"])
        lines.append(f"| {r['case']} | " + " | ".join(f"{w:.2f}" for w in
                                                        r["frequencies_rad_s"]) + " |")
    lines += ["", "The paper's composite λ_cr (243 PZT5A, 275 MFC, 480 MFC at its Λ = 60°) are "
              "with piezo patches on: the control study below sets them beside ours."]
    summary = {"flutter": rows}
    iso = next(r for r in rows if r["case"] == "isotropic-ss")

    def isotropic_lco():
        return _isotropic_lco_study(out, quick, iso["lambda_coalescence"])

    # Minutes: cached with `all_cases`, as the studies below.
    summary["isotropic_lco"], more = (_cached(
        out, "isotropic_lco", {"quick": quick, "case": load_case("isotropic-ss").inputs(),
                               "lambda_coalescence": iso["lambda_coalescence"]}, isotropic_lco)
        if all_cases else isotropic_lco())
    lines += more
    if all_cases:  # minutes each: cached, so that an interrupted `--all` resumes past them
        summary["isotropic_convergence"], more = _cached(
            out, "isotropic_convergence", {"quick": quick, "bases": list(
                QUICK_CONVERGENCE_BASES if quick else CONVERGENCE_BASES),
                                           "case": load_case("isotropic-ss").inputs()},
            lambda: _isotropic_convergence_study(quick))
        lines += more
        summary["composite_lco"], more = _cached(
            out, "composite_lco", {"quick": quick, "reference": COMPOSITE_REFERENCE,
                                   "case": load_case("composite-clamped").inputs(),
                                   "yawed": load_case("composite-clamped-yaw").inputs()},
            lambda: _composite_lco_study(out, quick))
        lines += more
    if not quick:
        summary["control"], more = _control_study(out, all_cases)
        lines += more
    if design:
        summary["design"], more = _design_study(out)
        lines += more
    if correlation:
        summary["correlation"], more = _correlation_study(out)
        lines += more
    for helper in helpers:  # done: every row is cached (a helper that failed left its rows)
        helper.join()
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    text = "\n".join(lines) + "\n"
    atomic_write_text(out / "summary.md", text)
    if docs is not None:
        command = "jaxflutter reproduce" + (" --quick" if quick else "") + (
            " --all" if all_cases else "") + (" --design" if design else "") + (
            " --correlation" if correlation else "")
        atomic_write_text(docs, f"<!-- written by `{command}`; do not edit by hand -->\n\n"
                          + text)
    return summary
