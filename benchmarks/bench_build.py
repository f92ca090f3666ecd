"""Build benchmark per mesh: FE assembly by jaxflutter (one compiled pass: the quadrature once per
element size, element matrices as linear combinations of its integrals, one scatter per matrix
straight into the free-DOF numbering; compile apart) against an element-by-element NumPy loop
(the same element integrals from the same Gauss tables, accumulated into dense global matrices
in a Python loop) — matrices checked equal — plus, timed apart, the AEM eigen-solve (2 AEMs:
SciPy `eig`, left and right) and the exact nonlinear modal tensors of the reduced model (jacfwd
of the condensed FE force; no NumPy counterpart is timed: it would need the condensed von
Kármán force by hand), and one flutter-boundary determination up to 16×16.

Run: `.venv/bin/python benchmarks/bench_build.py [--meshes 8 12 16 24]`. Medians of repeated
runs (one eigen-solve at 24×24); machine noted.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import numpy as np
from _timing import median_time

import jaxflutter as jf
from jaxflutter.assembly import element_dofs, free_dofs
from jaxflutter.cases import load_case
from jaxflutter.element import ElementBasis


def numpy_assembly(panel) -> dict:
    """The seven linear matrices of `panel` (free DOF), as `jf.assemble`, by an element loop in
    NumPy."""
    nx, ny = panel.mesh
    basis = ElementBasis(float(panel.a) / nx, float(panel.b) / ny)
    w, N, dN = (np.asarray(basis.weights), np.asarray(basis.N), np.asarray(basis.dN))
    Bk, Bm = np.asarray(basis.Bk), np.asarray(basis.Bm)
    abd = np.asarray(panel.laminate.abd_matrix())
    rho_h = float(panel.laminate.mass_per_area)
    bdofs, mdofs = element_dofs(nx, ny)
    free_b, free_m = free_dofs(nx, ny, panel.boundary)
    nb, nm = 4 * (nx + 1) * (ny + 1), 2 * (nx + 1) * (ny + 1)
    bb = {k: np.zeros((nb, nb)) for k in ("mass", "bending", "ax", "ay", "damping")}
    Km, Kbm = np.zeros((nm, nm)), np.zeros((nb, nm))
    for e in range(nx * ny):
        A, B, D = abd[:3, :3], abd[:3, 3:], abd[3:, 3:]  # per element for a patched panel
        b, m = np.ix_(bdofs[e], bdofs[e]), np.ix_(mdofs[e], mdofs[e])
        g = np.einsum("q,qi,qj->ij", w, N, N)
        bb["mass"][b] += rho_h * g
        bb["bending"][b] += np.einsum("q,qai,ab,qbj->ij", w, Bk, D, Bk)
        bb["ax"][b] += np.einsum("q,qi,qj->ij", w, N, dN[:, 0])
        bb["ay"][b] += np.einsum("q,qi,qj->ij", w, N, dN[:, 1])
        bb["damping"][b] += g
        Km[m] += np.einsum("q,qai,ab,qbj->ij", w, Bm, A, Bm)
        Kbm[np.ix_(bdofs[e], mdofs[e])] += np.einsum("q,qai,ab,qbj->ij", w, Bk, B, Bm)
    fb, fm = np.ix_(free_b, free_b), np.ix_(free_m, free_m)
    out = {k: v[fb] for k, v in bb.items()}
    out["membrane"], out["coupling"] = Km[fm], Kbm[np.ix_(free_b, free_m)]
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", type=int, nargs="+", default=[8, 12, 16, 24])
    args = parser.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"jax {jax.__version__} on {jax.devices()[0].platform}")
    case = load_case("isotropic-ss")
    print("| mesh | bending DOF | jaxflutter assembly s (compiled; first call) | NumPy element "
          "loop s | NumPy / jaxflutter | max rel. diff | AEM eigen-solve s | modal tensors + "
          "ROM s (2 AEMs) | flutter_boundary s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for n in args.meshes:
        panel = case.panel.with_mesh((n, n))
        t = time.perf_counter()
        model = jf.assemble(panel)
        model.bending.block_until_ready()
        first = time.perf_counter() - t
        compiled = median_time(lambda: jf.assemble(panel).bending.block_until_ready(), 5)
        ref = numpy_assembly(panel)
        loop = median_time(lambda: numpy_assembly(panel), 3)
        # Relative to each matrix's largest entry; the isotropic coupling is zero up to the
        # round-off of B = Σ Q̄ (z_k² − z_{k−1}²)/2 (1e-13 in-jit), so it is scaled by K_b.
        diff = max(float(np.max(np.abs(np.asarray(getattr(model, k)) - v))
                         / (np.max(np.abs(v)) or np.max(np.abs(ref["bending"]))))
                   for k, v in ref.items())
        # The dense eigen-solve grows like n³ (minutes at 24×24): one run there, and the
        # timed runs' basis is the one used below (no extra solve).
        eig_times = []
        for _ in range(3 if n <= 16 else 1):
            t = time.perf_counter()
            basis = jf.aeroelastic_modes(model, 2, 0.0)
            eig_times.append(time.perf_counter() - t)
        eig = float(np.median(eig_times))
        t = time.perf_counter()
        jax.block_until_ready(jf.reduced_model(model, basis).cubic)
        rom_first = time.perf_counter() - t
        rom = median_time(lambda: jax.block_until_ready(jf.reduced_model(model, basis).cubic),
                          3 if n <= 16 else 1)
        if n <= 16:
            t = time.perf_counter()
            fb = jf.flutter_boundary(model, 0.0, 0.01)
            flutter = f"{time.perf_counter() - t:.1f} (λ_coal {fb.lambda_coalescence:.3f})"
        else:
            flutter = "not run (dense 2n eigenproblem)"
        print(f"| {n}×{n} | {model.n_bending} | {compiled:.4f} ({first:.2f}) | {loop:.4f} | "
              f"{loop / compiled:.1f}× | {diff:.1e} | {eig:.3f} | {rom:.3f} ({rom_first:.2f}) | "
              f"{flutter} |")


if __name__ == "__main__":
    main()
