"""Reference undamped panel-flutter boundaries from the public Ritz code `panels` (optional).

`panels` (PyPI, tested with 0.14.0) models a flat plate with the classical laminated plate
theory (`model="plate_clpt_donnell"`) and Bardell's hierarchical functions, `terms` × `terms`
of them per displacement field. The aeroelastic problem is

    (K + β A) φ = ω² M φ,   A = `Shell.calc_kA` at β = 1 (first-order piston theory,
                            flow along +x, Δp = −β ∂w/∂x, no aerodynamic damping),

and the flutter boundary is the smallest β at which two of the lowest `N_TRACK` eigenvalues
ω² coalesce and turn complex. It is returned as λ = β a³ / D110, with D110 the D11 of the same
laminate with every ply turned to 0°. Units: in, lbf, s (the jaxflutter presets); λ is
dimensionless.

The plate is symmetric and flat, so bending and in-plane motion are uncoupled (the coupling
blocks of K, M and A are exactly zero); only the `w` block of the Ritz constants is solved.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.linalg import cholesky, eigvals, solve_triangular

#: Geometry (in), stacking sequence (deg, from x toward y), ply thickness (in), preset, edges.
CASES = {
    "isotropic-ss": dict(a=28.0, b=28.0, stack=[0.0], plyt=0.054, material="aluminum",
                         clamped=False),
    "composite-clamped": dict(a=30.0, b=24.0, stack=[-40.0, 40.0, -40.0], plyt=0.016,
                              material="graphite_epoxy", clamped=True),
}
# Number of lowest eigenvalues watched for coalescence. Note: the composite case has a nearly
# degenerate pair, modes 24-25 (1635.1 / 1636.2 rad/s), that coalesces already at λ ≈ 25.3;
# with 12 tracked modes the first coalescence found is that of modes 8-9 (λ ≈ 142).
N_TRACK = 12
LAM_STEP = 10.0  # scan step in λ before the bisection
LAM_MAX = 1.0e4  # give up beyond this λ
RTOL = 1e-7  # relative width of the final bracket


def _shell_class():
    """`panels.shell.Shell`, imported lazily: `panels` is an optional benchmark dependency."""
    try:
        from panels.shell import Shell
    except ImportError as err:
        raise ImportError(
            "benchmarks/_panels_reference.py needs the optional package `panels` "
            "(pip install panels==0.14.0)") from err
    return Shell


def _lamina(name: str) -> tuple[tuple[float, ...], float, float]:
    """(`panels` laminaprop (E1, E2, ν12, G12, G13, G23) in psi, ρ in lbf·s²/in⁴, Q11 of a 0° ply
    in psi) of the jaxflutter preset `name`. G13, G23 are unused by the CLPT."""
    from jaxflutter import materials

    mat = materials.PRESETS[name]()
    if isinstance(mat, materials.Isotropic):
        E1 = E2 = float(mat.E)
        nu12, G12 = float(mat.nu), float(mat.G)
    else:
        E1, E2, nu12, G12 = (float(v) for v in (mat.E1, mat.E2, mat.nu12, mat.G12))
    q11 = E1 / (1.0 - nu12**2 * E2 / E1)
    return (E1, E2, nu12, G12, G12, G12), float(mat.rho), q11


def _bending_matrices(case: str, terms: int):
    """Build the `w` blocks of K, M and A (β = 1) with `panels`.

    Returns `(K, M, A, scale)`: three dense `(n, n)` arrays (lbf/in, lbf·s²/in, in), with
    n = (terms − 2)² simply supported or (terms − 4)² clamped, and `scale = a³ / D110` (in/lbf),
    so that λ = β · scale.
    """
    spec = CASES[case]
    laminaprop, rho, q11 = _lamina(spec["material"])
    # panels' defaults: u = v = w = 0 on every edge, all derivatives free (simply supported);
    # clamping adds w_,n = 0 on each edge.
    flags = {f"{e}wr": 0.0 for e in ("x1", "x2", "y1", "y2")} if spec["clamped"] else {}
    shell = _shell_class()(
        a=spec["a"], b=spec["b"], stack=spec["stack"], plyt=spec["plyt"],
        laminaprop=laminaprop, rho=rho, m=terms, n=terms, model="plate_clpt_donnell",
        flow="x", beta=1.0, **flags)
    w = slice(2, None, 3)  # Ritz constants are ordered (u, v, w) per term
    K = shell.calc_kC().toarray()[w, w]
    M = shell.calc_kM().toarray()[w, w]
    A = shell.calc_kA().toarray()[w, w]
    # A flag 0 zeroes one of Bardell's four end functions: drop those (all-zero) constants.
    keep = np.flatnonzero(np.diag(M) > 0.0)
    K, M, A = (X[np.ix_(keep, keep)] for X in (K, M, A))
    h = spec["plyt"] * len(spec["stack"])
    return K, M, A, spec["a"] ** 3 / (q11 * h**3 / 12.0)


def _coalescence(case: str, terms: int) -> float:
    """λ at the first coalescence: scan in steps of `LAM_STEP`, then bisect to `RTOL`."""
    K, M, A, scale = _bending_matrices(case, terms)
    L = cholesky(M, lower=True)  # M = L Lᵀ; solve the standard problem L⁻¹ (K + βA) L⁻ᵀ
    Kt = solve_triangular(L, solve_triangular(L, K, lower=True).T, lower=True).T
    At = solve_triangular(L, solve_triangular(L, A, lower=True).T, lower=True).T

    def coalesced(lam: float) -> bool:
        ev = eigvals(Kt + (lam / scale) * At)
        ev = ev[np.argsort(ev.real)][:N_TRACK]
        return bool(np.any(np.abs(ev.imag) > 1e-9 * np.abs(ev.real).max()))

    lo = 0.0
    while not coalesced(lo + LAM_STEP):
        lo += LAM_STEP
        if lo > LAM_MAX:
            raise RuntimeError(f"{case}: no coalescence below λ = {LAM_MAX:g}")
    hi = lo + LAM_STEP
    while hi - lo > RTOL * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if coalesced(mid) else (mid, hi)
    return hi


def panels_coalescence(case: str, terms: int = 16) -> tuple[float, float]:
    """Undamped flutter boundary of `case` ("isotropic-ss" or "composite-clamped") with
    `terms` × `terms` Bardell functions.

    Returns `(lambda_coalescence, wall_seconds)`: λ = β a³ / D110 at the first coalescence, and
    the `time.perf_counter` time of a second, warm call (matrix build + search).
    """
    if case not in CASES:
        raise ValueError(f"unknown case {case!r}; expected one of {sorted(CASES)}")
    _coalescence(case, terms)  # warm-up: imports, caches
    t0 = time.perf_counter()
    lam = _coalescence(case, terms)
    return lam, time.perf_counter() - t0


if __name__ == "__main__":
    print(f"{'case':<20}{'terms':>6}{'lambda':>14}{'time (s)':>10}")
    for name in CASES:
        for n in (8, 12, 16, 20):
            lam, sec = panels_coalescence(name, n)
            print(f"{name:<20}{n:>6}{lam:>14.4f}{sec:>10.3f}")
