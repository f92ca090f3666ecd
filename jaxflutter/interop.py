"""Exports for other tools: the linear reduced model for python-control, and mode shapes and
patch layouts as VTK for ParaView (through meshio).

Both libraries are optional extras (`pip install jaxflutter[control]`, `jaxflutter[vtk]`);
they are imported only when called.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .assembly import FEModel
from .rom import ReducedModel


def state_space_matrices(rom: ReducedModel, lam, yaw_deg=0.0, ca=0.0, time: str = "s"):
    """(A, B, C, D) of the linear reduced model at λ as NumPy arrays.

    State x = (q̂, dq̂/dt) with q̂ = q/h; inputs the actuator voltages (V); outputs the sensor
    charges, then w/h at the model's output points. `time="s"` (seconds) or `"tau"` (τ = ω0 t,
    the model's own scale: then x = (q̂, dq̂/dτ), as `ReducedModel.linear_state_matrix`).
    """
    if time not in ("s", "tau"):
        raise ValueError(f"time must be 's' or 'tau', got {time!r}")
    n = rom.size
    A = np.asarray(rom.linear_state_matrix(lam, yaw_deg, ca))
    B = np.asarray(rom.input_matrix())
    sensing = np.asarray(rom.output_matrix()).reshape(-1, 2 * n)
    output = np.asarray(rom.output)
    deflection = np.concatenate([output, np.zeros_like(output)], axis=1)
    C = np.concatenate([sensing, deflection])
    if time == "s":  # x_t = T x_τ with T = diag(I, ω0 I); d/dt = ω0 d/dτ
        w0 = float(rom.omega0)
        T = np.concatenate([np.ones(n), np.full(n, w0)])
        A = w0 * (T[:, None] * A / T[None, :])
        B = w0 * T[:, None] * B
        C = C / T[None, :]
    return A, B, C, np.zeros((C.shape[0], B.shape[1]))


def state_space(rom: ReducedModel, lam, yaw_deg=0.0, ca=0.0, time: str = "s"):
    """The linear reduced model at λ as a `control.StateSpace` (python-control), with named
    signals: inputs `V0…`, outputs `charge0…` then `w_over_h0…`, states `q0…`, `dq0…`
    (`state_space_matrices` for the units)."""
    import control

    A, B, C, D = state_space_matrices(rom, lam, yaw_deg, ca, time)
    n = rom.size
    s = C.shape[0] - np.asarray(rom.output).shape[0]
    return control.ss(A, B, C, D, inputs=[f"V{k}" for k in range(B.shape[1])],
                      outputs=[f"charge{k}" for k in range(s)]
                      + [f"w_over_h{k}" for k in range(C.shape[0] - s)],
                      states=[f"q{k}" for k in range(n)] + [f"dq{k}" for k in range(n)])


def node_deflections(model: FEModel, vectors) -> np.ndarray:
    """w at every FE node (N_nodes, r) of free bending DOF vectors (nb, r); node (i, j) has index
    j (nx + 1) + i."""
    vectors = np.asarray(vectors, dtype=float)
    if vectors.ndim == 1:
        vectors = vectors[:, None]
    if vectors.shape[0] != model.n_bending:
        raise ValueError(f"vectors must have {model.n_bending} rows (free bending DOF), got "
                         f"{vectors.shape[0]}")
    full = np.asarray(model.expand_bending(vectors))
    return full[0::4]


def write_vtk(path, model: FEModel, vectors=None, names=None, layout=None) -> Path:
    """Write the panel's mesh as an unstructured VTK file (`.vtu`, or any meshio format by
    extension): point data w of each column of `vectors` (free bending DOF, e.g.
    `basis.right`; named by `names`, default mode_1, …), cell data of a `PatchLayout` (density,
    actuator_channel, sensor_channel; −1 = none). Coordinates in the panel's length units."""
    import meshio

    nx, ny = model.mesh
    i, j = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), indexing="xy")
    points = np.stack([i.ravel() * float(model.a) / nx, j.ravel() * float(model.b) / ny,
                       np.zeros(i.size)], axis=1)
    ei, ej = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    ei, ej = ei.ravel(), ej.ravel()  # element index j nx + i
    quads = np.stack([ej * (nx + 1) + ei, ej * (nx + 1) + ei + 1,
                      (ej + 1) * (nx + 1) + ei + 1, (ej + 1) * (nx + 1) + ei], axis=1)
    point_data = {}
    if vectors is not None:
        w = node_deflections(model, vectors)
        names = names or [f"mode_{k + 1}" for k in range(w.shape[1])]
        if len(names) != w.shape[1]:
            raise ValueError(f"names: {len(names)} names for {w.shape[1]} vectors")
        point_data = {name: w[:, k] for k, name in enumerate(names)}
    cell_data = {}
    if layout is not None:
        if tuple(layout.mesh) != (nx, ny):
            raise ValueError(f"layout: its mesh {layout.mesh} is not the model's {(nx, ny)}")
        cell_data = {"density": [np.asarray(layout.density, dtype=float)],
                     "actuator_channel": [np.asarray(layout.actuator_channel, dtype=np.int32)],
                     "sensor_channel": [np.asarray(layout.sensor_channel, dtype=np.int32)]}
    path = Path(path)
    meshio.write(path, meshio.Mesh(points, [("quad", quads)], point_data=point_data,
                                   cell_data=cell_data))
    return path
