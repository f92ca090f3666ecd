"""The free-DOF FE matrices as SciPy sparse matrices, and the shift-invert eigen-solves on them.

Every eigenproblem that needs a few eigenpairs of the full FE model is solved here, host side,
with ARPACK on a shift-invert operator whose sparse LU factorisation (SuperLU) is made once per
matrix and reused for the right and the left (transposed) problem:

- natural modes: K_L φ = ω² M_b φ (`natural_modes`), symmetric (`eigsh`);
- undamped aeroelastic eigenvalues: (K_L + λ (D110/a³) A_a) φ = μ M_b φ (`undamped_modes`),
  right and left vectors;
- damped aeroelastic eigenvalues: (s² M_b + s g_a G̃ + K_L + λ Ã_a) φ = 0 (`damped_eigenvalues`),
  on the first-order form [[0, I], [−K, −C]] z = s diag(I, M_b) z.

K_L = K_b − K_bm K_m⁻¹ K_mb is never formed (it is dense when the laminate has bending–extension
coupling): a solve with K_L − σ M_b is a solve with the sparse block matrix
[[K_b − σ M_b, K_bm], [K_mb, K_m]], and a product with K_L uses a factorisation of K_m.

The element matrices are rebuilt here from the `FEModel`'s per-element laminate data, so nothing
of size nb × nb is dense. Memory: a 48 × 48 simply supported mesh (9,212 free bending DOF) holds
about 2.3 M non-zeros per bending-family matrix (≈ 28 MB in CSC), against 680 MB for one dense
matrix (`SparseMatrices.nbytes`).
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import math

import jax
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .assembly import FEModel, check_element_matrices
from .element import aerodynamic_matrices

#: ARPACK's relative tolerance (eigenvalues to about 1e-11 relative) and iteration cap.
_ARPACK_TOL = 1e-12
_ARPACK_MAXITER = 5000
#: Shifts in units of ω0² (ω² problems) and ω0 (s problems): below the lowest frequency of any
#: constrained panel (≈ 19.7 ω0 simply supported, 36 ω0 clamped) and clear of it, so that the
#: nearest eigenvalues are the lowest and no two wanted ones sit at nearly equal distance.
_SHIFT_OMEGA2 = -25.0
_SHIFT_S = -5.0


def _ncv(k: int, n: int) -> int:
    """Arnoldi vectors: 3 k (2 k + 1, ARPACK's default, stalls when the k-th and (k+1)-th
    eigenvalues are nearly as far from the shift)."""
    return min(n, max(3 * k, 20))


def _scatter(element_mats: np.ndarray, rows: np.ndarray, cols: np.ndarray, shape) -> sp.csc_array:
    """Σ_e element_mats[e] at the free numbering (rows, cols), constrained DOF (−1) dropped."""
    nelem, r, c = element_mats.shape
    ii = np.broadcast_to(rows[:, :, None], (nelem, r, c)).ravel()
    jj = np.broadcast_to(cols[:, None, :], (nelem, r, c)).ravel()
    vv = element_mats.ravel()
    keep = (ii >= 0) & (jj >= 0)
    return sp.csc_array(sp.coo_array((vv[keep], (ii[keep], jj[keep])), shape=shape))


@dataclasses.dataclass(frozen=True, eq=False)
class SparseMatrices:
    """The constrained FE matrices of an `FEModel` in SciPy CSC form.

    `mass` M_b, `bending` K_b, `ax` A_x, `ay` A_y, `damping` G (nb × nb); `membrane` K_m
    (nm × nm); `coupling` K_bm (nb × nm, no entries when B = 0). The aerodynamic ones are the
    raw integrals, as in `FEModel`; `aero_stiffness` and `aero_damping` scale them.
    """

    mass: sp.csc_array
    bending: sp.csc_array
    ax: sp.csc_array
    ay: sp.csc_array
    damping: sp.csc_array
    membrane: sp.csc_array
    coupling: sp.csc_array
    d110: float
    a: float
    omega0: float

    @property
    def n_bending(self) -> int:
        return self.mass.shape[0]

    @property
    def coupled(self) -> bool:
        """Whether K_bm has any entry above round-off (B ≠ 0 somewhere)."""
        if self.coupling.nnz == 0:
            return False
        scale = max(abs(self.bending).max(), 1e-300)
        return bool(abs(self.coupling).max() > 1e-14 * scale)

    @property
    def nbytes(self) -> int:
        """Bytes held by the matrices' index and value arrays."""
        return sum(m.data.nbytes + m.indices.nbytes + m.indptr.nbytes
                   for m in (self.mass, self.bending, self.ax, self.ay, self.damping,
                             self.membrane, self.coupling))

    def aero_stiffness(self, yaw_deg: float) -> sp.csc_array:
        """(D110/a³) A_a, A_a = A_x cos Λ + A_y sin Λ (multiply by λ)."""
        t = math.radians(float(yaw_deg))
        return (self.d110 / self.a**3) * (math.cos(t) * self.ax + math.sin(t) * self.ay)

    @property
    def aero_damping(self) -> sp.csc_array:
        """(D110/(ω0 a⁴)) G (multiply by g_a = √(λ C_a))."""
        return (self.d110 / (self.omega0 * self.a**4)) * self.damping

    def factorise(self, matrix: sp.sparray) -> _Factorised:
        """A sparse LU of `matrix` + the in-plane condensation: solves with
        matrix − K_bm K_m⁻¹ K_mb, directly and transposed."""
        return _Factorised(matrix, self.coupling if self.coupled else None, self.membrane)

    def stiffness_product(self, x: np.ndarray) -> np.ndarray:
        """K_L x (x: (nb,) or (nb, k))."""
        out = self.bending @ x
        if self.coupled:
            out = out - self.coupling @ self._membrane_lu.solve(self.coupling.T @ x)
        return out

    @property
    def _membrane_lu(self):
        lu = self.__dict__.get("_mlu")
        if lu is None:
            lu = _splu(self.membrane)
            object.__setattr__(self, "_mlu", lu)
        return lu

    def project(self, right: np.ndarray, left: np.ndarray | None = None):
        """Galerkin/Petrov–Galerkin projections Φ_Lᵀ X Φ_R (n × n) of M_b, K_L, A_x, A_y and G
        (`left` defaults to `right`), as a dict."""
        left = right if left is None else left
        out = {name: left.T @ (getattr(self, name) @ right)
               for name in ("mass", "ax", "ay", "damping")}
        out["stiffness"] = left.T @ self.stiffness_product(right)
        return out


def _splu(matrix):
    """SuperLU of a structurally symmetric FE matrix: minimum-degree ordering of A + Aᵀ with
    diagonal pivots (at 32 × 32 a third of the default COLAMD's fill and 3x faster solves; with
    any threshold pivoting the fill can explode on an indefinite shift, 43 s at 48 × 48). One
    solve checks the backward error; past 1e-12 the default, pivoting COLAMD LU is used."""
    a = sp.csc_array(matrix)
    lu = spla.splu(a, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    b = _start_vector(a.shape[0])
    x = lu.solve(b.astype(lu.U.dtype))
    scale = abs(a).sum(axis=0).max() * np.abs(x).sum() + np.abs(b).sum()
    if np.isfinite(x).all() and np.abs(a @ x - b).sum() <= 1e-12 * scale:
        return lu
    return spla.splu(a)


class _Factorised:
    """Solves with S = matrix − K_bm K_m⁻¹ K_mb through the sparse block matrix
    [[matrix, K_bm], [K_mb, K_m]] (or `matrix` alone when there is no coupling)."""

    def __init__(self, matrix, coupling, membrane):
        self.nb = matrix.shape[0]
        block = matrix if coupling is None else sp.block_array(
            [[matrix, coupling], [coupling.T, membrane]])
        try:
            self.lu = _splu(block)
        except RuntimeError as err:  # "Factor is exactly singular"
            raise ValueError(f"the shifted FE matrix is singular ({err}); the panel may be "
                             f"unconstrained or the shift an eigenvalue") from err
        self.dtype = self.lu.U.dtype

    def solve(self, rhs: np.ndarray, trans: str = "N") -> np.ndarray:
        if self.lu.shape[0] == self.nb:
            return self.lu.solve(rhs, trans=trans)
        pad = np.zeros((self.lu.shape[0] - self.nb,) + rhs.shape[1:], dtype=rhs.dtype)
        return self.lu.solve(np.concatenate([rhs, pad]), trans=trans)[: self.nb]


def model_key(model: FEModel) -> str | None:
    """A digest of everything the model's matrices depend on (None under a trace): the key of
    the caches of what a study would otherwise recompute per call (`sparse_matrices`, the
    undamped coalescence)."""
    digest = hashlib.sha1(repr((model.mesh, model.boundary)).encode())
    try:
        for leaf in jax.tree_util.tree_leaves(model):
            digest.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    except jax.errors.TracerArrayConversionError:
        return None
    return digest.hexdigest()


_CACHES: list = []


class _LRU:
    """A small least-recently-used cache (every one is emptied by `clear_caches`)."""

    def __init__(self, size: int):
        self.size, self.items = size, collections.OrderedDict()
        _CACHES.append(self)

    def get(self, key, make):
        if key is None:
            return make()
        if key in self.items:
            self.items.move_to_end(key)
            return self.items[key]
        value = self.items[key] = make()
        if len(self.items) > self.size:
            self.items.popitem(last=False)
        return value


def clear_caches() -> None:
    """Forget the cached sparse matrices and undamped coalescences (e.g. to time a cold
    call)."""
    for cache in _CACHES:
        cache.items.clear()


_MATRICES = _LRU(4)


def sparse_matrices(model: FEModel) -> SparseMatrices:
    """The model's free-DOF matrices, sparse, assembled from its element matrices (no dense
    nb × nb matrix is formed). The last few models' matrices are cached (`model_key`)."""
    return _MATRICES.get(model_key(model), lambda: _sparse_matrices(model))


def _sparse_matrices(model: FEModel) -> SparseMatrices:
    check_element_matrices(model)
    aero = aerodynamic_matrices(model.basis)
    nb, nm = model.n_bending, model.n_inplane
    bdofs, mdofs = model.element_free_dofs
    nelem = bdofs.shape[0]

    def bending_family(m):
        m = np.asarray(m)
        m = np.broadcast_to(m, (nelem,) + m.shape[-2:]) if m.ndim == 2 else m
        return _scatter(m, bdofs, bdofs, (nb, nb))

    return SparseMatrices(
        mass=bending_family(model.element_mass), bending=bending_family(model.element_bending),
        ax=bending_family(aero.ax), ay=bending_family(aero.ay),
        damping=bending_family(aero.damping),
        membrane=_scatter(np.asarray(model.element_membrane), mdofs, mdofs, (nm, nm)),
        coupling=_scatter(np.asarray(model.element_coupling), bdofs, mdofs, (nb, nm)),
        d110=float(model.d110), a=float(model.a), omega0=float(model.omega0))


# --- eigen-solves ---------------------------------------------------------------------------------

def _start_vector(n: int) -> np.ndarray:
    """A fixed ARPACK start vector: ARPACK's own is random, and results would differ in the
    last digits from call to call."""
    return np.random.default_rng(0).standard_normal(n)


def _arpack_count(k: int, n: int) -> int:
    if not 1 <= k < n - 1:
        raise ValueError(f"k = {k} eigenpairs requested of a problem of size {n}: use a dense "
                         f"solve (jaxflutter.modes) for such a small mesh")
    return k


#: Modes past those wanted that a caller of `natural_modes` computes, so that a degenerate
#: pair at the cut is not split (one of the pair can be missed at the edge of the spectrum).
MODE_MARGIN = 6


def natural_modes(sm: SparseMatrices, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The `k` lowest in-vacuo eigenpairs: ω² (k,) ascending and shapes (nb, k), mass-
    normalised (φᵀ M_b φ = 1). Shift-invert about σ = −25 ω0² (below every ω², so the
    shifted matrix stays definite even for a panel with rigid modes)."""
    nb = sm.n_bending
    k = _arpack_count(k, nb)
    sigma = _SHIFT_OMEGA2 * sm.omega0**2
    fact = sm.factorise(sm.bending - sigma * sm.mass)
    op = spla.LinearOperator((nb, nb), matvec=fact.solve, dtype=float)
    stiff = spla.LinearOperator((nb, nb), matvec=sm.stiffness_product, dtype=float)
    mu, vecs = spla.eigsh(stiff, k=k, M=sm.mass, sigma=sigma, OPinv=op, which="LM",
                          tol=_ARPACK_TOL, maxiter=_ARPACK_MAXITER, ncv=_ncv(k, nb),
                          v0=_start_vector(nb))
    order = np.argsort(mu)
    mu, vecs = mu[order], vecs[:, order]
    # ARPACK's vectors are M-orthonormal to its tolerance; normalise each exactly.
    vecs = vecs / np.sqrt(np.einsum("ik,ik->k", vecs, sm.mass @ vecs))
    return mu, vecs


def _warm_start(vectors: np.ndarray, dtype) -> np.ndarray:
    """An ARPACK start vector in the span of earlier eigenvectors (n, k) of a nearby problem:
    the Krylov space then holds the wanted invariant subspace almost from its first steps."""
    v = vectors / np.linalg.norm(vectors, axis=0)
    v = v.sum(axis=1)
    return (v.real + v.imag if np.dtype(dtype).kind == "f" else v).astype(dtype)


def _shift_invert_eigs(apply, n: int, k: int, dtype, start=None):
    """The `k` largest-magnitude eigenpairs ν of the operator `apply` (ARPACK), from the fixed
    start vector or `start` (n, k) eigenvectors of a nearby problem (`_warm_start`)."""
    op = spla.LinearOperator((n, n), matvec=apply, dtype=dtype)
    k = _arpack_count(k, n)
    v0 = _start_vector(n).astype(dtype) if start is None else _warm_start(start, dtype)
    try:
        return spla.eigs(op, k=k, which="LM", tol=_ARPACK_TOL, maxiter=_ARPACK_MAXITER,
                         ncv=_ncv(k, n), v0=v0)
    except spla.ArpackNoConvergence as err:
        raise RuntimeError(f"the shift-invert eigen-solve did not converge ({err})") from err


def undamped_modes(sm: SparseMatrices, lam: float, yaw_deg: float, k: int, *,
                   left: bool = False, shift: float | None = None, start=None):
    """The `k` undamped aeroelastic eigenvalues μ = ω² of (K_L + λ (D110/a³) A_a) φ = μ M_b φ
    nearest `shift` (rad²/s²; default −25 ω0²: the lowest), sorted by real part, with right
    vectors (nb, k) and, if `left`, left vectors ψ ((K_L + λ Ã_a)ᵀ ψ = μ M_b ψ) in the same
    order. Vectors unscaled. `start`: right vectors (nb, j) of a nearby λ to start from."""
    nb = sm.n_bending
    sigma = _SHIFT_OMEGA2 * sm.omega0**2 if shift is None else float(shift)
    shifted = sm.bending + float(lam) * sm.aero_stiffness(yaw_deg) - sigma * sm.mass
    fact = sm.factorise(shifted)
    nu, vr = _shift_invert_eigs(lambda x: fact.solve(sm.mass @ x), nb, k, float, start)
    mu = sigma + 1.0 / nu
    order = np.argsort(mu.real)
    mu, vr = mu[order], vr[:, order]
    if not left:
        return mu, vr
    nu_l, vl = _shift_invert_eigs(lambda x: fact.solve(sm.mass @ x, trans="T"), nb, k, float)
    mu_l = sigma + 1.0 / nu_l
    # Pair each left vector with the right eigenvalue it belongs to.
    match = np.argmin(np.abs(mu_l[None, :] - mu[:, None]), axis=1)
    if np.unique(match).size != match.size:
        raise RuntimeError("left and right aeroelastic eigenvalues could not be paired")
    return mu, vr, vl[:, match]


def damped_eigenvalues(sm: SparseMatrices, lam: float, yaw_deg: float, ca: float, k: int,
                       shift: complex | None = None, start=None):
    """The `k` damped aeroelastic eigenvalues s (rad/s) nearest `shift` (default −5 ω0: the
    lowest frequencies, with their conjugates; a complex shift finds the eigenvalues near one
    frequency), sorted by imaginary part, and the first-order eigenvectors (2 nb, k) = [φ; s φ]
    in the same order.

    First-order form A z = s B z, A = [[0, I], [−K, −C]], B = diag(I, M_b), K = K_L + λ Ã_a,
    C = √(λ C_a) G̃; shift-invert (A − σB)⁻¹ B needs one solve with K + σ C + σ² M_b. The
    velocity half is carried divided by ω_r = 20 ω0 (about the lowest frequency): x and s x
    differ by |s| ≫ 1 in these units, and an unbalanced operator costs Arnoldi digits.
    `start`: eigenvectors (2 nb, j) of a nearby λ to start from."""
    nb = sm.n_bending
    sigma = _SHIFT_S * sm.omega0 if shift is None else shift
    K = sm.bending + float(lam) * sm.aero_stiffness(yaw_deg)
    C = math.sqrt(float(lam) * float(ca)) * sm.aero_damping
    fact = sm.factorise(K + sigma * C + sigma**2 * sm.mass)
    c_sigma = C + sigma * sm.mass
    omega_r = 20.0 * sm.omega0

    def apply(z):  # D⁻¹ (A − σB)⁻¹ B D, D = diag(I, ω_r I)
        r1, r2 = z[:nb], omega_r * (sm.mass @ z[nb:])
        x = -fact.solve(r2 + c_sigma @ r1)
        return np.concatenate([x, (r1 + sigma * x) / omega_r])

    if start is not None:
        start = np.concatenate([start[:nb], start[nb:] / omega_r])
    nu, z = _shift_invert_eigs(apply, 2 * nb, k, fact.dtype, start)
    s = sigma + 1.0 / nu
    z[nb:] *= omega_r
    order = np.argsort(s.imag)
    return s[order], z[:, order]


#: Newton iterations of `damped_crossing`, and its tolerance (relative, on λ and on s).
_CROSSING_ITERATIONS = 12
_CROSSING_RTOL = 1e-11


def damped_crossing(sm: SparseMatrices, yaw_deg: float, ca: float, lam: float, s: complex,
                    phi: np.ndarray):
    """The point where a damped aeroelastic eigenvalue crosses the imaginary axis, by Newton's
    method on the nonlinear eigenproblem itself: (λ, s = iω, φ) with Q(s, λ) φ = 0 and
    cᴴ φ = 1, Q = s² M_b + s √(λ C_a) G̃ + K_L + λ Ã_a, from a guess (λ, s, φ (nb,)) near it
    (the scan projection's critical eigenpair). Each step is one sparse LU of Q(s, λ) and two
    solves (the bordered Newton system eliminated through Q⁻¹ Q φ = φ: the step is inverse
    iteration with an eigenvalue update), and converges quadratically; one step past
    convergence gives ∂s/∂λ at the solution.

    Returns (λ (–), s (rad/s, Re s = 0), φ (nb,), ∂s/∂λ (rad/s)), or None where the iteration
    does not converge within `_CROSSING_ITERATIONS` steps (the caller falls back to a bracketing
    search). ∂s/∂λ (from the last step's solves) says in which direction the mode crosses."""
    lam, s = float(lam), complex(0.0, complex(s).imag)
    phi = np.asarray(phi, dtype=complex)
    c = phi / np.vdot(phi, phi)  # cᴴ φ = 1
    K = sm.bending.astype(complex)
    A, G, M = sm.aero_stiffness(yaw_deg), sm.aero_damping, sm.mass
    converged = False
    for _ in range(_CROSSING_ITERATIONS):
        if not lam > 0:
            return None
        g = math.sqrt(lam * ca)
        try:
            fact = sm.factorise(K + lam * A + (s * g) * G + s**2 * M)
        except ValueError:  # Q exactly singular: (λ, s) is the crossing
            return None
        gphi = G @ phi
        x_s = fact.solve(g * gphi + 2 * s * (M @ phi))  # Q⁻¹ ∂Q/∂s φ
        x_lam = fact.solve(A @ phi + (0.5 * s * math.sqrt(ca / lam)) * gphi)  # Q⁻¹ ∂Q/∂λ φ
        alpha, beta = np.vdot(c, x_s), np.vdot(c, x_lam)
        # φ + δφ = −x_s δs − x_λ δλ with cᴴ(φ + δφ) = 1 and δs = −Re s + i y (Re s → 0):
        # i α y + β δλ = −1 + α Re s, two real equations for (y, δλ).
        rhs = -1.0 + alpha * s.real
        y, dlam = np.linalg.solve([[-alpha.imag, beta.real], [alpha.real, beta.imag]],
                                  [rhs.real, rhs.imag])
        ds = complex(-s.real, y)
        phi = -x_s * ds - x_lam * dlam
        phi /= np.vdot(c, phi)
        s, lam = complex(0.0, s.imag + y), lam + dlam
        if converged:
            # Q was factorised at the solution, so Q⁻¹ ≈ φ ψᵀ/(ε ψᵀφ) up to O(ε) terms:
            # x_s ∝ ψᵀ ∂Q/∂s φ and x_λ ∝ ψᵀ ∂Q/∂λ φ, and ∂s/∂λ = −ψᵀ∂Q/∂λ φ / ψᵀ∂Q/∂s φ = −β/α.
            return lam, s, phi, complex(-beta / alpha)
        # One more step once converged: its solves give ∂s/∂λ at the solution (from the step
        # before, Q⁻¹ is the one of the previous iterate, off by the square root of the error).
        converged = abs(dlam) <= _CROSSING_RTOL * abs(lam) and abs(y) <= _CROSSING_RTOL * abs(s)
    return None


#: Subspace iterations of `coalescing_pair`, and its tolerance on the relative residual.
_PAIR_ITERATIONS = 12
_PAIR_RTOL = 1e-9


def coalescing_pair(sm: SparseMatrices, lam: float, yaw_deg: float, shift: float, start=None):
    """The two undamped aeroelastic eigenvalues μ = ω² nearest `shift` (rad²/s²; where a pair
    coalesces) and their real invariant subspace, by subspace iteration with one sparse LU of
    K_L + λ Ã_a − σ M_b: near a coalescence the pair sits much closer to σ than any other
    eigenvalue, so each iteration gains digits, and a start from a nearby λ's subspace
    (`start`, (nb, 2)) needs only a few. Real arithmetic throughout: past the coalescence the
    pair is complex and the subspace is its real 2-D invariant one.

    Returns (μ (2,) sorted by real part, subspace (nb, 2), M_b-orthonormal), or None where the
    residual ‖(K_L + λÃ) X − M_b X R‖ does not fall below `_PAIR_RTOL` ‖(K_L + λÃ) X‖ within
    `_PAIR_ITERATIONS` (the caller falls back to ARPACK)."""
    A = float(lam) * sm.aero_stiffness(yaw_deg)
    fact = sm.factorise(sm.bending + A - float(shift) * sm.mass)
    X = (np.random.default_rng(0).standard_normal((sm.n_bending, 2)) if start is None
         else np.asarray(start, dtype=float))
    for _ in range(_PAIR_ITERATIONS):
        # Orthonormal first (a shift next to one of the pair makes the two columns nearly
        # parallel), then M-orthonormal: X ← X L⁻ᵀ with Xᵀ M X = L Lᵀ.
        X = np.linalg.qr(fact.solve(sm.mass @ X))[0]
        MX = sm.mass @ X
        L = np.linalg.cholesky(X.T @ MX)
        X, MX = np.linalg.solve(L, X.T).T, np.linalg.solve(L, MX.T).T
        KX = sm.stiffness_product(X) + A @ X
        R = X.T @ KX  # Xᵀ M X = I
        if np.linalg.norm(KX - MX @ R) <= _PAIR_RTOL * np.linalg.norm(KX):
            mu = np.linalg.eigvals(R).astype(complex)
            return mu[np.argsort(mu.real)], X
    return None
