"""Shared part of the gradient checks (`check_*_gradient.py`): a line through the design along
one random direction in the design variables, a scalar objective of the step t along it, its
reverse-mode derivative at t = 0 timed beside the forward objective, and central differences
of it."""

import os
import platform
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxflutter import design


def path_through(space, binary, weights, n_modes: int, seed: int):
    """design(t) → (densities, `DesignWeights`) on a line through the layout `binary` (nelem,)
    of `space` with the controller `weights`, along a random direction (NumPy generator of
    `seed`) in every candidate's density and every weight. The start lies inside the box: the
    densities are clipped to [0, 1], where a central difference is one-sided, so the layout's
    actuators are at 0.98 and the other candidates at 0.02."""
    candidates = np.asarray(space.candidates)
    rho0 = jnp.asarray(np.where(candidates, np.where(binary, 0.98, 0.02), 0.0))
    w0 = design.DesignWeights.from_control_weights(weights, n_modes)
    rng = np.random.default_rng(seed)
    d_rho = jnp.asarray(np.where(candidates, rng.uniform(-1.0, 1.0, binary.shape), 0.0))
    d_w = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.normal(size=np.shape(x))), w0)
    return lambda t: (rho0 + t * d_rho,
                      jax.tree_util.tree_map(lambda a, b: a + t * b, w0, d_w))


def derivative_at_zero(objective) -> dict:
    """`objective(t)` compiled, with its value and reverse-mode derivative at t = 0; each of
    the gradient and the forward alone timed on its first (compiling) and second call
    (seconds). Returns `value`, `derivative`, `forward` (the compiled objective), `again` (its
    value from the forward alone), `grad_s`, `first_grad_s`, `forward_s`, `first_forward_s`."""
    value_and_grad = eqx.filter_jit(jax.value_and_grad(objective))
    forward = eqx.filter_jit(objective)
    t0 = jnp.asarray(0.0)
    out = {"forward": forward}
    for name, call in (("grad", lambda: value_and_grad(t0)), ("forward", lambda: forward(t0))):
        for stage in ("first_", ""):
            start = time.perf_counter()
            result = jax.block_until_ready(call())
            out[f"{stage}{name}_s"] = time.perf_counter() - start
        if name == "grad":
            out["value"], out["derivative"] = float(result[0]), float(result[1])
        else:
            out["again"] = float(result)
    return out


def print_central_differences(forward, derivative: float, steps) -> None:
    """The Markdown table of the central difference at each step h against `derivative`."""
    print("| h | central difference | reverse mode | relative difference |")
    print("| --- | --- | --- | --- |")
    for h in steps:
        central = (float(forward(jnp.asarray(h))) - float(forward(jnp.asarray(-h)))) / (2 * h)
        print(f"| {h:.0e} | {central:.10e} | {derivative:.10e} | "
              f"{abs(central - derivative) / abs(derivative):.2e} |", flush=True)


def print_check(r: dict, setting: str, space, line, build_s: float, name: str, digits: int,
                steps) -> None:
    """The check's report: the machine; `setting` (the case, layout, models, λ) with the count
    of design variables along `line` and the design space's build time; `name`'s value (to
    `digits`) and the timings of `derivative_at_zero`'s `r`; the central differences at
    `steps`."""
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} on "
          f"{jax.default_backend()}; affinity {sorted(os.sched_getaffinity(0))}")
    weights = sum(np.size(x) for x in jax.tree_util.tree_leaves(line(0.0)[1]))
    print(f"{setting}; {int(np.sum(space.candidates))} candidate densities + {weights} log "
          f"weights; design space built in {build_s:.0f} s")
    print(f"{name} {r['value']:.{digits}f} (forward alone {r['again']:.{digits}f}); "
          f"gradient {r['grad_s']:.2f} s (first call {r['first_grad_s']:.1f} s), "
          f"forward {r['forward_s']:.2f} s (first {r['first_forward_s']:.1f} s)")
    print_central_differences(r["forward"], r["derivative"], steps)
