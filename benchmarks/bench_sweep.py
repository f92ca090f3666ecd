"""LCO sweep benchmark: W_max/h at 256 values of λ (2 AEMs, `isotropic-ss`, 12×12 mesh) as one
jitted vmap (jaxflutter) vs SciPy `solve_ivp` (DOP853) on the same reduced model, horizon,
window and tolerances in a Python loop, and vs a hand-vectorised NumPy RK4 (all λ at once) at
matched accuracy.

- SciPy is timed on a subset of λ spread over the range and scaled to 256 (said in the table).
- Accuracy: every method's W_max/h on that subset against a tight reference (jaxflutter at
  rtol 1e-12); the RK4 step is halved until its error is no larger than jaxflutter's (or
  1e-7, whichever is larger).
- jaxflutter's time is the compiled run (median of `--repeat`), compile time apart; it also
  computes the panel-wide maximum, frequency and participation, which the others do not.

Run: `.venv/bin/python benchmarks/bench_sweep.py [--points 256] [--scipy-subset 4]`.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import jax
import numpy as np
import scipy.integrate
from _timing import median_time

import jaxflutter as jf
from jaxflutter.cases import build_reduced_model, load_case


def _numpy_rom(rom):
    return {k: np.asarray(getattr(rom, k)) for k in
            ("stiffness", "aero_x", "damping", "cubic", "quadratic", "output")}


def _scipy_amplitude(r, lam, ca, settings, ts):
    n = r["stiffness"].shape[0]
    k_lin = r["stiffness"] + lam * r["aero_x"]
    c = np.sqrt(lam * ca) * r["damping"]

    def f(t, x):
        q, p = x[:n], x[n:]
        nl = np.einsum("rstu,s,t,u->r", r["cubic"], q, q, q, optimize=False)
        return np.concatenate([p, -(c @ p + k_lin @ q + nl)])

    x0 = np.zeros(2 * n)
    x0[0] = settings.initial_deflection
    sol = scipy.integrate.solve_ivp(f, (0.0, settings.duration), x0, method="DOP853",
                                    t_eval=ts, rtol=settings.rtol, atol=settings.atol)
    return np.max(np.abs(sol.y[:n].T @ r["output"][0]))


def _rk4_amplitudes(r, lams, ca, settings, substeps):
    """Fixed-step RK4 over all λ at once; samples the window at the same times as the others
    (`substeps` RK4 steps per sample interval)."""
    n = r["stiffness"].shape[0]
    k_lin = r["stiffness"][None] + lams[:, None, None] * r["aero_x"][None]
    c = np.sqrt(lams * ca)[:, None, None] * r["damping"][None]
    cubic = r["cubic"]

    def f(q, p):
        nl = np.einsum("rstu,bs,bt,bu->br", cubic, q, q, q, optimize=True)
        acc = -(np.einsum("brs,bs->br", c, p) + np.einsum("brs,bs->br", k_lin, q) + nl)
        return p, acc

    spacing = settings.window / (settings.samples - 1)
    dt = spacing / substeps
    start = settings.duration - settings.window
    n_before = int(round(start / dt))
    dt_before = start / n_before
    q = np.zeros((lams.size, n))
    q[:, 0] = settings.initial_deflection
    p = np.zeros_like(q)

    def step(q, p, h):
        k1q, k1p = f(q, p)
        k2q, k2p = f(q + 0.5 * h * k1q, p + 0.5 * h * k1p)
        k3q, k3p = f(q + 0.5 * h * k2q, p + 0.5 * h * k2p)
        k4q, k4p = f(q + h * k3q, p + h * k3p)
        return (q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q),
                p + h / 6 * (k1p + 2 * k2p + 2 * k3p + k4p))

    for _ in range(n_before):
        q, p = step(q, p, dt_before)
    out = r["output"][0]
    amp = np.abs(q @ out)
    for _ in range(settings.samples - 1):
        for _ in range(substeps):
            q, p = step(q, p, dt)
        amp = np.maximum(amp, np.abs(q @ out))
    return amp



def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=256)
    ap.add_argument("--scipy-subset", type=int, default=4)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"jax {jax.__version__} on {jax.devices()[0].platform}")
    case = load_case("isotropic-ss")
    _, rom = build_reduced_model(case, "aem:2")
    ca = float(case.ca)
    settings = jf.LCOSettings()
    lams = np.linspace(550.0, 1400.0, args.points)
    subset = lams[np.linspace(0, args.points - 1, args.scipy_subset).round().astype(int)]
    ts = np.linspace(settings.duration - settings.window, settings.duration, settings.samples)

    def run_jax(lam_values, s=settings):
        res = jf.lco_sweep(rom, lam_values, 0.0, ca, s, chunk_size=lam_values.size,
                           progress=False)
        return res.w_max_over_h

    t = time.perf_counter()
    run_jax(lams)
    first = time.perf_counter() - t
    jax_time = median_time(lambda: run_jax(lams), args.repeat)
    compile_time = max(first - jax_time, 0.0)

    reference = run_jax(subset, jf.LCOSettings(rtol=1e-12, atol=1e-14, max_steps=2_000_000))
    jax_err = np.max(np.abs(run_jax(subset) / reference - 1))

    r = _numpy_rom(rom)
    scipy_amp, scipy_times = [], []
    for lam in subset:
        t = time.perf_counter()
        scipy_amp.append(_scipy_amplitude(r, lam, ca, settings, ts))
        scipy_times.append(time.perf_counter() - t)
    scipy_err = np.max(np.abs(np.array(scipy_amp) / reference - 1))
    scipy_total = statistics.median(scipy_times) * args.points

    target = max(jax_err, 1e-7)
    substeps = 1
    while True:
        rk_err = np.max(np.abs(_rk4_amplitudes(r, subset, ca, settings, substeps) / reference - 1))
        if rk_err <= target or substeps >= 64:
            break
        substeps *= 2
    rk_time = median_time(lambda: _rk4_amplitudes(r, lams, ca, settings, substeps), 1)
    dt = settings.window / (settings.samples - 1) / substeps

    print(f"\n{args.points} λ in [550, 1400], 2 AEMs, horizon τ = {settings.duration:g}, window "
          f"{settings.window:g} ({settings.samples} samples), rtol {settings.rtol:g}, atol "
          f"{settings.atol:g}; errors = max relative W_max/h error on {args.scipy_subset} λ vs "
          "jaxflutter at rtol 1e-12\n")
    print("| method | time for all λ, s | vs jaxflutter | max rel. error |")
    print("| --- | --- | --- | --- |")
    print(f"| jaxflutter `lco_sweep` (Dopri8, one solve of the stacked ROMs; compile "
          f"{compile_time:.1f} s apart) | {jax_time:.2f} | 1 | {jax_err:.1e} |")
    print(f"| SciPy solve_ivp DOP853 loop (timed on {args.scipy_subset} λ, median × "
          f"{args.points}) | {scipy_total:.1f} | {scipy_total / jax_time:.0f}× slower | "
          f"{scipy_err:.1e} |")
    print(f"| NumPy RK4, all λ vectorised (dt = {dt:.2e}) | {rk_time:.2f} | "
          f"{rk_time / jax_time:.1f}× slower | {rk_err:.1e} |")
    print(f"\nSciPy per λ: median {statistics.median(scipy_times):.2f} s "
          f"(min {min(scipy_times):.2f}, max {max(scipy_times):.2f})")


if __name__ == "__main__":
    main()
