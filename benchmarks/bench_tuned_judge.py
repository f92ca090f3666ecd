"""The λ_max judge of a tuned controller: the closed-loop runs of one `robust_lambda_max` sweep
with the weights of a first controller (compiling the sweep), then with a second controller's
weights (other c_R, c_e and per-mode factors: what `studies.pass_rate_gains` and
`rest_growth_gains` hand to the judge), in one run.

The weights are traced arguments of the compiled sweep (`control._weights_fields`), so the
second controller's first call runs the program compiled for the first; before, each new set
of weights was a static argument and compiled the sweep again.

Case: `isotropic-ss` (PZT5A, the preset layout, 12×12), the LQR + EKF designed on 12 AEMs
acting on the 24-AEM truth plant, 3 λ × 2 switch-on states, one λ a batch (as the judge
runs a truth plant). Run: `.venv/bin/python benchmarks/bench_tuned_judge.py`.
"""

from __future__ import annotations

import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxflutter import control
from jaxflutter.cases import load_case
from jaxflutter.outcome import outcome_name
from jaxflutter.studies import patched_reduced_model

FRACTIONS = (1.3, 1.7, 2.2)
PHASES = 2


def main() -> None:
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores "
          f"({len(os.sched_getaffinity(0))} usable), jax {jax.__version__} on "
          f"{jax.devices()[0].platform}")
    case = load_case("isotropic-ss").replace(basis="aem:12")
    patched = patched_reduced_model(case, actuator="pzt5a")
    plant = patched.reduced_model("aem:24", 0.0)
    lams = jnp.asarray(FRACTIONS) * patched.lambda_cr(case)
    factors = tuple(np.random.default_rng(0).uniform(0.55, 1.8, patched.rom.size))
    controllers = {"first (TRUTH_PLANT_WEIGHTS, per-mode factors 1)": control.ControlWeights(
                       c_r=100.0, c_e=1e3, r_e_regularisation=1.0,
                       mode_weights=(1.0,) * patched.rom.size),
                   "second (c_R 173.5, c_e 554, per-mode factors 0.55-1.8)":
                       control.ControlWeights(c_r=173.5, c_e=554.0, r_e_regularisation=1.0,
                                              mode_weights=factors)}

    def sweep(weights):
        start = time.perf_counter()
        outcome = jax.block_until_ready(control._switch_on_sweep(
            patched.rom, lams, jnp.ones(len(lams), bool), None, 0.0, float(case.ca),
            control._weights_fields(weights, patched.rom.size),
            float(patched.layout.material.v_max), PHASES, 0.0,
            (("decay_ratio", control.DECAY_RATIO),), plant, batch=1)[0])
        names = np.asarray(outcome_name(outcome), dtype=object).reshape(len(lams), PHASES)
        return time.perf_counter() - start, names

    print(f"\n{len(lams)} λ ({', '.join(f'{f:g}' for f in FRACTIONS)} λ_cr) × {PHASES} "
          "switch-on states, 12-AEM controller on the 24-AEM plant\n")
    print("| controller | first call (s) | second call (s) | outcomes |")
    print("| --- | --- | --- | --- |")
    firsts = []
    for label, weights in controllers.items():
        first, names = sweep(weights)
        again, _ = sweep(weights)
        firsts.append(first)
        print(f"| {label} | {first:.1f} | {again:.1f} | "
              f"{'; '.join(','.join(row) for row in names)} |")
    print(f"\nthe second controller's first call against the first's: {firsts[1]:.1f} s / "
          f"{firsts[0]:.1f} s = {firsts[1] / firsts[0]:.2f}")


if __name__ == "__main__":
    main()
