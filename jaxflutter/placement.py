"""Actuator and sensor placement by gain norms (paper eq. 37, Figs. 4, 6, 8, 11).

- **NFCG** (norm of feedback control gain): every candidate element carries an actuator pair on
  its own voltage channel at once; the LQR gain K = R⁻¹ Bᵀ P of the linear reduced model at the
  design λ has one row per element, and NFCG_e = ‖K_e‖₂ (row e). Since K_e = b_eᵀ P / c_R,
  the norm grows with the element's control authority b_e.
- **NKFEG** (norm of Kalman filter estimator gain): every candidate carries a sensor pair on
  its own charge channel; the steady Kalman gain K = P Cᵀ R_e⁻¹ of the filter Riccati equation
  A P + P Aᵀ − P Cᵀ R_e⁻¹ C P + Q_e = 0 has one column per element, NKFEG_e = ‖K^e‖₂.

Choices, stated (DESIGN.md): the candidates are evaluated on the bare panel's reduced model
(the patches' own mass and stiffness are left out of the map; they are in every closed-loop
run). With one channel per element the paper's R_e = C Cᵀ is singular (rank ≤ 2n), and with a
regularised C Cᵀ the gain scales like 1/‖C‖ and ranks the weakest sensors highest, so the NKFEG
map uses R_e = r_e I with r_e the median of c_e c_eᵀ over the candidates (a common
measurement-noise level): it ranks sensing authority. Weights are
`jaxflutter.control.ControlWeights` in the reduced model's units (c_R per channel).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._checks import check_positive
from .assembly import FEModel
from .control import ControlWeights, lqr_weights
from .materials import Piezoelectric
from .piezo import element_coupling_vector
from .riccati import solve_continuous_are
from .rom import ReducedModel, modal_input_output


def element_couplings(model: FEModel, material: Piezoelectric, fibre_angle=0.0,
                      embedded_depth=None) -> Float[Array, "nelem nb"]:
    """K_bφ of a unit-density patch pair on each element alone (row e: element e); bonded, or
    embedded `embedded_depth` below the faces (`jaxflutter.piezo`)."""
    per_element = element_coupling_vector(model, material, fibre_angle, embedded_depth)
    nelem = model.element_bending_dofs.shape[0]
    full = jnp.zeros((nelem, model.n_full_bending))
    full = full.at[jnp.arange(nelem)[:, None], model.element_bending_dofs].add(per_element[None])
    return full[:, model.free_bending]


def _candidate_io(model: FEModel, rom: ReducedModel, material, fibre_angle,
                  embedded_depth=None):
    """Per-element modal actuation (nelem, n) and sensing (nelem, n) of unit-density pairs."""
    couplings = element_couplings(model, material, fibre_angle, embedded_depth)
    act, sens = modal_input_output(model, rom.basis, couplings.T, couplings)
    return act.T, sens


def nfcg_map(model: FEModel, rom: ReducedModel, material: Piezoelectric, lam, yaw_deg=0.0,
             ca=0.0, weights: ControlWeights = ControlWeights(), fibre_angle=0.0,
             embedded_depth=None) -> Float[Array, " nelem"]:
    """NFCG of every element (module docstring); `rom` is projected on `model`'s basis."""
    check_positive("design lambda", lam)
    act, _ = _candidate_io(model, rom, material, fibre_angle, embedded_depth)
    A = rom.linear_state_matrix(lam, yaw_deg, ca)
    Q, _ = lqr_weights(rom, weights)
    B = jnp.concatenate([jnp.zeros_like(act.T), act.T])  # (2n, nelem)
    R = weights.c_r * jnp.eye(B.shape[1])
    K = B.T @ solve_continuous_are(A, B, Q, R) / weights.c_r
    return jnp.linalg.norm(K, axis=1)


def nkfeg_map(model: FEModel, rom: ReducedModel, material: Piezoelectric, lam, yaw_deg=0.0,
              ca=0.0, weights: ControlWeights = ControlWeights(), fibre_angle=0.0,
              embedded_depth=None) -> Float[Array, " nelem"]:
    """NKFEG of every element with the common R_e = r_e I (module docstring)."""
    check_positive("design lambda", lam)
    _, sens = _candidate_io(model, rom, material, fibre_angle, embedded_depth)
    A = rom.linear_state_matrix(lam, yaw_deg, ca)
    C = jnp.concatenate([sens, jnp.zeros_like(sens)], axis=1)  # (nelem, 2n)
    r_e = jnp.median(jnp.sum(sens**2, axis=1))
    Q_e = weights.c_e * jnp.eye(C.shape[1])
    P = solve_continuous_are(A.T, C.T, Q_e, r_e * jnp.eye(C.shape[0]))  # filter ARE (dual)
    return jnp.linalg.norm(P @ C.T / r_e, axis=0)


def select_elements(score, mesh: tuple[int, int], area_fraction: float,
                    symmetric: bool = False, exclude=None) -> np.ndarray:
    """The element indices with the highest `score` (nelem,) covering exactly
    round(`area_fraction` × nelem) elements; with `symmetric`, whole pairs (i, j)/(i, ny−1−j)
    ranked by their mean score (an odd budget on an odd ny takes one centre-row element).
    `exclude` (indices) are never chosen (e.g. elements already taken by actuators)."""
    nx, ny = mesh
    nelem = nx * ny
    if not 0.0 < float(area_fraction) <= 1.0:
        raise ValueError(f"area fraction must lie in (0, 1], got {area_fraction!r}")
    count = int(round(float(area_fraction) * nelem + 1e-9))
    if count < 1:
        raise ValueError(f"area fraction {area_fraction:g} is smaller than one element "
                         f"(1/{nelem} of the panel)")
    score = np.array(score, dtype=float)
    if score.shape != (nelem,):
        raise ValueError(f"score must have shape ({nelem},), got {score.shape}")
    if exclude is not None:
        score[np.asarray(exclude, dtype=int)] = -np.inf
    if np.sum(np.isfinite(score)) < count:
        raise ValueError(f"only {int(np.sum(np.isfinite(score)))} elements are free for "
                         f"{count} patches")
    if not symmetric:
        return np.sort(np.argsort(-score, kind="stable")[:count])
    e = np.arange(nelem)
    i, j = e % nx, e // nx
    mirror = (ny - 1 - j) * nx + i
    groups = sorted({tuple(sorted((int(a), int(b)))) for a, b in zip(e, mirror)},
                    key=lambda g: -np.mean(score[list(g)]))
    chosen: list[int] = []
    for g in groups:
        if not np.all(np.isfinite(score[list(g)])):
            continue
        if len(chosen) + len(set(g)) <= count:
            chosen.extend(set(g))
        if len(chosen) == count:
            break
    if len(chosen) != count:
        raise ValueError(f"a symmetric layout cannot cover exactly {count} elements here; "
                         "choose an even budget or symmetric=False")
    return np.sort(np.asarray(chosen))


#: Share of the patch budget given to actuators (the rest are sensors), and the number of
#: voltage / charge channels a selected layout is grouped into (upstream to downstream).
ACTUATOR_SHARE = 2 / 3
CHANNELS = 2


def _channels(elements: np.ndarray, nx: int, n_channels: int) -> list[list[tuple[int, int]]]:
    """Split elements into `n_channels` groups by their streamwise position i."""
    order = sorted(elements.tolist(), key=lambda e: (e % nx, e // nx))
    parts = np.array_split(np.asarray(order), min(n_channels, len(order)))
    return [[(int(e % nx), int(e // nx)) for e in part] for part in parts]


def layout_from_maps(mesh: tuple[int, int], material: Piezoelectric, nfcg, nkfeg,
                     area_fraction: float, symmetric: bool = True, fibre_angle: float = 0.0,
                     actuator_share: float = ACTUATOR_SHARE, channels: int = CHANNELS,
                     embedded_depth: float | None = None):
    """A layout covering exactly round(`area_fraction` × nelem) elements: the
    `actuator_share` of them with the highest NFCG as actuators, then the highest NKFEG among
    the rest as sensors; each group split streamwise into `channels` channels. Returns the
    `PatchLayout` and its plain-data form (`layout_from_dict` reads it back)."""
    from .piezo import patch_layout

    nx, ny = mesh
    nelem = nx * ny
    if not 0.0 < float(area_fraction) <= 1.0:
        raise ValueError(f"area fraction must lie in (0, 1], got {area_fraction!r}")
    total = int(round(float(area_fraction) * nelem))
    if total < 2:
        raise ValueError(f"area fraction {area_fraction:g} is smaller than two elements (one "
                         f"actuator and one sensor, 2/{nelem} of the panel)")
    n_act = max(1, int(round(actuator_share * total)))
    if total - n_act < 1:
        raise ValueError(f"area fraction {area_fraction:g} leaves no element for a sensor")
    if symmetric and ny % 2 == 0:  # whole mirror pairs
        n_act += n_act % 2
        if (total - n_act) % 2:
            raise ValueError(f"a symmetric layout of {total} elements needs an even budget")
    act = select_elements(nfcg, mesh, n_act / nelem, symmetric)
    sen = select_elements(nkfeg, mesh, (total - n_act) / nelem, symmetric, exclude=act)
    groups = {"actuators": _channels(act, nx, channels), "sensors": _channels(sen, nx, channels)}
    data = {"material": material.name, "fibre_angle": float(fibre_angle),
            "actuators": [[list(p) for p in g] for g in groups["actuators"]],
            "sensors": [[list(p) for p in g] for g in groups["sensors"]]}
    if embedded_depth is not None:
        data["embedded_depth"] = float(embedded_depth)
    return patch_layout(mesh, material, groups["actuators"], groups["sensors"],
                        fibre_angle, embedded_depth=embedded_depth), data
