"""The linear flutter boundaries of a panel: `lambda_coalescence` and `lambda_cr`.

- `lambda_coalescence`: the first λ at which two undamped aeroelastic frequencies ω² coalesce
  and turn complex (C_a = 0), with its frequency `coalescence_omega_rad_s`.
- `lambda_cr`: the first λ at which a damped eigenvalue's real part crosses zero at the case's
  own C_a (onset of flutter); the two can differ a lot (DESIGN.md).

How a boundary is found, and why it is not missed between scan points:

1. **Scan** on a projection onto the `n_scan_modes` lowest natural modes (cheap: a batched
   eigenvalue solve of a small matrix) over λ in doubling chunks [0, 64], [64, 128], … with 128
   points each (steps of 0.4–0.8 % of λ). The first unstable scan point brackets a boundary.
2. **Between scan points**, an instability can appear and vanish again (a weak coalescence of
   two close modes). Every local minimum of a gap between adjacent ω² (undamped), and of a gap
   between adjacent damped frequencies Im s or of a negated damped real part (damped), along
   the scan is minimised (Brent's bounded method: parabolic steps on a smooth dip,
   golden-section ones on a cusp) in its two neighbouring intervals; if that search meets an
   unstable point, the bracket closes there.
3. **Refine on the full FE problem**: the bracket is checked on the full eigenproblem (widened
   locally if the projection moved it; if 10 % does not reach the full problem's boundary, the
   projection is doubled and the search repeated) and refined by Brent's method to 1e-7
   relative, on a function that is smooth through the boundary: Re[(μ_a − μ_b)²] for the
   coalescing pair (positive before, −4 Im² after) and max Re s for the onset. The full
   problem's few tracked eigenvalues come from sparse shift-invert solves
   (`jaxflutter.sparse`), or from a dense solve of every eigenvalue (`eigensolver="dense"`, the
   reference, and what a tiny mesh gets). On the sparse path two cheaper solves come first,
   each checked and replaced by the above where it fails: the onset by Newton's method on
   the full nonlinear eigenproblem from the scan's critical eigenpair
   (`sparse.damped_crossing`: one LU per step, 4–6 steps, against ~12 ARPACK solves), and the
   coalescing pair at each λ of Brent's method by subspace iteration on its own 2-D
   subspace (`sparse.coalescing_pair`: one LU and 2–4 block solves). Either way, a full
   solve of every tracked mode just below the boundary confirms that none is unstable
   there.

The mode labels (`*_modes`) are the two in-vacuo mode numbers (1 = lowest) with the largest
amplitudes in the mode that turns unstable at the boundary (for degenerate in-vacuo pairs, such
as (2, 1)/(1, 2) of a square plate, the number within the pair is arbitrary).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from scipy import optimize

from . import sparse
from ._checks import check_finite, check_nonnegative
from .assembly import FEModel
from .modes import (
    StandardForm,
    damped_eigenvalues,
    natural_modes,
    omega_squared,
    standard_form,
)

#: Relative imaginary part of ω² above which a pair counts as coalesced (round-off on
#: near-degenerate real pairs stays near √ε ≈ 1e-8).
COMPLEX_TOL = 1e-6
#: Relative real part of s above which an eigenvalue counts as unstable.
UNSTABLE_TOL = 1e-9
#: Relative tolerance of the refined boundaries.
REFINE_RTOL = 1e-7
SCAN_POINTS = 128
#: Relative difference below which two eigenvalues' frequencies (or a dip curve) count as
#: equal: round-off of the eigen-solve, well below any physical gap.
TIE_RTOL = 1e-10
LAMBDA_SCAN_MAX = 2.0**17


@dataclasses.dataclass(frozen=True)
class FlutterBoundary:
    """Both linear flutter boundaries at one yaw angle and C_a.

    `lambda_coalescence` (C_a = 0) with `coalescence_omega_rad_s` and `coalescence_modes`;
    `lambda_cr` (onset at `ca`) with `cr_omega_rad_s` and `cr_modes`. The mode pairs are the two
    dominant in-vacuo modes (1-based) of the mode that turns unstable.
    """

    lambda_coalescence: float
    coalescence_omega_rad_s: float
    coalescence_modes: tuple[int, int]
    lambda_cr: float
    cr_omega_rad_s: float
    cr_modes: tuple[int, int]
    yaw: float
    ca: float

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# --- indicators on eigenvalue arrays (numpy) ---------------------------------------------------

def _coalesced(mu) -> bool:
    return bool(np.any(np.abs(mu.imag) > COMPLEX_TOL * np.abs(mu)))


def _unstable(s) -> bool:
    return bool(np.any(s.real > UNSTABLE_TOL * np.abs(s)))


def _gaps(mu):
    """Relative gaps between adjacent (real-sorted) ω²: (…, n − 1)."""
    re = mu.real
    return (re[..., 1:] - re[..., :-1]) / np.maximum(np.abs(mu[..., 1:]), 1e-300)


def _relative_real_parts(s):
    return s.real / np.maximum(np.abs(s), 1e-300)


_omega_squared_batch = jax.jit(jax.vmap(omega_squared, in_axes=(None, 0)))


@jax.jit
def _damped_eigenpairs(form: StandardForm, lam, ca):
    """Eigenvalues s (2n,) of the projected problem and their mode shapes on the free bending
    DOF (nb, 2n) (jitted: inside `lambda_cr`'s JVP rule the form's arrays are tracers of
    known values, which NumPy cannot read)."""
    n = form.size
    K = form.stiffness + lam * form.aero_stiffness
    C = jnp.sqrt(lam * ca) * form.aero_damping
    top = jnp.concatenate([jnp.zeros((n, n)), jnp.eye(n)], axis=1)
    s, z = jnp.linalg.eig(jnp.concatenate([top, jnp.concatenate([-K, -C], axis=1)], axis=0))
    return s, form.to_physical @ z[:n]
_damped_batch = jax.jit(jax.vmap(damped_eigenvalues, in_axes=(None, 0, None)))


class _Problem:
    """One boundary search, undamped coalescence or damped onset, on a given standard form,
    watching the `n_track` lowest aeroelastic modes."""

    def __init__(self, form, damped: bool, ca: float, n_track: int):
        self.form, self.damped, self.ca, self.n_track = form, damped, ca, n_track

    def _select(self, vals):
        if not self.damped:
            return vals[: self.n_track]  # ω², sorted by real part
        # s sorted by Im: keep one of each conjugate pair (and real roots), lowest first.
        upper = vals[vals.imag >= -1e-12 * np.abs(vals)]
        # A coalesced pair shares Im s to round-off, so the sort by Im orders it at random;
        # order it by real part, or each pair member's curve would zigzag between the two
        # (a spurious dip at every scan point).
        im, re = upper.imag, upper.real
        tied = np.flatnonzero(np.abs(np.diff(im)) <= TIE_RTOL * np.abs(upper[1:]))
        for i in tied:
            if re[i] > re[i + 1]:
                upper[[i, i + 1]] = upper[[i + 1, i]]
                re = upper.real
        return upper[: self.n_track]

    def eig(self, lam):
        if self.damped:
            vals = np.asarray(damped_eigenvalues(self.form, float(lam), self.ca))
        else:
            vals = np.asarray(omega_squared(self.form, float(lam)))
        return self._select(vals)

    def eig_batch(self, lams):
        lams = np.asarray(lams, dtype=float)
        if self.damped:
            vals = np.asarray(_damped_batch(self.form, lams, self.ca))
        else:
            vals = np.asarray(_omega_squared_batch(self.form, lams))
        return np.stack([self._select(v) for v in vals])

    def unstable(self, vals) -> bool:
        return _unstable(vals) if self.damped else _coalesced(vals)

    def dip_curves(self, vals):
        """Curves whose interior minima may hide an instability: gaps between adjacent ω²
        (undamped); for the damped problem, real parts (negated) and gaps between adjacent
        Im s (with damping proportional to mass the real parts stay flat right up to a
        window, but the frequencies still close in on each other)."""
        if not self.damped:
            return _gaps(vals)
        im = vals.imag
        gaps = (im[..., 1:] - im[..., :-1]) / np.maximum(np.abs(vals[..., 1:]), 1e-300)
        return np.concatenate([-_relative_real_parts(vals), gaps], axis=-1)


class _Unstable(Exception):
    def __init__(self, lam):
        self.lam = lam


def _search_dip_for_instability(problem: _Problem, lo, hi, k):
    """Minimise curve k of `problem.dip_curves` on [lo, hi] (Brent's bounded method: parabolic
    steps on a smooth dip, golden-section ones on a cusp); return the first unstable λ met, or
    None."""
    def f(x):
        vals = problem.eig(x)
        if problem.unstable(vals):
            raise _Unstable(x)
        return problem.dip_curves(vals)[k]

    try:
        optimize.minimize_scalar(f, bounds=(lo, hi), method="bounded",
                                 options={"xatol": REFINE_RTOL * max(abs(hi), 1.0),
                                          "maxiter": 100})
    except _Unstable as hit:
        return hit.lam
    return None


def _scan_bracket(problem: _Problem, lam_max=LAMBDA_SCAN_MAX):
    """(lo, hi): lo stable, hi unstable, on the scan problem; first instability in λ."""
    lams_all, curves_all = [], []
    start, end = 0.0, 64.0
    checked = 1  # interior indices below this were examined for dips
    while start < lam_max:
        lams = np.linspace(start, end, SCAN_POINTS + 1)[(1 if lams_all else 0):]
        vals = problem.eig_batch(lams)
        unstable = [problem.unstable(v) for v in vals]
        first = next((i for i, u in enumerate(unstable) if u), None)
        stop = len(lams) if first is None else first
        lams_all.extend(lams[:stop])
        curves_all.extend(problem.dip_curves(vals[:stop]))
        grid = np.asarray(lams_all)
        curves = np.asarray(curves_all)
        # Local minima of each curve at interior points with both neighbours stable.
        for j in range(max(checked, 1), len(grid) - 1):
            # A minimum at round-off (a gap already closed) cannot be resolved by a search
            # whose every value is round-off too; the instability, if any, shows elsewhere.
            mins = np.flatnonzero((curves[j] < curves[j - 1]) & (curves[j] <= curves[j + 1])
                                  & (np.abs(curves[j]) > TIE_RTOL))
            for k in mins:
                hit = _search_dip_for_instability(problem, grid[j - 1], grid[j + 1], k)
                if hit is not None:
                    return float(grid[j - 1]), float(hit)
        checked = max(len(grid) - 1, 1)
        if first is not None:
            if not grid.size:
                raise ValueError("the panel is unstable at λ = 0: check the stiffness matrix")
            return float(grid[-1]), float(lams[first])
        start, end = end, 2.0 * end
    raise RuntimeError(f"no flutter boundary found for λ ≤ {lam_max:g}")


def _bisect(problem: _Problem, lo, hi):
    while hi - lo > REFINE_RTOL * hi:
        mid = 0.5 * (lo + hi)
        if problem.unstable(problem.eig(mid)):
            hi = mid
        else:
            lo = mid
    return lo, hi


def _bracket_on_full(full: _Problem, lo, hi):
    """(lo, hi) moved so that the full problem is stable at lo and unstable at hi."""
    # The projection moves the boundary slightly: widen geometrically until the full problem
    # is stable at lo and unstable at hi.
    step = 1e-5
    while not full.unstable(full.eig(hi)):
        lo, hi = hi, hi * (1 + step)
        step *= 4
        if step > 0.1:
            raise _NotConfirmed("the full problem is stable 10 % past the projection's bracket")
    step = 1e-5
    while full.unstable(full.eig(lo)):
        lo, hi = lo * (1 - step), lo
        step *= 4
        if step > 0.1:
            raise _NotConfirmed("the full problem is unstable 10 % below the projection's "
                                "bracket")
    return lo, hi


def _refine_full(scan: _Problem, full: _Problem, lo, hi):
    """The boundary of the full problem near the scan bracket (lo, hi), to REFINE_RTOL."""
    if isinstance(full, _SparseProblem) and full.damped and scan.form is not None:
        lam = full.crossing(scan.form, lo, hi)
        if lam is not None:
            return lam
    target = scan.eig(hi)
    whole = full
    if hasattr(full, "near"):
        centre = (target[np.argmax(target.real)] if full.damped
                  else target[np.argmax(np.abs(target.imag))])
        full = full.near(centre)
    lo, hi = _bracket_on_full(full, lo, hi)
    if full.damped:
        def f(lam):
            return float(np.max(full.eig(lam).real))
    else:
        # The coalescing pair: the two full eigenvalues nearest the scan problem's coalescence.
        centre = target[np.argmax(np.abs(target.imag))].real

        def f(lam):
            mu = full.eig(lam)
            a, b = mu[np.argsort(np.abs(mu - centre))[:2]]
            return float(((a - b) ** 2).real)

    flo, fhi = f(lo), f(hi)
    if (full.damped and flo < 0 < fhi) or (not full.damped and flo > 0 > fhi):
        # To 1e-10, well inside REFINE_RTOL (Brent's last steps are superlinear, so this costs
        # one or two more solves): the dense oracle must resolve the Newton path's value.
        lam = float(optimize.brentq(f, lo, hi, xtol=1e-12, rtol=1e-3 * REFINE_RTOL))
    else:
        lo, hi = _bisect(full, lo, hi)
        lam = 0.5 * (lo + hi)
    if whole is not full and whole.unstable(whole.eig(lam * (1 - 4 * REFINE_RTOL))):
        raise _NotConfirmed("another mode of the full problem is unstable below the boundary")
    return lam


class _Spectrum(_Problem):
    """A damped onset search on the eigenvalues s(λ) of any linear system (the reduced
    model's): `eigenvalues(λ)` → (m,) complex, `batch(λs)` → (k, m)."""

    def __init__(self, eigenvalues, batch, n_track: int):
        super().__init__(None, damped=True, ca=0.0, n_track=n_track)
        self._eigenvalues, self._batch = eigenvalues, batch

    def eig(self, lam):
        return self._select(np.asarray(self._eigenvalues(float(lam))))

    def eig_batch(self, lams):
        vals = np.asarray(self._batch(np.asarray(lams, dtype=float)))
        return np.stack([self._select(v) for v in vals])


def onset_pressure(eigenvalues, batch, n_track: int, lam_max: float = LAMBDA_SCAN_MAX
                   ) -> float:
    """The first λ at which an eigenvalue s(λ) of a linear system crosses into the right half
    plane, searched as `lambda_cr` is (module docstring: doubling scan chunks, a search in
    every dip, Brent's method to `REFINE_RTOL`) — one onset search for the FE boundary and the
    reduced model's (`jaxflutter.rom.critical_pressure`). `eigenvalues(λ)` → (m,) complex,
    `batch(λs)` → (k, m); the `n_track` lowest frequencies are watched."""
    problem = _Spectrum(eigenvalues, batch, n_track)
    lo, hi = _scan_bracket(problem, lam_max)
    return _refine_full(problem, problem, lo, hi)


def _boundary_mode_labels(form, lam, ca, damped, s_target):
    """In-vacuo mode numbers (1-based, ascending) of the two largest NM amplitudes in the
    projection's mode nearest `s_target` (the projection's coordinates are NM amplitudes)."""
    n = form.size
    K = np.asarray(form.stiffness + lam * form.aero_stiffness)
    C = math.sqrt(lam * ca) * np.asarray(form.aero_damping) if damped else np.zeros((n, n))
    w, v = np.linalg.eig(np.block([[np.zeros((n, n)), np.eye(n)], [-K, -C]]))
    w = np.where(w.imag > 0, w, np.inf)
    vec = v[:n, np.argmin(np.abs(w - s_target))]
    return tuple(sorted(int(i) + 1 for i in np.argsort(-np.abs(vec))[:2]))


class _SparseProblem(_Problem):
    """The full FE problem for the refinement: only the eigenvalues nearest the low end of the
    spectrum, from sparse shift-invert solves (`jaxflutter.sparse`)."""

    def __init__(self, matrices, yaw_deg, damped: bool, ca: float, n_track: int):
        super().__init__(None, damped, ca, n_track)
        self.matrices, self.yaw = matrices, float(yaw_deg)
        size = matrices.n_bending * (2 if damped else 1)
        # Both members of each conjugate pair (damped) and a margin, so that the n_track lowest
        # are among those found.
        self.k = min((2 * n_track + 6) if damped else (n_track + 4), size - 2)
        self.critical_s = None  # the onset's eigenvalue, where `crossing` found it
        self.last_near = None

    def eig(self, lam):
        if self.damped:
            vals, _ = sparse.damped_eigenvalues(self.matrices, float(lam), self.yaw, self.ca,
                                                self.k)
        else:
            vals, _ = sparse.undamped_modes(self.matrices, float(lam), self.yaw, self.k)
        return self._select(vals)

    def near(self, target) -> _NearProblem:
        """The same problem watching only the few eigenvalues nearest `target` (s or ω²); the
        last one made is kept as `last_near`."""
        self.last_near = _NearProblem(self, target)
        return self.last_near

    def crossing(self, form: StandardForm, lo, hi) -> float | None:
        """The damped onset by Newton's method on the full problem (`sparse.damped_crossing`)
        from the scan projection's critical eigenpair at `hi`; None (the caller brackets
        instead) where it does not converge or not to an onset of the scan's mode within 10 %
        of the bracket, or where another tracked mode is unstable just below it. The crossing
        eigenvalue is kept as `critical_s`."""
        w, v = (np.asarray(x) for x in _damped_eigenpairs(form, float(hi), self.ca))
        k = int(np.argmax(np.where(w.imag > 0, w.real, -np.inf)))
        phi = v[:, k]
        found = sparse.damped_crossing(self.matrices, self.yaw, self.ca, hi, w[k], phi)
        if found is None:
            return None
        lam, s, _, ds_dlam = found
        if not (0.9 * lo <= lam <= 1.1 * hi and ds_dlam.real > 0
                and abs(s.imag - w[k].imag) <= 0.05 * abs(w[k].imag)):
            return None
        if self.unstable(self.eig(lam * (1 - 4 * REFINE_RTOL))):
            return None
        self.critical_s = s
        return lam


class _NearProblem(_Problem):
    """A full sparse problem reduced to the `_NEAR_COUNT` eigenvalues nearest one target (the
    scan's critical eigenvalue): each solve is a few Arnoldi steps instead of tens. The
    refinement confirms afterwards that no other tracked mode is unstable."""

    def __init__(self, problem: _SparseProblem, target):
        super().__init__(None, problem.damped, problem.ca, _NEAR_COUNT)
        self.problem = problem
        # Damped: a complex shift at the critical frequency on the imaginary axis; undamped:
        # the real ω² where the pair coalesces.
        self.shift = complex(0.0, abs(target.imag)) if problem.damped else float(target.real)
        self._vectors = None  # the last solve's: the next, at a nearby λ, starts from them
        self._pair = None  # the coalescing pair's subspace, likewise
        # The refinement asks again for the bracket ends it has just checked: one LU each.
        self._solved = {}

    def eig(self, lam):
        lam = float(lam)
        if lam not in self._solved:
            self._solved[lam] = self._eig(lam)
        return self._solved[lam]

    def _eig(self, lam):
        p = self.problem
        if p.damped:
            vals, self._vectors = sparse.damped_eigenvalues(
                p.matrices, float(lam), p.yaw, p.ca, _NEAR_COUNT, shift=self.shift,
                start=self._vectors)
        else:
            # The coalescing pair alone, by subspace iteration (a few solves), where it
            # converges; else ARPACK's few eigenvalues nearest the pair.
            pair = sparse.coalescing_pair(p.matrices, float(lam), p.yaw, self.shift,
                                          self._pair)
            if pair is not None:
                vals, self._pair = pair
                return vals
            vals, self._vectors = sparse.undamped_modes(
                p.matrices, float(lam), p.yaw, _NEAR_COUNT, shift=self.shift,
                start=self._vectors)
        return vals


#: Eigenvalues watched near the critical one during the refinement.
_NEAR_COUNT = 4


EIGENSOLVERS = ("sparse", "dense")


class _NotConfirmed(Exception):
    """The full problem does not confirm the scan projection's bracket."""


class _Searches:
    """The boundary searches of one model at one yaw: scan projections on the natural modes
    (doubled in size until the full problem confirms the bracket) and the full problem."""

    def __init__(self, model: FEModel, yaw_deg, n_modes, n_scan_modes, eigensolver):
        if not 1 <= n_modes <= n_scan_modes:
            raise ValueError(f"n_modes must be between 1 and n_scan_modes ({n_scan_modes}), "
                             f"got {n_modes}")
        if eigensolver not in EIGENSOLVERS:
            raise ValueError(f"eigensolver must be one of {list(EIGENSOLVERS)}, "
                             f"got {eigensolver!r}")
        check_finite("yaw", yaw_deg)
        self.model, self.yaw = model, float(yaw_deg)
        self.n_scan = min(int(n_scan_modes), model.n_bending)
        self.n_track = min(int(n_modes), self.n_scan)
        # ARPACK needs fewer eigenpairs than DOF − 1: a tiny mesh is solved densely.
        self.dense = eigensolver == "dense" or 2 * self.n_track + 8 >= model.n_bending
        self.matrices = None if self.dense else sparse.sparse_matrices(model)
        self._full_form = standard_form(model, yaw_deg) if self.dense else None
        self._scan_forms = {}

    def scan_form(self, n_scan: int) -> StandardForm:
        form = self._scan_forms.get(n_scan)
        if form is not None:
            return form
        if self.dense or n_scan >= self.model.n_bending - 1:
            modes = natural_modes(self.model, n_scan, dense=True)
            omega2 = np.asarray(modes.frequencies_rad_s) ** 2
            form = standard_form(self.model, self.yaw, modes.shapes)
        else:
            m = self.matrices
            omega2, shapes = sparse.natural_modes(m, n_scan)
            p = m.project(shapes)
            t = math.radians(self.yaw)
            form = StandardForm(
                jnp.asarray(p["stiffness"]),
                jnp.asarray(m.d110 / m.a**3 * (math.cos(t) * p["ax"] + math.sin(t) * p["ay"])),
                jnp.asarray(m.d110 / (m.omega0 * m.a**4) * p["damping"]), jnp.asarray(shapes))
        if not omega2[0] > 1e-10 * omega2[-1]:
            raise ValueError(f"model: the panel has a rigid-body mode (lowest omega^2 "
                             f"{omega2[0]:.3g} rad^2/s^2; no boundary condition?), so no "
                             "flutter boundary")
        self._scan_forms[n_scan] = form
        return form

    def full(self, damped: bool, ca: float) -> _Problem:
        if self.dense:
            return _Problem(self._full_form, damped, ca, self.n_track)
        return _SparseProblem(self.matrices, self.yaw, damped, ca, self.n_track)

    def boundary(self, damped: bool, ca: float):
        """(λ of the boundary on the full problem, the scan form that bracketed it, the full
        problem that refined it)."""
        n_scan = self.n_scan
        full = self.full(damped, ca)
        while True:
            form = self.scan_form(n_scan)
            scan = _Problem(form, damped, ca, self.n_track)
            lo, hi = _scan_bracket(scan)
            try:
                return _refine_full(scan, full, lo, hi), form, full
            except _NotConfirmed as err:
                if n_scan >= self.model.n_bending:
                    raise RuntimeError(f"the full FE problem does not confirm the boundary "
                                       f"found on the natural-mode projection ({err})") from None
                n_scan = min(2 * n_scan, self.model.n_bending)


def _coalescence(searches: _Searches):
    lam_c, scan_form, full = searches.boundary(False, 0.0)
    # The pair just past λ_c, from the refinement's own few-eigenvalue problem where it had one.
    mu = (getattr(full, "last_near", None) or full).eig(lam_c * (1 + 2 * REFINE_RTOL))
    pair = mu[np.argsort(-np.abs(mu.imag))[:2]]
    omega_c = math.sqrt(float(np.mean(pair.real)))
    s_c = 1j * np.sqrt(pair[0])
    labels = _boundary_mode_labels(scan_form, lam_c * (1 + 1e-6), 0.0, False,
                                   s_c if s_c.imag > 0 else -s_c)
    return float(lam_c), omega_c, labels


#: Undamped coalescences already found, per (model, yaw, settings): bases, boundaries and
#: studies ask for the same one again.
_COALESCENCES = sparse._LRU(64)


def _cached_coalescence(searches: _Searches, n_modes, n_scan_modes, eigensolver):
    key = sparse.model_key(searches.model)
    key = None if key is None else (key, searches.yaw, n_modes, n_scan_modes, eigensolver)
    return _COALESCENCES.get(key, lambda: _coalescence(searches))


def lambda_coalescence(model: FEModel, yaw_deg: float = 0.0, *, n_modes: int = 12,
                       n_scan_modes: int = 24, eigensolver: str = "sparse") -> float:
    """The undamped coalescence λ alone (as `flutter_boundary(...).lambda_coalescence`, at
    half its cost; cached per model and yaw)."""
    searches = _Searches(model, yaw_deg, n_modes, n_scan_modes, eigensolver)
    return _cached_coalescence(searches, n_modes, n_scan_modes, eigensolver)[0]


def flutter_boundary(model: FEModel, yaw_deg: float = 0.0, ca: float = 0.0, *,
                     n_modes: int = 12, n_scan_modes: int = 24,
                     eigensolver: str = "sparse") -> FlutterBoundary:
    """Both linear flutter boundaries of `model` at yaw `yaw_deg` (degrees) and aerodynamic
    damping coefficient `ca` (see the module docstring for the method).

    **Arguments:**

    - `model`: the assembled panel.
    - `yaw_deg`: flow yaw angle Λ in degrees (from x toward y).
    - `ca`: C_a for `lambda_cr` (`lambda_coalescence` always uses C_a = 0).
    - `n_modes`: the boundaries concern the `n_modes` lowest aeroelastic modes. The full FE
      spectrum also holds close pairs of mesh-level modes whose weak coalescences come at low
      λ, depend on the mesh and vanish with damping; they are not a panel's flutter boundary.
    - `n_scan_modes`: natural modes in the scanning projection to start with (capped at the
      DOF count); doubled until the full FE problem, on which the values are refined, confirms
      the projection's bracket.
    - `eigensolver`: "sparse" (shift-invert solves of the full problem for the few eigenvalues
      tracked, `jaxflutter.sparse`) or "dense" (every eigenvalue of the full problem: the
      reference for small meshes; used anyway when the mesh has too few DOF for ARPACK).
    """
    check_nonnegative("ca", ca)
    searches = _Searches(model, yaw_deg, n_modes, n_scan_modes, eigensolver)
    lam_c, omega_c, labels = _cached_coalescence(searches, n_modes, n_scan_modes, eigensolver)

    # Damped onset.
    lam_cr, scan_form, full = searches.boundary(True, float(ca))
    s_cr = getattr(full, "critical_s", None)  # where Newton's method found it
    if s_cr is None:
        s = full.eig(lam_cr)  # tracked only: the critical one is the least damped
        s_cr = s[np.argmax(s.real)]
    omega_cr = float(abs(s_cr.imag))
    cr_labels = _boundary_mode_labels(scan_form, lam_cr * (1 + 1e-6), float(ca), True, s_cr)

    return FlutterBoundary(
        lambda_coalescence=float(lam_c), coalescence_omega_rad_s=omega_c,
        coalescence_modes=labels, lambda_cr=float(lam_cr),
        cr_omega_rad_s=omega_cr, cr_modes=cr_labels, yaw=float(yaw_deg), ca=float(ca))
