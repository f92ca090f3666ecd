"""The LCO study: one limit-cycle run of a case's reduced model at one λ."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..cases import Case, build_reduced_model
from ..rom import ReducedModel
from ..simulate import LCOResponse, LCOSettings, check_lco_inputs, limit_cycle
from ._common import finite_or_none


@dataclasses.dataclass(frozen=True)
class LCOStudy:
    """`response` (`LCOResponse`: measures and the measured window) of the case named `case`
    at `lam` on `rom` (the case's basis), run with `settings`; `inputs` the case as data."""

    case: str
    lam: float
    rom: ReducedModel
    response: LCOResponse
    settings: LCOSettings
    inputs: dict

    def to_dict(self) -> dict:
        r, s = self.response, self.settings
        return {"case": self.case, "lam": self.lam, "basis": self.inputs["basis"],
                "lam0": sorted({float(v) for v in np.asarray(self.rom.basis.lam0)}),
                "w_max_over_h": finite_or_none(r.w_max_over_h),
                "w_max_over_h_panel": finite_or_none(r.w_max_over_h_panel),
                "frequency_rad_s": finite_or_none(r.frequency_rad_s),
                "participation": [finite_or_none(p) for p in r.participation],
                "status": r.status_name,
                "settings": {"duration": s.duration, "window": s.window, "rtol": s.rtol,
                             "atol": s.atol},
                "inputs": self.inputs}


def lco_study(case: Case, lam: float, settings: LCOSettings = LCOSettings()) -> LCOStudy:
    """One LCO run of `case` (its basis, yaw and C_a) at `lam` (`jaxflutter.limit_cycle`)."""
    check_lco_inputs(lam, float(case.yaw), float(case.ca))
    _, rom = build_reduced_model(case)
    r = limit_cycle(rom, lam, float(case.yaw), float(case.ca), settings)
    return LCOStudy(case.name, float(lam), rom, r, settings, case.inputs())
