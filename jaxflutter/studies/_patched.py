"""The patched panel of a study: a layout on a case, its FE model and its reduced model."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp

from ..assembly import FEModel, assemble
from ..cases import Case, case_layout
from ..flutter import flutter_boundary
from ..piezo import (
    PatchLayout,
    actuator_coupling,
    assemble_with_patches,
    patched_element_properties,
    sensor_coupling,
)
from ..rom import ReducedModel, modal_basis, reduced_model

ACTUATORS = ("pzt5a", "mfc")


def check_actuator(actuator: str) -> str:
    """`actuator` if it names a piezoelectric material of the patches, else a ValueError."""
    if actuator not in ACTUATORS:
        raise ValueError(f"actuator must be one of {', '.join(ACTUATORS)}, got {actuator!r}")
    return actuator


class PatchedModel(eqx.Module):
    """A case with patches on: the `layout`, the patched panel's `model` (FE) and `rom`, the
    case's basis computed on the patched panel at the case's yaw, with the layout's actuator
    and sensor couplings."""

    layout: PatchLayout
    model: FEModel
    rom: ReducedModel

    def lambda_cr(self, case: Case) -> float:
        """λ_cr of the patched panel at the case's yaw and C_a (FE, `flutter_boundary`)."""
        return flutter_boundary(self.model, float(case.yaw), float(case.ca)).lambda_cr

    def reduced_model(self, basis: str, yaw_deg: float) -> ReducedModel:
        """The patched panel in another basis (`jaxflutter.rom.parse_basis`) at `yaw_deg`,
        with the layout's couplings: e.g. a truth plant for the controller `rom` designs."""
        return _patched_rom(self.model, self.layout, basis, yaw_deg)


def _patched_rom(model: FEModel, layout: PatchLayout, basis: str, yaw_deg: float
                 ) -> ReducedModel:
    return reduced_model(model, modal_basis(model, basis, yaw_deg),
                         actuator_coupling=actuator_coupling(model, layout),
                         sensor_coupling=sensor_coupling(model, layout))


def patched_reduced_model(case: Case, layout: PatchLayout | None = None,
                          actuator: str = "pzt5a") -> PatchedModel:
    """`case` with `layout` on (default: the case's own `[patches]`, else the preset's layout
    in `actuator` material, `jaxflutter.cases.case_layout`): FE model and reduced model in
    the case's basis of the patched panel."""
    if layout is None:
        layout = case_layout(case, check_actuator(actuator))
    if tuple(layout.mesh) != tuple(case.panel.mesh):
        raise ValueError(f"layout: defined on a {layout.mesh} mesh, the case has "
                         f"{case.panel.mesh}")
    model = assemble_with_patches(case.panel, layout)
    return PatchedModel(layout, model, _patched_rom(model, layout, case.basis, float(case.yaw)))


@dataclasses.dataclass(frozen=True)
class PatchEffect:
    """How a layout's patches move λ_cr of a case (FE, `flutter_boundary` at the case's yaw and
    C_a): `bare`; with only the patches' `mass` (the host's stiffness kept on every element);
    with only their `stiffness` (the host's mass kept); with `both` (the patched panel, as
    `PatchedModel.lambda_cr`). Each a λ_cr, nondimensional with the bare panel's D; embedded
    layers replace host material, so their mass and stiffness are net of the host's."""

    case: str
    bare: float
    mass: float
    stiffness: float
    both: float
    area_fraction: float

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def patch_effect_study(case: Case, layout: PatchLayout | None = None,
                       actuator: str = "pzt5a") -> PatchEffect:
    """λ_cr of `case` bare, with `layout`'s patch mass only, stiffness only, and both (default
    layout: `patched_reduced_model`'s): which of the two sets the patched panel's λ_cr."""
    if layout is None:
        layout = case_layout(case, check_actuator(actuator))
    abd, mass = patched_element_properties(case.panel, layout)
    laminate = case.panel.laminate
    host_abd = jnp.broadcast_to(laminate.abd_matrix()[None], abd.shape)
    host_mass = jnp.broadcast_to(laminate.mass_per_area, mass.shape)

    def lambda_cr(element_abd, element_mass):
        model = assemble(case.panel, element_abd=element_abd, element_mass_per_area=element_mass)
        return float(flutter_boundary(model, float(case.yaw), float(case.ca)).lambda_cr)

    return PatchEffect(case.name, lambda_cr(host_abd, host_mass), lambda_cr(host_abd, mass),
                       lambda_cr(abd, host_mass), lambda_cr(abd, mass),
                       float(layout.area_fraction))
