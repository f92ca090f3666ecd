"""Materials: isotropic, orthotropic lamina and piezoelectric, with the paper's Table A1 presets.

Units are whatever consistent system the user picks; the presets use in, lbf, s (psi for
moduli, lbf·s²/in⁴ for density, in/V for charge constants, V for voltages, in for thickness).

Sign convention: the lamina's principal axis 1 is the fibre direction; a ply angle θ turns axis 1
from the panel's x axis toward its y axis (counter-clockwise seen from +z, the side the panel's
top faces). The flow yaw angle Λ (see `jaxflutter.modes`) is measured the same way.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._checks import check_positive, check_range


class AbstractMaterial(eqx.Module):
    """A linear elastic material in plane stress, in its principal axes (1 = fibre)."""

    name: eqx.AbstractVar[str]
    rho: eqx.AbstractVar[Float[Array, ""]]

    def reduced_stiffness(self) -> Float[Array, "3 3"]:
        """Plane-stress reduced stiffness Q (principal axes), acting on (ε1, ε2, γ12)."""
        raise NotImplementedError


def _orthotropic_q(E1, E2, G12, nu12) -> Float[Array, "3 3"]:
    nu21 = nu12 * E2 / E1
    den = 1.0 - nu12 * nu21
    q11 = E1 / den
    q22 = E2 / den
    q12 = nu12 * E2 / den
    zero = jnp.zeros_like(q11)
    return jnp.array([[q11, q12, zero], [q12, q22, zero], [zero, zero, G12]])


class Isotropic(AbstractMaterial):
    """Isotropic material: Young's modulus `E`, Poisson's ratio `nu`, density `rho`.

    The shear modulus is `E / (2 (1 + nu))` unless `G` is given explicitly.
    """

    name: str = eqx.field(static=True)
    E: Float[Array, ""]
    nu: Float[Array, ""]
    rho: Float[Array, ""]
    G: Float[Array, ""]

    def __init__(self, name: str, E, nu, rho, G=None):
        check_positive(f"{name}.E", E)
        check_range(f"{name}.nu", nu, -1.0, 0.5)
        check_positive(f"{name}.rho", rho)
        self.name = name
        self.E = jnp.asarray(E, dtype=float)
        self.nu = jnp.asarray(nu, dtype=float)
        self.rho = jnp.asarray(rho, dtype=float)
        if G is None:
            self.G = self.E / (2.0 * (1.0 + self.nu))
        else:
            check_positive(f"{name}.G", G)
            self.G = jnp.asarray(G, dtype=float)

    def reduced_stiffness(self):
        return _orthotropic_q(self.E, self.E, self.G, self.nu)


class Orthotropic(AbstractMaterial):
    """Orthotropic lamina: moduli `E1` (fibre), `E2`, shear modulus `G12`, major Poisson's ratio
    `nu12` (ν21 = ν12 E2 / E1 follows), density `rho`."""

    name: str = eqx.field(static=True)
    E1: Float[Array, ""]
    E2: Float[Array, ""]
    G12: Float[Array, ""]
    nu12: Float[Array, ""]
    rho: Float[Array, ""]

    def __init__(self, name: str, E1, E2, G12, nu12, rho):
        for field, value in (("E1", E1), ("E2", E2), ("G12", G12), ("rho", rho)):
            check_positive(f"{name}.{field}", value)
        if all(isinstance(v, (int, float)) for v in (E1, E2, nu12)):
            # Positive definiteness of Q needs ν12² < E1/E2.
            check_range(f"{name}.nu12", nu12, -math.sqrt(E1 / E2), math.sqrt(E1 / E2))
        self.name = name
        self.E1 = jnp.asarray(E1, dtype=float)
        self.E2 = jnp.asarray(E2, dtype=float)
        self.G12 = jnp.asarray(G12, dtype=float)
        self.nu12 = jnp.asarray(nu12, dtype=float)
        self.rho = jnp.asarray(rho, dtype=float)

    def reduced_stiffness(self):
        return _orthotropic_q(self.E1, self.E2, self.G12, self.nu12)


class Piezoelectric(AbstractMaterial):
    """A piezoelectric layer: its elastic material plus charge constants and limits.

    **Arguments:**

    - `elastic`: the layer's `Isotropic` or `Orthotropic` elastic properties.
    - `d1`, `d2`: charge constants (in/V) for strain along principal axes 1 and 2 — d31 = d32 for
      a through-thickness field (PZT), d11 and d12 for a field along the fibres (MFC).
    - `field`: `"thickness"` (field through the thickness, E = V / h_p) or `"fibre"` (field
      along the fibres between interdigitated electrodes, E = V / electrode_spacing).
    - `v_max`: largest voltage magnitude the layer accepts (V).
    - `thickness`: layer thickness h_p.
    - `electrode_spacing`: interdigitated electrode pitch (only for `field="fibre"`).
    """

    elastic: Isotropic | Orthotropic
    d1: Float[Array, ""]
    d2: Float[Array, ""]
    v_max: Float[Array, ""]
    thickness: Float[Array, ""]
    electrode_spacing: Float[Array, ""]
    field: str = eqx.field(static=True)

    def __init__(self, elastic, d1, d2, v_max, thickness, field="thickness",
                 electrode_spacing=None):
        name = elastic.name
        if field not in ("thickness", "fibre"):
            raise ValueError(f"{name}.field must be 'thickness' or 'fibre', got {field!r}")
        check_positive(f"{name}.v_max", v_max)
        check_positive(f"{name}.thickness", thickness)
        if field == "fibre":
            if electrode_spacing is None:
                raise ValueError(f"{name}.electrode_spacing is required for field='fibre'")
            check_positive(f"{name}.electrode_spacing", electrode_spacing)
        else:
            electrode_spacing = thickness
        self.elastic = elastic
        self.d1 = jnp.asarray(d1, dtype=float)
        self.d2 = jnp.asarray(d2, dtype=float)
        self.v_max = jnp.asarray(v_max, dtype=float)
        self.thickness = jnp.asarray(thickness, dtype=float)
        self.electrode_spacing = jnp.asarray(electrode_spacing, dtype=float)
        self.field = field

    @property
    def name(self) -> str:
        return self.elastic.name

    @property
    def rho(self):
        return self.elastic.rho

    def reduced_stiffness(self):
        return self.elastic.reduced_stiffness()


# --- Table A1 presets (in, lbf, s) -------------------------------------------------------------

def aluminum() -> Isotropic:
    """Aluminium of Table A1: E = 10.5e6 psi, ν = 0.31, ρ = 2.588e-4 lbf·s²/in⁴.

    Table A1 also lists G = 3.38e6 psi, which is not E / 2(1 + ν) = 4.01e6 psi. An isotropic
    plate's shear modulus is fixed by E and ν, and the paper's own λ_cr = 512 for the simply
    supported square plate (which depends only on D = E h³ / 12(1 − ν²) and the isotropic
    stiffness pattern) implies the isotropic value, so the preset uses G = E / 2(1 + ν).
    """
    return Isotropic("aluminum", E=10.5e6, nu=0.31, rho=2.588e-4)


def graphite_epoxy() -> Orthotropic:
    """Graphite-epoxy of Table A1: E1 = 22.5e6, E2 = 1.17e6, G12 = 0.66e6 psi, ν12 = 0.22
    (ν21 = 0.011 follows), ρ = 1.458e-4 lbf·s²/in⁴."""
    return Orthotropic("graphite_epoxy", E1=22.5e6, E2=1.17e6, G12=0.66e6, nu12=0.22,
                       rho=1.458e-4)


def pzt5a() -> Piezoelectric:
    """PZT5A of Table A1: E = 9.0e6 psi, G = 3.43e6 psi (as tabulated), ν = 0.30,
    ρ = 7.10e-4, d31 = d32 = −7.51e-9 in/V, field through the thickness, V_max = 820 V,
    h_p = 0.009 in."""
    elastic = Isotropic("pzt5a", E=9.0e6, nu=0.30, rho=7.10e-4, G=3.43e6)
    return Piezoelectric(elastic, d1=-7.51e-9, d2=-7.51e-9, v_max=820.0, thickness=0.009)


#: Default MFC interdigitated-electrode pitch, in: 0.5 mm (0.0197 in), the pitch of the
#: common M-series MFC. The field per volt in an MFC is 1 / electrode_spacing, not 1 / h_p.
MFC_ELECTRODE_SPACING = 0.5 / 25.4


def mfc() -> Piezoelectric:
    """Macro-fiber composite of Table A1: E1 = 5.29e6, E2 = 1.10e6, G12 = 2.12e6 psi,
    ν12 = 0.25, ρ = 7.07e-4, d11 = 2.09e-8, d12 = −8.27e-9 in/V (field along the fibres),
    V_max = 2000 V, h_p = 0.009 in; electrode spacing `MFC_ELECTRODE_SPACING`."""
    elastic = Orthotropic("mfc", E1=5.29e6, E2=1.10e6, G12=2.12e6, nu12=0.25, rho=7.07e-4)
    return Piezoelectric(elastic, d1=2.09e-8, d2=-8.27e-9, v_max=2000.0, thickness=0.009,
                         field="fibre", electrode_spacing=MFC_ELECTRODE_SPACING)


PRESETS = {"aluminum": aluminum, "graphite_epoxy": graphite_epoxy, "pzt5a": pzt5a, "mfc": mfc}


def material(name: str) -> AbstractMaterial:
    """The preset material called `name` (one of `PRESETS`)."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise ValueError(
            f"material: unknown material {name!r}; presets are {sorted(PRESETS)}"
        ) from None
