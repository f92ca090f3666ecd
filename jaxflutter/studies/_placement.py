"""The placement study: NFCG/NKFEG maps of a case and the layout they select."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..assembly import assemble
from ..cases import Case
from ..flutter import lambda_coalescence
from ..materials import material
from ..piezo import PatchLayout, layout_to_dict
from ..placement import ACTUATOR_SHARE, layout_from_maps, nfcg_map, nkfeg_map
from ..rom import modal_basis, reduced_model
from ._patched import check_actuator


@dataclasses.dataclass(frozen=True)
class PlacementStudy:
    """`layout` (the selected `PatchLayout`) from the maps `nfcg`, `nkfeg` (ny, nx) of the bare
    panel's case named `case` at `design_lam`; `symmetric` whether the layout was chosen
    mirror-symmetric about y = b/2; `inputs` the case as plain data."""

    case: str
    design_lam: float
    layout: PatchLayout
    nfcg: np.ndarray
    nkfeg: np.ndarray
    symmetric: bool
    inputs: dict

    def to_dict(self) -> dict:
        layout = self.layout
        return {"case": self.case, "actuator": layout.material.name,
                "design_lam": self.design_lam, "area_fraction": layout.area_fraction,
                "elements": int(layout.covered.sum()), "actuator_share": ACTUATOR_SHARE,
                "symmetric": self.symmetric, "layout": layout_to_dict(layout),
                "nfcg": self.nfcg.tolist(), "nkfeg": self.nkfeg.tolist(),
                "inputs": self.inputs}


def placement_study(case: Case, actuator: str, area: float, lam: float | None = None,
                    symmetric: bool | None = None) -> PlacementStudy:
    """NFCG/NKFEG maps of `case` (bare panel, the case's basis) at the design λ `lam`
    (default 1.5 × λ_coalescence) and the layout they select for the fraction `area` of the
    panel (`jaxflutter.placement.layout_from_maps`). `symmetric` (default: whether the case is,
    `Case.mirror_symmetric`) chooses a layout symmetric about y = b/2."""
    check_actuator(actuator)
    if not 0.0 < area <= 1.0:
        raise ValueError(f"area must lie in (0, 1], got {area!r}")
    if symmetric is None:
        symmetric = case.mirror_symmetric
    model = assemble(case.panel)
    yaw, ca = float(case.yaw), float(case.ca)
    if lam is None:
        lam = 1.5 * lambda_coalescence(model, yaw)
    elif not lam > 0:
        raise ValueError(f"design lambda must be positive, got {lam!r}")
    rom = reduced_model(model, modal_basis(model, case.basis, yaw))
    piezo_material = material(actuator)
    depth = case.patch_depth
    nfcg = np.asarray(nfcg_map(model, rom, piezo_material, lam, yaw, ca, embedded_depth=depth))
    nkfeg = np.asarray(nkfeg_map(model, rom, piezo_material, lam, yaw, ca, embedded_depth=depth))
    layout, _ = layout_from_maps(case.panel.mesh, piezo_material, nfcg, nkfeg, area, symmetric,
                                 embedded_depth=depth)
    return PlacementStudy(case.name, float(lam), layout, nfcg, nkfeg, bool(symmetric),
                          case.inputs())
