"""The linear study of a case: both flutter boundaries and the in-vacuo frequencies."""

from __future__ import annotations

import dataclasses

from .._checks import check_positive
from ..assembly import assemble
from ..cases import Case
from ..flutter import FlutterBoundary, flutter_boundary, lambda_coalescence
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


def richardson_order(values, meshes) -> float | None:
    """The order p of f(h) ≈ f0 + C h^p fitted to the last three of `values` on `meshes`
    (elements per side, h = 1/mesh; bisection on p in [0.1, 8]); None when the three are not
    monotone."""
    (f1, f2, f3), (h1, h2, h3) = values[-3:], [1.0 / m for m in meshes[-3:]]
    if (f2 - f1) * (f3 - f2) <= 0:
        return None
    ratio = (f1 - f2) / (f2 - f3)
    lo, hi = 0.1, 8.0
    for _ in range(100):
        p = 0.5 * (lo + hi)
        lo, hi = (p, hi) if (h1**p - h2**p) / (h2**p - h3**p) < ratio else (lo, p)
    return p


def richardson_estimate(values, meshes) -> float:
    """The mesh-converged value from the last three of `values` on `meshes` (elements per
    side), h = 1/mesh: f(h) ≈ f0 + C h^p with the order p fitted to the three
    (`richardson_order`); the last value itself when the three are not monotone."""
    p = richardson_order(values, meshes)
    f2, f3 = values[-2:]
    if p is None:
        return float(f3)
    h2, h3 = 1.0 / meshes[-2], 1.0 / meshes[-1]
    return float(f3 - (f2 - f3) * h3**p / (h2**p - h3**p))


#: Boundaries `directional_convergence` can study.
DIRECTIONAL_QUANTITIES = ("lambda_coalescence", "lambda_cr")
#: How far (relative) c_x + c_y may be from the square meshes' error constant.
DIRECTIONAL_CONSISTENCY = 0.25


@dataclasses.dataclass(frozen=True)
class DirectionalConvergence:
    """A flutter boundary's mesh error split by direction: λ(nx, ny) ≈ `converged` +
    `c_x` nx^-p + `c_y` ny^-p, p = `order` (dimensionless λ; nx, ny elements along x, y).

    Where the unstable modes have more waves along one direction (the composite's coalescing
    modes 8–9 along the flow), a mesh graded to match reaches an accuracy with fewer DOF than
    a square one. `values` holds the λ computed, by mesh."""

    case: str
    quantity: str
    converged: float
    order: float
    c_x: float
    c_y: float
    values: dict

    def error_estimate(self, mesh) -> float:
        """The relative error bound |c_x| nx^-p + |c_y| ny^-p over |converged| of the
        (nx, ny) mesh: the two directions' errors can have opposite signs, and no cancellation
        between them is counted on."""
        nx, ny = mesh
        p = self.order
        return (abs(self.c_x) * nx**-p + abs(self.c_y) * ny**-p) / abs(self.converged)

    def mesh_for(self, rtol: float, *, square: bool = False,
                 max_elements: int = 128) -> tuple[int, int]:
        """The (nx, ny) mesh of fewest nodes whose `error_estimate` is within `rtol` (with
        `square`, the smallest n × n); a ValueError if none up to `max_elements` a side is.
        A mesh coarser than those fitted is an extrapolation of the asymptotic form: check its
        value against `converged`."""
        check_positive("rtol", rtol)
        sizes = range(2, int(max_elements) + 1)
        fits = ([(n, n) for n in sizes] if square
                else [(nx, ny) for nx in sizes for ny in sizes])
        fits = [m for m in fits if self.error_estimate(m) <= rtol]
        if not fits:
            raise ValueError(f"rtol: no mesh up to {max_elements} elements a side has an "
                             f"estimated error within {rtol:g}")
        return min(fits, key=lambda m: ((m[0] + 1) * (m[1] + 1), m))

    def to_dict(self) -> dict:
        return {"case": self.case, "quantity": self.quantity, "converged": self.converged,
                "order": self.order, "c_x": self.c_x, "c_y": self.c_y,
                "values": {f"{nx}x{ny}": v for (nx, ny), v in self.values.items()}}


def directional_convergence(case: Case, meshes=(16, 32, 64),
                            quantity: str = "lambda_coalescence") -> DirectionalConvergence:
    """`quantity` ("lambda_coalescence" or "lambda_cr") of `case` on the square meshes
    `meshes` (three ascending sizes: the converged value and the order, `richardson_order`),
    and on (m1, m3), (m2, m3), (m3, m1), (m3, m2): the x constant c_x from the two meshes that
    differ only in nx, at the finest ny (whose own error is common to both), and c_y
    likewise. Seven boundary searches. A ValueError where the parts do not add up to the
    square meshes' error (`DIRECTIONAL_CONSISTENCY`): meshes outside the asymptotic range."""
    if quantity not in DIRECTIONAL_QUANTITIES:
        raise ValueError(f"quantity must be one of {list(DIRECTIONAL_QUANTITIES)}, "
                         f"got {quantity!r}")
    meshes = tuple(int(m) for m in meshes)
    if len(meshes) != 3 or not 2 <= meshes[0] < meshes[1] < meshes[2]:
        raise ValueError(f"meshes must be three ascending sizes >= 2, got {meshes}")
    m1, m2, m3 = meshes

    def value(mesh):
        model = assemble(case.panel.with_mesh(mesh))
        if quantity == "lambda_coalescence":
            return lambda_coalescence(model, float(case.yaw))
        return flutter_boundary(model, float(case.yaw), float(case.ca)).lambda_cr

    values = {mesh: float(value(mesh)) for mesh in ((m1, m1), (m2, m2), (m3, m3),
                                                      (m1, m3), (m2, m3), (m3, m1), (m3, m2))}
    square = [values[(m, m)] for m in meshes]
    order = richardson_order(square, meshes)
    if order is None:
        raise ValueError(f"meshes: {quantity} is not monotone on the square meshes {meshes} "
                         f"({square}); use finer ones")
    scale = m1**-order - m2**-order
    converged = richardson_estimate(square, meshes)
    c_x = (values[(m1, m3)] - values[(m2, m3)]) / scale
    c_y = (values[(m3, m1)] - values[(m3, m2)]) / scale
    # The two parts must add up to the square meshes' own error constant; they do not where a
    # mesh is too coarse for the asymptotic form, e.g. where it brings another mode in.
    square_constant = (square[0] - converged) * m1**order
    if abs(c_x + c_y - square_constant) > DIRECTIONAL_CONSISTENCY * abs(square_constant):
        raise ValueError(f"meshes: the x and y parts of the error of {quantity} (c_x + c_y = "
                         f"{c_x + c_y:.4g}) do not add up to the square meshes' "
                         f"({square_constant:.4g}): {meshes} are not in the asymptotic range; "
                         "use finer ones")
    return DirectionalConvergence(case.name, quantity, converged, order, c_x, c_y, values)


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
