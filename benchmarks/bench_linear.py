"""The linear layer: flutter boundaries, aeroelastic modes and their cost against the mesh, and
the undamped boundary beside the Ritz code `panels` (optional: `pip install panels`).

1. `flutter_boundary` (both boundaries) of `isotropic-ss` and `composite-clamped` at 16 × 16,
   beside `panels` (16 × 16 Ritz terms, the undamped coalescence only, `_panels_reference.py`),
   and the ratio; jaxflutter's per-model caches are emptied before every timed call. Beside
   them, jaxflutter's Richardson estimate from its 16/24/32 meshes.
2. At equal accuracy (λ_coal within 0.1 % of the converged value): the cheapest n × n mesh and
   the cheapest nx × ny mesh by the error estimate of `studies.directional_convergence` on the
   16, 32, 64 meshes (|C_x| nx^-p + |C_y| ny^-p: no cancellation between the two directions is
   credited, although on the composite they have opposite signs), and what `flutter_boundary`
   and `lambda_coalescence` (panels' quantity) cost there, beside panels.
3. 6 AEMs of `composite-clamped` at 24 × 24; λ_cr of `composite-clamped` at 32 × 32 (compiled:
   a first call at that mesh, then the timed one).
4. How each cost grows with the free bending DOF, meshes 8 … 48: assembly, sparse matrices,
   12 natural modes, 6 AEMs, `flutter_boundary`; the sparse matrices' memory beside one dense
   nb × nb matrix.

Run: `.venv/bin/python benchmarks/bench_linear.py [--repeat 3] [--meshes 8,16,24,32,48]`.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
from _timing import median_time  # noqa: E402

import jaxflutter as jf  # noqa: E402
from jaxflutter import sparse  # noqa: E402
from jaxflutter.cases import load_case  # noqa: E402
from jaxflutter.studies import directional_convergence, richardson_estimate  # noqa: E402

jax.config.update("jax_enable_x64", True)


def _cold(fn):
    """`fn` with jaxflutter's per-model caches emptied first: every timed call is a cold one."""
    def run():
        sparse.clear_caches()
        return fn()
    return run


def _model(name, mesh):
    case = load_case(name)
    return case, jf.assemble(case.panel.with_mesh((mesh, mesh)))


def _boundary(name, mesh):
    case, model = _model(name, mesh)
    return jf.flutter_boundary(model, float(case.yaw), float(case.ca))


def _panels(panels_coalescence, name, terms, repeat):
    """(λ_coal, median seconds of `repeat` warm calls) of panels with `terms` x `terms`."""
    runs = [panels_coalescence(name, terms) for _ in range(repeat)]
    return runs[0][0], statistics.median(t for _, t in runs)


#: The accuracy of the comparison: relative to the converged λ_coal.
EQUAL_ACCURACY = 1e-3


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--meshes", default="8,16,24,32,48")
    args = parser.parse_args(argv)
    meshes = [int(m) for m in args.meshes.split(",")]
    print(f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}, "
          f"jax {jax.__version__} (CPU)\n")

    try:
        import panels  # noqa: F401  (_panels_reference imports it only when called)
        from _panels_reference import panels_coalescence
    except ImportError as err:
        panels_coalescence = None
        print(f"(panels not available: {err}; its columns are left out)\n")

    print("## 16 x 16: flutter_boundary (both boundaries) against panels (16 x 16 terms)\n")
    print("| case | jaxflutter s | panels s | ratio | jaxflutter λ_coal | panels λ_coal | "
          "jaxflutter λ_cr | jaxflutter λ_coal extrap. (16/24/32) |")
    print("|---|---|---|---|---|---|---|---|")
    for name in ("isotropic-ss", "composite-clamped"):
        case, model = _model(name, 16)
        fb = jf.flutter_boundary(model, float(case.yaw), float(case.ca))  # compiles
        t_ours = median_time(_cold(lambda: jf.flutter_boundary(model, float(case.yaw),
                                                              float(case.ca))), args.repeat)
        seq = [_boundary(name, m).lambda_coalescence for m in (16, 24, 32)]
        extrap = richardson_estimate(seq, [16, 24, 32])
        if panels_coalescence is not None:
            lam_p, t_p = _panels(panels_coalescence, name, 16, args.repeat)
            row_p = f"{t_p:.2f} | {t_ours / t_p:.2f} | {lam_p:.2f}"
        else:
            row_p = "– | – | –"
        print(f"| {name} | {t_ours:.2f} | {row_p.split(' | ')[0]} | {row_p.split(' | ')[1]} | "
              f"{fb.lambda_coalescence:.2f} | {row_p.split(' | ')[2]} | {fb.lambda_cr:.2f} | "
              f"{extrap:.2f} |")

    print(f"\n## Equal accuracy: λ_coal within {EQUAL_ACCURACY:.1%} of the converged value "
          "(compiled, caches emptied; --repeat rounds, each timing the three in turn: medians, "
          "and the median of each round's ratio)\n")
    print("| case | converged λ_coal (order p) | C_x, C_y | mesh | λ_coal | error | "
          "flutter_boundary s | lambda_coalescence s | panels s (16 terms; error vs 24) | "
          "lambda_coalescence / panels | flutter_boundary / panels |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in ("isotropic-ss", "composite-clamped"):
        conv = directional_convergence(load_case(name), (16, 32, 64))
        converged, p, cx, cy = conv.converged, conv.order, conv.c_x, conv.c_y
        square, graded = (conv.mesh_for(EQUAL_ACCURACY, square=True),
                          conv.mesh_for(EQUAL_ACCURACY))
        if panels_coalescence is not None:
            lam_p, _ = panels_coalescence(name, 16)
            ref_p, _ = panels_coalescence(name, 24)
        for mesh in dict.fromkeys([square, graded]):
            case = load_case(name)
            model = jf.assemble(case.panel.with_mesh(mesh))
            fb = jf.flutter_boundary(model, float(case.yaw), float(case.ca))  # compiles
            rounds = []
            for _ in range(args.repeat):  # in turn, so that the machine's drift hits all three
                t_fb = median_time(_cold(lambda: jf.flutter_boundary(
                    model, float(case.yaw), float(case.ca))), 1)
                t_c = median_time(_cold(lambda: jf.lambda_coalescence(model, float(case.yaw))),
                                  1)
                t_p = (panels_coalescence(name, 16)[1] if panels_coalescence is not None
                       else math.nan)
                rounds.append((t_fb, t_c, t_p, t_c / t_p, t_fb / t_p))
            t_fb, t_c, t_p, r_c, r_fb = (statistics.median(col) for col in zip(*rounds))
            lam = fb.lambda_coalescence
            panels_col = (f"{t_p:.2f} ({abs(lam_p / ref_p - 1):.1e})"
                          if panels_coalescence is not None else "–")
            print(f"| {name} | {converged:.3f} ({p:.2f}) | {cx:.3g}, {cy:.3g} | "
                  f"{mesh[0]} x {mesh[1]} | {lam:.3f} | {abs(lam / converged - 1):.1e} | "
                  f"{t_fb:.2f} | {t_c:.2f} | {panels_col} | {r_c:.2f} | {r_fb:.2f} |",
                  flush=True)

    print("\n## Goals: 6 AEMs at 24 x 24; lambda_cr at 32 x 32 (composite-clamped)\n")
    case, model24 = _model("composite-clamped", 24)
    lam_c = jf.lambda_coalescence(model24, 0.0)
    t_aem = median_time(_cold(lambda: jf.aeroelastic_modes(model24, 6, 0.0,
                                                           lambda_coalescence=lam_c)),
                        args.repeat)
    _, model32 = _model("composite-clamped", 32)
    sparse.clear_caches()
    t = time.perf_counter()
    fb32 = jf.flutter_boundary(model32, 0.0, float(case.ca))
    t_first = time.perf_counter() - t
    t_cr = median_time(_cold(lambda: jf.flutter_boundary(model32, 0.0, float(case.ca))),
                       args.repeat)
    print(f"- 6 AEMs at 24 x 24 (given λ_coal): {t_aem:.2f} s (goal 3 s)")
    print(f"- flutter_boundary at 32 x 32: {t_cr:.2f} s (first call at this mesh "
          f"{t_first:.2f} s), λ_cr = {fb32.lambda_cr:.3f} (goal 60 s)\n")

    print("## Cost against the mesh (composite-clamped; seconds, median of --repeat)\n")
    print("| mesh | free bending DOF | assemble | sparse matrices | sparse MB | dense MB (one "
          "nb x nb) | 12 NMs | 6 AEMs (λ_coal given) | flutter_boundary |")
    print("|---|---|---|---|---|---|---|---|---|")
    for mesh in meshes:
        case, model = _model("composite-clamped", mesh)
        panel = case.panel.with_mesh((mesh, mesh))
        rep = 1 if mesh >= 32 else args.repeat
        t_asm = median_time(lambda: jax.block_until_ready(jf.assemble(panel)), rep)
        t_sp = median_time(_cold(lambda: sparse.sparse_matrices(model)), rep)
        mb = sparse.sparse_matrices(model).nbytes / 2**20
        t_nm = median_time(_cold(lambda: jf.natural_mode_basis(model, 12)), rep)
        lam_c = jf.lambda_coalescence(model, 0.0)
        t_aem = median_time(_cold(lambda: jf.aeroelastic_modes(model, 6, 0.0,
                                                               lambda_coalescence=lam_c)), rep)
        t_fb = median_time(_cold(lambda: jf.flutter_boundary(model, 0.0, float(case.ca))), rep)
        dense_mb = model.n_bending**2 * 8 / 2**20
        print(f"| {mesh} x {mesh} | {model.n_bending} | {t_asm:.2f} | {t_sp:.2f} | {mb:.1f} | "
              f"{dense_mb:.0f} | {t_nm:.2f} | {t_aem:.2f} | {t_fb:.2f} |", flush=True)


if __name__ == "__main__":
    main()
