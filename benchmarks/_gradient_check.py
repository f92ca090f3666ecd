"""Shared part of the gradient checks (`check_*_gradient.py`): a scalar objective of the step t
along one random direction in the design variables, its reverse-mode derivative at t = 0
timed beside the forward objective, and central differences of it."""

import time

import equinox as eqx
import jax
import jax.numpy as jnp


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
