"""Gradient check at design scale: the reverse-mode derivative of the truth loop's rest growth
(the objective the `reproduce --design` rows descend: `jaxflutter.studies.rest_growth_design`'s
swap ranking and `rest_growth_gains`' weights) against central differences.

Default: `composite-clamped` 12×12, MFC, its gain-norm layout (`placement_study` at the
paper's area, or `--layout` a layout file), the controller on the case's basis (6 AEMs) and the
truth plant aem:12 of the patched panel (the control study's `TRUTH_PLANT`),
`TRUTH_PLANT_WEIGHTS`, at `--fraction` × λ_cr (default 1.8: the design λ of that row, the
first `REST_SCAN` λ past the gain-norm layout's rest-stable limit). The rest growth is a
linear eigenvalue, so there is no horizon: what the check covers is the whole chain from the
densities (assembly, projection on both bases, couplings) and the log weights (LQR and Kalman
Riccati solutions) to the loop's leading real part. The derivative is taken along one random
direction in all the design variables at once: the log weights (c_R, c_e, per-mode) and the
candidates' densities (inside the box: the layout's actuators at 0.98, the other candidates at
0.02). Central differences at each `--step` h.

Run (one CPU: `docs/xla-cpu-lapack-deadlock.md`): `taskset -c 0 .venv/bin/python
benchmarks/check_rest_growth_gradient.py [--case composite-clamped] [--actuator mfc]
[--layout LAYOUT.toml] [--basis aem:6] [--fraction 1.8] [--step 1e-4,1e-5,1e-6]`.
"""

from __future__ import annotations

import argparse
import time

import jax.numpy as jnp
from _gradient_check import derivative_at_zero, path_through, print_check

from jaxflutter import design, studies
from jaxflutter.cases import load_case
from jaxflutter.control import TRUTH_PLANT_WEIGHTS
from jaxflutter.io import read_layout
from jaxflutter.reproduce import PAPER_CONTROL, TRUTH_PLANT
from jaxflutter.rom import modal_basis


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", default="composite-clamped")
    parser.add_argument("--actuator", default="mfc")
    parser.add_argument("--layout", help="a layout file (default: the gain-norm layout)")
    parser.add_argument("--basis", help="the controller's basis (default the case's; the "
                        "isotropic design rows use aem:6)")
    parser.add_argument("--plant", default=TRUTH_PLANT)
    parser.add_argument("--fraction", type=float, default=1.8)
    parser.add_argument("--step", default="1e-4,1e-5,1e-6")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    steps = [float(h) for h in args.step.split(",")]

    start = time.perf_counter()
    case = load_case(args.case)
    if args.basis is not None:
        case = case.replace(basis=args.basis)
    if args.layout is None:
        area = PAPER_CONTROL[(args.case, args.actuator)][0]
        layout = studies.placement_study(case, args.actuator, area).layout
    else:
        layout = read_layout(args.layout, case.panel.mesh, args.actuator)
    patched = studies.patched_reduced_model(case, layout, args.actuator)
    lambda_cr = patched.lambda_cr(case)
    plant = modal_basis(patched.model, args.plant, float(case.yaw))
    space, binary = studies.layout_design_space(
        case, patched, [args.fraction * lambda_cr], plant_basis=plant,
        reference=TRUTH_PLANT_WEIGHTS)
    build = time.perf_counter() - start

    line = path_through(space, binary, TRUTH_PLANT_WEIGHTS, patched.rom.size, args.seed)

    def growth(t):
        return jnp.max(design.rest_growth(space, *line(t)))

    r = derivative_at_zero(growth)

    print_check(r, f"{args.case} {case.panel.mesh[0]}x{case.panel.mesh[1]}, {args.actuator}, "
                f"layout {args.layout or 'gain-norm (placement_study)'}, controller {case.basis} "
                f"on plant {args.plant}, lambda {args.fraction:g} x {lambda_cr:.2f}", space, line,
                build, "rest growth (per tau)", 8, steps)

if __name__ == "__main__":
    main()
