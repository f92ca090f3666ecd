"""Yawed flow on the [−40/40/−40] composite panel: the flutter boundary against the yaw angle,
and limit cycles at Λ = 60° with the 7 multi-yaw aeroelastic modes (paper Figs. 11–13).

Run: `.venv/bin/python examples/yawed_flow.py [MESH] [BASIS]` (default 12 elements a side and
the paper's `aem:2@0,2@90,1@22.5,1@45,1@67.5`). Yaw Λ and ply angles are both measured from x
toward y; the two signs of Λ meet a ±40° laminate differently, so both are shown. The paper's
seven AEMs are nearly dependent (condition ≈ 6e6 on 12 × 12; on coarser meshes beyond the 1e8
limit and refused): on a coarse mesh pass a smaller set such as `aem:2@0,2@90,1@45`.
"""

import sys

import numpy as np

import jaxflutter as jf
from jaxflutter.cases import MULTI_YAW_BASIS, load_case

mesh = int(sys.argv[1]) if len(sys.argv) > 1 else 12
spec = sys.argv[2] if len(sys.argv) > 2 else MULTI_YAW_BASIS
case = load_case("composite-clamped")
model = jf.assemble(case.panel.with_mesh((mesh, mesh)))

for yaw in (-60.0, 0.0, 60.0):
    fb = jf.flutter_boundary(model, yaw_deg=yaw, ca=float(case.ca))
    print(f"yaw {yaw:6.1f} deg: lambda_cr {fb.lambda_cr:8.2f}")

# One basis for every yaw (by default 2 AEMs at 0° and 90°, one at 22.5°, 45°, 67.5°),
# re-biorthonormalised; its condition number is reported.
basis = jf.modal_basis(model, spec, 60.0)
rom = jf.reduced_model(model, basis)
lam_cr = jf.critical_pressure(rom, 60.0, float(case.ca))
print(f"multi-yaw basis: {basis.right.shape[1]} modes, condition {basis.condition:.1f}, "
      f"reduced-model lambda_cr at 60 deg {lam_cr:.2f}")
lams = lam_cr * np.array([1.2, 1.6])
for row in jf.lco_sweep(rom, lams, yaws=60.0, ca=float(case.ca), progress=False).rows():
    amp = "-" if row["w_max_over_h"] is None else f"{row['w_max_over_h']:.4f}"
    print(f"lambda {row['lam']:8.2f} at 60 deg: W_max/h {amp}  {row['status']}")
