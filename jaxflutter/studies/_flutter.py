"""The linear study of a case: both flutter boundaries and the in-vacuo frequencies."""

from __future__ import annotations

import dataclasses

from ..assembly import assemble
from ..cases import Case
from ..flutter import FlutterBoundary, flutter_boundary
from ..rom import natural_mode_basis


@dataclasses.dataclass(frozen=True)
class FlutterStudy:
    """`boundary` (both boundaries, `jaxflutter.flutter.FlutterBoundary`) of the case named
    `case` at its yaw and C_a; `frequencies_rad_s` its lowest in-vacuo frequencies (rad/s, up
    to six); `omega0_rad_s` the time scale ω0; `inputs` the case as plain data."""

    case: str
    boundary: FlutterBoundary
    frequencies_rad_s: tuple[float, ...]
    omega0_rad_s: float
    inputs: dict

    def to_dict(self) -> dict:
        b = self.boundary.to_dict()
        return {"case": self.case, **b, "coalescence_modes": list(b["coalescence_modes"]),
                "cr_modes": list(b["cr_modes"]),
                "frequencies_rad_s": list(self.frequencies_rad_s),
                "omega0_rad_s": self.omega0_rad_s, "inputs": self.inputs}


def flutter_study(case: Case) -> FlutterStudy:
    """λ_cr, λ_coalescence and the in-vacuo frequencies of `case` on its own mesh."""
    model = assemble(case.panel)
    nm = natural_mode_basis(model, min(6, model.n_bending))
    boundary = flutter_boundary(model, float(case.yaw), float(case.ca))
    return FlutterStudy(case.name, boundary, tuple(float(w) for w in nm.frequencies_rad_s),
                        float(model.omega0), case.inputs())


def richardson_estimate(values, meshes) -> float:
    """The mesh-converged value from the last three of `values` on `meshes` (elements per
    side), h = 1/mesh: f(h) ≈ f0 + C h^p with the order p fitted to the three (bisection on
    p in [0.1, 8]); the last value itself when the three are not monotone."""
    (f1, f2, f3), (h1, h2, h3) = values[-3:], [1.0 / m for m in meshes[-3:]]
    if (f2 - f1) * (f3 - f2) <= 0:
        return float(f3)
    ratio = (f1 - f2) / (f2 - f3)
    lo, hi = 0.1, 8.0
    for _ in range(100):
        p = 0.5 * (lo + hi)
        lo, hi = (p, hi) if (h1**p - h2**p) / (h2**p - h3**p) < ratio else (lo, p)
    return float(f3 - (f2 - f3) * h3**p / (h2**p - h3**p))


@dataclasses.dataclass(frozen=True)
class ConvergenceStudy:
    """`studies` (one `FlutterStudy` per mesh of `meshes`, square n × n) and the Richardson
    estimates (`richardson_estimate`, last three meshes) of λ_coalescence, λ_cr and each
    frequency in `extrapolated`."""

    case: str
    meshes: tuple[int, ...]
    studies: tuple[FlutterStudy, ...]
    extrapolated: dict

    def to_dict(self) -> dict:
        return {"case": self.case, "meshes": list(self.meshes),
                "studies": [s.to_dict() for s in self.studies],
                "extrapolated": self.extrapolated}


def convergence_study(case: Case, meshes=(8, 12, 16, 24, 32)) -> ConvergenceStudy:
    """`flutter_study` of `case` on each n × n mesh of `meshes` (ascending, at least three),
    with Richardson estimates of the converged values."""
    meshes = tuple(int(m) for m in meshes)
    if len(meshes) < 3 or any(b <= a for a, b in zip(meshes, meshes[1:])) or meshes[0] < 2:
        raise ValueError(f"meshes must be at least three ascending sizes >= 2, got {meshes}")
    studies = tuple(flutter_study(case.replace(mesh=(m, m))) for m in meshes)
    series = {"lambda_coalescence": [s.boundary.lambda_coalescence for s in studies],
              "lambda_cr": [s.boundary.lambda_cr for s in studies]}
    n_freq = min(len(s.frequencies_rad_s) for s in studies)
    for k in range(n_freq):
        series[f"frequency_{k + 1}_rad_s"] = [s.frequencies_rad_s[k] for s in studies]
    return ConvergenceStudy(case.name, meshes, studies,
                            {name: richardson_estimate(v, meshes) for name, v in series.items()})
