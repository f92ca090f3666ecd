"""Ply-angle tailoring of the clamped [θ/−θ/θ] graphite-epoxy panel for the largest flutter onset
λ_cr at Λ = 0° and 60°: gradient ascent on θ with the differentiable `jf.lambda_cr`, beside a
brute-force scan of θ.

Run: `python examples/ply_tailoring.py [MESH] [SCAN_POINTS] [STEPS]` (defaults 8, 19 — θ every
5° — and at most 40 ascent steps).
"""

import sys

import jax
import numpy as np

import jaxflutter as jf

jax.config.update("jax_enable_x64", True)

mesh = int(sys.argv[1]) if len(sys.argv) > 1 else 8
scan_points = int(sys.argv[2]) if len(sys.argv) > 2 else 19
max_steps = int(sys.argv[3]) if len(sys.argv) > 3 else 40
ge = jf.graphite_epoxy()


def lambda_cr(theta, yaw):
    """λ_cr of the 30 × 24 × 0.048 in clamped [θ/−θ/θ] panel at yaw `yaw` (C_a = 0.01)."""
    plies = [jf.Ply(ge, 0.016, a) for a in (theta, -theta, theta)]
    panel = jf.Panel(30.0, 24.0, jf.Laminate(plies), "clamped", (mesh, mesh))
    return jf.lambda_cr(jf.assemble(panel), yaw, 0.01)


value_and_grad = jax.value_and_grad(lambda_cr)

for yaw in (0.0, 60.0):
    thetas = np.linspace(-90.0, 90.0, scan_points) if yaw else np.linspace(0.0, 90.0,
                                                                            scan_points)
    scan = np.array([float(lambda_cr(t, yaw)) for t in thetas])
    best = int(np.argmax(scan))
    print(f"yaw {yaw:g} deg, scan of theta: max lambda_cr = {scan[best]:.2f} at "
          f"theta = {thetas[best]:.1f} deg")

    # Gradient ascent from the scan's worst point, with a step that halves whenever λ_cr
    # would fall (λ_cr has kinks where the critical mode pair changes).
    theta = float(thetas[int(np.argmin(scan))])
    value, grad = (float(v) for v in value_and_grad(theta, yaw))
    step = 10.0 / max(abs(grad), 1e-12)
    for _ in range(max_steps):
        trial = float(np.clip(theta + step * grad, thetas[0], thetas[-1]))
        trial_value, trial_grad = (float(v) for v in value_and_grad(trial, yaw))
        if trial_value > value:
            theta, value, grad = trial, trial_value, trial_grad
            step *= 1.5
        else:
            step *= 0.5
        if step * abs(grad) < 1e-3:  # degrees
            break
    print(f"yaw {yaw:g} deg, gradient ascent: lambda_cr = {value:.2f} at theta = {theta:.2f} deg "
          f"(dlambda_cr/dtheta = {grad:.3g} per deg)")
    # A fine scan around the ascent's end: a derivative far from zero there means λ_cr jumps
    # (another mode pair turns unstable first just past it), which the coarse scan can miss.
    fine = np.clip(theta + np.linspace(-1.0, 1.0, 9 if max_steps > 3 else 2), thetas[0],
                   thetas[-1])
    values = [float(lambda_cr(t, yaw)) for t in fine]
    print(f"yaw {yaw:g} deg, fine scan around it: "
          + ", ".join(f"{t:.2f}: {v:.2f}" for t, v in zip(fine, values)))
