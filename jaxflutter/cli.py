"""The `jaxflutter` command line: parses, calls the library (`jaxflutter.studies`), prints.

Subcommands: `flutter`, `lco`, `sweep`, `control`, `placement`, `lambda-max`, `optimize`,
`design`, `weights` and `reproduce` (the main job). Every error a user can cause ends in exit
status 2 and one line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from . import studies
from ._checks import check_positive_integer
from .cases import CASES, Case, build_reduced_model, load_case
from .control import (
    ROBUST_PHASES,
    SWEEP_PHASES,
    TRUTH_PLANT_WEIGHTS,
    ClosedLoopNoise,
    ControlWeights,
)
from .io import read_layout, write_layout
from .simulate import LCOSettings, check_lco_inputs, lco_transient
from .sweep import lco_sweep


def _parse_mesh(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    if not (len(parts) == 2 and all(p.isdecimal() and int(p) >= 1 for p in parts)):
        raise ValueError(f"--mesh must look like 12x12 (positive elements along x, y), got "
                         f"{text!r}")
    return int(parts[0]), int(parts[1])


def _parse_float(name: str, text: str | None, minimum: float = -math.inf) -> float | None:
    if text is None:  # an optional flag not given
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {text!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum:g}, got {value:g}")
    return value


def _parse_lam_range(text: str) -> np.ndarray:
    try:
        start, stop, count = text.split(":")
        start, stop, count = float(start), float(stop), int(count)
    except ValueError:
        raise ValueError(f"--lam must look like START:STOP:N (N points, both ends included), "
                         f"got {text!r}") from None
    if not (1 <= count <= 10**6 and math.isfinite(start) and math.isfinite(stop)):
        raise ValueError(f"--lam: N must be 1 to 1,000,000 and the ends finite, got {text!r}")
    return np.linspace(start, stop, count)


def _case(args) -> Case:
    return load_case(args.case).replace(  # None: the case's own
        mesh=None if args.mesh is None else _parse_mesh(args.mesh),
        yaw=_parse_float("--yaw", args.yaw), basis=getattr(args, "basis", None))


def _settings(args) -> LCOSettings:
    duration = _parse_float("--duration", getattr(args, "duration", None))
    return LCOSettings() if duration is None else LCOSettings(
        duration=duration, window=min(LCOSettings.window, duration))


def _layout(args, case: Case):
    return None if args.layout is None else read_layout(args.layout, case.panel.mesh,
                                                        args.actuator)


def _plotting():
    from . import plotting  # matplotlib: the `plot` extra, imported only for a figure

    return plotting


def _emit(args, report: dict, text: str) -> int:
    print(json.dumps(report, indent=2) if args.json else text)
    return 0


def _cmd_flutter(args) -> int:
    if args.meshes:
        try:
            meshes = [int(m) for m in args.meshes.split(",")]
        except ValueError:
            raise ValueError(f"--meshes must look like 8,16,24, got {args.meshes!r}") from None
        r = studies.convergence_study(_case(args), meshes).to_dict()
        x = r["extrapolated"]
        rows = [(m, s["lambda_coalescence"], s["lambda_cr"], s["frequencies_rad_s"])
                for m, s in zip(r["meshes"], r["studies"])] + [
            ("extr", x["lambda_coalescence"], x["lambda_cr"],
             [v for k, v in x.items() if k.startswith("frequency")])]
        return _emit(args, r, "\n".join(
            [f"case {r['case']}: n x n meshes; lambda_coal, lambda_cr, frequencies (rad/s)"]
            + [f"{m:>5} {c:12.4f} {cr:12.4f}  " + " ".join(f"{w:9.2f}" for w in f)
               for m, c, cr, f in rows]))
    r = studies.flutter_study(_case(args)).to_dict()
    i = r["inputs"]
    return _emit(args, r, "\n".join([
        f"case {r['case']}: {i['a']:g} x {i['b']:g}, {i['boundary']}, mesh {i['mesh'][0]}x"
        f"{i['mesh'][1]}, yaw {i['yaw']:g} deg, C_a {i['ca']:g}",
        "in-vacuo frequencies (rad/s): " + ", ".join(f"{w:.2f}" for w in r["frequencies_rad_s"]),
        f"lambda_coalescence = {r['lambda_coalescence']:.4f}  (C_a = 0; omega "
        f"{r['coalescence_omega_rad_s']:.2f} rad/s; in-vacuo modes {r['coalescence_modes']})",
        f"lambda_cr          = {r['lambda_cr']:.4f}  (C_a = {i['ca']:g}; omega "
        f"{r['cr_omega_rad_s']:.2f} rad/s; in-vacuo modes {r['cr_modes']})"]))


def _cmd_lco(args) -> int:
    case, settings = _case(args), _settings(args)
    study = studies.lco_study(case, _parse_float("--lam", args.lam), settings)
    r, rom, lam, report = study.response, study.rom, study.lam, study.to_dict()
    if args.plot:
        history = lco_transient(rom, lam, float(case.yaw), float(case.ca), settings)
        report["plot"] = str(_plotting().plot_lco(rom, history, r, args.plot, f"{case.name}, "
                                                  f"{case.basis}, λ = {lam:g}: {r.status_name}"))
    text = [f"case {case.name}, basis {case.basis}, lambda {lam:g}: status {r.status_name}"]
    if report["w_max_over_h"] is not None:
        freq = report["frequency_rad_s"]
        text += [f"W_max/h = {report['w_max_over_h']:.6f} at ("
                 + ", ".join(f"{v:g}" for v in rom.output_points[0])
                 + f"); panel-wide {report['w_max_over_h_panel']:.6f}",
                 "LCO frequency: " + ("-" if freq is None else f"{freq:.3f} rad/s"),
                 "participation: " + ", ".join(f"{p:.4f}" for p in r.participation)]
    return _emit(args, report, "\n".join(text))


def _cmd_sweep(args) -> int:
    case, lams, settings = _case(args), _parse_lam_range(args.lam), _settings(args)
    check_lco_inputs(lams, float(case.yaw), float(case.ca))
    _, rom = build_reduced_model(case)
    res = lco_sweep(rom, lams, float(case.yaw), float(case.ca), settings, out=args.out,
                    progress=not args.json, inputs=case.inputs(), devices=args.devices,
                    shared_steps=not args.own_steps)
    if args.plot:
        _plotting().plot_sweep({f"{case.basis}": res}, args.plot, f"{case.name}: LCO amplitude")
    rows = res.rows()
    fmt = lambda v: f"{'-':>12}" if v is None else f"{v:12.6f}"  # noqa: E731
    text = [f"case {case.name}, basis {case.basis}",
            f"{'lambda':>12} {'W_max/h':>12} {'panel':>12} {'freq rad/s':>12}  status"]
    text += [f"{r['lam']:12.4f} {fmt(r['w_max_over_h'])} {fmt(r['w_max_over_h_panel'])} "
             f"{fmt(r['frequency_rad_s'])}  {r['status']}" for r in rows]
    return _emit(args, rows, "\n".join(text))


#: The `ControlWeights` fields `control`, `lambda-max` and `design` take as flags (`_weights`).
WEIGHT_FLAGS = {"--c-r": "c_r", "--c-e": "c_e", "--r-e-regularisation": "r_e_regularisation"}


def _weights(args, truth_plant: bool = False) -> ControlWeights:
    """The flags' weights over the defaults: `TRUTH_PLANT_WEIGHTS` for a loop judged on a
    truth plant, else `ControlWeights()` (the paper's look)."""
    given = {field: _parse_float(flag, getattr(args, field)) for flag, field in
             WEIGHT_FLAGS.items() if getattr(args, field) is not None}
    for flag, field in WEIGHT_FLAGS.items():
        if field in given and not given[field] > 0:
            raise ValueError(f"{flag} must be positive, got {given[field]:g}")
    return dataclasses.replace(TRUTH_PLANT_WEIGHTS if truth_plant else ControlWeights(),
                               **given)


def _cmd_control(args) -> int:
    case = _case(args)
    sigma = [_parse_float(flag, text, minimum=0.0) for flag, text in (
        ("--process-noise", args.process_noise), ("--measurement-noise", args.measurement_noise))]
    noise = ClosedLoopNoise(args.seed, *sigma) if any(s > 0 for s in sigma) else None
    study = studies.control_study(case, _parse_float("--lam", args.lam), _layout(args, case),
                                  actuator=args.actuator, weights=_weights(args),
                                  settings=_settings(args), noise=noise)
    r = study.to_dict()
    if args.plot:
        r["plot"] = str(_plotting().plot_control(study.response, study.v_max, args.plot,
                                                 f"{case.name}, {args.actuator}, "
                                                 f"λ = {r['lam']:g}: {r['status']}"))
    text = [f"case {case.name}, {args.actuator} ({r['area_fraction']:.1%} of the area, "
            f"{r['actuator_channels']} voltage channels), lambda {r['lam']:g}: {r['status']}",
            f"W_max/h open loop {r['w_max_over_h_open_loop']:.4f} -> controlled "
            + ("-" if r["w_max_over_h_controlled"] is None
               else f"{r['w_max_over_h_controlled']:.2e}")]
    if r["v_peak"] is not None:
        text.append(f"peak voltage applied {r['v_peak']:.1f} V (clip {r['v_max']:g} V), "
                    f"demanded {r['v_peak_demanded']:.1f} V; control energy "
                    f"{r['control_energy']:.4g} V^2 s")
    return _emit(args, r, "\n".join(text))


def _cmd_lambda_max(args) -> int:
    case, lam = _case(args), _parse_float("--design-lam", args.design_lam)
    if args.plant is not None and not args.sweep:
        raise ValueError("--plant: judge on a truth plant with --sweep K")
    weights = _weights(args, truth_plant=args.plant is not None)
    study = (studies.robust_lambda_max_study(case, _layout(args, case), actuator=args.actuator,
                                             weights=weights, design_lam=lam, phases=args.sweep,
                                             plant_basis=args.plant) if args.sweep
             else studies.lambda_max_study(case, _layout(args, case), actuator=args.actuator,
                                           weights=weights, design_lam=lam,
                                           check_points=args.check,
                                           switch_on_phases=args.phases))
    r = study.to_dict()
    if args.plot and args.sweep:
        r["plot"] = str(_plotting().plot_pass_rate(study.record, args.plot, case.name))
    return _emit(args, r, f"case {case.name}, {args.actuator}: lambda_cr {r['lambda_cr']:.2f}, "
                 f"lambda_max {r['lambda_max']:.2f}, ratio {r['ratio']:.3f} "
                 f"({r['choices']['controller']})")


def _cmd_placement(args) -> int:
    case = _case(args)
    study = studies.placement_study(case, args.actuator, _parse_float("--area", args.area),
                                    _parse_float("--lam", args.lam),
                                    False if args.asymmetric else None)
    r = study.to_dict()
    text = [f"case {case.name}, {args.actuator}, design lambda {r['design_lam']:.2f}: "
            f"{r['elements']} elements ({r['area_fraction']:.1%})"]
    for key in ("actuators", "sensors"):
        for c, group in enumerate(r["layout"][key]):
            text.append(f"  {key[:-1]} channel {c}: " + " ".join(f"({i},{j})" for i, j in group))
    if args.out:
        r["out"] = str(write_layout(args.out, study.layout))
        text.append(f"layout written to {args.out}")
    if args.plot:
        r["plot"] = str(_plotting().plot_placement(
            case.panel.mesh, study.nfcg, study.nkfeg, study.layout, args.plot,
            f"{case.name}, {args.actuator}, design λ = {r['design_lam']:.0f}"))
    return _emit(args, r, "\n".join(text))


def _cmd_optimize(args) -> int:
    case = _case(args)
    check_positive_integer("--steps", args.steps)
    fractions = tuple(_parse_float("--design-fractions", f)
                      for f in args.design_fractions.split(","))
    study = studies.compare_layouts(
        case, args.actuator, _parse_float("--area", args.area), args.steps,
        actuation_ramp=args.ramp, ramp_continuation=args.ramp_continuation,
        design_fractions=fractions, objective=args.objective, switch_on_phases=args.phases,
        swap_rounds=args.swap_rounds, progress=not args.json,
        checkpoint=args.checkpoint or f"optimize-{case.name}-{args.actuator}.ckpt")
    r = study.to_dict()
    if args.out:
        r["out"] = str(write_layout(args.out, study.optimized.patched.layout))
    if args.plot:
        gain_norm = np.asarray(study.gain_norm.patched.layout.actuator_channel) >= 0
        r["plot"] = str(_plotting().plot_optimized_layout(
            case.panel.mesh, study.descent.density, study.binary, gain_norm,
            study.space.sensors.covered, args.plot, f"{case.name}, {args.actuator}"))
    return _emit(args, r, f"case {case.name}, {args.actuator}, {r['actuator_elements']} "
                 f"actuator + {r['sensor_elements']} sensor elements, {args.steps} steps: "
                 f"lambda_max {r['lambda_max_gain_norm']:.1f} (gain norms) -> "
                 f"{r['lambda_max_optimized']:.1f} (optimised); phase-robust "
                 f"{r['lambda_max_gain_norm_robust']:.1f} -> "
                 f"{r['lambda_max_optimized_robust']:.1f}")


def _cmd_design(args) -> int:
    case = _case(args)
    check_positive_integer("--rounds", args.rounds)
    if args.judge < 0:
        raise ValueError(f"--judge must be a non-negative integer, got {args.judge}")
    if args.gain_stages < 0:
        raise ValueError(f"--gain-stages must be a non-negative integer, got "
                         f"{args.gain_stages}")
    study = studies.rest_growth_design(
        case, _layout(args, case), actuator=args.actuator, plant_basis=args.plant,
        weights=_weights(args, truth_plant=True),
        fraction=_parse_float("--fraction", args.fraction),
        rounds=args.rounds, judge_phases=args.judge or None, gain_stages=args.gain_stages,
        gain_objective=args.gain_objective,
        checkpoint=args.checkpoint or f"design-{case.name}-{args.actuator}.json")
    r = study.to_dict()
    if args.out:
        r["out"] = str(write_layout(args.out, study.designed_layout))
    growth = r["rest_growth"]
    text = [f"case {case.name}, {args.actuator}, controller on {case.basis}, plant "
            f"{args.plant}: design lambda {r['design_lambda']:.2f} "
            f"({r['design_lambda'] / r['lambda_cr']:.2f} lambda_cr); rest growth "
            f"{growth['gain_norm']:.4g} -> {growth['designed']:.4g} per tau, "
            f"{r['moved_elements']} elements moved"]
    wall = r.get("wall_s", {})
    if "search" in wall:
        text.append(f"  search: {wall['search']:.0f} s")
    for name, g in r["gains"].items():
        w = g["weights"]
        if g.get("objective") == "pass-rate":
            found = "; ".join(
                f"lambda {s['design_lambda']:.2f}: soft pass rate {s['start_rate']:.3f} -> "
                f"{s['rate']:.3f}" for s in g["stages"])
        else:
            found = (f"rest-stable limit {_fmt_limit(g['start_limit'])} -> "
                     f"{_fmt_limit(g['limit'])} lambda_cr")
        text.append(f"  gains tuned on the {name} layout: {found}, "
                    f"c_r {w['c_r']:.4g}, c_e {w['c_e']:.4g}, mode weights "
                    + ("none" if w["mode_weights"] is None else
                       ", ".join(f"{m:.3g}" for m in w["mode_weights"]))
                    + f" ({g['wall_s']:.0f} s)")
    for name, j in r["judged"].items():
        text.append(f"  {name}: " + (j["error"] if "error" in j else
                                     f"lambda_cr {j['lambda_cr']:.2f}, lambda_max "
                                     f"{j['lambda_max']:.2f} ({j['ratio']:.3f} lambda_cr)")
                    + (f"; judged in {wall[name]:.0f} s" if name in wall else ""))
    if args.out:
        text.append(f"designed layout written to {args.out}")
    return _emit(args, r, "\n".join(text))


def _fmt_limit(limit) -> str:
    return "none" if limit is None else f"{limit:g}"


def _parse_floats(name: str, text: str) -> tuple[float, ...]:
    values = tuple(_parse_float(name, part.strip()) for part in text.split(","))
    if not all(v > 0 for v in values):
        raise ValueError(f"{name} must be positive numbers separated by commas, got {text!r}")
    return values


def _cmd_weights(args) -> int:
    case = _case(args)
    check_positive_integer("--sweep", args.sweep)
    eps = _parse_float("--r-e-regularisation", args.r_e_regularisation, minimum=0.0)
    study = studies.weights_study(
        case, _layout(args, case), actuator=args.actuator, plant_basis=args.plant,
        c_q=_parse_floats("--c-q", args.c_q), c_r=_parse_floats("--c-r", args.c_r),
        c_e=_parse_floats("--c-e", args.c_e), r_e_regularisation=eps, phases=args.sweep,
        checkpoint=args.checkpoint, progress=not args.json)
    r = study.to_dict()
    text = [f"case {case.name}, {args.actuator}, controller on {case.basis}, plant "
            f"{args.plant}, K = {args.sweep}, lambda_cr {r['lambda_cr']:.2f}, eps {eps:g}",
            f"{'c_q':>8} {'c_r':>8} {'c_e':>8} {'lambda_max':>11} {'/lambda_cr':>10} "
            f"{'V_peak dem.':>11} {'energy V^2 s':>12}"]
    for row in r["rows"]:
        head = f"{row['c_q']:8.3g} {row['c_r']:8.3g} {row['c_e']:8.3g} "
        text.append(head + (row["error"] if row["error"] else
                            f"{row['lambda_max']:11.2f} {row['ratio']:10.3f} "
                            f"{row['v_peak_demanded']:11.4g} {row['control_energy']:12.4g}"))
    best = r["best"]
    if best is not None:
        text.append(f"largest lambda_max: c_q {best['c_q']:g}, c_r {best['c_r']:g}, c_e "
                    f"{best['c_e']:g}")
    if args.plot:
        r["plot"] = str(_plotting().plot_weights(study, args.plot,
                                                 f"{case.name}, {args.actuator}, plant "
                                                 f"{args.plant}, K = {args.sweep}"))
        text.append(f"figure written to {args.plot}")
    return _emit(args, r, "\n".join(text))


def _cmd_reproduce(args) -> int:
    from .reproduce import reproduce  # the paper study, imported for this command only
    reproduce(Path(args.out), quick=args.quick, all_cases=args.all, design=args.design,
              correlation=args.correlation, docs=args.docs, jobs=args.jobs)
    print(f"wrote {Path(args.out) / 'summary.md'}" + (f" and {args.docs}" if args.docs else ""))
    return 0


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # a usage error in one line too, not the usage block
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="jaxflutter",
        description="Nonlinear supersonic panel flutter and its active suppression (JAX).")
    sub = parser.add_subparsers(dest="command", required=True)
    case_help = f"a preset ({', '.join(CASES)}) or a TOML case file"

    def command(name, help, func, *, basis=True, duration=False, plot=True, lam=None):
        p = sub.add_parser(name, help=help)
        p.add_argument("case", help=case_help)
        if lam:
            p.add_argument("--lam", required=True, help=lam)
        p.add_argument("--mesh", help="elements along x and y, e.g. 12x12")
        p.add_argument("--yaw", help="flow yaw angle in degrees (from x toward y)")
        if basis:
            p.add_argument("--basis", help="nm:N, aem:N, nm:MxF or aem:N@yaw,M@yaw,... "
                                           "(default: the case's)")
        if duration:
            p.add_argument("--duration", help="open-loop run length in tau = omega0 t "
                                              f"(default {LCOSettings.duration:g})")
        if plot:
            p.add_argument("--plot", metavar="FILE.png", help="write a figure")
        p.add_argument("--json", action="store_true", help="machine-readable output")
        p.set_defaults(func=func)
        return p

    def actuator(p, layout=True):
        p.add_argument("--actuator", required=True, choices=("pzt5a", "mfc"))
        if layout:
            p.add_argument("--layout", help="a TOML layout file (default: the case file's "
                                            "[patches], else the preset's default layout)")

    def weights(p, truth_plant=None):
        """`truth_plant`: None (the paper's defaults), "always" or "with --plant"."""
        for flag, field in WEIGHT_FLAGS.items():
            paper, truth = (getattr(w, field) for w in (ControlWeights(), TRUTH_PLANT_WEIGHTS))
            default = {None: f"{paper:g}", "always": f"{truth:g}",
                       "with --plant": f"{paper:g}; {truth:g} with --plant"}[truth_plant]
            p.add_argument(flag, dest=field, help=f"controller weight {field} "
                                                  f"(default {default})")

    p = command("flutter", "linear flutter boundaries", _cmd_flutter, basis=False, plot=False)
    p.add_argument("--meshes", help="N1,N2,...: a mesh convergence study on n x n meshes "
                                    "(Richardson estimate from the last three)")
    command("lco", "one limit-cycle run of the reduced model", _cmd_lco, duration=True,
            lam="dynamic pressure lambda")
    p = command("sweep", "LCO amplitude over a range of lambda", _cmd_sweep, duration=True,
                lam="START:STOP:N (N points, both ends included)")
    p.add_argument("--out", help="a .npz file: written as chunks finish, resumed if present")
    p.add_argument("--devices", type=int, help="shard the sweep over this many devices")
    p.add_argument("--own-steps", action="store_true", help="each shard its own steps")
    p = command("control", "LQR + EKF suppression of the LCO with piezo patches", _cmd_control,
                duration=True, lam="dynamic pressure lambda")
    actuator(p)
    weights(p)
    p.add_argument("--process-noise", default="0", help="on the modal accelerations, /sqrt(tau)")
    p.add_argument("--measurement-noise", default="0", help="on the charges, in units of R_e")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p = command("lambda-max", "maximum flutter-free lambda with control", _cmd_lambda_max)
    actuator(p)
    weights(p, "with --plant")
    p.add_argument("--sweep", type=int, default=0, help="K switch-on states per lambda, swept")
    p.add_argument("--plant", help="with --sweep: the truth plant's basis (e.g. aem:12); the "
                   "controller stays on the case's basis")
    p.add_argument("--design-lam", help="fix the controller at this lambda")
    p.add_argument("--check", type=int, default=0, help="check by a sweep of N lambda")
    p.add_argument("--phases", type=int, default=1, help="suppressed at each of K phases")
    p = command("placement", "NFCG/NKFEG maps and the layout they select", _cmd_placement)
    actuator(p, layout=False)
    p.add_argument("--area", required=True, help="patch area as a fraction of the panel")
    p.add_argument("--lam", help="design lambda (default 1.5 x lambda_coalescence)")
    p.add_argument("--asymmetric", action="store_true", help="never mirror about y = b/2")
    p.add_argument("--out", metavar="LAYOUT.toml", help="write the layout (for --layout)")
    p = command("optimize", "actuator layout by gradient descent vs gain norms", _cmd_optimize)
    actuator(p, layout=False)
    p.add_argument("--area", required=True, help="patch area as a fraction of the panel")
    p.add_argument("--steps", type=int, required=True, help="gradient steps")
    p.add_argument("--out", metavar="LAYOUT.toml", help="write the optimised layout")
    p.add_argument("--checkpoint", help="resumed if present (default optimize-CASE-A.ckpt)")
    p.add_argument("--ramp", type=float, default=0.0, metavar="Q",
                   help="actuation ∝ ρ/(1 + Q(1 − ρ)) (RAMP; default 0: ∝ ρ)")
    p.add_argument("--ramp-continuation", action="store_true", help="grow Q from 0")
    p.add_argument("--design-fractions", default="0.9", help="of the gain-norm lambda_max")
    p.add_argument("--phases", type=int, default=1, help="objective over K switch-on phases")
    p.add_argument("--objective", choices=studies.OBJECTIVES, default="cost")
    p.add_argument("--swap-rounds", type=int, default=0,
                   help=f"refine by N rounds of swaps judged by the {ROBUST_PHASES}-phase "
                        "lambda_max")

    p = command("design", "layout by swaps lowering the truth loop's rest growth, judged by "
                "lambda_max on the truth plant", _cmd_design, plot=False)
    actuator(p)
    weights(p, "always")
    p.add_argument("--plant", default="aem:24", help="the truth plant's basis (default "
                   "aem:24); the controller stays on the case's basis (--basis)")
    p.add_argument("--fraction", help="design lambda / lambda_cr (default: just past the "
                   "layout's rest-stable limit on the plant)")
    p.add_argument("--rounds", type=int, default=8, help="swap rounds (default 8)")
    p.add_argument("--judge", type=int, default=SWEEP_PHASES,
                   help=f"K switch-on states of each layout's lambda_max on the plant "
                        f"(default {SWEEP_PHASES}; 0: not judged)")
    p.add_argument("--gain-stages", type=int, default=0,
                   help="also tune the controller weights on each layout, at most N "
                        "continuation stages, and judge both layouts with them (default 0: "
                        "not tuned)")
    p.add_argument("--gain-objective", choices=studies.GAIN_OBJECTIVES, default="rest-growth",
                   help="what the gains are tuned by: the truth loop's rest growth (default), "
                        "or the truth plant's soft pass rate just past each layout's "
                        "lambda_max")
    p.add_argument("--out", metavar="LAYOUT.toml", help="write the designed layout")
    p.add_argument("--checkpoint", help="a JSON file: the search, the tuned gains and each "
                   "judged layout written as they finish, resumed (default "
                   "design-CASE-A.json)")

    p = command("weights", "lambda_max on the truth plant over a grid of controller weights",
                _cmd_weights)
    actuator(p)
    grid = studies.WEIGHT_GRID
    for flag, field in (("--c-q", "c_q"), ("--c-r", "c_r"), ("--c-e", "c_e")):
        p.add_argument(flag, dest=field, default=",".join(f"{v:g}" for v in grid[field]),
                       help=f"comma-separated {field} values (default "
                            f"{','.join(f'{v:g}' for v in grid[field])})")
    p.add_argument("--r-e-regularisation", default="1", help="epsilon of R_e (default 1)")
    p.add_argument("--plant", default="aem:24", help="the truth plant's basis (default "
                   "aem:24); the controller stays on the case's basis (--basis)")
    p.add_argument("--sweep", type=int, default=SWEEP_PHASES,
                   help=f"K switch-on states per lambda (default {SWEEP_PHASES})")
    p.add_argument("--checkpoint", help="a JSON file: written as weight sets finish, resumed")

    p = sub.add_parser("reproduce", help="the paper's study on the built-in cases")
    p.add_argument("--out", default="reproduce-out", help="output folder")
    p.add_argument("--quick", action="store_true", help="coarse meshes, a few minutes")
    p.add_argument("--all", action="store_true",
                   help="all three cases, all the paper's studies (hours on 2 cores)")
    p.add_argument("--design", action="store_true",
                   help="also layouts and gains designed against the truth plant, beyond the "
                        "paper (about 5 min a case on one core)")
    p.add_argument("--correlation", action="store_true",
                   help="also which design objective ranks layouts by the truth-plant "
                        "lambda_max (beyond the paper; about 20 min a case on one core)")
    p.add_argument("--docs", metavar="RESULTS.md", help="also write the summary there")
    p.add_argument("--jobs", type=int, default=1,
                   help="processes, each on one CPU: the others compute the control (and "
                        "design, correlation) rows while the first runs the rest (default 1)")
    p.set_defaults(func=_cmd_reproduce)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, RuntimeError, ModuleNotFoundError) as err:
        if isinstance(err, ModuleNotFoundError) and err.name != "matplotlib":
            raise  # only an optional extra's absence (figures: matplotlib) is the user's
        text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(err))  # one line
        print(f"jaxflutter {args.command}: error: {text}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
