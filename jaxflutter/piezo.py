"""Piezoelectric patches: layouts, their mass and stiffness, actuator and sensor couplings
(paper eqs. 2–4, 7–11, 19, 22).

A patch is a pair of piezoelectric layers of thickness h_p on whole elements, symmetric about
the host mid-plane: the top layer occupies z ∈ [z_i, z_i + h_p], the bottom one
[−z_i − h_p, −z_i]. *Bonded* on the faces (the default), z_i = h/2 and the layers add to the
host. *Embedded* in the laminate at a depth d below each face (`embedded_depth`), the layers
replace the host material in z ∈ [h/2 − d − h_p, h/2 − d] (and its mirror), so the thickness stays
h: z_i = h/2 − d − h_p ≥ 0. The pair is driven with equal and opposite voltages ±V, so its
in-plane forces cancel (N_φ neglected) and it applies a bending moment per volt

    M_φ = ∫ Q̄_p d E z dz = Q̄_p (d₁, d₂, 0)_θ · (h_p / e) · (2 z_i + h_p),

(h + h_p for bonded layers) with e the field length: h_p for a through-thickness field (PZT5A:
E = V/h_p) and the electrode spacing for a field along the fibres (MFC, interdigitated
electrodes: E = V/e). (d₁, d₂, 0)_θ is the free piezoelectric strain per unit field in the
layer's principal axes turned by the fibre angle θ into panel axes (engineering shear).

The patch layers add their A, B, D contributions and mass to the elements they cover (less those
of the host material they replace, when embedded) — for actuators and sensors alike — scaled by a
per-element density ρ_e ∈ [0, 1] (1 = a patch; the design issue differentiates through ρ_e). The
actuator coupling per volt is, per element, K_bφ = −∫ B_kᵀ M_φ dA with κ = B_k w_b (so
M_b Ẅ + … + K W = −K_bφ V, paper eq. 10), and the sensor output is the charge q^s = −K_φb W_b
with K_φb = K_bφᵀ (reciprocity, eq. 11). Elements are grouped into voltage channels (actuators)
and charge channels (sensors): one column of K_bφ (one row of K_φb) per channel, summed over the
channel's elements.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ._checks import check_positive_integer, file_integer, file_number
from .assembly import FEModel, Panel, assemble
from .laminate import transformed_reduced_stiffness
from .materials import Piezoelectric


def channel_array(channel):
    """`channel` as a NumPy array, or as it is where it is traced (a design that compiles one
    program for layouts whose channels differ passes them as arguments)."""
    return channel if isinstance(channel, jax.core.Tracer) else np.asarray(channel)


class PatchLayout(eqx.Module):
    """Which elements carry a patch pair, with which role and channel.

    `density` (nelem,) ∈ [0, 1]: patch presence (mass, stiffness and actuation scale with it);
    `actuator_channel`, `sensor_channel` (nelem,): the voltage / charge channel of each element,
    −1 for none (an element may be both: a self-sensing actuator). `material` the piezoelectric
    layer, `fibre_angle` (degrees, x toward y) its principal axis 1. Element (i, j) has index
    j nx + i (`jaxflutter.assembly`). `embedded_depth` (length units of the panel): None for
    layers bonded on the faces, else the depth of the embedded layers below each face (module
    docstring).
    """

    material: Piezoelectric
    fibre_angle: Float[Array, ""]
    density: Float[Array, " nelem"]
    actuator_channel: Int[Array, " nelem"]
    sensor_channel: Int[Array, " nelem"]
    mesh: tuple[int, int] = eqx.field(static=True)
    n_actuators: int = eqx.field(static=True)
    n_sensors: int = eqx.field(static=True)
    embedded_depth: float | None = eqx.field(static=True, default=None)

    @property
    def covered(self) -> np.ndarray:
        """Boolean (nelem,): elements with an actuator or a sensor (a JAX array where the
        channels are traced)."""
        return ((channel_array(self.actuator_channel) >= 0)
                | (channel_array(self.sensor_channel) >= 0))

    @property
    def area_fraction(self) -> float:
        """Fraction of the panel area covered by patches (density-weighted)."""
        return float(jnp.sum(jnp.where(jnp.asarray(self.covered), self.density, 0.0))
                     / self.density.shape[0])


def patch_layout(mesh: tuple[int, int], material: Piezoelectric,
                 actuators: list[list[tuple[int, int]]], sensors: list[list[tuple[int, int]]],
                 fibre_angle: float = 0.0, density=None,
                 embedded_depth: float | None = None) -> PatchLayout:
    """A layout from channel groups of element indices (i, j) (i along x, j along y).

    `actuators[c]` lists the elements of voltage channel c, `sensors[c]` those of charge
    channel c. An element may appear in one actuator and one sensor channel at most.
    `embedded_depth`: None (bonded on the faces) or the embedded layers' depth below each face.
    """
    if embedded_depth is not None:
        embedded_depth = float(embedded_depth)
        if not np.isfinite(embedded_depth) or embedded_depth < 0:
            raise ValueError(f"layout.embedded_depth must be >= 0, got {embedded_depth}")
    nx, ny = mesh
    nelem = nx * ny
    act = np.full(nelem, -1)
    sen = np.full(nelem, -1)
    for name, groups, target in (("actuators", actuators, act), ("sensors", sensors, sen)):
        for c, group in enumerate(groups):
            if not group:
                raise ValueError(f"{name}[{c}]: a channel needs at least one element")
            for i, j in group:
                if not (0 <= i < nx and 0 <= j < ny):
                    raise ValueError(f"{name}[{c}]: element ({i}, {j}) lies outside the "
                                     f"{nx} x {ny} mesh")
                e = j * nx + i
                if target[e] >= 0:
                    raise ValueError(f"{name}: element ({i}, {j}) is in two channels")
                target[e] = c
    if density is None:
        density = np.where((act >= 0) | (sen >= 0), 1.0, 0.0)
    density = jnp.asarray(density, dtype=float)
    if density.shape != (nelem,):
        raise ValueError(f"density must have shape ({nelem},), got {density.shape}")
    d = np.asarray(density) if not isinstance(density, jax.core.Tracer) else None
    if d is not None and (np.any(d < 0) or np.any(d > 1)):
        raise ValueError("density must lie in [0, 1]")
    return PatchLayout(material, jnp.asarray(fibre_angle, dtype=float), density,
                       jnp.asarray(act), jnp.asarray(sen), (nx, ny), len(actuators),
                       len(sensors), embedded_depth)


def shuffled_layouts(layout: PatchLayout, count: int, seed: int = 0) -> list[PatchLayout]:
    """`count` layouts with `layout`'s patches moved to random elements: each a random
    permutation of the mesh's elements applied to the density and both channel maps, so the
    material, fibre angle, mounting, area, channels, their element counts and the
    self-sensing pairs are kept (NumPy generator of `seed`)."""
    check_positive_integer("count", count)
    rng = np.random.default_rng(seed)
    nelem = layout.density.shape[0]
    shuffled = []
    for _ in range(count):
        p = rng.permutation(nelem)
        shuffled.append(eqx.tree_at(
            lambda x: (x.density, x.actuator_channel, x.sensor_channel), layout,
            (layout.density[p], layout.actuator_channel[p], layout.sensor_channel[p])))
    return shuffled


def _inner_face(material: Piezoelectric, h, embedded_depth):
    """z_i of the top layer's inner face (module docstring); embedded layers must fit in h/2."""
    if embedded_depth is None:
        return h / 2
    z_i = h / 2 - embedded_depth - material.thickness
    try:
        fits = float(z_i) >= -1e-12 * float(h)
    except jax.errors.ConcretizationTypeError:
        fits = True  # traced host thickness: checked when called with numbers
    if not fits:
        raise ValueError(f"layout.embedded_depth = {embedded_depth:g}: two {material.name} layers "
                         f"of {float(material.thickness):g} at that depth do not fit in the "
                         f"host's thickness {float(h):g}")
    return jnp.maximum(z_i, 0.0)


def _layer_pair_abd(material: Piezoelectric, fibre_angle, z_i) -> Float[Array, "6 6"]:
    """A, B, D of the two piezoelectric layers about the host mid-plane (B cancels)."""
    qbar = transformed_reduced_stiffness(material.reduced_stiffness(), fibre_angle)
    z_o = z_i + material.thickness
    A = 2 * qbar * (z_o - z_i)
    D = 2 * qbar * (z_o**3 - z_i**3) / 3
    return jnp.block([[A, jnp.zeros((3, 3))], [jnp.zeros((3, 3)), D]])


def moment_per_volt(material: Piezoelectric, fibre_angle, h, embedded_depth=None
                    ) -> Float[Array, " 3"]:
    """(M_x, M_y, M_xy) per volt of a top/bottom pair driven at ±V on a host of thickness h,
    bonded on its faces or embedded `embedded_depth` below them."""
    t = jnp.deg2rad(fibre_angle)
    m, n = jnp.cos(t), jnp.sin(t)
    d1, d2 = material.d1, material.d2
    # Free strain per unit field, principal axes (d1, d2, 0) → panel axes (engineering shear).
    strain = jnp.stack([d1 * m * m + d2 * n * n, d1 * n * n + d2 * m * m, 2 * (d1 - d2) * m * n])
    qbar = transformed_reduced_stiffness(material.reduced_stiffness(), fibre_angle)
    hp = material.thickness
    z_i = _inner_face(material, h, embedded_depth)
    return qbar @ strain * (hp / material.electrode_spacing) * (2 * z_i + hp)


def patched_element_properties(panel: Panel, layout: PatchLayout
                               ) -> tuple[Float[Array, "nelem 6 6"], Float[Array, " nelem"]]:
    """Per-element ABD and mass per area of the panel with the layout's patches (density-scaled,
    on every covered element: actuators and sensors alike; embedded layers replace host
    material)."""
    if tuple(layout.mesh) != tuple(panel.mesh):
        raise ValueError(f"layout: its mesh {layout.mesh} is not the panel's {panel.mesh}")
    lam = panel.laminate
    material = layout.material
    nelem = layout.density.shape[0]
    rho = jnp.where(jnp.asarray(layout.covered), layout.density, 0.0)
    z_i = _inner_face(material, lam.thickness, layout.embedded_depth)
    added_abd = _layer_pair_abd(material, layout.fibre_angle, z_i)
    added_mass = 2 * material.rho * material.thickness
    if layout.embedded_depth is not None:
        z_o = z_i + material.thickness
        added_abd = added_abd - lam.abd_between(z_i, z_o) - lam.abd_between(-z_o, -z_i)
        added_mass = added_mass - lam.mass_between(z_i, z_o) - lam.mass_between(-z_o, -z_i)
    abd = lam.abd_matrix()[None] + rho[:, None, None] * added_abd[None]
    mass = lam.mass_per_area + rho * added_mass
    return abd.reshape(nelem, 6, 6), mass


def assemble_with_patches(panel: Panel, layout: PatchLayout, **kwargs) -> FEModel:
    """`assemble` with the patches' mass and stiffness (normalisation stays the bare panel's)."""
    abd, mass = patched_element_properties(panel, layout)
    return assemble(panel, element_abd=abd, element_mass_per_area=mass, **kwargs)


def element_coupling_vector(model: FEModel, material: Piezoelectric, fibre_angle,
                            embedded_depth=None) -> Float[Array, " 16"]:
    """−∫ B_kᵀ M_φ dA of a unit-density pair on one element (its 16 bending DOF), per volt."""
    basis = model.basis
    m_phi = moment_per_volt(material, fibre_angle, model.h, embedded_depth)
    return -jnp.einsum("g,gik,i->k", basis.weights, basis.Bk, m_phi)


def _channel_matrix(model: FEModel, layout: PatchLayout, channel, n_channels
                    ) -> Float[Array, "nb c"]:
    """The element vectors, density-scaled, summed into channel columns."""
    per_element = element_coupling_vector(model, layout.material, layout.fibre_angle,
                                          layout.embedded_depth)
    channel = channel_array(channel)
    onehot = (channel[:, None] == np.arange(n_channels)[None, :]).astype(float)  # (nelem, c)
    weights = layout.density[:, None] * jnp.asarray(onehot)
    contrib = per_element[None, :, None] * weights[:, None, :]  # (nelem, 16, c)
    full = jnp.zeros((model.n_full_bending, n_channels))
    full = full.at[model.element_bending_dofs].add(contrib)
    return full[model.free_bending]


def actuator_coupling(model: FEModel, layout: PatchLayout) -> Float[Array, "nb k"]:
    """K_bφ (free bending DOF × voltage channels): M_b Ẅ + … + K W = −K_bφ V."""
    return _channel_matrix(model, layout, layout.actuator_channel, layout.n_actuators)


def sensor_coupling(model: FEModel, layout: PatchLayout) -> Float[Array, "s nb"]:
    """K_φb (charge channels × free bending DOF) = K_bφᵀ of the sensor elements: q^s = −K_φb W_b."""
    return _channel_matrix(model, layout, layout.sensor_channel, layout.n_sensors).T


def _channel_elements(where: str, entry, mesh) -> list[tuple[int, int]]:
    """A channel of a layout file: a list of [i, j] pairs, or a rectangle {i = [lo, hi],
    j = [lo, hi]} (inclusive)."""
    if isinstance(entry, dict):
        if set(entry) != {"i", "j"} or not all(
                isinstance(entry[k], list) and len(entry[k]) == 2 for k in "ij"):
            raise ValueError(f"{where}: a rectangle needs exactly i = [lo, hi] and j = [lo, hi]")
        (i0, i1), (j0, j1) = ([file_integer(f"{where}.{k}", v) for v in entry[k]] for k in "ij")
        # Checked before the elements are listed: a huge rectangle would take forever.
        if not (0 <= i0 <= i1 < mesh[0] and 0 <= j0 <= j1 < mesh[1]):
            raise ValueError(f"{where}: the rectangle i = [{i0}, {i1}], j = [{j0}, {j1}] lies "
                             f"outside the {mesh[0]} x {mesh[1]} mesh or has lo > hi")
        return [(i, j) for i in range(i0, i1 + 1) for j in range(j0, j1 + 1)]
    if not isinstance(entry, list) or not all(isinstance(p, list) and len(p) == 2 for p in entry):
        raise ValueError(f"{where}: a channel is a list of [i, j] element pairs or a rectangle")
    return [(file_integer(f"{where}", i), file_integer(f"{where}", j)) for i, j in entry]


def layout_from_dict(data: dict, mesh: tuple[int, int], material_name: str | None = None
                     ) -> PatchLayout:
    """A layout from the parsed contents of a layout file (TOML)::

        material = "pzt5a"            # or "mfc"; optional when the caller gives one
        fibre_angle = 0.0             # degrees, x toward y (MFC)
        embedded_depth = 0.002        # optional: embedded this far below each face (length
                                      # units of the panel); absent: bonded on the faces
        actuators = [ [[0, 4], [0, 5]], { i = [8, 9], j = [4, 7] } ]   # one entry per channel
        sensors = [ [[3, 5], [3, 6]] ]
    """
    from .materials import material

    allowed = {"material", "fibre_angle", "actuators", "sensors", "embedded_depth"}
    unknown = set(data) - allowed
    if unknown:
        raise ValueError(f"layout: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    name = data.get("material", material_name)
    if name not in ("pzt5a", "mfc"):
        raise ValueError(f"layout.material must be 'pzt5a' or 'mfc', got {name!r}")
    groups = {}
    for key in ("actuators", "sensors"):
        entries = data.get(key, [])
        if not isinstance(entries, list):
            raise ValueError(f"layout.{key} must be a list of channels")
        groups[key] = [_channel_elements(f"layout.{key}[{c}]", e, mesh)
                       for c, e in enumerate(entries)]
    if not groups["actuators"]:
        raise ValueError("layout.actuators: at least one actuator channel is needed")
    return patch_layout(mesh, material(name), groups["actuators"], groups["sensors"],
                        file_number("layout.fibre_angle", data.get("fibre_angle", 0.0)),
                        embedded_depth=None if data.get("embedded_depth") is None else
                        file_number("layout.embedded_depth", data["embedded_depth"]))


def layout_to_dict(layout: PatchLayout) -> dict:
    """The plain data of a layout file (`layout_from_dict`'s input) for `layout`: `material`,
    `fibre_angle`, `actuators` and `sensors` (one list of [i, j] pairs per channel, in element
    order j nx + i) and, for embedded layers, `embedded_depth`. `layout_from_dict` of it
    (with the layout's mesh) gives `layout` back. Only what a layout file can say: a preset
    material (pzt5a, mfc), whole patches (density 1 on every covered element) and no empty
    channel; anything else is a `ValueError`."""
    from .materials import material

    name = layout.material.name
    if name not in ("pzt5a", "mfc") or not bool(eqx.tree_equal(layout.material, material(name))):
        raise ValueError(f"layout.material: a layout file names a preset (pzt5a, mfc); "
                         f"{name!r} is not one, or not as preset")
    covered = layout.covered
    density = np.asarray(layout.density)
    if not np.all(density[covered] == 1.0):
        raise ValueError("layout.density: a layout file has whole patches (density 1 on every "
                         "covered element); round the layout first")
    nx = layout.mesh[0]
    data = {"material": name, "fibre_angle": float(layout.fibre_angle)}
    for key, channel, count in (("actuators", layout.actuator_channel, layout.n_actuators),
                                ("sensors", layout.sensor_channel, layout.n_sensors)):
        channel = np.asarray(channel)
        groups = [[[int(e % nx), int(e // nx)] for e in np.flatnonzero(channel == c)]
                  for c in range(count)]
        empty = [c for c, g in enumerate(groups) if not g]
        if empty:
            raise ValueError(f"layout.{key}: channel {empty[0]} has no element (a layout file "
                             "cannot say so)")
        data[key] = groups
    if layout.embedded_depth is not None:
        data["embedded_depth"] = float(layout.embedded_depth)
    return data
