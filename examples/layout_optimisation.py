"""Designing the actuator layout by gradient descent through the nonlinear closed loop: the
densities of every candidate element are optimised under an area budget, the gradient coming
from `jax.grad` through the patched FE model, the reduced model, the Riccati solve and the
closed-loop simulation (`jaxflutter.design`).

Run: `.venv/bin/python examples/layout_optimisation.py [MESH] [STEPS]` (default 8 elements a
side, 10 steps; the test suite runs a 6 × 6 mesh for 1 step).
"""

import sys

import numpy as np

import jaxflutter as jf
from jaxflutter.cases import load_case
from jaxflutter.piezo import patch_layout

mesh = int(sys.argv[1]) if len(sys.argv) > 1 else 8
steps = int(sys.argv[2]) if len(sys.argv) > 2 else 10

panel = load_case("isotropic-ss").panel.with_mesh((mesh, mesh))
# Two fixed sensor patches near the LCO's largest deflection; every other element may carry an
# actuator, on voltage channel 0 (upstream half) or 1 (downstream half).
i_s, j_s = int(0.75 * mesh), mesh // 2
sensors = patch_layout((mesh, mesh), jf.pzt5a(), [], [[(i_s, j_s - 1), (i_s, j_s)]])
channel = np.where(np.arange(mesh * mesh) % mesh < mesh / 2, 0, 1)
channel[sensors.covered] = -1

model = jf.assemble(panel)
basis = jf.aeroelastic_modes(model, 2, 0.0)  # a fixed (Ritz) basis for the design
space = jf.design_space(panel, basis, jf.pzt5a(), channel, sensors, lams=[1200.0], yaws=0.0,
                        ca=0.01, settings=jf.LCOSettings(duration=20.0, window=2.0,
                                                         samples=256))
settings = jf.OptimizeSettings(steps=steps, learning_rate=0.05, duration=0.5,
                               final_window=0.2, samples=200)
result = jf.optimize_layout(space, area_fraction=0.22, settings=settings, symmetric=True,
                            progress=False)
first, last = result.history[0], result.history[-1]
print(f"loss {first['loss']:.4f} -> {last['loss']:.4f} over {len(result.history)} steps "
      f"(normalised cost {first['cost']:.4f} -> {last['cost']:.4f})")
print(f"{result.budget} actuator elements kept:")
print(np.where(result.binary, "A", np.where(sensors.covered, "S", ".")).reshape(mesh, mesh)
      [::-1])
