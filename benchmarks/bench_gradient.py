"""Gradient benchmark: one reverse-mode gradient of a closed-loop objective with respect to every
element density (and the controller weights) against one forward evaluation of the same
objective (`jaxflutter.design`; `isotropic-ss`, default 12×12, 2 AEMs, PZT5A, one flight
condition, default λ = 1400, τ = 1 after a stored switch-on state; the fixed-step Dopri8 loop of
`closed_loop(fixed_step=True)`, checkpointed adjoint). Both compiled, medians of `--repeat`,
compile apart; memory from XLA's compiled memory analysis (temporaries + arguments + outputs).
Finite differences would need two forward runs per element (central): their cost is stated,
not run.

Run: `.venv/bin/python benchmarks/bench_gradient.py [--repeat 3] [--duration 1.0] [--mesh 12]
[--lam 1400]`.
"""

from __future__ import annotations

import argparse
import os
import platform

import jax
import jax.numpy as jnp
import numpy as np
from _timing import median_time

import jaxflutter as jf
from jaxflutter import design
from jaxflutter.cases import load_case
from jaxflutter.piezo import patch_layout


def _memory(compiled) -> float:
    m = compiled.memory_analysis()
    if m is None:
        return float("nan")
    return (m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes) / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--duration", type=float, default=1.0)
    parser.add_argument("--mesh", type=int, default=12)
    parser.add_argument("--lam", type=float, default=1400.0)
    args = parser.parse_args()
    case = load_case("isotropic-ss").replace(mesh=(args.mesh, args.mesh))
    nx, ny = case.panel.mesh
    i, j = int(0.75 * nx), ny // 2  # two sensor elements around (0.75 a, 0.5 b)
    sensors = patch_layout((nx, ny), jf.pzt5a(), [], [[(i, j - 1), (i, j)]])
    channel = np.where(np.arange(nx * ny) % nx < nx / 2, 0, 1)
    channel[sensors.covered] = -1
    model = jf.assemble(case.panel)
    basis = jf.aeroelastic_modes(model, 2, 0.0)
    space = design.design_space(case.panel, basis, jf.pzt5a(), channel, sensors, [args.lam], 0.0,
                                float(case.ca))
    rho = jnp.where(jnp.asarray(space.candidates), 0.15, 0.0)
    weights = design.DesignWeights.from_control_weights(jf.ControlWeights(), 2)

    def loss(rho, w):
        o = design.closed_loop_objectives(space, rho, w, duration=args.duration,
                                          final_window=0.5, samples=400)
        return jnp.sum(o.cost) + jnp.sum(o.residual)

    forward = jax.jit(loss).lower(rho, weights).compile()
    gradient = jax.jit(jax.grad(loss, argnums=(0, 1))).lower(rho, weights).compile()
    t_fwd = median_time(lambda: jax.block_until_ready(forward(rho, weights)), args.repeat)
    t_grad = median_time(lambda: jax.block_until_ready(gradient(rho, weights)), args.repeat)
    n_design = int(space.candidates.sum()) + 2 + 2
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} on "
          f"{jax.default_backend()}; isotropic-ss {nx}×{ny}, 2 AEMs, λ = {args.lam:g}, "
          f"τ = {args.duration:g}, "
          f"median of {args.repeat}")
    print("| evaluation | time s | memory MiB | vs forward |")
    print("| --- | --- | --- | --- |")
    print(f"| forward objective | {t_fwd:.3f} | {_memory(forward):.1f} | 1 |")
    print(f"| reverse-mode gradient ({n_design} design variables) | {t_grad:.3f} | "
          f"{_memory(gradient):.1f} | {t_grad / t_fwd:.2f}× |")
    print(f"| central differences (2 × {n_design} forward runs, not run) | "
          f"{2 * n_design * t_fwd:.1f} | — | {2 * n_design}× |")


if __name__ == "__main__":
    main()
