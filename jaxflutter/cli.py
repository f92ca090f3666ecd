"""The `jaxflutter` command line: thin — parses, calls the library, prints and saves.

Subcommands: `flutter` (linear flutter boundaries of a case), `lco` (one limit-cycle run),
`sweep` (a vectorised λ sweep of LCO amplitudes), `control` (LQR + EKF suppression of the LCO
with piezoelectric patches), `placement` (NFCG/NKFEG maps and the layout they select) and
`lambda-max` (the maximum flutter-free dynamic pressure with control), `optimize` (actuators
by gradient descent through the closed loop, against the gain-norm layout) and `reproduce` (the
main job: the paper's study on the built-in cases, written to a folder).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from ._checks import check_nonnegative, check_positive_integer
from .assembly import assemble
from .cases import CASES, Case, build_reduced_model, load_case
from .flutter import flutter_boundary
from .modes import natural_modes
from .simulate import LCOSettings, check_lco_inputs, limit_cycle, simulate
from .sweep import lco_sweep


def _parse_mesh(text: str) -> tuple[int, int]:
    try:
        nx, ny = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--mesh must look like 12x12 (elements along x, y), got {text!r}")
    if nx < 1 or ny < 1:
        raise ValueError(f"--mesh must be positive, got {text!r}")
    return nx, ny


def _parse_float(name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{name} must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {text!r}")
    return value


def flutter_report(case: Case) -> dict:
    """λ_cr, λ_coalescence and the in-vacuo frequencies of `case`, with its inputs."""
    model = assemble(case.panel)
    nm = natural_modes(model, min(6, model.n_bending))
    fb = flutter_boundary(model, float(case.yaw), float(case.ca))
    out = {"case": case.name, **fb.to_dict()}
    out["coalescence_modes"] = list(fb.coalescence_modes)
    out["cr_modes"] = list(fb.cr_modes)
    out["frequencies_rad_s"] = [float(w) for w in nm.frequencies_rad_s]
    out["omega0_rad_s"] = float(model.omega0)
    out["inputs"] = case.inputs()
    return out


def _print_flutter(r: dict) -> None:
    i = r["inputs"]
    print(f"case {r['case']}: {i['a']:g} x {i['b']:g}, {i['boundary']}, mesh "
          f"{i['mesh'][0]}x{i['mesh'][1]}, yaw {i['yaw']:g} deg, C_a {i['ca']:g}")
    print("in-vacuo frequencies (rad/s): " + ", ".join(f"{w:.2f}" for w in r["frequencies_rad_s"]))
    print(f"lambda_coalescence = {r['lambda_coalescence']:.4f}  (C_a = 0; omega "
          f"{r['coalescence_omega_rad_s']:.2f} rad/s; in-vacuo modes {r['coalescence_modes']})")
    print(f"lambda_cr          = {r['lambda_cr']:.4f}  (C_a = {i['ca']:g}; omega "
          f"{r['cr_omega_rad_s']:.2f} rad/s; in-vacuo modes {r['cr_modes']})")


def _cmd_flutter(args) -> int:
    case = load_case(args.case)
    if args.mesh is not None:
        case = case.replace(mesh=_parse_mesh(args.mesh))
    if args.yaw is not None:
        case = case.replace(yaw=_parse_float("--yaw", args.yaw))
    report = flutter_report(case)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_flutter(report)
    return 0


def _parse_lam_range(text: str) -> np.ndarray:
    try:
        start, stop, count = text.split(":")
        start, stop, count = float(start), float(stop), int(count)
    except ValueError:
        raise ValueError(f"--lam must look like START:STOP:N (N points, both ends included), "
                         f"got {text!r}") from None
    if count < 1 or not (math.isfinite(start) and math.isfinite(stop)):
        raise ValueError(f"--lam: N must be positive and the ends finite, got {text!r}")
    return np.linspace(start, stop, count)


def _case_from_args(args) -> Case:
    case = load_case(args.case)
    if args.mesh is not None:
        case = case.replace(mesh=_parse_mesh(args.mesh))
    if args.yaw is not None:
        case = case.replace(yaw=_parse_float("--yaw", args.yaw))
    if args.basis is not None:
        case = case.replace(basis=args.basis)
    return case


def _settings(args) -> LCOSettings:
    kw = {}
    if args.duration is not None:
        kw["duration"] = _parse_float("--duration", args.duration)
        kw["window"] = min(LCOSettings.window, kw["duration"])
    return LCOSettings(**kw)


def _finite_or_none(v):
    v = float(v)
    return v if math.isfinite(v) else None


def _cmd_lco(args) -> int:
    case = _case_from_args(args)
    lam = _parse_float("--lam", args.lam)
    check_lco_inputs(lam, float(case.yaw), float(case.ca))
    settings = _settings(args)
    model, rom = build_reduced_model(case)
    r = limit_cycle(rom, lam, float(case.yaw), float(case.ca), settings)
    report = {
        "case": case.name, "lam": lam, "basis": case.basis,
        "lam0": sorted({float(v) for v in np.asarray(rom.basis.lam0)}),
        "w_max_over_h": _finite_or_none(r.w_max_over_h),
        "w_max_over_h_panel": _finite_or_none(r.w_max_over_h_panel),
        "frequency_rad_s": _finite_or_none(r.frequency_rad_s),
        "participation": [_finite_or_none(p) for p in r.participation],
        "status": r.status_name,
        "settings": {"duration": settings.duration, "window": settings.window,
                     "rtol": settings.rtol, "atol": settings.atol},
        "inputs": case.inputs(),
    }
    if args.plot:
        from .plotting import plot_lco

        ts = np.linspace(0.0, settings.duration, 8000)
        x0 = np.zeros(2 * rom.size)
        x0[0] = settings.initial_deflection
        history = simulate(rom, x0, ts, lam, float(case.yaw), float(case.ca), settings)
        report["plot"] = str(plot_lco(rom, history, r, args.plot,
                                      f"{case.name}, {case.basis}, λ = {lam:g}: {r.status_name}"))
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        amp = report["w_max_over_h"]
        print(f"case {case.name}, basis {case.basis}, lambda {lam:g}: status {r.status_name}")
        if report["status"] != "diverged":
            print(f"W_max/h = {amp:.6f} at ({', '.join(f'{v:g}' for v in rom.output_points[0])})"
                  f"; panel-wide {report['w_max_over_h_panel']:.6f}")
            freq = report["frequency_rad_s"]
            print("LCO frequency: " + ("-" if freq is None else f"{freq:.3f} rad/s"))
            print("participation: " + ", ".join(f"{p:.4f}" for p in r.participation))
    return 0


def _cmd_sweep(args) -> int:
    case = _case_from_args(args)
    lams = _parse_lam_range(args.lam)
    check_lco_inputs(lams, float(case.yaw), float(case.ca))
    settings = _settings(args)
    model, rom = build_reduced_model(case)
    res = lco_sweep(rom, lams, float(case.yaw), float(case.ca), settings, out=args.out,
                    progress=not args.json, inputs=case.inputs(), devices=args.devices,
                    shared_steps=not args.own_steps)
    if args.plot:
        from .plotting import plot_sweep

        plot_sweep({f"{case.basis}": res}, args.plot, f"{case.name}: LCO amplitude")
    rows = res.rows()
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(f"case {case.name}, basis {case.basis}")
        print(f"{'lambda':>12} {'W_max/h':>12} {'panel':>12} {'freq rad/s':>12}  status")
        for r in rows:
            def fmt(v):
                return f"{'-':>12}" if v is None else f"{v:12.6f}"

            print(f"{r['lam']:12.4f} {fmt(r['w_max_over_h'])} {fmt(r['w_max_over_h_panel'])} "
                  f"{fmt(r['frequency_rad_s'])}  {r['status']}")
    return 0


def _patched_reduced_model(case: Case, actuator: str, layout_file: str | None):
    """(layout, patched FEModel, ROM with actuation and sensing) for `control`/`lambda-max`:
    the layout file, else the case file's [patches], else the preset's default layout; the
    case's basis computed on the patched panel."""
    import tomllib

    from .cases import case_layout
    from .piezo import (
        actuator_coupling,
        assemble_with_patches,
        layout_from_dict,
        sensor_coupling,
    )
    from .rom import modal_basis, reduced_model

    if actuator not in ("pzt5a", "mfc"):
        raise ValueError(f"--actuator must be pzt5a or mfc, got {actuator!r}")
    if layout_file is None:
        layout = case_layout(case, actuator)
    else:
        try:
            data = tomllib.loads(Path(layout_file).read_text())
        except (OSError, tomllib.TOMLDecodeError) as err:
            raise ValueError(f"--layout: cannot read {layout_file}: {err}") from None
        layout = layout_from_dict(data, case.panel.mesh, actuator)
    model = assemble_with_patches(case.panel, layout)
    basis = modal_basis(model, case.basis, float(case.yaw))  # AEMs of the patched panel
    rom = reduced_model(model, basis, actuator_coupling=actuator_coupling(model, layout),
                        sensor_coupling=sensor_coupling(model, layout))
    return layout, model, rom


def lambda_max_report(case: Case, actuator: str, layout_file: str | None = None,
                      design_lam: float | None = None, check_points: int = 0,
                      switch_on_phases: int = 1) -> dict:
    """λ_cr with the patches on, λ_max and their ratio (`jaxflutter.control.lambda_max`),
    checked by a vectorised sweep of `check_points` λ if > 0; suppressed at a λ only if at
    every one of `switch_on_phases` switch-on phases (`jaxflutter.control.suppression_run`)."""
    from .control import ControlWeights, lambda_max

    if design_lam is not None and design_lam <= 0:
        raise ValueError(f"--design-lam must be positive, got {design_lam!r}")
    layout, model, rom = _patched_reduced_model(case, actuator, layout_file)
    yaw, ca = float(case.yaw), float(case.ca)
    lambda_cr = flutter_boundary(model, yaw, ca).lambda_cr
    weights = ControlWeights()
    result = lambda_max(rom, lambda_cr, v_max=float(layout.material.v_max), yaw_deg=yaw, ca=ca,
                        weights=weights, design_lam=design_lam, check_points=check_points,
                        switch_on_phases=switch_on_phases)
    return {"case": case.name, "actuator": actuator, "lambda_cr": lambda_cr,
            "lambda_max": result.lambda_max, "ratio": result.ratio,
            "lambda_fail": result.lambda_fail, "check": [list(c) for c in result.check],
            "consistent": result.consistent,
            "lambda_max_conservative": result.lambda_max_conservative,
            "choices": {"basis": case.basis,
                        "controller": "redesigned at each lambda" if design_lam is None
                        else f"fixed, designed at lambda {design_lam:g}",
                        "v_max": float(layout.material.v_max), "suppressed_if": "W_max/h < 0.01 "
                        "over the last 2 of 22 periods of the developed LCO after switch-on",
                        "switch_on_phases": switch_on_phases,
                        "area_fraction": layout.area_fraction, "weights":
                        dataclasses.asdict(weights), "bisection_rtol": 5e-3},
            "runs": [[lam, ok, _finite_or_none(w), _finite_or_none(v)]
                     for lam, ok, w, v in result.runs], "inputs": case.inputs()}


def _cmd_lambda_max(args) -> int:
    case = _case_from_args(args)
    design = None if args.design_lam is None else _parse_float("--design-lam", args.design_lam)
    if args.check < 0:
        raise ValueError(f"--check must be >= 0, got {args.check}")
    check_positive_integer("--phases", args.phases)  # here, not after λ_cr
    report = lambda_max_report(case, args.actuator, args.layout, design, args.check,
                               args.phases)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"case {case.name}, {args.actuator}: lambda_cr {report['lambda_cr']:.2f}, "
              f"lambda_max {report['lambda_max']:.2f}, ratio {report['ratio']:.3f} "
              f"({report['choices']['controller']})")
    return 0


def control_report(case: Case, lam: float, actuator: str, layout_file: str | None = None,
                   plot: str | None = None, settings: LCOSettings = LCOSettings(),
                   noise: tuple[float, float, int] | None = None) -> dict:
    """Suppress the LCO of `case` at `lam` with `actuator` patches (default layout unless a
    layout file is given): LQR designed at `lam`, EKF on the sensor charges, V clipped at the
    material's V_max; `noise` = (σ_p, σ_m, seed) adds seeded process and measurement noise
    (`jaxflutter.control.ClosedLoopNoise`)."""
    from .control import ClosedLoopNoise, ControlWeights, closed_loop, controller_gain

    check_lco_inputs(lam, float(case.yaw), float(case.ca))
    layout, model, rom = _patched_reduced_model(case, actuator, layout_file)
    weights = ControlWeights()
    gain = controller_gain(rom, lam, float(case.yaw), float(case.ca), weights)
    v_max = float(layout.material.v_max)
    disturbance = None
    if noise is not None and (noise[0] > 0 or noise[1] > 0):
        disturbance = ClosedLoopNoise(int(noise[2]), noise[0], noise[1])
    r = closed_loop(rom, gain, lam, float(case.yaw), float(case.ca), v_max=v_max,
                    weights=weights, open_loop=settings, noise=disturbance)
    status = ("diverged" if not bool(r.success)
              else "suppressed" if bool(r.suppressed) else "not_suppressed")
    ok = bool(r.success)
    report = {
        "case": case.name, "lam": lam, "actuator": actuator, "basis": case.basis,
        "w_max_over_h_open_loop": _finite_or_none(r.w_max_over_h_open_loop),
        "w_max_over_h_controlled": _finite_or_none(r.w_max_over_h_controlled) if ok else None,
        "v_peak": _finite_or_none(r.v_peak) if ok else None,
        "v_peak_demanded": _finite_or_none(r.v_peak_demanded) if ok else None,
        "control_energy": _finite_or_none(r.control_energy(rom.omega0)) if ok else None,
        "v_max": v_max, "estimation_error": _finite_or_none(r.estimation_error) if ok else None,
        "status": status, "area_fraction": layout.area_fraction,
        "actuator_channels": layout.n_actuators, "sensor_channels": layout.n_sensors,
        "weights": dataclasses.asdict(weights), "inputs": case.inputs(),
        "noise": None if disturbance is None else {
            "process": noise[0], "measurement": noise[1], "seed": int(noise[2]),
            "interval": disturbance.interval},
    }
    if plot:
        from .plotting import plot_control

        report["plot"] = str(plot_control(r, v_max, plot, f"{case.name}, {actuator}, λ = "
                                          f"{lam:g}: {status}"))
    return report


def _cmd_control(args) -> int:
    case = _case_from_args(args)
    noise = [_parse_float(flag, text) for flag, text in (
        ("--process-noise", args.process_noise), ("--measurement-noise", args.measurement_noise))]
    for flag, value in zip(("--process-noise", "--measurement-noise"), noise):
        if value < 0:
            raise ValueError(f"{flag} must be >= 0, got {value:g}")
    noise = (*noise, args.seed)
    report = control_report(case, _parse_float("--lam", args.lam), args.actuator, args.layout,
                            args.plot, _settings(args), noise)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"case {case.name}, {args.actuator} ({report['area_fraction']:.1%} of the area, "
              f"{report['actuator_channels']} voltage channels), lambda {report['lam']:g}: "
              f"{report['status']}")
        print(f"W_max/h open loop {report['w_max_over_h_open_loop']:.4f} -> controlled "
              + ("-" if report["w_max_over_h_controlled"] is None
                 else f"{report['w_max_over_h_controlled']:.2e}"))
        if report["v_peak"] is not None:
            print(f"peak voltage applied {report['v_peak']:.1f} V (clip {report['v_max']:g} V), "
                  f"demanded {report['v_peak_demanded']:.1f} V; control energy "
                  f"{report['control_energy']:.4g} V^2 s")
    return 0


def _write_layout(path, data: dict) -> str:
    """A layout file (TOML) from its plain-data form (`jaxflutter.piezo.layout_from_dict`)."""
    Path(path).write_text("\n".join(f"{k} = {json.dumps(v)}" for k, v in data.items()) + "\n")
    return str(path)


OBJECTIVES = ("cost", "log-energy")


def _optimize_settings(rom, lams, yaw: float, ca: float, steps: int, objective: str,
                       ramp_continuation: bool):
    """`OptimizeSettings` for `optimize_report`'s `objective`."""
    from .control import SETTLE_PERIODS, WINDOW_PERIODS
    from .design import OptimizeSettings
    from .simulate import lco_batch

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
    # linearisation beyond |Δρ| ≈ 0.1 (composite-clamped, measured), and Adam's first step
    # moves every one of the ~140 candidate densities by the learning rate.
    return OptimizeSettings(steps=steps, learning_rate=0.02,
                            ramp_continuation=ramp_continuation, cost_weight=0.0,
                            residual_weight=0.0, log_energy_weight=1.0,
                            duration=(SETTLE_PERIODS + WINDOW_PERIODS) * period,
                            final_window=WINDOW_PERIODS * period)


def optimize_report(case: Case, actuator: str, area: float, steps: int, *,
                    out: str | None = None, checkpoint: str | None = None,
                    plot: str | None = None, progress: bool = True,
                    settings=None, actuation_ramp: float = 0.0,
                    ramp_continuation: bool = False,
                    design_fractions: tuple[float, ...] = (0.9,),
                    objective: str = "cost", switch_on_phases: int = 1,
                    swap_rounds: int = 0) -> dict:
    """Gradient-designed actuators against the NFCG/NKFEG layout at the same area, sensors,
    channel count and V_max (`jaxflutter.design`): place by gain norms; find that layout's
    λ_max; optimise the actuator densities (same actuator budget, the gain-norm sensors kept,
    each candidate on the channel of the nearest gain-norm actuator) at `design_fractions` ×
    that λ_max (default 0.9; beyond λ_max the saturated loop of the starting layout diverges
    and the objective is undefined), starting from the gain-norm layout relaxed to densities;
    round to a 0/1 layout and find its λ_max with the hard clip; both layouts' closed loops at
    the design λ.
    `actuation_ramp`: RAMP q of the actuation's density interpolation (`jaxflutter.design`),
    grown from 0 over the steps with `ramp_continuation` (when `settings` is not given).
    `design_fractions`: the design conditions, as fractions of the gain-norm λ_max (several:
    one layout for all, the objective their mean; the closed loops are compared at the
    first). `objective` (when `settings` is not given): "cost", the normalised LQR cost plus
    the residual RMS w/h over 2 τ; or "log-energy", the mean log energy (`jaxflutter.design`:
    how fast the loop suppresses) over the λ_max rule's horizon, `SETTLE_PERIODS` +
    `WINDOW_PERIODS` periods of the developed LCO (the longest among the design λ).
    `switch_on_phases`: the objective averaged over that many switch-on phases of each design
    λ's LCO (`jaxflutter.design.design_space`). Both layouts' λ_max is reported as defined
    (one switch-on) and phase-robust (suppressed at each of `ROBUST_PHASES` switch-on phases
    at every λ): near λ_max the single-switch-on verdict depends on the phase, by ±8 % on
    `composite-clamped`, which is more than most design gains.
    `swap_rounds` N > 0: then refine the 0/1 layout by up to N rounds of gradient-ranked swap
    moves judged by the phase-robust λ_max test (`jaxflutter.refine`) at `lambda_growth` × the
    gain-norm layout's phase-robust λ_max, starting from whichever of the rounded descent
    layout and the gain-norm layout scores better there."""
    import tempfile

    from .control import ROBUST_PHASES
    from .design import design_space, optimize_layout
    from .materials import material
    from .piezo import patch_layout

    check_positive_integer("--steps", steps)
    if not 0.0 < area < 1.0:
        raise ValueError(f"--area must lie in (0, 1), got {area!r}")
    check_nonnegative("--ramp", actuation_ramp)  # here, not after the gain-norm λ_max
    fractions = np.atleast_1d(np.asarray(design_fractions, dtype=float))
    if fractions.size == 0 or not np.all((fractions > 0) & np.isfinite(fractions)):
        raise ValueError(f"--design-fractions must be positive numbers, got {design_fractions!r}")
    if objective not in OBJECTIVES:
        raise ValueError(f"--objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    check_positive_integer("--phases", switch_on_phases)
    if isinstance(swap_rounds, bool) or not isinstance(swap_rounds, int) or swap_rounds < 0:
        raise ValueError(f"--swap-rounds must be a non-negative integer, got {swap_rounds!r}")
    symmetric = case.name == "isotropic-ss"
    # The gain-norm layout (and the optimised one, without `out`) live in a scratch folder.
    with tempfile.TemporaryDirectory(prefix="jaxflutter-optimize-") as scratch:
        work = Path(scratch)
        gain_norm_file = str(work / "gain_norm_layout.toml")
        placed = placement_report(case, actuator, area, symmetric=symmetric, out=gain_norm_file)
        gain_norm = lambda_max_report(case, actuator, gain_norm_file)
        layout, model, rom = _patched_reduced_model(case, actuator, gain_norm_file)
        nx, ny = case.panel.mesh
        sensors = patch_layout((nx, ny), layout.material, [],
                               [[tuple(p) for p in g] for g in placed["layout"]["sensors"]])
        # Every candidate takes the channel of the nearest gain-norm actuator: the starting layout
        # keeps its channels exactly and the design has the same number of them.
        gain_norm_channel = np.asarray(layout.actuator_channel)
        act = gain_norm_channel >= 0
        e = np.arange(nx * ny)
        centres = np.stack([e % nx, e // nx], axis=1)
        nearest = np.argmin(np.linalg.norm(centres[:, None] - centres[act][None], axis=2), axis=1)
        channel = gain_norm_channel[act][nearest]
        channel[sensors.covered] = -1
        lams = fractions * gain_norm["lambda_max"]
        lam = float(lams[0])
        if settings is None:
            settings = _optimize_settings(rom, lams, float(case.yaw), float(case.ca), steps,
                                          objective, ramp_continuation)
        space = design_space(case.panel, rom.basis, material(actuator), channel, sensors, lams,
                             float(case.yaw), float(case.ca), initial_density=act.astype(float),
                             actuation_ramp=actuation_ramp, switch_on_phases=switch_on_phases)
        initial = np.where(space.candidates, 0.7 * act + 0.3 * act.sum() / space.candidates.sum(),
                           0.0)
        result = optimize_layout(space, act.sum() / (nx * ny), settings, initial=initial,
                                 symmetric=symmetric, checkpoint=checkpoint, progress=progress)
        robust = {"gain_norm": lambda_max_report(case, actuator, gain_norm_file,
                                                 switch_on_phases=ROBUST_PHASES)}

        def layout_data(binary):
            chosen = np.flatnonzero(binary)
            groups = [[[int(e % nx), int(e // nx)] for e in chosen if channel[e] == c]
                      for c in range(int(channel.max()) + 1)]
            return {"material": actuator, "fibre_angle": 0.0,
                    "actuators": [g for g in groups if g],
                    "sensors": placed["layout"]["sensors"]}

        # Phase-robust λ_max reports by layout (None: it has none), each computed once: the
        # refinement asks for its starts and swaps, the final evaluation for the layout kept.
        known = {np.asarray(act, dtype=bool).tobytes(): robust["gain_norm"]}

        def robust_lambda_max(binary):
            """The phase-robust λ_max of a 0/1 layout as reported below (−∞ if it has none)."""
            key = np.asarray(binary, dtype=bool).tobytes()
            if key not in known:
                f = str(work / "candidate_layout.toml")
                _write_layout(f, layout_data(binary))
                try:
                    known[key] = lambda_max_report(case, actuator, f,
                                                   switch_on_phases=ROBUST_PHASES)
                except ValueError:  # not suppressed at the first point, or nothing flutters
                    known[key] = None
            return -np.inf if known[key] is None else known[key]["lambda_max"]

        binary, refined = result.binary, None
        if swap_rounds:
            refined = _refine(case, space, {"descent": result.binary, "gain_norm": act},
                              robust["gain_norm"]["lambda_max"], gain_norm["lambda_cr"],
                              swap_rounds, symmetric,
                              None if checkpoint is None else f"{checkpoint}.refine.json",
                              progress, robust_lambda_max)
            binary = np.asarray(refined.pop("binary"))
        data = layout_data(binary)
        optimized_file = out or str(work / "optimized_layout.toml")
        _write_layout(optimized_file, data)
        optimized = lambda_max_report(case, actuator, optimized_file)
        robust["optimized"] = (known.get(np.asarray(binary, dtype=bool).tobytes())
                               or lambda_max_report(case, actuator, optimized_file,
                                                    switch_on_phases=ROBUST_PHASES))
        at_design = {}
        for name, f in (("gain_norm", gain_norm_file), ("optimized", optimized_file)):
            run = control_report(case, lam, actuator, f)  # one closed-loop run per layout
            at_design[name] = {k: run[k] for k in ("w_max_over_h_controlled", "v_peak",
                                                   "v_peak_demanded", "control_energy",
                                                   "status")}
        report = {
            "case": case.name, "actuator": actuator, "area": area, "steps": steps,
            "lambda_max_optimized": optimized["lambda_max"],
            "lambda_max_gain_norm": gain_norm["lambda_max"],
            "lambda_max_optimized_robust": robust["optimized"]["lambda_max"],
            "lambda_max_gain_norm_robust": robust["gain_norm"]["lambda_max"],
            "robust_phases": ROBUST_PHASES, "switch_on_phases": switch_on_phases,
            "lambda_cr_optimized": optimized["lambda_cr"],
            "lambda_cr_gain_norm": gain_norm["lambda_cr"],
            "design_lambda": lam, "design_lambdas": lams.tolist(), "at_design_lambda": at_design,
            "lambda_max_runs": {"gain_norm": gain_norm["runs"], "optimized": optimized["runs"],
                                "gain_norm_robust": robust["gain_norm"]["runs"],
                                "optimized_robust": robust["optimized"]["runs"]},
            "actuator_elements": int(act.sum()),
            "channels": {"gain_norm": len(placed["layout"]["actuators"]),
                         "optimized": len(data["actuators"])},  # a channel may empty on rounding
            "sensor_elements": int(sensors.covered.sum()), "symmetric": symmetric,
            "history": result.history, "stopped": result.stopped, "layout": data,
            "gain_norm_layout": placed["layout"], "settings": repr(settings),
            "actuation_ramp": actuation_ramp, "ramp_continuation": settings.ramp_continuation,
            "objective": objective, "swap_rounds": swap_rounds, "refine": refined,
            "inputs": case.inputs()}
        if out:
            report["out"] = optimized_file
        if plot:
            from .plotting import plot_optimized_layout

            report["plot"] = str(plot_optimized_layout(case.panel.mesh, result.density,
                                                       binary, act, sensors.covered, plot,
                                                       f"{case.name}, {actuator}"))
        return report


def _refine(case: Case, space, starts: dict, lambda_max_robust: float, lambda_cr: float,
            rounds: int, symmetric: bool, checkpoint, progress: bool,
            lambda_max_of=None) -> dict:
    """`optimize_report`'s swap refinement (`jaxflutter.refine`) from the better-scoring of
    the `starts` layouts at `lambda_growth` × `lambda_max_robust` among those whose
    `lambda_max_of` reaches `lambda_max_robust` (`_refine_start`), guarded at λ_max's
    bracketing points below it (from `lambda_cr`: a layout failing at one of them has its λ_max
    there, whatever it does higher up), each layout judged on its own basis (the case's, as
    `lambda_max_report` evaluates it), a swap kept only if `lambda_max_of` (0/1 layout → its
    phase-robust λ_max) does not fall; a plain-data record."""
    from .control import BRACKET_GROWTH, BRACKET_START
    from .refine import RefineSettings, layout_margin, refine_layout
    from .rom import modal_basis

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
    start = names[_refine_start(scores, maxima, lambda_max_robust)]
    r = refine_layout(space, starts[start], lam, settings, symmetric=symmetric, guards=guards,
                      basis_of=basis_of, lambda_max_of=lambda_max_of, checkpoint=checkpoint,
                      progress=progress)
    return {"binary": r.binary.tolist(), "start": start, "lambda_test": lam, "guards": guards,
            "start_scores": {k: _finite_or_none(v) for k, v in zip(names, scores)},
            "start_lambda_max": None if maxima is None else dict(zip(names, maxima)),
            "lambda": r.lam, "score": _finite_or_none(r.score), "history": r.history,
            "stopped": r.stopped, "settings": repr(settings), "lambda_max": r.lambda_max,
            "changed_elements": int(np.sum(r.binary != starts[start]))}


def _refine_start(scores, maxima, reference: float) -> int:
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


def placement_report(case: Case, actuator: str, area: float, lam: float | None = None,
                     symmetric: bool = True, out: str | None = None, plot: str | None = None
                     ) -> dict:
    """NFCG/NKFEG maps of `case` at the design λ (default 1.5 × λ_coalescence) and the layout
    they select for `area` of the panel (see `jaxflutter.placement`)."""
    from .flutter import lambda_coalescence
    from .materials import material
    from .placement import ACTUATOR_SHARE, layout_from_maps, nfcg_map, nkfeg_map
    from .rom import modal_basis, reduced_model

    if actuator not in ("pzt5a", "mfc"):
        raise ValueError(f"--actuator must be pzt5a or mfc, got {actuator!r}")
    if not 0.0 < area <= 1.0:
        raise ValueError(f"--area must lie in (0, 1], got {area!r}")
    model = assemble(case.panel)
    yaw, ca = float(case.yaw), float(case.ca)
    if lam is None:
        lam = 1.5 * lambda_coalescence(model, yaw)
    elif lam <= 0:
        raise ValueError(f"design lambda must be positive, got {lam!r}")
    rom = reduced_model(model, modal_basis(model, case.basis, yaw))
    piezo_material = material(actuator)
    nfcg = np.asarray(nfcg_map(model, rom, piezo_material, lam, yaw, ca))
    nkfeg = np.asarray(nkfeg_map(model, rom, piezo_material, lam, yaw, ca))
    layout, data = layout_from_maps(case.panel.mesh, piezo_material, nfcg, nkfeg, area,
                                    symmetric)
    report = {"case": case.name, "actuator": actuator, "design_lam": lam,
              "area_fraction": layout.area_fraction, "elements": int(layout.covered.sum()),
              "actuator_share": ACTUATOR_SHARE, "symmetric": symmetric, "layout": data,
              "nfcg": nfcg.tolist(), "nkfeg": nkfeg.tolist(), "inputs": case.inputs()}
    if out:
        report["out"] = _write_layout(out, data)
    if plot:
        from .plotting import plot_placement

        report["plot"] = str(plot_placement(case.panel.mesh, nfcg, nkfeg, layout, plot,
                                            f"{case.name}, {actuator}, design λ = {lam:.0f}"))
    return report


def _cmd_placement(args) -> int:
    case = _case_from_args(args)
    lam = None if args.lam is None else _parse_float("--lam", args.lam)
    report = placement_report(case, args.actuator, _parse_float("--area", args.area), lam,
                              not args.asymmetric, args.out, args.plot)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"case {case.name}, {args.actuator}, design lambda {report['design_lam']:.2f}: "
              f"{report['elements']} elements ({report['area_fraction']:.1%})")
        for key in ("actuators", "sensors"):
            for c, group in enumerate(report["layout"][key]):
                print(f"  {key[:-1]} channel {c}: " + " ".join(f"({i},{j})" for i, j in group))
        if args.out:
            print(f"layout written to {args.out}")
    return 0


def _cmd_reproduce(args) -> int:
    from .reproduce import reproduce

    reproduce(Path(args.out), quick=args.quick, all_cases=args.all)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxflutter",
        description="Nonlinear supersonic panel flutter and its active suppression (JAX).")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("flutter", help="linear flutter boundaries of a case")
    p.add_argument("case", help=f"a preset ({', '.join(CASES)}) or a TOML case file")
    p.add_argument("--mesh", help="elements along x and y, e.g. 12x12")
    p.add_argument("--yaw", help="flow yaw angle in degrees (from x toward y)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=_cmd_flutter)

    def nonlinear_options(p):
        p.add_argument("case", help=f"a preset ({', '.join(CASES)}) or a TOML case file")
        p.add_argument("--basis", help="nm:N, aem:N, nm:MxF or aem:N@yaw,M@yaw,... "
                                       "(default: the case's)")
        p.add_argument("--mesh", help="elements along x and y, e.g. 12x12")
        p.add_argument("--yaw", help="flow yaw angle in degrees (from x toward y)")
        p.add_argument("--duration", help=f"run length in tau = omega0 t (default "
                                          f"{LCOSettings.duration:g})")
        p.add_argument("--plot", metavar="FILE.png", help="write a figure")
        p.add_argument("--json", action="store_true", help="machine-readable output")

    p = sub.add_parser("lco", help="one limit-cycle run of the reduced model")
    nonlinear_options(p)
    p.add_argument("--lam", required=True, help="dynamic pressure lambda")
    p.set_defaults(func=_cmd_lco)

    p = sub.add_parser("sweep", help="LCO amplitude over a range of lambda (vectorised)")
    nonlinear_options(p)
    p.add_argument("--lam", required=True, help="START:STOP:N (N points, both ends included)")
    p.add_argument("--out", help="a .npz file: written as chunks finish, resumed if present")
    p.add_argument("--devices", type=int, help="shard the sweep over this many devices "
                   "(default: one; on CPU set XLA_FLAGS=--xla_force_host_platform_device_count=N)")
    p.add_argument("--own-steps", action="store_true",
                   help="with --devices: each device's shard takes its own steps (no per-step "
                   "communication; rows agree with the shared-step sweep to the tolerances)")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("control", help="LQR + EKF suppression of the LCO with piezo patches")
    nonlinear_options(p)
    p.add_argument("--lam", required=True, help="dynamic pressure lambda")
    p.add_argument("--actuator", required=True, choices=("pzt5a", "mfc"))
    p.add_argument("--layout", help="a TOML layout file (default: the case file's [patches], "
                                    "else the preset's default layout)")
    p.add_argument("--process-noise", default="0", metavar="SIGMA_P",
                   help="white noise on the modal accelerations, per sqrt(tau) (default 0)")
    p.add_argument("--measurement-noise", default="0", metavar="SIGMA_M",
                   help="white noise on the sensor charges, in units of the filter's R_e "
                        "(default 0)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.set_defaults(func=_cmd_control)

    p = sub.add_parser("lambda-max", help="maximum flutter-free dynamic pressure with control")
    p.add_argument("case", help=f"a preset ({', '.join(CASES)}) or a TOML case file")
    p.add_argument("--actuator", required=True, choices=("pzt5a", "mfc"))
    p.add_argument("--layout", help="a TOML layout file (default: as for control)")
    p.add_argument("--design-lam", help="fix the controller at this lambda (default: redesign "
                                        "at each lambda)")
    p.add_argument("--check", type=int, default=0, metavar="N",
                   help="check the bisected boundary by a vectorised sweep of N lambda "
                        "(default 0: no check)")
    p.add_argument("--phases", type=int, default=1, metavar="K",
                   help="suppressed only if at each of K switch-on phases of the LCO (default 1)")
    p.add_argument("--basis", help="reduced-order basis (default: the case's)")
    p.add_argument("--mesh", help="elements along x and y, e.g. 12x12")
    p.add_argument("--yaw", help="flow yaw angle in degrees (from x toward y)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=_cmd_lambda_max)

    p = sub.add_parser("optimize", help="actuator layout by gradient descent vs gain norms")
    p.add_argument("case", help=f"a preset ({', '.join(CASES)}) or a TOML case file")
    p.add_argument("--actuator", required=True, choices=("pzt5a", "mfc"))
    p.add_argument("--area", required=True, help="patch area (actuators + sensors) as a "
                                                 "fraction of the panel")
    p.add_argument("--steps", type=int, required=True, help="gradient steps")
    p.add_argument("--out", metavar="LAYOUT.toml", help="write the optimised layout")
    p.add_argument("--checkpoint", help="checkpoint file (default optimize-CASE-ACTUATOR"
                                        ".ckpt.npz): written every step, resumed if present")
    p.add_argument("--plot", metavar="FILE.png", help="write the densities and layouts")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--basis", help="reduced-order basis (default: the case's)")
    p.add_argument("--mesh", help="elements along x and y, e.g. 12x12")
    p.add_argument("--yaw", help="flow yaw angle in degrees (from x toward y)")
    p.add_argument("--ramp", type=float, default=0.0, metavar="Q",
                   help="actuation ∝ ρ/(1 + Q(1 − ρ)) (RAMP; default 0: ∝ ρ)")
    p.add_argument("--ramp-continuation", action="store_true",
                   help="grow the RAMP Q linearly from 0 over the steps")
    p.add_argument("--design-fractions", default="0.9", metavar="F1,F2,...",
                   help="design at these fractions of the gain-norm lambda_max (default 0.9)")
    p.add_argument("--phases", type=int, default=1, metavar="K",
                   help="average the objective over K switch-on phases of the LCO (default 1)")
    p.add_argument("--objective", choices=OBJECTIVES, default="cost",
                   help="cost: LQR cost + residual over 2 tau; log-energy: mean log energy "
                        "over the lambda_max settle time (how fast the loop suppresses)")
    p.add_argument("--swap-rounds", type=int, default=0, metavar="N",
                   help="then refine the 0/1 layout by up to N rounds of gradient-ranked swaps "
                        "judged by the phase-robust lambda_max test (default 0: none)")
    p.set_defaults(func=_cmd_optimize)

    p = sub.add_parser("placement", help="NFCG/NKFEG maps and the layout they select")
    nonlinear_options(p)
    p.add_argument("--actuator", required=True, choices=("pzt5a", "mfc"))
    p.add_argument("--area", required=True, help="patch area as a fraction of the panel")
    p.add_argument("--lam", help="design lambda (default 1.5 x lambda_coalescence)")
    p.add_argument("--asymmetric", action="store_true", help="do not mirror about y = b/2")
    p.add_argument("--out", metavar="LAYOUT.toml", help="write the layout (for control --layout)")
    p.set_defaults(func=_cmd_placement)

    p = sub.add_parser("reproduce", help="the paper's study on the built-in cases")
    p.add_argument("--out", default="reproduce-out", help="output folder")
    p.add_argument("--quick", action="store_true", help="coarse meshes, about a minute")
    p.add_argument("--all", action="store_true", help="all three cases, all studies")
    p.set_defaults(func=_cmd_reproduce)
    return parser


def _cmd_optimize(args) -> int:
    case = _case_from_args(args)
    checkpoint = args.checkpoint or f"optimize-{case.name}-{args.actuator}.ckpt.npz"
    report = optimize_report(case, args.actuator, _parse_float("--area", args.area), args.steps,
                             out=args.out, checkpoint=checkpoint, plot=args.plot,
                             progress=not args.json, actuation_ramp=args.ramp,
                             ramp_continuation=args.ramp_continuation,
                             design_fractions=tuple(
                                 _parse_float("--design-fractions", f)
                                 for f in args.design_fractions.split(",")),
                             objective=args.objective, switch_on_phases=args.phases,
                             swap_rounds=args.swap_rounds)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"case {case.name}, {args.actuator}, {report['actuator_elements']} actuator + "
              f"{report['sensor_elements']} sensor elements, {args.steps} steps: lambda_max "
              f"{report['lambda_max_gain_norm']:.1f} (gain norms) -> "
              f"{report['lambda_max_optimized']:.1f} (optimised); phase-robust "
              f"{report['lambda_max_gain_norm_robust']:.1f} -> "
              f"{report['lambda_max_optimized_robust']:.1f}")
    return 0


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, RuntimeError) as err:
        print(f"jaxflutter {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
