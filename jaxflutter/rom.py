"""Modal bases (natural and aeroelastic modes) and the reduced-order model in modal coordinates
(paper section II.B, eqs. 14–23).

**Bases.** Every `ModalBasis` has right vectors Φ_R (columns scaled so that their largest
w-component is +1) and left vectors Φ_L with Φ_Lᵀ M_b Φ_R = I.

- Natural modes (NMs): K_b φ = ω² M_b φ; Φ_L = Φ_R (Φ_Rᵀ M_b Φ_R)⁻¹ (a Galerkin projection).
- Aeroelastic modes (AEMs) at λ0: (K_b + λ0 (D110/a³) A_a) φ = ω² M_b φ (right) and
  (K_b + λ0 (D110/a³) A_a)ᵀ ψ = ω² M_b ψ (left), biorthonormalised. The default
  λ0 = 0.9 × `lambda_coalescence` at the basis's yaw angle (DESIGN.md).
- A multi-yaw AEM basis joins the sets of several yaw angles (each with its own λ0) and is
  re-biorthonormalised, Φ_L ← Φ_L (Φ_Rᵀ M_bᵀ Φ_L)⁻¹; the condition number of that matrix is
  kept (`ModalBasis.condition`) and a basis whose vectors are numerically dependent is an error.
- A span basis (`span_basis`) keeps the space of such sets instead, dependent or not: the
  in-vacuo Ritz modes of their union, with the dependent directions dropped.

K_b is `FEModel.linear_stiffness` (in-plane DOF condensed). Bases are computed host-side (SciPy)
and then held fixed: in design gradients they act as a Ritz basis, and gradients flow through
the projected matrices.

**Basis specifications** (strings, as on the command line): `nm:N` (the N lowest NMs),
`aem:N` (the N lowest AEMs at the case's yaw), `aem:N@Λ1,M@Λ2,…` (multi-yaw; Λ in degrees),
`span:N@Λ1,M@Λ2,…` (the span basis of those AEM sets),
and `nm:MxF` / `aem:MxF` — the M lowest modes of each of the y-half-wave families n = 1…F
(dominant half-wave number n in a sine series of w along y), or of the listed families with
`nm:Mx1,3,5`: the paper's "six NMs" of the square plate are `nm:6x1`, the (m, 1) modes
m = 1…6; `nm:8x1,3,5` adds the n = 3, 5 families that a converged reference at Λ = 0 needs
(the even families are not excited by a symmetric flow and start).

**The reduced model** (`ReducedModel`) is written in τ = ω0 t and q̂ = q / h (W_b = h Φ_R q̂):

    q̂'' + √(λ C_a) D q̂' + (K + λ (A_x cos Λ + A_y sin Λ)) q̂ + Q(q̂, q̂) + C(q̂, q̂, q̂) = 0,

all matrices premultiplied by M̄⁻¹ (M̄ = Φ_Lᵀ M_b Φ_R) and divided by ω0² (by ω0 for D), so
every coefficient is dimensionless; Q (only when B ≠ 0) and C are the exact Taylor coefficients
of the projected condensed von Kármán force (`jaxflutter.nonlinear.modal_stiffness`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
from jaxtyping import Array, Bool, Float

from . import flutter, sparse
from ._checks import check_finite, check_finite_arrays, check_nonnegative, check_positive
from .aerodynamics import aerodynamic_influence
from .assembly import FEModel, deflection_matrix, panel_grid
from .nonlinear import modal_stiffness

#: Fraction of the undamped coalescence used for λ0 by default (DESIGN.md; paper: within 10 %).
DEFAULT_LAMBDA0_FRACTION = 0.9
#: Largest condition number of Φ_Rᵀ M_b Φ_L accepted for a (re-)biorthonormalised basis.
MAX_BASIS_CONDITION = 1e8
#: Relative imaginary part of an AEM frequency² above which λ0 counts as past a coalescence.
_COMPLEX_TOL = 1e-7
#: Relative frequency gap below which natural modes count as degenerate.
_DEGENERATE_TOL = 1e-6


class ModalBasis(eqx.Module):
    """A modal basis on the free bending DOF.

    `right`, `left` (nb, n): Φ_R (largest w-component of each column = +1) and Φ_L with
    Φ_Lᵀ M_b Φ_R = I. `frequencies_rad_s` (n,): ω of each mode at its λ0 (in vacuo for NMs).
    `lam0` (n,): the λ0 of each mode (0 for NMs); `yaw` (n,): the yaw angle (degrees) each mode
    was computed at. `kind` is "nm", "aem", "mixed" (`combine_bases`) or "span" (`span_basis`);
    `condition` () the condition number of the biorthonormalisation, an array (data, like the
    vectors: bases of other layouts or panels share one compiled model).
    """

    right: Float[Array, "nb n"]
    left: Float[Array, "nb n"]
    frequencies_rad_s: Float[Array, " n"]
    lam0: Float[Array, " n"]
    yaw: Float[Array, " n"]
    kind: str = eqx.field(static=True)
    condition: Float[Array, ""] = eqx.field(converter=jnp.asarray)

    @property
    def size(self) -> int:
        return self.right.shape[1]


# --- helpers (NumPy, host side) -----------------------------------------------------------------

def _w_rows(model: FEModel) -> np.ndarray:
    """Positions of the w DOF (not the slopes) among the free bending DOF."""
    return np.flatnonzero(np.asarray(model.free_bending) % 4 == 0)


def _scale_max_w(model: FEModel, right: np.ndarray) -> np.ndarray:
    w = right[_w_rows(model)]
    peak = w[np.argmax(np.abs(w), axis=0), np.arange(right.shape[1])]
    return right / peak


def _biorthonormal_left(mass: np.ndarray, right: np.ndarray, left: np.ndarray):
    """Φ_L (Φ_Rᵀ M_bᵀ Φ_L)⁻¹ and the condition number of the matrix inverted."""
    s = right.T @ mass.T @ left
    cond = float(np.linalg.cond(s))
    if not np.isfinite(cond) or cond > MAX_BASIS_CONDITION:
        raise ValueError(
            f"basis: the modes are numerically dependent (condition number {cond:.3g} of "
            f"Φ_Rᵀ M_b Φ_L > {MAX_BASIS_CONDITION:g}); use fewer modes or other yaw angles")
    return left @ np.linalg.inv(s), cond


def _nodal_w(model: FEModel, vectors: np.ndarray) -> np.ndarray:
    """w of each column at the nodes, shape (n, ny+1, nx+1)."""
    nx, ny = model.mesh
    full = np.zeros((model.n_full_bending, vectors.shape[1]))
    full[np.asarray(model.free_bending)] = vectors
    return full[0::4].T.reshape(-1, ny + 1, nx + 1)


def _sine_coefficients(model: FEModel, vectors: np.ndarray) -> np.ndarray:
    """Sine-series coefficients c[k, m−1, n−1] of w on the nodes for each column k."""
    nx, ny = model.mesh
    w = _nodal_w(model, np.asarray(vectors))
    x = np.linspace(0.0, 1.0, nx + 1)
    y = np.linspace(0.0, 1.0, ny + 1)
    sx = np.sin(np.pi * np.arange(1, nx + 1)[:, None] * x[None, :])  # (m, i)
    sy = np.sin(np.pi * np.arange(1, ny + 1)[:, None] * y[None, :])  # (n, j)
    return np.einsum("kji,mi,nj->kmn", w, sx, sy)


def half_wave_numbers(model: FEModel, vectors) -> np.ndarray:
    """(m, n): the dominant half-wave numbers along x and y of each column of `vectors`
    (nb, k), from a sine series of w on the nodes. Shape (k, 2)."""
    c = _sine_coefficients(model, vectors)
    flat = np.abs(c).reshape(c.shape[0], -1).argmax(axis=1)
    m, n = np.unravel_index(flat, c.shape[1:])
    return np.stack([m + 1, n + 1], axis=1)


def _purify_degenerate(mass, model: FEModel, omega2: np.ndarray, shapes: np.ndarray
                       ) -> np.ndarray:
    """Rotate every degenerate cluster of natural modes (e.g. (2,1)/(1,2) of a square) onto
    vectors of one half-wave family each; eigh returns an arbitrary mix of them. `mass` M_b
    (sparse or dense)."""
    out = shapes.copy()
    k = 0
    while k < len(omega2):
        end = k + 1
        while end < len(omega2) and omega2[end] - omega2[k] <= _DEGENERATE_TOL * omega2[k]:
            end += 1
        if end - k > 1:
            v = shapes[:, k:end]
            c = _sine_coefficients(model, v).reshape(end - k, -1)
            strongest = np.argsort(-np.sum(c**2, axis=0))[: end - k]
            v = v @ np.linalg.inv(c[:, strongest].T)  # each column one (m, n)
            # Löwdin M-orthonormalisation keeps the columns as close to pure as possible.
            g = v.T @ mass @ v
            e, u = np.linalg.eigh(g)
            out[:, k:end] = v @ (u / np.sqrt(e)) @ u.T
        k = end
    return out


def _select_families(model: FEModel, vectors: np.ndarray, per_family: int,
                     families: tuple[int, ...], what: str) -> np.ndarray:
    """Indices (ascending frequency) of the `per_family` lowest columns of each of the
    y-half-wave families `families`."""
    n = half_wave_numbers(model, vectors)[:, 1]
    chosen = []
    for fam in families:
        idx = np.flatnonzero(n == fam)[:per_family]
        if idx.size < per_family:
            raise ValueError(f"basis: only {idx.size} {what} of y-half-wave family {fam} among "
                             f"the {vectors.shape[1]} computed; use a finer mesh or fewer modes")
        chosen.extend(idx.tolist())
    return np.sort(np.asarray(chosen))


# --- bases --------------------------------------------------------------------------------------

def _families(families) -> tuple[int, ...] | None:
    """`None`, F (→ 1…F) or a sequence of y-half-wave family numbers → a tuple."""
    if families is None:
        return None
    fams = tuple(range(1, int(families) + 1)) if np.ndim(families) == 0 else tuple(
        int(f) for f in families)
    if not fams or min(fams) < 1 or len(set(fams)) != len(fams):
        raise ValueError(f"basis: families must be distinct positive integers, got {families!r}")
    return fams


def _lowest_count(model: FEModel, needed: int, families) -> int:
    """How many of the lowest modes to compute first: a margin past `needed` (a degenerate
    pair must not be cut), more when families are picked from them (doubled on a shortfall)."""
    want = needed * (3 if families else 1) + sparse.MODE_MARGIN
    return min(want, model.n_bending)


def _fewer_than_all(model: FEModel, k: int) -> bool:
    """Whether `k` eigenpairs can come from a shift-invert solve (ARPACK needs k < n − 1);
    otherwise the mesh is small enough for a dense solve of every mode."""
    return k < model.n_bending - 1


def natural_mode_basis(model: FEModel, n_modes: int, families=None) -> ModalBasis:
    """The `n_modes` lowest in-vacuo modes (`families=None`), or the `n_modes` lowest of each
    y-half-wave family: `families` = F for 1…F, or a sequence such as (1, 3, 5). Sparse
    shift-invert solves (`jaxflutter.sparse`) for the lowest modes only."""
    families = _families(families)
    _check_count(model, n_modes * (len(families) if families else 1))
    matrices = sparse.sparse_matrices(model)
    k = _lowest_count(model, n_modes * (len(families) if families else 1), families)
    while True:
        if _fewer_than_all(model, k):
            omega2, shapes = sparse.natural_modes(matrices, k)
        else:
            omega2, shapes = scipy.linalg.eigh(np.asarray(model.linear_stiffness),
                                               np.asarray(model.mass))
        shapes = _purify_degenerate(matrices.mass, model, omega2, shapes)
        try:
            if families is None:
                idx = np.arange(n_modes)
            else:
                idx = _select_families(model, shapes, n_modes, families, "natural modes")
            break
        except ValueError:
            if k >= model.n_bending:
                raise
            k = min(2 * k, model.n_bending)
    right = _scale_max_w(model, shapes[:, idx])
    left, cond = _biorthonormal_left(matrices.mass, right, right)
    return ModalBasis(jnp.asarray(right), jnp.asarray(left),
                      jnp.sqrt(jnp.clip(jnp.asarray(omega2[idx]), 0.0)),
                      jnp.zeros(idx.size), jnp.zeros(idx.size), "nm", cond)


def aeroelastic_modes(model: FEModel, n_modes: int, yaw_deg: float = 0.0,
                      lam0: float | None = None, *, families: int | None = None,
                      lambda_coalescence: float | None = None) -> ModalBasis:
    """The `n_modes` lowest aeroelastic modes at λ0 and yaw `yaw_deg` (degrees), biorthonormal.

    **Arguments:**

    - `n_modes`: modes kept (per y-half-wave family when `families`, F or a sequence of
      family numbers, is given).
    - `lam0`: the λ0 of eq. 15; default 0.9 × `lambda_coalescence`. Must lie in
      [0, `lambda_coalescence`).
    - `lambda_coalescence`: the undamped coalescence at `yaw_deg` if already known
      (`jaxflutter.flutter.lambda_coalescence`); computed when `None`.
    """
    check_finite("yaw", yaw_deg)
    families = _families(families)
    _check_count(model, n_modes * (len(families) if families else 1))
    if lambda_coalescence is None:
        lambda_coalescence = flutter.lambda_coalescence(model, float(yaw_deg))
    if lam0 is None:
        lam0 = DEFAULT_LAMBDA0_FRACTION * lambda_coalescence
    check_nonnegative("lam0", lam0)
    if lam0 >= lambda_coalescence:
        raise ValueError(f"lam0 = {lam0:g} must lie below the undamped coalescence "
                         f"lambda_coalescence = {lambda_coalescence:.6g} at yaw {yaw_deg:g} deg")
    matrices = sparse.sparse_matrices(model)
    k = _lowest_count(model, n_modes * (len(families) if families else 1), families)
    while True:
        if _fewer_than_all(model, k):
            mu, vr, vl = sparse.undamped_modes(matrices, float(lam0), float(yaw_deg), k,
                                               left=True)
        else:
            stiff = np.asarray(model.linear_stiffness + lam0 * model.d110 / model.a**3
                               * aerodynamic_influence(model, yaw_deg))
            mu, vl, vr = scipy.linalg.eig(stiff, np.asarray(model.mass), left=True, right=True)
            order = np.argsort(mu.real)
            mu, vl, vr = mu[order], vl[:, order], vr[:, order]
        count = n_modes if families is None else vr.shape[1]
        if np.any(np.abs(mu[:count].imag) > _COMPLEX_TOL * np.abs(mu[:count])):
            raise ValueError(f"lam0 = {lam0:g}: the aeroelastic frequencies are complex (at or "
                             f"above a coalescence); choose a smaller lam0")
        if families is None:
            break
        try:
            idx = _select_families(model, _real_vectors(vr), n_modes, families,
                                   "aeroelastic modes")
            break
        except ValueError:
            if k >= model.n_bending:
                raise
            k = min(2 * k, model.n_bending)

    vr, vl = _real_vectors(vr), _real_vectors(vl)
    if families is None:
        idx = np.arange(n_modes)
    right = _scale_max_w(model, vr[:, idx])
    left, cond = _biorthonormal_left(matrices.mass, right, vl[:, idx])
    n = idx.size
    return ModalBasis(jnp.asarray(right), jnp.asarray(left),
                      jnp.sqrt(jnp.asarray(mu.real[idx])), jnp.full(n, float(lam0)),
                      jnp.full(n, float(yaw_deg)), "aem", cond)


def _real_vectors(v):
    """Eigenvectors real up to a phase: rotated by the phase of their largest component."""
    big = v[np.argmax(np.abs(v), axis=0), np.arange(v.shape[1])]
    return (v * (np.abs(big) / big)).real


def combine_bases(model: FEModel, bases: list[ModalBasis]) -> ModalBasis:
    """Join bases (e.g. AEMs at several yaw angles) and re-biorthonormalise the combined set."""
    right = np.concatenate([np.asarray(b.right) for b in bases], axis=1)
    left = np.concatenate([np.asarray(b.left) for b in bases], axis=1)
    _check_count(model, right.shape[1])
    left, cond = _biorthonormal_left(sparse.sparse_matrices(model).mass, right, left)
    kinds = {b.kind for b in bases}
    return ModalBasis(jnp.asarray(right), jnp.asarray(left),
                      jnp.concatenate([b.frequencies_rad_s for b in bases]),
                      jnp.concatenate([b.lam0 for b in bases]),
                      jnp.concatenate([b.yaw for b in bases]),
                      kinds.pop() if len(kinds) == 1 else "mixed", cond)


def span_basis(model: FEModel, bases: list[ModalBasis], rtol: float = 1e-8) -> ModalBasis:
    """The in-vacuo Ritz modes of the space the bases' right vectors span: a Galerkin basis
    (Φ_L ∝ Φ_R) for sets that are numerically dependent, such as AEMs at several yaw angles on
    a panel whose first AEMs barely change with yaw (`combine_bases` refuses those).

    The union is M_b-orthonormalised through the eigen-decomposition of its Gram matrix; the
    directions whose Gram eigenvalue is below `rtol` × the largest are dropped (so the result
    may have fewer modes than the bases together); the rest are rotated to diagonalise the
    projected stiffness K (ω² of the Ritz modes, ascending) and scaled as every basis (largest
    w = +1). `lam0` is 0 and `yaw` NaN for every mode (they belong to no single flight state).
    """
    check_positive("rtol", rtol)
    right = np.concatenate([np.asarray(b.right) for b in bases], axis=1)
    matrices = sparse.sparse_matrices(model)
    mass = matrices.mass
    gram = right.T @ (mass @ right)
    g, u = np.linalg.eigh(0.5 * (gram + gram.T))
    keep = g > rtol * g.max()
    orthonormal = right @ (u[:, keep] / np.sqrt(g[keep]))
    k = orthonormal.T @ matrices.stiffness_product(orthonormal)
    omega2, v = np.linalg.eigh(0.5 * (k + k.T))
    modes = _scale_max_w(model, orthonormal @ v)
    left, cond = _biorthonormal_left(mass, modes, modes)
    n = modes.shape[1]
    return ModalBasis(jnp.asarray(modes), jnp.asarray(left),
                      jnp.asarray(np.sqrt(np.maximum(omega2, 0.0))), jnp.zeros(n),
                      jnp.full(n, jnp.nan), "span", cond)


def _check_count(model: FEModel, n: int) -> None:
    if not 1 <= n <= model.n_bending:
        raise ValueError(f"basis: the number of modes must be between 1 and the "
                         f"{model.n_bending} bending DOF of the mesh, got {n}")


@dataclasses.dataclass(frozen=True)
class BasisSpec:
    """A parsed basis specification: `kind` "nm" or "aem"; `parts` ((count, yaw or None), …)
    (yaw None = the case's); `families` the y-half-wave family numbers of `KIND:MxF`, else
    None."""

    kind: str
    parts: tuple[tuple[int, float | None], ...]
    families: tuple[int, ...] | None = None

    def __str__(self) -> str:
        if self.families is not None:
            f = self.families
            fams = str(len(f)) if f == tuple(range(1, len(f) + 1)) else ",".join(map(str, f))
            return f"{self.kind}:{self.parts[0][0]}x{fams}"
        return f"{self.kind}:" + ",".join(
            str(c) if y is None else f"{c}@{y:g}" for c, y in self.parts)


_PART = re.compile(r"^\s*(\d+)\s*(?:@\s*([-+0-9.eE]+)\s*)?$")
_FAMILY = re.compile(r"^\s*(\d+)\s*x\s*(\d+(?:\s*,\s*\d+)*)\s*$")


def parse_basis(text: str) -> BasisSpec:
    """Parse `nm:N`, `aem:N`, `nm:MxF`, `aem:MxF`, `aem:N@Λ,M@Λ,…` or `span:N@Λ,M@Λ,…` (see
    the module docstring); a malformed string is a `ValueError` naming `basis`."""
    usage = ("basis must look like nm:6, aem:2, nm:6x1, nm:8x1,3,5, aem:2@0,2@90,1@45 or "
             f"span:7@60,7@15 (count@yaw in degrees), got {text!r}")
    kind, sep, rest = str(text).partition(":")
    kind = kind.strip().lower()
    if not sep or kind not in ("nm", "aem", "span") or not rest.strip():
        raise ValueError(usage)
    fam = _FAMILY.match(rest)
    if fam:
        if kind == "span":
            raise ValueError(usage)
        count = int(fam.group(1))
        numbers = [int(v) for v in fam.group(2).split(",")]
        if count < 1 or min(numbers) < 1 or len(set(numbers)) != len(numbers):
            raise ValueError(usage)
        families = tuple(range(1, numbers[0] + 1)) if len(numbers) == 1 else tuple(numbers)
        return BasisSpec(kind, ((count, None),), families)
    parts = []
    for piece in rest.split(","):
        m = _PART.match(piece)
        if not m or int(m.group(1)) < 1:
            raise ValueError(usage)
        yaw = None
        if m.group(2) is not None:
            try:
                yaw = float(m.group(2))
            except ValueError:
                raise ValueError(usage) from None
            if not math.isfinite(yaw):
                raise ValueError(usage)
        parts.append((int(m.group(1)), yaw))
    if kind == "nm" and any(y is not None for _, y in parts):
        raise ValueError(f"basis: natural modes have no yaw angle, got {text!r}")
    if len(parts) > 1 and any(y is None for _, y in parts):
        raise ValueError(f"basis: every part of a multi-yaw basis needs @yaw, got {text!r}")
    return BasisSpec(kind, tuple(parts))


def modal_basis(model: FEModel, spec: str | BasisSpec, yaw_deg: float = 0.0,
                lam0: float | None = None) -> ModalBasis:
    """The basis that `spec` names, for a panel in flow at `yaw_deg` (the yaw of `aem:N`).
    `lam0` overrides the default λ0 (single-yaw AEM bases only)."""
    spec = parse_basis(spec) if isinstance(spec, str) else spec
    if spec.kind == "nm":
        return natural_mode_basis(model, spec.parts[0][0], spec.families)
    if spec.kind == "span":
        if lam0 is not None:
            raise ValueError("lam0: a span basis uses the default λ0 at each yaw angle")
        return span_basis(model, [aeroelastic_modes(model, c, yaw_deg if y is None else y)
                                  for c, y in spec.parts])
    if len(spec.parts) == 1:
        count, yaw = spec.parts[0]
        return aeroelastic_modes(model, count, yaw_deg if yaw is None else yaw, lam0,
                                 families=spec.families)
    if lam0 is not None:
        raise ValueError("lam0: a multi-yaw basis uses the default λ0 at each yaw angle")
    return combine_bases(model, [aeroelastic_modes(model, c, y) for c, y in spec.parts])


# --- the reduced model --------------------------------------------------------------------------


@functools.cache
def cubic_monomials(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(i, j, k, orderings): the m = n(n+1)(n+2)/6 distinct cubic monomials q_i q_j q_k of n
    coordinates, i ≤ j ≤ k, and how many orderings (s, t, u) each stands for (1, 3 or 6)."""
    i, j, k = np.array([(i, j, k) for i in range(n) for j in range(i, n)
                        for k in range(j, n)], dtype=np.int32).reshape(-1, 3).T
    orderings = np.where((i == j) & (j == k), 1.0, np.where((i < j) & (j < k), 6.0, 3.0))
    return i, j, k, orderings


#: Default output point as fractions of (a, b) (DESIGN.md: W_max/h at (0.75 a, 0.5 b)).
DEFAULT_OUTPUT_POINT = (0.75, 0.5)


class ReducedModel(eqx.Module):
    """The nonlinear panel in modal coordinates q̂ = q/h and time τ = ω0 t (module docstring).

    Dimensionless coefficients, all premultiplied by M̄⁻¹: `stiffness` (n, n) K/ω0²;
    `aero_x`, `aero_y` (n, n) (D110/a³) A_x, A_y / ω0² (multiplied by λ); `damping` (n, n)
    (D110/(ω0 a⁴)) G / ω0 (multiplied by √(λ C_a)); `quadratic` (n, n, n) and `cubic`
    (n, n, n, n) the nonlinear force per h², h³. `output` (p, n): w/h at `output_points`
    (p, 2) per unit q̂; `panel_output` (g, n): w/h on a uniform grid over the panel.
    `actuation` (n, k): q̂'' gains `actuation @ V` for voltages V (k channels), i.e.
    −M̄⁻¹ Φ_Lᵀ K_bφ / (h ω0²); `sensing` (s, n): the sensor charges q^s = `sensing @ q̂`, i.e.
    −h K_φb Φ_R (paper eqs. 19, 21–22). Both have zero width without patches.
    `omega0` (rad/s), `h` (length), and the `basis` it was projected on.
    """

    stiffness: Float[Array, "n n"]
    aero_x: Float[Array, "n n"]
    aero_y: Float[Array, "n n"]
    damping: Float[Array, "n n"]
    quadratic: Float[Array, "n n n"]
    cubic: Float[Array, "n n n n"]
    output: Float[Array, "p n"]
    output_points: Float[Array, "p 2"]
    panel_output: Float[Array, "g n"]
    actuation: Float[Array, "n k"]
    sensing: Float[Array, "s n"]
    omega0: Float[Array, ""]
    h: Float[Array, ""]
    basis: ModalBasis

    @property
    def size(self) -> int:
        return self.stiffness.shape[0]

    def linear_stiffness(self, lam, yaw_deg) -> Float[Array, "n n"]:
        """K + λ (A_x cos Λ + A_y sin Λ), dimensionless."""
        t = jnp.deg2rad(yaw_deg)
        return self.stiffness + lam * (jnp.cos(t) * self.aero_x + jnp.sin(t) * self.aero_y)

    def packed_cubic(self) -> Float[Array, "n m"]:
        """The cubic tensor on the m = n(n+1)(n+2)/6 distinct monomials q̂_i q̂_j q̂_k, i ≤ j ≤ k
        (`cubic_monomials`): column (i, j, k) sums the tensor's entries over the monomial's
        orderings, so C(q̂, q̂, q̂) = `packed_cubic() @ monomials`. n m entries against n⁴
        (24 modes: 5.3× fewer), formed once per solve (`flight_matrices`)."""
        c = self.cubic
        symmetric = sum(c.transpose(0, *order) for order in
                        ((1, 2, 3), (1, 3, 2), (2, 1, 3), (2, 3, 1), (3, 1, 2), (3, 2, 1))) / 6
        i, j, k, orderings = cubic_monomials(self.size)
        return symmetric[:, i, j, k] * orderings[None, :]

    def nonlinear_force(self, q: Float[Array, " n"],
                        packed_cubic: Float[Array, "n m"] | None = None) -> Float[Array, " n"]:
        """Q(q̂, q̂) + C(q̂, q̂, q̂); `packed_cubic` (`packed_cubic()`) where the caller formed it
        once for many calls."""
        n = self.size
        if packed_cubic is None:
            packed_cubic = self.packed_cubic()
        i, j, k, _ = cubic_monomials(n)
        # Matrix-vector products, one index at a time: faster in a solver's loop on CPU than a
        # three-operand einsum.
        quadratic = (self.quadratic.reshape(-1, n) @ q).reshape(n, n) @ q
        return quadratic + packed_cubic @ (q[i] * q[j] * q[k])

    def flight_matrices(self, lam, yaw_deg, ca) -> tuple[Float[Array, "n n"], Float[Array, "n n"],
                                                         Float[Array, "n m"]]:
        """(K + λ A(Λ), √(λ C_a) G, `packed_cubic()`): the linear stiffness and damping at one
        flight condition and the cubic force's operator, formed once per solve (outside the
        solver's loop) for `derivative_at`; the last does not depend on the flight condition."""
        return (self.linear_stiffness(lam, yaw_deg), jnp.sqrt(lam * ca) * self.damping,
                self.packed_cubic())

    def derivative_at(self, matrices, x: Float[Array, " 2n"], voltage=None) -> Float[Array, " 2n"]:
        """dX/dτ of the state X = (q̂, q̂') at the flight condition whose `flight_matrices` are
        `matrices`, open loop or with actuator `voltage` (k,) in V."""
        stiffness, damping, packed_cubic = matrices
        n = self.size
        q, p = x[:n], x[n:]
        acc = -(damping @ p + stiffness @ q + self.nonlinear_force(q, packed_cubic))
        if voltage is not None:
            acc = acc + self.actuation @ voltage
        return jnp.concatenate([p, acc])

    def state_derivative(self, x: Float[Array, " 2n"], lam, yaw_deg, ca, voltage=None
                         ) -> Float[Array, " 2n"]:
        """dX/dτ of the state X = (q̂, q̂'), open loop or with actuator `voltage` (k,) in V."""
        return self.derivative_at(self.flight_matrices(lam, yaw_deg, ca), x, voltage)

    def input_matrix(self) -> Float[Array, "2n k"]:
        """B of the state equation (paper eq. 26), per volt and unit τ."""
        return jnp.concatenate([jnp.zeros_like(self.actuation), self.actuation], axis=0)

    def output_matrix(self) -> Float[Array, "s 2n"]:
        """C of the sensor equation (paper eq. 26): charges from the state."""
        return jnp.concatenate([self.sensing, jnp.zeros_like(self.sensing)], axis=1)

    def linear_state_matrix(self, lam, yaw_deg, ca) -> Float[Array, "2n 2n"]:
        """The linear part A of the state equation (paper eq. 26), per unit τ."""
        n = self.size
        top = jnp.concatenate([jnp.zeros((n, n)), jnp.eye(n)], axis=1)
        bottom = jnp.concatenate([-self.linear_stiffness(lam, yaw_deg),
                                  -jnp.sqrt(lam * ca) * self.damping], axis=1)
        return jnp.concatenate([top, bottom], axis=0)

    def shapes(self) -> Float[Array, "nb n"]:
        """Φ_R on the free bending DOF."""
        return self.basis.right


def modal_input_output(model: FEModel, basis: ModalBasis, actuator_coupling, sensor_coupling):
    """(actuation (n, k), sensing (s, n)) in the reduced model's units (`ReducedModel`):
    −M̄⁻¹ Φ_Lᵀ K_bφ / (h ω0²) and −h K_φb Φ_R."""
    m_inv = jnp.linalg.inv(model.project("mass", basis.left, basis.right))
    actuation = -(m_inv @ (basis.left.T @ actuator_coupling)) / (model.h * model.omega0**2)
    return actuation, -model.h * (sensor_coupling @ basis.right)


def reduced_model(model: FEModel, basis: ModalBasis, output_points=None,
                  panel_grid_per_element: int = 4, actuator_coupling=None,
                  sensor_coupling=None) -> ReducedModel:
    """Project `model` on `basis` (eq. 19–20): linear matrices and the exact nonlinear modal
    tensors, computed once.

    **Arguments:** `output_points` (p, 2) panel coordinates of the deflection outputs (default
    the single point (0.75 a, 0.5 b)); `panel_grid_per_element`: grid intervals per element
    side for the panel-wide maximum; `actuator_coupling` K_bφ (nb, k) and `sensor_coupling`
    K_φb (s, nb) of piezoelectric patches (`jaxflutter.piezo`), if any — `model` is then the
    patched panel's.
    """
    if output_points is None:
        output_points = [[DEFAULT_OUTPUT_POINT[0] * float(model.a),
                          DEFAULT_OUTPUT_POINT[1] * float(model.b)]]
    check_positive("panel_grid_per_element", panel_grid_per_element)
    right, left = basis.right, basis.left
    m_inv = jnp.linalg.inv(model.project("mass", left, right))
    w0sq = model.omega0**2

    def project(name, scale):
        return m_inv @ model.project(name, left, right) / scale

    tensors = modal_stiffness(model, model.h * right, left)
    quadratic = jnp.einsum("rk,kst->rst", m_inv, tensors.quadratic) / (model.h * w0sq)
    cubic = jnp.einsum("rk,kstu->rstu", m_inv, tensors.cubic) / (model.h * w0sq)
    pts = np.atleast_2d(np.asarray(output_points, dtype=float))
    nb, n = right.shape
    kbp = jnp.zeros((nb, 0)) if actuator_coupling is None else jnp.asarray(actuator_coupling)
    kpb = jnp.zeros((0, nb)) if sensor_coupling is None else jnp.asarray(sensor_coupling)
    if kbp.shape[0] != nb or kpb.shape[1] != nb:
        raise ValueError(f"actuator_coupling must be ({nb}, k) and sensor_coupling (s, {nb}); "
                         f"got {kbp.shape} and {kpb.shape}")
    actuation, sensing = modal_input_output(model, basis, kbp, kpb)
    return ReducedModel(
        stiffness=project("linear_stiffness", w0sq),
        aero_x=model.d110 / model.a**3 * project("ax", w0sq),
        aero_y=model.d110 / model.a**3 * project("ay", w0sq),
        damping=model.d110 / (model.omega0 * model.a**4) * project("damping", model.omega0),
        quadratic=quadratic, cubic=cubic,
        output=deflection_matrix(model, pts) @ right,
        output_points=jnp.asarray(pts),
        panel_output=deflection_matrix(model, panel_grid(model, panel_grid_per_element)) @ right,
        actuation=actuation, sensing=sensing,
        omega0=model.omega0, h=model.h, basis=basis)


def flutters(rom: ReducedModel, lam, yaw_deg=0.0, ca=0.0) -> Bool[Array, ""]:
    """Whether the reduced model's linear open loop is unstable at λ: an eigenvalue of its
    linear state matrix with a positive real part (relative to its modulus, above
    `jaxflutter.flutter.UNSTABLE_TOL`, as the FE boundary's).
    Jittable (not differentiable)."""
    s = jnp.linalg.eigvals(rom.linear_state_matrix(lam, yaw_deg, ca))
    return jnp.max(s.real / jnp.maximum(jnp.abs(s), 1e-300)) > flutter.UNSTABLE_TOL


def critical_pressure(rom: ReducedModel, yaw_deg: float = 0.0, ca: float = 0.0,
                      lam_max: float = flutter.LAMBDA_SCAN_MAX) -> float:
    """λ_cr of the reduced model: the first λ ≤ `lam_max` at which an eigenvalue of its linear
    state matrix has a positive real part, found by the same onset search as the FE boundary
    (`jaxflutter.flutter.onset_pressure`, to 1e-7 relative). With `ca = 0` this is the
    coalescence. A RuntimeError if the model is stable up to `lam_max`."""
    check_finite_arrays("rom", rom)
    check_nonnegative("ca", ca)
    yaw, ca = jnp.asarray(yaw_deg, dtype=float), jnp.asarray(ca, dtype=float)

    def batch(lams):
        return _eigenvalue_batch(rom, jnp.asarray(lams, dtype=float), yaw, ca)

    return flutter.onset_pressure(lambda lam: batch([lam])[0], batch, rom.size, lam_max)


@eqx.filter_jit  # one program per model shape and batch size (a new closure would recompile)
def _eigenvalue_batch(rom: ReducedModel, lams, yaw_deg, ca):
    return jax.vmap(lambda lam: jnp.linalg.eigvals(rom.linear_state_matrix(lam, yaw_deg, ca)))(
        lams)
