"""Library import and the linear flutter boundary of the paper's isotropic panel.

Run: `.venv/bin/python examples/flutter_boundary.py [MESH]` (default 8 elements a side).
"""

import sys

import jaxflutter as jf
from jaxflutter.cases import load_case

mesh = int(sys.argv[1]) if len(sys.argv) > 1 else 8

case = load_case("isotropic-ss")  # Al 28 × 28 × 0.054 in, simply supported, C_a = 0.01
model = jf.assemble(case.panel.with_mesh((mesh, mesh)))

modes = jf.natural_modes(model, 6)
print("in-vacuo frequencies (rad/s):", [round(float(w), 2) for w in modes.frequencies_rad_s])

boundary = jf.flutter_boundary(model, yaw_deg=float(case.yaw), ca=float(case.ca))
print(f"lambda_coalescence = {boundary.lambda_coalescence:.3f} (classical 512.6), "
      f"modes {boundary.coalescence_modes}")
print(f"lambda_cr          = {boundary.lambda_cr:.3f} at C_a = {float(case.ca)}")

# The eigenvalues themselves, just above the onset: one real part has crossed zero.
s = jf.aeroelastic_eigenvalues(model, 1.001 * boundary.lambda_cr, float(case.yaw),
                               float(case.ca))
print("largest real part just above lambda_cr:", float(s.real.max()))
