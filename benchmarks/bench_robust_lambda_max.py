"""One whole `robust_lambda_max` (the default search: sweeps of `SWEEP_POINTS` λ × `SWEEP_PHASES`
switch-on states, then the refinement of the bracket to 0.5 %) as `reproduce` and the design
judge run it: wall time of a first call (compiling) and a second, the λ run and λ_max.

Case: `isotropic-ss` (PZT5A, the preset layout, 12×12): `--models paper` the 2-AEM loop on its
own design model; `--models truth` the 6-AEM controller on the 12-AEM truth plant (one λ a
batch). Run: `.venv/bin/python benchmarks/bench_robust_lambda_max.py --models paper`; to
compare commits, run it with `PYTHONPATH=<a clone of the other commit>` on the other core
(`taskset -c 1`) at the same time.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax

import jaxflutter as jf
from jaxflutter.cases import load_case
from jaxflutter.control import TRUTH_PLANT_WEIGHTS, ControlWeights
from jaxflutter.studies import patched_reduced_model

MODELS = {"paper": ("aem:2", None, ControlWeights()),
          "truth": ("aem:6", "aem:12", TRUTH_PLANT_WEIGHTS)}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--models", choices=sorted(MODELS), default="paper")
    args = parser.parse_args()
    print(f"jaxflutter from {os.path.dirname(jf.__file__)}")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores "
          f"({len(os.sched_getaffinity(0))} usable), jax {jax.__version__} on "
          f"{jax.devices()[0].platform}")
    basis, plant_basis, weights = MODELS[args.models]
    case = load_case("isotropic-ss").replace(basis=basis)
    patched = patched_reduced_model(case, actuator="pzt5a")
    plant = None if plant_basis is None else patched.reduced_model(plant_basis, 0.0)
    lambda_cr = patched.lambda_cr(case)
    print(f"\n{basis} controller on {plant_basis or 'its design model'}, λ_cr {lambda_cr:.2f}\n")
    print("| call | s | λ run | λ_max | λ_fail | λ_max/λ_cr |")
    print("| --- | --- | --- | --- | --- | --- |")
    for call in ("first", "second"):
        start = time.perf_counter()
        r = jf.robust_lambda_max(patched.rom, lambda_cr, v_max=float(
            patched.layout.material.v_max), ca=float(case.ca), weights=weights, plant=plant)
        print(f"| {call} | {time.perf_counter() - start:.1f} | {len(r.points)} | "
              f"{r.lambda_max:.2f} | {r.lambda_fail:.2f} | {r.ratio:.3f} |", flush=True)


if __name__ == "__main__":
    main()
