"""λ_max judge benchmark: one sweep of `robust_lambda_max`, its closed-loop runs one λ a batch
(`lax.map` over λ, the K switch-on states of one λ vmapped) against all λ × K runs in one
vmapped batch, in one run, for a truth-plant loop and the paper's 2-AEM loop.

A vmapped adaptive solve steps every member until the slowest is done; the runs of one sweep
differ several times in steps (a run that blows up stiffens as it grows; higher λ, higher
frequencies), so one batch charges every λ the worst run's steps.

jaxflutter chooses between them by the batch's size (`control.JUDGE_BATCH_VALUES`).

Case: `isotropic-ss` (PZT5A, the preset layout, 12×12): (truth) the LQR + EKF designed on 12
AEMs (c_R = 100, c_e = 1e3, ε = 1, the truth-plant studies' weights) acting on the 24-AEM truth
plant; (paper) the 2-AEM model with the default weights, as its own plant. Times are the
compiled call's (the second call), the outcomes of both printed.
Run: `.venv/bin/python benchmarks/bench_judge.py [--models truth,paper] [--fractions ...]
[--phases K]`.
"""

from __future__ import annotations

import argparse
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

#: The two loops: (label, controller basis, truth plant or None, weights, default λ/λ_cr, K).
MODELS = {
    "truth": ("12-AEM controller on the 24-AEM plant", "aem:12", "aem:24",
              control.ControlWeights(c_r=100.0, c_e=1e3, r_e_regularisation=1.0),
              "1.3,1.7,2.2", 2),
    "paper": ("2-AEM design model (the paper's)", "aem:2", None, control.ControlWeights(),
              ",".join(f"{f:.4g}" for f in np.linspace(1.2, 3.0, 12)), 8),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default="truth,paper", help="truth, paper or both")
    parser.add_argument("--fractions", help="λ/λ_cr (default: the model's, see MODELS)")
    parser.add_argument("--phases", type=int, help="K (default: the model's)")
    args = parser.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"jax {jax.__version__} on {jax.devices()[0].platform}")
    for key in args.models.split(","):
        label, basis, plant_basis, weights, fractions, phases = MODELS[key]
        fractions = [float(f) for f in (args.fractions or fractions).split(",")]
        phases = args.phases or phases
        case = load_case("isotropic-ss").replace(basis=basis)
        patched = patched_reduced_model(case, actuator="pzt5a")
        plant = None if plant_basis is None else patched.reduced_model(plant_basis, 0.0)
        lambda_cr = patched.lambda_cr(case)
        lams = jnp.asarray(fractions) * lambda_cr
        options = (("decay_ratio", control.DECAY_RATIO),)
        fixed = (None, 0.0, float(case.ca), control._weights_fields(weights, patched.rom.size),
                 float(patched.layout.material.v_max), phases, 0.0, options, plant)
        chosen = control._lambdas_per_batch(patched.rom, plant or patched.rom, len(lams),
                                            phases)
        print(f"\nisotropic-ss, λ_cr = {lambda_cr:.2f}, {label}, {len(fractions)} λ × {phases} "
              f"switch-on states; jaxflutter's choice: {chosen} λ a batch\n")
        rows = {}
        for batch in (1, len(lams)):
            def sweep(batch=batch):
                return jax.block_until_ready(control._switch_on_sweep(
                    patched.rom, lams, jnp.ones(len(lams), bool), *fixed, batch=batch))
            start = time.perf_counter()
            sweep()
            first = time.perf_counter() - start
            start = time.perf_counter()
            outcome = sweep()[0]
            rows[batch] = (first, time.perf_counter() - start, np.asarray(
                outcome_name(outcome), dtype=object).reshape(len(fractions), -1))
        print("| λ a batch | first call s | compiled call s |")
        print("| --- | --- | --- |")
        for batch, (first, second, _) in rows.items():
            print(f"| {batch} | {first:.1f} | {second:.1f} |")
        one, every = rows[1], rows[len(lams)]
        print(f"\nratio (all λ in one batch / one λ a batch, compiled): {every[1] / one[1]:.2f}")
        print("\n| λ/λ_cr | outcomes, one λ a batch | outcomes, one batch |")
        print("| --- | --- | --- |")
        for k, f in enumerate(fractions):
            print(f"| {f:g} | {', '.join(one[2][k])} | {', '.join(every[2][k])} |")


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    main()
