"""Suppressing the limit cycle of the isotropic panel with PZT5A patches: LQR on the reduced
model, an extended Kalman filter on the sensor charges, voltages clipped at 820 V (paper
Fig. 5), optionally with seeded measurement noise.

Run: `.venv/bin/python examples/closed_loop.py [LAMBDA] [SIGMA_M]` (default λ = 1400, no
noise). The default layout covers 22 of the 144 elements.
"""

import sys

import jaxflutter as jf
from jaxflutter.cases import default_layout, load_case
from jaxflutter.piezo import actuator_coupling, assemble_with_patches, sensor_coupling

lam = float(sys.argv[1]) if len(sys.argv) > 1 else 1400.0
sigma_m = float(sys.argv[2]) if len(sys.argv) > 2 else 0.0

case = load_case("isotropic-ss")
layout = default_layout(case, "pzt5a")
model = assemble_with_patches(case.panel, layout)  # patch mass and stiffness included
basis = jf.aeroelastic_modes(model, 2, 0.0)         # AEMs of the patched panel
rom = jf.reduced_model(model, basis, actuator_coupling=actuator_coupling(model, layout),
                       sensor_coupling=sensor_coupling(model, layout))
print(f"lambda_cr with patches {jf.critical_pressure(rom, 0.0, float(case.ca)):.1f}")

weights = jf.ControlWeights()  # c_Q = 1, c_R = 1e-4, c_e = 1e3 (reduced-model units)
gain = jf.controller_gain(rom, lam, 0.0, float(case.ca), weights)
noise = jf.ClosedLoopNoise(seed=0, measurement=sigma_m) if sigma_m > 0 else None
r = jf.closed_loop(rom, gain, lam, 0.0, float(case.ca), v_max=820.0, weights=weights,
                   duration=5.0, noise=noise)
print(f"W_max/h open loop {float(r.w_max_over_h_open_loop):.4f} -> controlled "
      f"{float(r.w_max_over_h_controlled):.2e} (suppressed: {bool(r.suppressed)}); "
      f"peak voltage {float(r.v_peak):.0f} V applied, {float(r.v_peak_demanded):.0f} V demanded")
