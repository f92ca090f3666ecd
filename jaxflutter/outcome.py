"""How a run ended: one enumeration (`Outcome`) for the open-loop LCO runs, the closed-loop
suppression runs and the λ_max records, carried through `vmap` as an array of indices (as
diffrax's `RESULTS`).

An LCO run (`jaxflutter.simulate`) ends `flat`, `lco` or `not_periodic` when it reached its end
inside the divergence bound; a closed-loop run (`jaxflutter.control`) ends `suppressed` or
`not_suppressed`. Any run can end `diverged`, `max_steps_reached` or `solver_failed` (the
failures, `is_failure`); a closed loop whose open loop diverged before switch-on ends
`open_loop_diverged`, a fixed-step closed loop whose step amplifies a damped mode
`step_unstable`, and a λ at which no LQR gain stabilises the linear model (a sweep that
redesigns the controller per λ) `not_stabilisable`. A λ of `robust_lambda_max` whose loop is
unstable about rest is not run and its runs are recorded `rest_unstable`.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Int


class Outcome(eqx.Enumeration):
    """How a run ended (module docstring); `outcome_name` names one or a batch of them."""

    flat = "the panel stayed flat: the window's amplitude is below `flat_tolerance`"
    lco = "a steady limit-cycle oscillation"
    not_periodic = ("neither flat nor a steady periodic oscillation over the window: a slow "
                    "transient near λ_cr or quasi-periodic motion; run longer")
    diverged = "the state left the divergence bound or became non-finite"
    max_steps_reached = "the solver reached `max_steps` before the end of the run; raise it"
    solver_failed = "the ODE solver failed (step size too small or another diffrax failure)"
    open_loop_diverged = "the open loop diverged before switch-on: no developed LCO to suppress"
    not_suppressed = "the closed loop's W_max/h over the final window stayed above the tolerance"
    suppressed = "the closed loop's W_max/h over the final window fell below the tolerance"
    # Last, so that the indices stored in files before it was added keep their meaning.
    step_unstable = ("the fixed step left the solver's stability region for a damped mode of "
                     "the loop: the computed response is not the ODE's; use a smaller step")
    not_stabilisable = ("no controller: (A, B) is not stabilisable at this λ (an unstable mode "
                        "the actuators cannot reach), so the LCO cannot be suppressed")
    rest_unstable = ("not run: the loop linearised about rest (plant, LQR and steady Kalman "
                     "gains) is unstable at this λ, so the panel cannot be held flat whatever "
                     "the switch-on state (`robust_lambda_max`)")


# Index order (equinox numbers the items in the order of the class body).
_NAMES = tuple(Outcome._name_to_item)
_MESSAGES = tuple(Outcome[getattr(Outcome, name)] for name in _NAMES)
_FAILURES = ("diverged", "max_steps_reached", "solver_failed", "open_loop_diverged",
             "step_unstable", "not_stabilisable")


def outcome_index(outcome: Outcome) -> Int[Array, "..."]:
    """The integer index (any batch shape) of `outcome`, e.g. to store it in a file."""
    return jax.tree_util.tree_leaves(outcome)[0]


def outcome_from_index(index) -> Outcome:
    """An `Outcome` (batch shape of `index`) from integer indices, e.g. read from a file."""
    index = np.asarray(index)
    if not np.issubdtype(index.dtype, np.integer) or np.any((index < 0)
                                                             | (index >= len(_NAMES))):
        raise ValueError(f"outcome indices must be integers in 0..{len(_NAMES) - 1}, got "
                         f"{index!r}")
    structure = jax.tree_util.tree_structure(Outcome.flat)
    return jax.tree_util.tree_unflatten(structure, [index.astype(np.int32)])


def outcome_name(outcome) -> str | list[str]:
    """The name(s) of `outcome`: an `Outcome` (scalar or batched, e.g. from a vmapped run) or
    integer indices (int or array). A scalar gives a `str`, a batch a (nested) `list` of them.
    Needs concrete values (outside `jit`)."""
    value = outcome_index(outcome) if isinstance(outcome, Outcome) else outcome
    if isinstance(value, jax.core.Tracer):
        raise ValueError("outcome_name needs a concrete outcome: call it outside jit")
    index = np.asarray(value)
    outcome_from_index(index)  # refuses what is no outcome index
    names = np.asarray(_NAMES, dtype=object)[index]
    return str(names) if index.ndim == 0 else names.tolist()


def is_failure(outcome: Outcome) -> Bool[Array, "..."]:
    """Whether `outcome` (any batch shape) is a failure: diverged, max_steps_reached,
    solver_failed, open_loop_diverged, step_unstable or not_stabilisable."""
    failed = jnp.zeros(jnp.shape(outcome_index(outcome)), dtype=bool)
    for name in _FAILURES:
        failed = failed | (outcome == getattr(Outcome, name))
    return failed


def outcome_from_diffrax(result: diffrax.RESULTS, successful: Outcome) -> Outcome:
    """The outcome of a solve that ended with diffrax's `result` (scalar): `successful` where
    it succeeded, `max_steps_reached`, `diverged` for `event_occurred` (jaxflutter's only event
    stops a run at the divergence bound), `solver_failed` for anything else."""
    return Outcome.where(
        result == diffrax.RESULTS.successful, successful,
        Outcome.where(result == diffrax.RESULTS.event_occurred, Outcome.diverged,
                      Outcome.where(result == diffrax.RESULTS.max_steps_reached,
                                    Outcome.max_steps_reached, Outcome.solver_failed)))


def failure_error_if(x, outcome: Outcome, where: str):
    """`x`, with a runtime error (`eqx.EquinoxRuntimeError`, a `RuntimeError`) if any member
    of the batched `outcome` is a failure, naming the outcome. Works under jit and vmap."""
    failed = is_failure(outcome)
    index = jnp.max(jnp.where(failed, outcome_index(outcome), 0))
    messages = [f"{where}: a run ended {name} ({message}); pass throw=False to keep going "
                "and read each run's `outcome`" for name, message in zip(_NAMES, _MESSAGES)]
    return eqx.branched_error_if(x, jnp.any(failed), index, messages)


def raise_failures(outcome, lams, where: str) -> None:
    """Host side: a `RuntimeError` naming every λ whose run failed and its outcome.
    `outcome`: an `Outcome` or indices (m,); `lams` (m,)."""
    names = outcome_name(outcome)
    names = [names] if isinstance(names, str) else names
    bad = [(float(lam), name) for lam, name in zip(np.atleast_1d(lams), names)
           if name in _FAILURES]
    if bad:
        listed = ", ".join(f"λ = {lam:g}: {name}" for lam, name in bad)
        raise RuntimeError(f"{where}: {len(bad)} of {len(names)} runs failed ({listed}); "
                           "pass throw=False to keep going and read each run's `outcome`")
