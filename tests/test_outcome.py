"""Run outcomes: diffrax's results mapped to `Outcome`, one naming function for scalar,
batched and stored outcomes, and runs that end flat, diverged or at `max_steps` named so (with
`throw=True` raising the named failure)."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxflutter as jf
from jaxflutter.outcome import outcome_from_index, outcome_index
from jaxflutter.simulate import lco_batch

CA = 0.01
SHORT = jf.LCOSettings(duration=20.0, window=2.0, samples=256)


def test_outcome_name_of_scalar_batched_and_stored_outcomes():
    assert jf.outcome_name(jf.Outcome.lco) == "lco"
    batched = jax.vmap(lambda x: jf.Outcome.where(x > 0, jf.Outcome.lco, jf.Outcome.diverged))(
        jnp.array([1.0, -1.0, 2.0]))
    assert jf.outcome_name(batched) == ["lco", "diverged", "lco"]
    assert np.array_equal(jf.is_failure(batched), [False, True, False])
    # Integer indices (as a sweep file stores them) name the same outcomes.
    assert jf.outcome_name(outcome_index(batched)) == ["lco", "diverged", "lco"]
    assert jf.outcome_name(int(outcome_index(jf.Outcome.suppressed))) == "suppressed"
    assert jf.outcome_name(outcome_from_index(np.array([[0, 1], [7, 8]]))) == [
        ["flat", "lco"], ["not_suppressed", "suppressed"]]
    for bad in (-1, len(jf.Outcome), 1.0):
        with pytest.raises(ValueError, match="outcome indices"):
            jf.outcome_name(bad)
    with pytest.raises(ValueError, match="outside jit"):
        jax.jit(lambda o: jf.outcome_name(o) and o)(jf.Outcome.lco)


def test_outcome_from_diffrax_maps_every_result():
    to_outcome = jax.jit(lambda r: jf.outcome_from_diffrax(r, jf.Outcome.flat))
    R = diffrax.RESULTS
    expected = {"successful": "flat", "max_steps_reached": "max_steps_reached",
                "event_occurred": "diverged", "dt_min_reached": "solver_failed",
                "max_steps_rejected": "solver_failed", "internal_error": "solver_failed"}
    for name, outcome in expected.items():
        assert jf.outcome_name(to_outcome(getattr(R, name))) == outcome, name


def test_an_event_ends_a_diffrax_solve_with_event_occurred():
    """The closed loop stops a diverging run with a `diffrax.Event`; in this diffrax the result
    is then `event_occurred` (not `successful`), which names the run diverged."""
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda t, y, args: y), diffrax.Dopri8(), 0.0, 10.0, None,
        jnp.array([1.0]), saveat=diffrax.SaveAt(t1=True),
        stepsize_controller=diffrax.PIDController(rtol=1e-8, atol=1e-10),
        event=diffrax.Event(lambda t, y, args, **kwargs: jnp.max(jnp.abs(y)) > 100.0),
        throw=False)
    assert bool(sol.result == diffrax.RESULTS.event_occurred)
    assert jf.outcome_name(jf.outcome_from_diffrax(sol.result, jf.Outcome.lco)) == "diverged"
    assert np.log(100.0) <= float(sol.ts[-1]) < 10.0  # stopped at the step past e^t = 100


@pytest.mark.slow
def test_runs_are_named_by_how_they_ended(aem2_8):
    """Below λ_cr the panel is flat; above it the LCO (W/h ≈ 1.07 at λ = 800) crosses a
    divergence bound of 0.3 (diverged, measures NaN) while the flat run beside it in the same
    sweep is still flat; 5 solver steps stop every member at max_steps_reached. `throw=True`
    raises the failure, naming λ where the sweep knows it."""
    lam_cr = float(jf.critical_pressure(aem2_8, 0.0, CA))
    lams = np.array([0.9 * lam_cr, 800.0])
    low_bound = jf.LCOSettings(duration=20.0, window=2.0, samples=256, divergence_bound=0.3)
    res = jf.lco_sweep(aem2_8, lams, 0.0, CA, low_bound, progress=False)
    assert jf.outcome_name(res.outcome) == ["flat", "diverged"]
    assert [row["status"] for row in res.rows()] == ["flat", "diverged"]
    assert res.w_max_over_h[0] < 1e-4 and np.isnan(res.w_max_over_h[1])
    with pytest.raises(RuntimeError, match=r"1 of 2 runs failed \(λ = 800: diverged\)"):
        jf.lco_sweep(aem2_8, lams, 0.0, CA, low_bound, progress=False, throw=True)
    few_steps = jf.LCOSettings(duration=20.0, window=2.0, samples=256, max_steps=5)
    batch = eqx.filter_jit(lco_batch)
    stopped = batch(aem2_8, lams, jnp.zeros(2), CA, few_steps)
    assert jf.outcome_name(stopped.outcome) == ["max_steps_reached"] * 2
    assert np.all(np.isnan(np.asarray(stopped.w_max_over_h)))
    with pytest.raises(RuntimeError, match="max_steps_reached"):
        batch(aem2_8, lams, jnp.zeros(2), CA, few_steps, throw=True)
