"""Gradient check at design scale: the reverse-mode derivative of the truth plant's soft pass
rate (the objective of `jaxflutter.studies.pass_rate_gains`) against central differences, over
the horizon the design really uses (the λ_max test's: 20 + 2 periods of the plant's LCO).

Default: `composite-clamped` 12×12, MFC, the case's layout or `--layout` (a layout file, e.g.
the gain-norm layout `jaxflutter placement --out` writes), the 12-AEM controller on the 24-AEM truth
plant, `TRUTH_PLANT_WEIGHTS`, K = 4 switch-on states at λ = 1.02 × `--lambda-max` (default
503.85, the gain-norm layout's robust λ_max on that plant at K = 8). The derivative is taken
along one random direction in all the design variables at once: the 14 log weights (c_R, c_e,
12 per-mode) and the actuator densities of the candidates around the layout (inside the box:
the layout's actuators at 0.98, the other candidates at 0.02). Central
differences at each `--step` h, one compiled forward objective for all of them; the wall
times of the gradient and of one forward evaluation are printed beside.

Run (one CPU: `docs/xla-cpu-lapack-deadlock.md`): `taskset -c 0 .venv/bin/python
benchmarks/check_pass_rate_gradient.py [--case composite-clamped] [--actuator mfc]
[--layout LAYOUT.toml] [--lambda-max 503.85] [--phases 4] [--step 1e-4,1e-5]`.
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", default="composite-clamped")
    parser.add_argument("--actuator", default="mfc")
    parser.add_argument("--layout", help="a layout file (default: the case's layout)")
    parser.add_argument("--basis", default="aem:12")
    parser.add_argument("--plant", default="aem:24")
    parser.add_argument("--lambda-max", type=float, default=503.85)
    parser.add_argument("--phases", type=int, default=studies.PASS_RATE_PHASES)
    parser.add_argument("--step", default="1e-4,1e-5")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    steps = [float(h) for h in args.step.split(",")]

    start = time.perf_counter()
    case = load_case(args.case).replace(basis=args.basis)
    layout = (None if args.layout is None
              else read_layout(args.layout, case.panel.mesh, args.actuator))
    patched = studies.patched_reduced_model(case, layout, args.actuator)
    lam = studies.PASS_RATE_ABOVE * args.lambda_max
    space, binary, period = studies.pass_rate_design_space(
        case, patched, lam, plant_basis=args.plant, weights=TRUTH_PLANT_WEIGHTS,
        phases=args.phases)
    horizon = studies.lambda_max_horizon(period)
    build = time.perf_counter() - start

    line = path_through(space, binary, TRUTH_PLANT_WEIGHTS, patched.rom.size, args.seed)

    def rate(t):
        return jnp.mean(design.closed_loop_objectives(space, *line(t), **horizon).pass_score)

    r = derivative_at_zero(rate)

    print_check(r, f"{args.case} {case.panel.mesh[0]}x{case.panel.mesh[1]}, {args.actuator}, "
                f"layout {args.layout or 'of the case'}, controller {args.basis} on plant "
                f"{args.plant}, K = {args.phases} at lambda {lam:.2f}; horizon "
                f"{horizon['duration']:.4f} tau ({horizon['samples']} samples), window "
                f"{horizon['final_window']:.4f}", space, line, build, "soft pass rate", 6, steps)

if __name__ == "__main__":
    main()
