"""A vmapped λ sweep of limit-cycle amplitudes with 2 aeroelastic modes (paper Fig. 2).

Run: `.venv/bin/python examples/lco_sweep.py [MESH] [POINTS]` (default 12 elements a side,
64 values of λ). The sweep is one jitted `vmap`; with `out=` it is written chunk by chunk and
resumes if interrupted.
"""

import sys

import numpy as np

import jaxflutter as jf
from jaxflutter.cases import load_case

mesh = int(sys.argv[1]) if len(sys.argv) > 1 else 12
points = int(sys.argv[2]) if len(sys.argv) > 2 else 64

case = load_case("isotropic-ss")
model = jf.assemble(case.panel.with_mesh((mesh, mesh)))

# Two AEMs at λ0 = 0.9 × the undamped coalescence, biorthonormal left/right vectors.
basis = jf.aeroelastic_modes(model, 2, yaw_deg=0.0)
rom = jf.reduced_model(model, basis)  # exact cubic modal tensors, output w at (0.75a, 0.5b)
print(f"lambda0 = {float(basis.lam0[0]):.2f}, reduced-model lambda_cr = "
      f"{jf.critical_pressure(rom, 0.0, float(case.ca)):.2f}")

lams = np.linspace(400.0, 1400.0, points)
result = jf.lco_sweep(rom, lams, yaws=0.0, ca=float(case.ca), chunk_size=64)
for row in result.rows()[:: max(1, points // 8)]:
    amp = "-" if row["w_max_over_h"] is None else f"{row['w_max_over_h']:.4f}"
    print(f"lambda {row['lam']:8.2f}  W_max/h {amp:>8}  {row['status']}")
