"""The linear study of a case: both flutter boundaries and the in-vacuo frequencies."""

from __future__ import annotations

import dataclasses

from ..assembly import assemble
from ..cases import Case
from ..flutter import FlutterBoundary, flutter_boundary
from ..modes import natural_modes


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
    nm = natural_modes(model, min(6, model.n_bending))
    boundary = flutter_boundary(model, float(case.yaw), float(case.ca))
    return FlutterStudy(case.name, boundary, tuple(float(w) for w in nm.frequencies_rad_s),
                        float(model.omega0), case.inputs())
