"""The paper's panels as presets, and TOML case files for any other panel.

Presets (in, lbf, s):

- `isotropic-ss`: simply supported aluminium square, 28 × 28 × 0.054 in, 12 × 12 mesh,
  Λ = 0°, C_a = 0.01.
- `composite-clamped`: clamped [−40/40/−40] graphite-epoxy, 30 × 24 × 0.048 in (three
  0.016 in plies), 12 × 12 mesh, Λ = 0°, C_a = 0.01.
- `composite-clamped-yaw`: as `composite-clamped` at Λ = −60° in our convention (Λ from x toward
  y, `docs/conventions.md`). The paper fixes no sign; it reports λ_cr = 480 at "60°", above its
  λ_cr at 0°, which is the trend of our −60° (bare 12 × 12: 342.6 at −60°, 248.5 at 0°,
  174.8 at +60°; with the embedded MFC layout 483.1 at −60°): the paper's Λ is our −Λ.

The composite presets' patches are embedded (`default_layout`), the isotropic one's bonded, as
the paper's ("bonded on isotropic plates and embedded into composite plates").

Each case also names its reduced-order basis (`Case.basis`, see `jaxflutter.rom.parse_basis`),
as in the paper: 2 AEMs for `isotropic-ss`, 6 AEMs for `composite-clamped`, and 7 AEMs from
Λ = 0, −22.5, −45, −67.5, −90° for `composite-clamped-yaw` (the paper's 0…90°, in our sign).

A case file (TOML):

```toml
name = "my-panel"
[panel]
a = 20.0                       # length along x (streamwise at zero yaw)
b = 30.0
boundary = "simply_supported"  # or "clamped"
mesh = [12, 18]                # elements along x, y
plies = [                      # bottom to top; angle in degrees from x toward y
  { material = "graphite_epoxy", thickness = 0.016, angle = 0.0 },
]
[flow]
yaw = 0.0                      # degrees, from x toward y
ca = 0.01                      # aerodynamic damping coefficient C_a
[model]                        # optional
basis = "aem:2"                # nm:N, aem:N, nm:MxF, aem:N@yaw,M@yaw,... (default aem:6)
[patches]                      # optional: piezo patch pairs (top + bottom) on whole elements
material = "pzt5a"             # or "mfc" (then fibre_angle = degrees from x toward y)
actuators = [ { i = [0, 1], j = [4, 7] } ]   # one entry per voltage channel: a rectangle of
sensors = [ [[3, 5], [3, 6]] ]               # elements (inclusive) or a list of [i, j]
embedded_depth = 0.002         # optional: layers embedded this far below each face (they
                               # replace host plies there); absent: bonded on the faces
[materials.my_alloy]           # optional: E, nu, rho (isotropic; G optional)
E = 10.0e6                     # or E1, E2, G12, nu12, rho (orthotropic)
nu = 0.33
rho = 2.5e-4
```
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._checks import check_finite, check_nonnegative, file_number
from .assembly import Panel
from .laminate import Laminate, Ply
from .materials import PRESETS, AbstractMaterial, Isotropic, Orthotropic, material
from .rom import parse_basis

#: Basis of a case file without a `[model]` table.
DEFAULT_BASIS = "aem:6"
#: Depth (in) of the composite presets' embedded patch layers below each face: 0, the layers
#: form the outer 0.009 in of each face in place of host material. Why: the paper gives the
#: patched composite as 30 × 24 × 0.048 in (the thickness is kept) and no cover ply, and
#: embedding anywhere deeper than 0.015 in does not fit two 0.009 in layers; 0 also gives the
#: largest moment arm. It is not fitted to the paper's λ_cr: with it (12 × 12, default layouts)
#: λ_cr is 289.1 with PZT5A (paper 243) and 232.2 with MFC (paper 275) at Λ = 0, 483.1 with MFC
#: at −60° (paper 480); at 0.007 in (on the outer/middle ply interface) 154.5 and 223.6; bonded
#: (+37 % thickness) 360.9 and 305.7; bare 248.5.
COMPOSITE_EMBEDDED_DEPTH = 0.0


def multi_yaw_basis(yaw_deg: float, span: bool = False) -> str:
    """The paper's 7-AEM basis for yawed flow (2 AEMs at Λ = 0 and 90°, 1 at 22.5, 45, 67.5°),
    on the side of `yaw_deg`'s sign (the paper's Λ is our −Λ, `composite-clamped-yaw`);
    with `span`, as the in-vacuo Ritz modes of the set's span (`span:…`, `rom.span_basis`)
    instead of the re-biorthonormalised AEMs."""
    s = "-" if float(yaw_deg) < 0 else ""
    return f"{'span' if span else 'aem'}:2@0,2@{s}90,1@{s}22.5,1@{s}45,1@{s}67.5"


def is_multi_yaw_basis(basis: str) -> bool:
    """Whether `basis` is `multi_yaw_basis` on either side, as AEMs or as their span."""
    return str(basis) in {multi_yaw_basis(side, span) for side in (1.0, -1.0)
                          for span in (False, True)}


#: The basis of the yawed preset (Λ = −60°): `multi_yaw_basis` at negative yaws, as its span.
#: Why not the re-biorthonormalised AEMs: their first modes barely change with yaw, and on the
#: preset's 12 × 12 mesh the set is refused as numerically dependent (condition of
#: Φ_Rᵀ M_b Φ_L 1.6e8 at Λ = −60°, 4.1e8 at 16 × 16; > `rom.MAX_BASIS_CONDITION`); the span
#: spans the same space with a Galerkin projection.
MULTI_YAW_BASIS = multi_yaw_basis(-60.0, span=True)


class Case(eqx.Module):
    """A named panel in a given flow: yaw angle `yaw` (degrees) and damping coefficient `ca`;
    `basis` the reduced-order basis its nonlinear studies use; `patch_depth` how the patches
    that studies lay on it are mounted (None: bonded on the faces; a depth (in): embedded that
    far below each face, `jaxflutter.piezo`)."""

    name: str = eqx.field(static=True)
    panel: Panel
    yaw: Float[Array, ""]
    ca: Float[Array, ""]
    basis: str = eqx.field(static=True)
    patches: str | None = eqx.field(static=True)
    patch_depth: float | None = eqx.field(static=True)

    def __init__(self, name: str, panel: Panel, yaw=0.0, ca=0.0, basis: str = DEFAULT_BASIS,
                 patches: dict | None = None, patch_depth: float | None = None):
        check_finite("flow.yaw", yaw)
        check_nonnegative("flow.ca", ca)
        self.name = name
        self.panel = panel
        self.yaw = jnp.asarray(yaw, dtype=float)
        self.ca = jnp.asarray(ca, dtype=float)
        self.basis = str(parse_basis(basis))
        if patches is not None:  # validated now, kept as JSON (a static, hashable field)
            from .piezo import layout_from_dict

            layout_from_dict(patches, panel.mesh, "pzt5a")
        self.patches = None if patches is None else json.dumps(patches, sort_keys=True)
        if patch_depth is not None:
            check_nonnegative("patches.embedded_depth", patch_depth)
            patch_depth = float(patch_depth)
        self.patch_depth = patch_depth

    def replace(self, *, mesh=None, yaw=None, ca=None, basis=None) -> Case:
        """A copy with another mesh, yaw, C_a or basis. A multi-yaw basis (`multi_yaw_basis`)
        follows a new yaw to its side (in its form, AEMs or span) unless `basis` is given."""
        panel = self.panel if mesh is None else self.panel.with_mesh(mesh)
        if basis is None and yaw is not None and is_multi_yaw_basis(self.basis):
            basis = multi_yaw_basis(float(yaw), span=str(self.basis).startswith("span:"))
        patches = None if self.patches is None else json.loads(self.patches)
        return Case(self.name, panel, self.yaw if yaw is None else yaw,
                    self.ca if ca is None else ca, self.basis if basis is None else basis,
                    patches, self.patch_depth)

    @property
    def mirror_symmetric(self) -> bool:
        """Whether panel and flow are unchanged by the reflection y → b − y: a mirror-symmetric
        panel (`Panel.mirror_symmetric`) in flow along ±x (sin Λ = 0). Placement and design
        then choose layouts symmetric about y = b/2."""
        return self.panel.mirror_symmetric and abs(math.sin(math.radians(float(self.yaw)))) < 1e-12

    def inputs(self) -> dict:
        """The case as plain data (what a result records as its inputs)."""
        p = self.panel
        return {
            "name": self.name, "a": float(p.a), "b": float(p.b), "boundary": p.boundary,
            "mesh": list(p.mesh),
            "plies": [{"material": ply.material.name, "thickness": float(ply.thickness),
                       "angle": float(ply.angle)} for ply in p.laminate.plies],
            "yaw": float(self.yaw), "ca": float(self.ca), "basis": self.basis,
        }


def _isotropic_ss() -> Case:
    lam = Laminate([Ply(material("aluminum"), 0.054, 0.0)])
    return Case("isotropic-ss", Panel(28.0, 28.0, lam, "simply_supported", (12, 12)), 0.0, 0.01,
                "aem:2")


def _composite(yaw: float, name: str, basis: str) -> Case:
    ge = material("graphite_epoxy")
    lam = Laminate([Ply(ge, 0.016, -40.0), Ply(ge, 0.016, 40.0), Ply(ge, 0.016, -40.0)])
    return Case(name, Panel(30.0, 24.0, lam, "clamped", (12, 12)), yaw, 0.01, basis,
                patch_depth=COMPOSITE_EMBEDDED_DEPTH)


CASES = {
    "isotropic-ss": _isotropic_ss,
    "composite-clamped": lambda: _composite(0.0, "composite-clamped", "aem:6"),
    "composite-clamped-yaw": lambda: _composite(-60.0, "composite-clamped-yaw", MULTI_YAW_BASIS),
}


_ISOTROPIC_KEYS = {"E", "nu", "rho", "G"}
_ORTHOTROPIC_KEYS = {"E1", "E2", "G12", "nu12", "rho"}


def _user_material(name: str, table: dict) -> AbstractMaterial:
    keys = set(table)
    where = f"materials.{name}"
    if keys <= _ISOTROPIC_KEYS and {"E", "nu", "rho"} <= keys:
        return Isotropic(where, **{k: file_number(f"{where}.{k}", v) for k, v in table.items()})
    if keys == _ORTHOTROPIC_KEYS:
        return Orthotropic(where, **{k: file_number(f"{where}.{k}", v) for k, v in table.items()})
    raise ValueError(
        f"{where}: give E, nu, rho (and optionally G) for an isotropic material or E1, E2, G12, "
        f"nu12, rho for an orthotropic one; got {sorted(keys)}")


def _check_keys(where: str, table: dict, allowed: set, required: set) -> None:
    if not isinstance(table, dict):
        raise ValueError(f"{where} must be a table")
    unknown = set(table) - allowed
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    missing = required - set(table)
    if missing:
        raise ValueError(f"{where}: missing key(s) {sorted(missing)}")


def case_from_dict(data: dict) -> Case:
    """A `Case` from the parsed contents of a case file."""
    _check_keys("case file", data, {"name", "panel", "flow", "materials", "model", "patches"},
                {"panel"})
    mats = {}
    if not isinstance(data.get("materials", {}), dict):
        raise ValueError("materials must be a table of [materials.NAME] tables")
    for mname, table in data.get("materials", {}).items():
        if not isinstance(table, dict):
            raise ValueError(f"materials.{mname} must be a table")
        mats[mname] = _user_material(mname, table)
    panel = data["panel"]
    _check_keys("panel", panel, {"a", "b", "boundary", "mesh", "plies"},
                {"a", "b", "boundary", "mesh", "plies"})
    plies = panel["plies"]
    if not isinstance(plies, list) or not plies:
        raise ValueError("panel.plies must be a non-empty list of plies")
    built = []
    for k, ply in enumerate(plies):
        where = f"panel.plies[{k}]"
        _check_keys(where, ply, {"material", "thickness", "angle"}, {"material", "thickness"})
        mname = ply["material"]
        if not isinstance(mname, str):
            raise ValueError(f"{where}.material must be a material name, got {mname!r}")
        if mname in mats:
            mat = mats[mname]
        elif mname in PRESETS:
            mat = material(mname)
        else:
            raise ValueError(
                f"{where}.material: unknown material {mname!r}; presets are {sorted(PRESETS)}"
                + (f", case-file materials are {sorted(mats)}" if mats else ""))
        thickness = file_number(f"{where}.thickness", ply["thickness"])
        if thickness <= 0:
            raise ValueError(f"{where}.thickness must be positive, got {thickness!r}")
        built.append(Ply(mat, thickness, file_number(f"{where}.angle", ply.get("angle", 0.0))))
    mesh = panel["mesh"]
    if not (isinstance(mesh, list) and len(mesh) == 2
            and all(isinstance(m, int) and not isinstance(m, bool) for m in mesh)):
        raise ValueError(f"panel.mesh must be two integers [nx, ny], got {mesh!r}")
    p = Panel(file_number("panel.a", panel["a"]), file_number("panel.b", panel["b"]),
              Laminate(built), panel["boundary"], tuple(mesh))
    flow = data.get("flow", {})
    _check_keys("flow", flow, {"yaw", "ca"}, set())
    model = data.get("model", {})
    _check_keys("model", model, {"basis"}, set())
    basis = model.get("basis", DEFAULT_BASIS)
    if not isinstance(basis, str):
        raise ValueError(f"model.basis must be a string such as \"aem:2\", got {basis!r}")
    patches = data.get("patches")
    if patches is not None and not isinstance(patches, dict):
        raise ValueError("patches must be a table (see jaxflutter.piezo.layout_from_dict)")
    # Studies that lay their own patches (placement) mount them as the case's are.
    depth = None if patches is None else patches.get("embedded_depth")
    depth = None if depth is None else file_number("patches.embedded_depth", depth)
    return Case(str(data.get("name", "case")), p, file_number("flow.yaw", flow.get("yaw", 0.0)),
                file_number("flow.ca", flow.get("ca", 0.0)), basis, patches, depth)


def load_case(name_or_path: str | Path) -> Case:
    """A preset by name (`CASES`) or a TOML case file by path."""
    key = str(name_or_path)
    if key in CASES:
        return CASES[key]()
    path = Path(key)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ValueError(f"case: no such case file {key!r}")
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
            raise ValueError(f"case: {key} is not valid TOML: {err}") from None
        return case_from_dict(data)
    raise ValueError(f"case: unknown case {key!r}; presets are {sorted(CASES)}, or give a "
                     f".toml case file")


def build_reduced_model(case: Case, basis: str | None = None, lam0: float | None = None):
    """Assemble `case` and project it on `basis` (default `case.basis`; `aem:N` at the case's
    yaw). Returns `(fe_model, reduced_model)`."""
    from .assembly import assemble
    from .rom import modal_basis, reduced_model

    model = assemble(case.panel)
    spec = parse_basis(case.basis if basis is None else basis)
    return model, reduced_model(model, modal_basis(model, spec, float(case.yaw), lam0))


def case_layout(case: Case, actuator: str = "pzt5a"):
    """The case file's `[patches]` layout if it has one (its `material`, else `actuator`),
    otherwise `default_layout(case, actuator)`."""
    if case.patches is not None:
        from .piezo import layout_from_dict

        return layout_from_dict(json.loads(case.patches), case.panel.mesh, actuator)
    return default_layout(case, actuator)


def default_layout(case: Case, actuator: str = "pzt5a"):
    """The documented default patch layout of a 12 × 12 preset (placement chooses others):
    patches at the leading edge and around the LCO's largest deflection at
    (0.75 a, 0.5 b), symmetric about y = b/2.

    - Actuator channel 0: elements i = 0, 1 (leading edge), j = 4…7; channel 1: i = 8, 9,
      j = 4…7 (16 actuator elements, two voltage channels).
    - Sensor channel 0: i = 3, j = 5, 6; channel 1: i = 10, 11, j = 5, 6 (6 elements) — 22 of
      144 elements (15.3 %) for `isotropic-ss`. The composite presets add j = 4 to both sensor
      groups (25 elements, 17.4 %).
    - `actuator`: "pzt5a" or "mfc" (fibres along x).
    - Mounted as `case.patch_depth` says: bonded on the faces of `isotropic-ss`, embedded
      in the composite presets at `COMPOSITE_EMBEDDED_DEPTH` below each face.
    """
    from .materials import material
    from .piezo import patch_layout

    if tuple(case.panel.mesh) != (12, 12):
        raise ValueError(f"layout: the default layout is defined on the 12 x 12 mesh, the case "
                         f"has {case.panel.mesh}; give a layout")
    if actuator not in ("pzt5a", "mfc"):
        raise ValueError(f"actuator must be 'pzt5a' or 'mfc', got {actuator!r}")
    actuators = [[(i, j) for i in (0, 1) for j in range(4, 8)],
                 [(i, j) for i in (8, 9) for j in range(4, 8)]]
    rows = (5, 6) if case.name == "isotropic-ss" else (4, 5, 6)
    sensors = [[(3, j) for j in rows], [(i, j) for i in (10, 11) for j in rows]]
    return patch_layout(case.panel.mesh, material(actuator), actuators, sensors,
                        embedded_depth=case.patch_depth)
