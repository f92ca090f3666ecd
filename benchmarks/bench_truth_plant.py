"""Truth-plant benchmark: the open-loop LCO (`lco_response`, 60 τ, the default tolerances) of the
patched `composite-clamped` panel (MFC, the preset layout, 12×12) in 6, 12 and 24 AEMs — the
design basis and the truth plants of the λ_max studies — at λ = 1.2 λ_cr.

1. The cubic force on the n(n+1)(n+2)/6 distinct monomials (`ReducedModel.packed_cubic`, what
   jaxflutter does) against the full n⁴ contraction it replaced (the same model with the old
   `nonlinear_force`), in one run; both W_max/h printed.
2. Which diffrax solver: Dopri8 (jaxflutter's), Tsit5, and the implicit Kvaerno5 and IMEX KenCarp5
   (the linear part implicit) on the same ODE, with their accepted steps: is the truth plant
   stiff for the explicit solver (issue: use an implicit solver if so)?

Times are the compiled call's median of `--repeat`, compile apart.
Run: `.venv/bin/python benchmarks/bench_truth_plant.py [--repeat 3] [--bases aem:6,aem:12,aem:24]`.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from _timing import median_time

from jaxflutter.cases import load_case
from jaxflutter.rom import ReducedModel, cubic_monomials
from jaxflutter.simulate import LCOSettings, lco_response
from jaxflutter.studies import patched_reduced_model

#: λ_cr of the patched panel (FE, `jaxflutter reproduce`'s control table, docs/results.md).
LAMBDA_CR = 232.23


class FullContraction(ReducedModel):
    """The same model with the n⁴ cubic contraction (jaxflutter before the packed monomials)."""

    def nonlinear_force(self, q, packed_cubic=None):
        n = self.size
        t = (self.cubic.reshape(-1, n) @ q).reshape(n, n, n) + self.quadratic
        return (t.reshape(-1, n) @ q).reshape(n, n) @ q


@eqx.filter_jit
def _steps(rom, lam, ca, solver, split):
    """The open-loop ODE of `lco_response` solved by `solver`: (W/h at the output point over
    the last 6 τ, accepted steps, result)."""
    n = rom.size
    matrices = rom.flight_matrices(lam, 0.0, ca)
    a = rom.linear_state_matrix(lam, 0.0, ca)
    settings = LCOSettings()
    full = diffrax.ODETerm(lambda t, x, _: rom.derivative_at(matrices, x))
    terms = (diffrax.MultiTerm(diffrax.ODETerm(lambda t, x, _: rom.derivative_at(matrices, x)
                                               - a @ x),
                               diffrax.ODETerm(lambda t, x, _: a @ x)) if split else full)
    ts = jnp.linspace(settings.duration - settings.window, settings.duration, settings.samples)
    sol = diffrax.diffeqsolve(
        terms, solver, 0.0, settings.duration, None,
        jnp.zeros(2 * n).at[0].set(settings.initial_deflection), saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=settings.rtol, atol=settings.atol,
                                                  norm=optx.max_norm),
        max_steps=settings.max_steps, throw=False)
    return jnp.max(jnp.abs(sol.ys[:, :n] @ rom.output[0])), sol.stats["num_steps"], sol.result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--bases", default="aem:6,aem:12,aem:24")
    args = parser.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"jax {jax.__version__} on {jax.devices()[0].platform}")
    case = load_case("composite-clamped")
    patched = patched_reduced_model(case, actuator="mfc")
    lam, ca = 1.2 * LAMBDA_CR, float(case.ca)
    print(f"\ncomposite-clamped, MFC, λ = {lam:.2f} (1.2 λ_cr), open-loop LCO over 60 τ\n")
    print("| basis | n | monomials | packed s | full n⁴ s | ratio | W_max/h packed | full |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    roms = {}
    for basis in args.bases.split(","):
        rom = roms[basis] = patched.reduced_model(basis, 0.0)
        full = FullContraction(**{f.name: getattr(rom, f.name) for f in dataclasses.fields(rom)})
        times, amplitude = [], []
        for model in (rom, full):
            def run(model=model):
                return jax.block_until_ready(lco_response(model, lam, 0.0, ca).w_max_over_h)
            amplitude.append(float(run()))  # compile
            times.append(median_time(run, args.repeat))
        print(f"| {basis} | {rom.size} | {len(cubic_monomials(rom.size)[0])} | {times[0]:.2f} | "
              f"{times[1]:.2f} | {times[1] / times[0]:.2f} | {amplitude[0]:.10f} | "
              f"{amplitude[1]:.10f} |")
    print("\nsolvers (same ODE, tolerances and max_steps as `lco_response`)\n")
    print("| basis | max abs eig A | solver | s | accepted steps | result | W_max/h |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for basis, rom in roms.items():
        radius = float(np.abs(np.linalg.eigvals(np.asarray(
            rom.linear_state_matrix(lam, 0.0, ca)))).max())
        solvers = [("Dopri8", diffrax.Dopri8(), False), ("Tsit5", diffrax.Tsit5(), False)]
        if rom.size <= 6:  # the implicit ones do not finish in max_steps (see the table)
            solvers += [("Kvaerno5", diffrax.Kvaerno5(), False),
                        ("KenCarp5 (IMEX)", diffrax.KenCarp5(), True)]
        for name, solver, split in solvers:
            def run(solver=solver, split=split):
                return jax.block_until_ready(_steps(rom, lam, ca, solver, split))
            w, steps, result = run()
            seconds = median_time(run, 1)
            ok = result == diffrax.RESULTS.successful
            print(f"| {basis} | {radius:.1f} | {name} | {seconds:.2f} | {int(steps)} | "
                  f"{'successful' if ok else 'max_steps or failure'} | "
                  f"{float(w):.10f} |")


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    main()
