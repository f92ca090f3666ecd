"""FE assembly time (compiled vs compile) per mesh, and the time of one flutter-boundary
determination per mesh size. Run: `.venv/bin/python benchmarks/bench_build.py`.

Prints one table; medians of repeated runs; the machine is noted.
"""

from __future__ import annotations

import os
import platform
import time

import jax
from _timing import median_time

import jaxflutter as jf
from jaxflutter.cases import load_case


def main():
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"jax {jax.__version__} on {jax.devices()[0].platform}")
    case = load_case("isotropic-ss")
    print("| mesh | bending DOF | first assembly (compile + run) s | assembly (compiled) s, median"
          " | flutter_boundary s (λ_coal + λ_cr) |")
    print("| --- | --- | --- | --- | --- |")
    for n in (8, 12, 16, 24):
        panel = case.panel.with_mesh((n, n))
        t = time.perf_counter()
        model = jf.assemble(panel)
        model.bending.block_until_ready()
        first = time.perf_counter() - t
        compiled = median_time(lambda: jf.assemble(panel).bending.block_until_ready(), 5)
        if n <= 16:
            t = time.perf_counter()
            fb = jf.flutter_boundary(model, 0.0, 0.01)
            flutter = f"{time.perf_counter() - t:.1f} (λ_coal {fb.lambda_coalescence:.3f})"
        else:
            flutter = "not run (dense 2n eigenproblem)"
        print(f"| {n}×{n} | {model.n_bending} | {first:.2f} | {compiled:.4f} | {flutter} |")


if __name__ == "__main__":
    main()
