"""The `jaxflutter` command line: thin — parses, calls the library, prints and saves.

Subcommands: `flutter` (linear flutter boundaries of a case) and `reproduce` (the main job:
the paper's study on the built-in cases, written to a folder).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from .assembly import assemble
from .cases import CASES, Case, load_case
from .flutter import flutter_boundary
from .modes import natural_modes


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

    p = sub.add_parser("reproduce", help="the paper's study on the built-in cases")
    p.add_argument("--out", default="reproduce-out", help="output folder")
    p.add_argument("--quick", action="store_true", help="coarse meshes, about a minute")
    p.add_argument("--all", action="store_true", help="all three cases, all studies")
    p.set_defaults(func=_cmd_reproduce)
    return parser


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
