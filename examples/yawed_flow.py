"""Yawed flow on the [−40/40/−40] composite panel: the flutter boundary against the yaw angle,
and limit cycles at Λ = 60° with the 7 multi-yaw aeroelastic modes (paper Figs. 11–13).

Run: `.venv/bin/python examples/yawed_flow.py [MESH]` (default 12 elements a side). Yaw Λ and
ply angles are both measured from x toward y; the two signs of Λ meet a ±40° laminate
differently, so both are shown.
"""

import sys

import numpy as np

import jaxflutter as jf
from jaxflutter.cases import MULTI_YAW_BASIS, load_case

mesh = int(sys.argv[1]) if len(sys.argv) > 1 else 12
case = load_case("composite-clamped")
model = jf.assemble(case.panel.with_mesh((mesh, mesh)))

for yaw in (-60.0, 0.0, 30.0, 60.0, 90.0):
    fb = jf.flutter_boundary(model, yaw_deg=yaw, ca=float(case.ca))
    print(f"yaw {yaw:6.1f} deg: lambda_cr {fb.lambda_cr:8.2f}")

# One basis for every yaw: 2 AEMs at 0° and 90°, one at 22.5°, 45°, 67.5°, re-biorthonormalised.
basis = jf.modal_basis(model, MULTI_YAW_BASIS, 60.0)
rom = jf.reduced_model(model, basis)
lam_cr = jf.critical_pressure(rom, 60.0, float(case.ca))
print(f"multi-yaw basis: {basis.right.shape[1]} modes, condition {basis.condition:.1f}, "
      f"reduced-model lambda_cr at 60 deg {lam_cr:.2f}")
lams = lam_cr * np.array([1.2, 1.6])
for row in jf.lco_sweep(rom, lams, yaws=60.0, ca=float(case.ca), progress=False).rows():
    amp = "-" if row["w_max_over_h"] is None else f"{row['w_max_over_h']:.4f}"
    print(f"lambda {row['lam']:8.2f} at 60 deg: W_max/h {amp}  {row['status']}")
