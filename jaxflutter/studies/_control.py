"""The control study: one closed-loop suppression run of a patched case at one λ."""

from __future__ import annotations

import dataclasses

import jax

from ..cases import Case
from ..control import (
    ClosedLoopNoise,
    ClosedLoopResponse,
    ControlWeights,
    closed_loop,
    controller_gain,
)
from ..outcome import is_failure, outcome_name
from ..piezo import PatchLayout
from ..simulate import LCOSettings, check_lco_inputs
from ._common import finite_or_none
from ._patched import PatchedModel, patched_reduced_model


@dataclasses.dataclass(frozen=True)
class ControlStudy:
    """The LQR + EKF run of `control_study`: `response` (`ClosedLoopResponse`, arrays over
    the closed-loop samples), its `outcome` name, the patched model it ran on (`patched`),
    `lam`, `v_max` (V), `weights`, `noise`, `omega0` (rad/s) and the case's `inputs`."""

    case: str
    lam: float
    patched: PatchedModel
    response: ClosedLoopResponse
    outcome: str
    v_max: float
    weights: ControlWeights
    noise: ClosedLoopNoise | None
    inputs: dict

    def to_dict(self) -> dict:
        r, layout = self.response, self.patched.layout
        ok = not bool(is_failure(r.outcome))  # measures of a failed run are not results
        noise = self.noise
        return {
            "case": self.case, "lam": self.lam, "actuator": layout.material.name,
            "basis": self.inputs["basis"],
            "w_max_over_h_open_loop": finite_or_none(r.w_max_over_h_open_loop),
            "w_max_over_h_controlled": finite_or_none(r.w_max_over_h_controlled) if ok else None,
            "v_peak": finite_or_none(r.v_peak) if ok else None,
            "v_peak_demanded": finite_or_none(r.v_peak_demanded) if ok else None,
            "control_energy": (finite_or_none(r.control_energy(self.patched.rom.omega0))
                               if ok else None),
            "v_max": self.v_max,
            "estimation_error": finite_or_none(r.estimation_error) if ok else None,
            "status": self.outcome, "area_fraction": layout.area_fraction,
            "actuator_channels": layout.n_actuators, "sensor_channels": layout.n_sensors,
            "weights": dataclasses.asdict(self.weights), "inputs": self.inputs,
            "noise": None if noise is None else {
                "process": float(noise.process), "measurement": float(noise.measurement),
                "key": jax.random.key_data(noise.key).tolist(), "interval": noise.interval},
        }


def control_study(case: Case, lam: float, layout: PatchLayout | None = None, *,
                  actuator: str = "pzt5a", weights: ControlWeights = ControlWeights(),
                  settings: LCOSettings = LCOSettings(), noise: ClosedLoopNoise | None = None,
                  patched: PatchedModel | None = None) -> ControlStudy:
    """Suppress the LCO of `case` at `lam` with the patches of `layout` (default: the case's,
    `patched_reduced_model`): LQR designed at `lam` with `weights`, EKF on the sensor charges,
    voltages clipped at the patch material's V_max; the open loop developed with `settings`;
    `noise` adds seeded process and measurement noise. `patched` reuses a patched model."""
    check_lco_inputs(lam, float(case.yaw), float(case.ca))
    if patched is None:
        patched = patched_reduced_model(case, layout, actuator)
    rom = patched.rom
    yaw, ca = float(case.yaw), float(case.ca)
    gain = controller_gain(rom, lam, yaw, ca, weights)
    v_max = float(patched.layout.material.v_max)
    r = closed_loop(rom, gain, lam, yaw, ca, v_max=v_max, weights=weights, open_loop=settings,
                    noise=noise)
    return ControlStudy(case.name, float(lam), patched, r, outcome_name(r.outcome), v_max,
                        weights, noise, case.inputs())
