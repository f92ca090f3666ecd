"""The panel, its mesh, scatter-add assembly and boundary conditions → `FEModel`.

Mesh: `nx × ny` equal rectangles on [0, a] × [0, b]; node (i, j) at (i a/nx, j b/ny) has number
n = j (nx + 1) + i, bending DOF 4n + (0: w, 1: w,x, 2: w,y, 3: w,xy) and in-plane DOF
2n + (0: u, 1: v). Element (i, j) has index j nx + i.

Boundary conditions (DESIGN.md):
- `simply_supported`: w = 0 on every edge, and the slope along the edge: w,y = 0 on x = 0, a and
  w,x = 0 on y = 0, b. w,xy stays free (the exact modes have w,xy ≠ 0 at the corners).
- `clamped`: w = w,x = w,y = w,xy = 0 on every edge.
In-plane: u = v = 0 on every edge (immovable) for both.
"""

from __future__ import annotations

import functools
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ._checks import check_positive
from .element import (
    DEFAULT_QUADRATURE_ORDER,
    ElementBasis,
    StiffnessIntegrals,
    aerodynamic_matrices,
    bending_shape_functions,
)
from .laminate import Laminate

BOUNDARY_CONDITIONS = ("simply_supported", "clamped")


class Panel(eqx.Module):
    """A rectangular panel: size `a` (along x, streamwise at zero yaw) × `b`, its laminate, its
    boundary condition and its finite-element mesh (`(nx, ny)` elements along x, y)."""

    a: Float[Array, ""]
    b: Float[Array, ""]
    laminate: Laminate
    boundary: str = eqx.field(static=True)
    mesh: tuple[int, int] = eqx.field(static=True)

    def __init__(self, a, b, laminate: Laminate, boundary: str = "simply_supported",
                 mesh=(12, 12)):
        check_positive("panel.a", a)
        check_positive("panel.b", b)
        if boundary not in BOUNDARY_CONDITIONS:
            raise ValueError(
                f"panel.boundary: unknown boundary condition {boundary!r}; "
                f"choose one of {list(BOUNDARY_CONDITIONS)}")
        try:
            nx, ny = (int(m) for m in mesh)
            ok = all(float(m) == int(m) for m in mesh)
        except (TypeError, ValueError):
            ok = False
        if not ok or nx < 1 or ny < 1:
            raise ValueError(
                f"panel.mesh must be two positive integers (elements along x, y), got {mesh!r}")
        if not isinstance(laminate, Laminate):
            raise ValueError("panel.laminate must be a jaxflutter.Laminate")
        self.a = jnp.asarray(a, dtype=float)
        self.b = jnp.asarray(b, dtype=float)
        self.laminate = laminate
        self.boundary = boundary
        self.mesh = (nx, ny)

    def with_mesh(self, mesh) -> Panel:
        return Panel(self.a, self.b, self.laminate, self.boundary, mesh)

    @property
    def mirror_symmetric(self) -> bool:
        """Whether the bare panel is unchanged by the reflection y → b − y: its laminate has no
        shear–extension or shear–bending coupling (A, B, D terms 16 and 26 vanish, relative to
        the diagonal), as the boundary condition and the uniform mesh always are."""
        for m in self.laminate.abd():
            m = np.asarray(m)
            scale = max(float(np.max(np.abs(np.diag(m)))), 1e-300)
            if np.max(np.abs(m[[0, 1, 2, 2], [2, 2, 0, 1]])) > 1e-10 * scale:
                return False
        return True


def node_number(i, j, nx):
    return j * (nx + 1) + i


def element_dofs(nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    """Global bending (nelem, 16) and in-plane (nelem, 8) DOF numbers of every element."""
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    i, j = i.ravel(), j.ravel()  # element index j*nx + i
    nodes = np.stack([node_number(i, j, nx), node_number(i + 1, j, nx),
                      node_number(i + 1, j + 1, nx), node_number(i, j + 1, nx)], axis=1)
    bending = (4 * nodes[:, :, None] + np.arange(4)).reshape(-1, 16)
    inplane = (2 * nodes[:, :, None] + np.arange(2)).reshape(-1, 8)
    return bending, inplane


def free_dofs(nx: int, ny: int, boundary: str) -> tuple[np.ndarray, np.ndarray]:
    """Unconstrained bending and in-plane DOF numbers (sorted)."""
    i, j = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), indexing="xy")
    i, j = i.ravel(), j.ravel()
    on_x_edge = (i == 0) | (i == nx)  # edges x = 0, a
    on_y_edge = (j == 0) | (j == ny)  # edges y = 0, b
    edge = on_x_edge | on_y_edge
    fixed = np.zeros((i.size, 4), dtype=bool)
    if boundary == "simply_supported":
        fixed[:, 0] = edge
        fixed[:, 1] = on_y_edge  # w,x along y = 0, b
        fixed[:, 2] = on_x_edge  # w,y along x = 0, a
    elif boundary == "clamped":
        fixed[:, :] = edge[:, None]
    else:
        raise ValueError(f"boundary: unknown boundary condition {boundary!r}")
    free_b = np.flatnonzero(~fixed.ravel())
    free_m = np.flatnonzero(~np.repeat(edge, 2))
    return free_b, free_m


class FEModel(eqx.Module):
    """The assembled, constrained linear FE model of a panel: its element matrices, numbering and
    normalisation, and what the nonlinear terms need.

    Element matrices (local DOF order, `jaxflutter.element`): `element_mass` ∫ ρh Nᵀ N,
    `element_bending` ∫ Bkᵀ D Bk (nelem, 16, 16); `element_membrane` ∫ Bmᵀ A Bm (nelem, 8, 8);
    `element_coupling` ∫ Bkᵀ B Bm (nelem, 16, 8). The aerodynamic element matrices depend on the
    geometry alone (`aerodynamic_matrices(basis)`).

    The global matrices on the free DOF (`free_bending`, `free_inplane` index the full
    numbering) are never stored. `jaxflutter.sparse.sparse_matrices` gives them sparse (what the
    eigen-solves use); `project` gives Galerkin projections Φ_Lᵀ X Φ_R from the element matrices
    (differentiable, what reduced models use); the properties `mass` M_b, `bending` K_b, `ax`
    A_x, `ay` A_y, `damping` G (nb × nb), `membrane` K_m (nm × nm) and `coupling` K_bm (nb × nm)
    assemble them dense — the reference for small meshes, O(nb²) memory. The aerodynamic
    matrices are the raw integrals ∫ Nᵀ N,x, ∫ Nᵀ N,y, ∫ Nᵀ N; `jaxflutter.aerodynamics` scales
    them by λ D110/a³ and g_a D110/(ω0 a⁴).

    Normalisation (`d110`, `rho_h`, `h`, `a`) always belongs to the bare host panel.
    """

    element_mass: Float[Array, "nelem 16 16"]
    element_bending: Float[Array, "nelem 16 16"]
    element_membrane: Float[Array, "nelem 8 8"]
    element_coupling: Float[Array, "nelem 16 8"]
    free_bending: Int[Array, " nb"]
    free_inplane: Int[Array, " nm"]
    element_bending_dofs: Int[Array, "nelem 16"]
    element_inplane_dofs: Int[Array, "nelem 8"]
    element_abd: Float[Array, "nelem 6 6"]
    element_mass_per_area: Float[Array, " nelem"]
    basis: ElementBasis
    a: Float[Array, ""]
    b: Float[Array, ""]
    d110: Float[Array, ""]
    rho_h: Float[Array, ""]
    h: Float[Array, ""]
    mesh: tuple[int, int] = eqx.field(static=True)
    boundary: str = eqx.field(static=True)

    @property
    def omega0(self) -> Float[Array, ""]:
        """Reference frequency ω0 = √(D110 / (ρh a⁴)), rad/s."""
        return jnp.sqrt(self.d110 / (self.rho_h * self.a**4))

    @property
    def n_bending(self) -> int:
        return self.free_bending.shape[0]

    @property
    def n_inplane(self) -> int:
        return self.free_inplane.shape[0]

    @property
    def n_full_bending(self) -> int:
        nx, ny = self.mesh
        return 4 * (nx + 1) * (ny + 1)

    @property
    def element_free_dofs(self) -> tuple[np.ndarray, np.ndarray]:
        """Element DOF in the free numbering, (nelem, 16) bending and (nelem, 8) in-plane, −1
        where constrained (from the mesh and boundary alone: constants even under jit)."""
        return _element_free_dofs(*self.mesh, self.boundary)

    def _bending_family(self, element_mats) -> Float[Array, "nb nb"]:
        rows = jnp.asarray(self.element_free_dofs[0])
        mats = jnp.broadcast_to(element_mats, (rows.shape[0],) + element_mats.shape[-2:])
        return _scatter(mats, rows, rows, self.n_bending, self.n_bending)

    @property
    def mass(self) -> Float[Array, "nb nb"]:
        return self._bending_family(self.element_mass)

    @property
    def bending(self) -> Float[Array, "nb nb"]:
        return self._bending_family(self.element_bending)

    @property
    def ax(self) -> Float[Array, "nb nb"]:
        return self._bending_family(aerodynamic_matrices(self.basis).ax)

    @property
    def ay(self) -> Float[Array, "nb nb"]:
        return self._bending_family(aerodynamic_matrices(self.basis).ay)

    @property
    def damping(self) -> Float[Array, "nb nb"]:
        return self._bending_family(aerodynamic_matrices(self.basis).damping)

    @property
    def membrane(self) -> Float[Array, "nm nm"]:
        rows = jnp.asarray(self.element_free_dofs[1])
        return _scatter(self.element_membrane, rows, rows, self.n_inplane, self.n_inplane)

    @property
    def coupling(self) -> Float[Array, "nb nm"]:
        b, m = (jnp.asarray(d) for d in self.element_free_dofs)
        return _scatter(self.element_coupling, b, m, self.n_bending, self.n_inplane)

    @property
    def linear_stiffness(self) -> Float[Array, "nb nb"]:
        """Bending stiffness with the in-plane DOF condensed (in-plane inertia neglected):
        K_b − K_bm K_m⁻¹ K_mb; equal to K_b when B = 0. Dense (see the class docstring)."""
        return self.bending - self.coupling @ jnp.linalg.solve(self.membrane, self.coupling.T)

    @property
    def coupled(self) -> bool:
        """Whether K_bm may be non-zero: True under a trace; else whether any element's B is
        above round-off relative to D."""
        try:
            abd = np.abs(np.asarray(self.element_abd))
        except jax.errors.TracerArrayConversionError:
            return True
        return bool(abd[:, :3, 3:].max() > 1e-12 * max(abd[:, 3:, 3:].max(), 1e-300))

    def project(self, name: str, left: Float[Array, "nb n"], right: Float[Array, "nb m"]
                ) -> Float[Array, "n m"]:
        """Φ_Lᵀ X Φ_R (n, m) for X = `name` ("mass", "linear_stiffness", "ax", "ay",
        "damping"), summed element by element (differentiable; no nb × nb matrix). The
        condensed stiffness subtracts (K_mb Φ_L)ᵀ K_m⁻¹ (K_mb Φ_R) when the laminate is
        coupled, with a dense K_m solve."""
        bdofs, mdofs = self.element_free_dofs
        lft, rgt = _element_rows(left, bdofs), _element_rows(right, bdofs)
        if name == "linear_stiffness":
            out = jnp.einsum("ein,eij,ejm->nm", lft, self.element_bending, rgt)
            if not self.coupled:
                return out
            kml = _gather_add(jnp.einsum("eji,ejn->ein", self.element_coupling, lft), mdofs,
                              self.n_inplane)
            kmr = _gather_add(jnp.einsum("eji,ejn->ein", self.element_coupling, rgt), mdofs,
                              self.n_inplane)
            return out - kml.T @ jnp.linalg.solve(self.membrane, kmr)
        if name == "mass":
            mats = self.element_mass
        elif name in ("ax", "ay", "damping"):
            mats = getattr(aerodynamic_matrices(self.basis), name)
            return jnp.einsum("ein,ij,ejm->nm", lft, mats, rgt)
        else:
            raise ValueError(f"project: unknown matrix {name!r}")
        return jnp.einsum("ein,eij,ejm->nm", lft, mats, rgt)

    def expand_bending(self, w_free: Float[Array, "nb ..."]) -> Float[Array, "nfull ..."]:
        """Free bending DOF → full numbering (zeros on constrained DOF)."""
        full = jnp.zeros((self.n_full_bending,) + w_free.shape[1:], dtype=w_free.dtype)
        return full.at[self.free_bending].set(w_free)


def _element_rows(vectors, dofs):
    """(nb, n) free-DOF vectors → (nelem, d, n) element rows (zeros where constrained)."""
    padded = jnp.concatenate([vectors, jnp.zeros((1,) + vectors.shape[1:], vectors.dtype)])
    return padded[jnp.where(jnp.asarray(dofs) < 0, vectors.shape[0], jnp.asarray(dofs))]


def _gather_add(element_rows, dofs, size):
    """Σ_e of (nelem, d, n) element rows into (size, n) at the free numbering `dofs`."""
    idx = jnp.where(jnp.asarray(dofs) < 0, size, jnp.asarray(dofs))
    out = jnp.zeros((size + 1,) + element_rows.shape[2:], element_rows.dtype)
    return out.at[idx].add(element_rows)[:size]


@functools.lru_cache(maxsize=32)
def _element_free_dofs(nx: int, ny: int, boundary: str) -> tuple[np.ndarray, np.ndarray]:
    bdofs, mdofs = element_dofs(nx, ny)
    free_b, free_m = free_dofs(nx, ny, boundary)
    nnodes = (nx + 1) * (ny + 1)
    return (_free_numbering(bdofs, free_b, 4 * nnodes), _free_numbering(mdofs, free_m, 2 * nnodes))


def _scatter(element_mats, rows, cols, size_r, size_c):
    """Σ_e over `element_mats` (nelem, r, c, ...) into (size_r, size_c, ...) at the free
    numbering `rows`, `cols` (nelem, r) and (nelem, c); constrained DOF carry index −1 and are
    dropped, so the full matrix is never formed."""
    rows = jnp.where(rows < 0, size_r, rows)
    cols = jnp.where(cols < 0, size_c, cols)
    out = jnp.zeros((size_r, size_c) + element_mats.shape[3:], dtype=element_mats.dtype)
    return out.at[rows[:, :, None], cols[:, None, :]].add(element_mats, mode="drop")


def _free_numbering(dofs: np.ndarray, free: np.ndarray, size: int) -> np.ndarray:
    """Element DOF `dofs` renumbered among the `free` ones (−1 where constrained)."""
    index = np.full(size, -1)
    index[free] = np.arange(free.size)
    return index[dofs]


#: Bytes per element the model holds: its mass, bending, membrane and coupling matrices
#: (16², 16², 8², 16 × 8 float64), times 2 for the assembly pass's intermediates (measured:
#: peak RSS grew 437 MB for 40,000 elements, 225 MB of element matrices).
BYTES_PER_ELEMENT = 2 * 8 * (2 * 16**2 + 8**2 + 16 * 8)


def _physical_memory() -> int | None:
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):
        return None


def check_element_matrices(model: FEModel) -> None:
    """Each element's mass and bending stiffness matrix symmetric positive semi-definite (up to
    round-off): an indefinite one (a negative density or stiffness, an edited model) would
    make the eigen-solves return NaN frequencies or meaningless modes. Concrete models only."""
    for name in ("element_mass", "element_bending"):
        mats = getattr(model, name)
        if isinstance(mats, jax.core.Tracer):
            continue
        mats = np.asarray(mats)
        low = np.linalg.eigvalsh(0.5 * (mats + mats.swapaxes(-1, -2)))
        bad = np.flatnonzero(~(low[:, 0] >= -1e-10 * np.abs(low[:, -1])))
        if bad.size:
            raise ValueError(f"model.{name}: element {int(bad[0])} is not positive "
                             f"semi-definite (lowest eigenvalue {low[bad[0], 0]:.3g}): a "
                             "negative density or stiffness?")


def check_mesh_fits(nx: int, ny: int) -> None:
    """One clear error for a mesh whose model cannot fit in this machine's memory (instead of
    an allocation failure deep in NumPy or a machine that swaps for hours)."""
    need, have = nx * ny * BYTES_PER_ELEMENT, _physical_memory()
    if have is not None and need > have:
        raise ValueError(f"mesh: {nx} x {ny} elements need about {need / 2**30:,.0f} GiB for "
                         f"the FE model; this machine has {have / 2**30:,.0f} GiB")


def assemble(panel: Panel, *, quadrature_order: int = DEFAULT_QUADRATURE_ORDER,
             element_abd: Float[Array, "nelem 6 6"] | None = None,
             element_mass_per_area: Float[Array, " nelem"] | None = None) -> FEModel:
    """Assemble the panel's constrained linear FE matrices.

    **Arguments:**

    - `panel`: geometry, laminate, boundary condition and mesh.
    - `quadrature_order`: Gauss points per direction (default 7, exact for the nonlinear
      energy).
    - `element_abd`, `element_mass_per_area`: per-element laminate stiffness and mass per area
      overriding the panel's laminate (for patches); the normalisation stays the bare panel's.

    **Returns:** an `FEModel`.
    """
    nx, ny = panel.mesh
    nelem = nx * ny
    check_mesh_fits(nx, ny)
    for name, value, shape in (("element_abd", element_abd, (nelem, 6, 6)),
                               ("element_mass_per_area", element_mass_per_area, (nelem,))):
        if value is not None and jnp.shape(value) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {jnp.shape(value)}")
    lam = panel.laminate
    basis = ElementBasis(panel.a / nx, panel.b / ny, quadrature_order)
    bdofs, mdofs = element_dofs(nx, ny)
    free_b, free_m = free_dofs(nx, ny, panel.boundary)
    element_abd, element_mass_per_area, mats = _assemble(
        panel, basis, element_abd, element_mass_per_area)
    # Geometry and numbering stay outside the compiled pass: concrete even under an outer jit.
    return FEModel(
        mats.mass, mats.bending, mats.membrane, mats.coupling,
        free_bending=jnp.asarray(free_b), free_inplane=jnp.asarray(free_m),
        element_bending_dofs=jnp.asarray(bdofs), element_inplane_dofs=jnp.asarray(mdofs),
        element_abd=element_abd, element_mass_per_area=element_mass_per_area,
        basis=basis, a=panel.a, b=panel.b, d110=lam.d110, rho_h=lam.mass_per_area,
        h=lam.thickness, mesh=(nx, ny), boundary=panel.boundary)


@eqx.filter_jit
def _assemble(panel: Panel, basis: ElementBasis, element_abd, element_rho_h):
    """The per-element laminate data and element matrices, in one compiled pass."""
    nx, ny = panel.mesh
    nelem = nx * ny
    lam = panel.laminate
    if element_abd is None:
        element_abd = jnp.broadcast_to(lam.abd_matrix(), (nelem, 6, 6))
    if element_rho_h is None:
        element_rho_h = jnp.broadcast_to(lam.mass_per_area, (nelem,))
    element_abd = jnp.asarray(element_abd, dtype=float)
    element_rho_h = jnp.asarray(element_rho_h, dtype=float)
    return (element_abd, element_rho_h,
            StiffnessIntegrals(basis).matrices(element_abd, element_rho_h))


def deflection_matrix(model: FEModel, points) -> Float[Array, "p nb"]:
    """The rows that map the free bending DOF to the deflection w at `points`.

    **Arguments:** `points` (p, 2): panel coordinates (x, y) inside [0, a] × [0, b].
    **Returns:** (p, nb), so that `deflection_matrix(model, pts) @ w_b` is w at the points.
    """
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    a, b = float(model.a), float(model.b)
    if pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
        raise ValueError(f"points must be finite (x, y) pairs, got shape {pts.shape}")
    tol = 1e-12 * max(a, b)
    if np.any(pts < -tol) or np.any(pts[:, 0] > a + tol) or np.any(pts[:, 1] > b + tol):
        raise ValueError(f"points must lie on the panel [0, {a:g}] x [0, {b:g}]")
    nx, ny = model.mesh
    ae, be = a / nx, b / ny
    i = np.clip(np.floor(pts[:, 0] / ae).astype(int), 0, nx - 1)
    j = np.clip(np.floor(pts[:, 1] / be).astype(int), 0, ny - 1)
    local = pts - np.stack([i * ae, j * be], axis=1)
    dofs = element_dofs(nx, ny)[0][j * nx + i]  # (p, 16); from the mesh: static under jit
    return _deflection_rows(local, ae, be, dofs, model.free_bending, model.n_full_bending)


@eqx.filter_jit  # one compiled pass: eagerly, every op compiles anew for each point count
def _deflection_rows(local, ae, be, dofs, free, n_full: int):
    shapes = jax.vmap(bending_shape_functions, in_axes=(0, 0, None, None))(
        local[:, 0], local[:, 1], ae, be)
    rows = jnp.zeros((local.shape[0], n_full), dtype=shapes.dtype)
    rows = rows.at[jnp.arange(local.shape[0])[:, None], dofs].add(shapes)
    return rows[:, free]


def panel_grid(model: FEModel, per_element: int = 4) -> np.ndarray:
    """Points of a uniform grid with `per_element` intervals per element side, (p, 2)."""
    nx, ny = model.mesh
    x = np.linspace(0.0, float(model.a), per_element * nx + 1)
    y = np.linspace(0.0, float(model.b), per_element * ny + 1)
    gx, gy = np.meshgrid(x, y, indexing="xy")
    return np.stack([gx.ravel(), gy.ravel()], axis=1)
