"""Differentiable design: reverse-mode gradients of the closed-loop objectives w.r.t. element
densities and controller weights against central differences, the budget projection against
SciPy, and the optimiser's checkpoint, NaN stop and input checks."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

import jaxflutter as jf
from jaxflutter import design


@pytest.fixture(scope="module")
def space(design_space_6):
    return design_space_6


def test_gradients_match_central_differences(space):
    rng = np.random.default_rng(0)
    rho = jnp.asarray(np.where(space.candidates, rng.uniform(0.3, 0.7, 36), 0.0))
    w0 = design.DesignWeights.from_control_weights(jf.ControlWeights(), 2)
    tight = jf.LCOSettings(rtol=1e-9, atol=1e-11)

    def loss(rho, w):
        # With a RAMP q ≠ 0, so the actuation's interpolation is differentiated too (q = 0
        # is the same expression).
        o = design.closed_loop_objectives(space, rho, w, duration=0.3, final_window=0.1,
                                          samples=120, settings=tight, actuation_ramp=3.0)
        return (jnp.sum(o.cost) + 10 * jnp.sum(o.residual) + 1e-3 * jnp.sum(o.v_peak)
                + jnp.sum(o.log_energy))

    f = jax.jit(loss)
    g_rho, g_w = jax.jit(jax.grad(loss, argnums=(0, 1)))(rho, w0)
    h = 1e-4

    def central(plus, minus):
        return (float(f(*plus)) - float(f(*minus))) / (2 * h)

    for e in rng.choice(np.flatnonzero(space.candidates), 5, replace=False):
        fd = central((rho.at[e].add(h), w0), (rho.at[e].add(-h), w0))
        np.testing.assert_allclose(float(g_rho[e]), fd, rtol=1e-4)
    for name, where, ad in (
            ("log_c_r", lambda w: w.log_c_r, g_w.log_c_r),
            ("log_c_e", lambda w: w.log_c_e, g_w.log_c_e),
            ("mode 2", lambda w: w.log_mode_weights, g_w.log_mode_weights[1])):
        bump = (lambda d: jnp.zeros(2).at[1].set(d)) if name == "mode 2" else (lambda d: d)
        plus = eqx.tree_at(where, w0, where(w0) + bump(h))
        minus = eqx.tree_at(where, w0, where(w0) - bump(h))
        np.testing.assert_allclose(float(ad), central((rho, plus), (rho, minus)), rtol=1e-4,
                                   err_msg=name)
    assert np.all(np.asarray(g_rho)[~space.candidates] == 0.0)  # non-candidates do nothing


def test_fixed_step_loop_matches_the_adaptive_solution(space):
    """The design's fixed-step loop (Δτ = 2/ρ) against adaptive Dopri8 at tight tolerances,
    same gain and switch-on state: the same response, not just a stable one."""
    rho = jnp.where(jnp.asarray(space.candidates), 0.5, 0.0)
    rom = design.design_reduced_model(space, rho)
    weights = design.DesignWeights.from_control_weights(jf.ControlWeights(), 2)
    lam = float(space.lams[0])
    gain = design.design_gain(rom, weights, lam, 0.0, space.ca)
    kw = dict(v_max=space.v_max, duration=0.3, settle_window=0.1, samples=120, smooth=True,
              x_on=space.x_on[0])
    fixed = jf.closed_loop(rom, gain, lam, 0.0, space.ca, fixed_step=True, **kw)
    adaptive = jf.closed_loop(rom, gain, lam, 0.0, space.ca,
                              open_loop=jf.LCOSettings(rtol=1e-11, atol=1e-13), **kw)
    assert bool(fixed.success) and bool(adaptive.success)
    scale = float(jnp.max(jnp.abs(adaptive.w)))
    np.testing.assert_allclose(fixed.w, adaptive.w, rtol=0, atol=1e-7 * scale)
    np.testing.assert_allclose(fixed.voltage_applied, adaptive.voltage_applied, rtol=0,
                               atol=1e-7 * space.v_max)
    with pytest.raises(ValueError, match="fixed_step"):
        jf.closed_loop(rom, gain, lam, 0.0, space.ca, fixed_step=True,
                       noise=jf.ClosedLoopNoise(0, process=0.01), **kw)
    # The objectives from that same run, recomputed here in NumPy from Q₀ = diag(ω̂, ω̂),
    # R₀ = c_R,ref I: the cost (trapezoid), the log energy and the residual.
    o = design.closed_loop_objectives(space, rho, weights, duration=0.3, final_window=0.1,
                                      samples=120)
    omega = np.asarray(rom.basis.frequencies_rad_s / rom.omega0)
    x = np.concatenate([np.asarray(fixed.q), np.asarray(fixed.q_dot)], axis=1)
    energy = x**2 @ np.concatenate([omega, omega])
    u = np.asarray(fixed.voltage_applied)
    ts = np.asarray(fixed.ts)
    integrand = energy + space.reference.c_r * np.sum(u**2, axis=1)
    cost = np.sum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(ts))
    np.testing.assert_allclose(float(o.cost[0]), cost, rtol=1e-10)
    np.testing.assert_allclose(float(o.log_energy[0]),
                               np.mean(np.log(energy / energy[0] + design.ENERGY_FLOOR)),
                               rtol=1e-10)
    late = ts >= 0.3 - 0.1
    np.testing.assert_allclose(float(o.residual[0]),
                               np.sqrt(np.mean(np.asarray(fixed.w)[late] ** 2)), rtol=1e-10)


def test_actuation_ramp_scales_authority_not_mass(space):
    """RAMP q: actuation ∝ ρ / (1 + q (1 − ρ)), mass and stiffness ∝ ρ; 0/1 layouts unchanged."""
    ramped = dataclasses.replace(space, actuation_ramp=3.0)
    cand = jnp.asarray(space.candidates)
    for rho, ratio in ((0.5, 0.5 / 2.5 / 0.5), (1.0, 1.0)):
        density = jnp.where(cand, rho, 0.0)
        lin, ramp = (design.design_reduced_model(s, density) for s in (space, ramped))
        np.testing.assert_allclose(ramp.actuation, ratio * lin.actuation, rtol=1e-12)
        np.testing.assert_allclose(ramp.stiffness, lin.stiffness, rtol=1e-12)
        np.testing.assert_allclose(ramp.sensing, lin.sensing, rtol=1e-12)


def test_flight_conditions_are_a_vmapped_batch(space):
    """Several (λ, yaw) at once, each with its own switch-on state, give each condition's own
    objectives (one layout, many flight states): swapping the conditions swaps the results."""
    x_on = jnp.stack([space.x_on[0], 0.8 * space.x_on[0]])

    rho = jnp.where(jnp.asarray(space.candidates), 0.5, 0.0)
    w0 = design.DesignWeights.from_control_weights(jf.ControlWeights(), 2)

    @jax.jit
    def run(flight, state):  # the space is closed over: its layout data stay concrete
        conditions = eqx.tree_at(lambda s: (s.lams, s.yaws, s.x_on), space,
                                 (jnp.array([1000.0, 1100.0])[flight],
                                  jnp.array([0.0, 30.0])[flight], x_on[state]))
        return design.closed_loop_objectives(conditions, rho, w0, duration=0.2,
                                             final_window=0.1, samples=80)

    same, swap = jnp.array([0, 1]), jnp.array([1, 0])
    batch, swapped = run(same, same), run(swap, swap)
    for field in ("cost", "residual", "v_peak", "log_energy"):
        np.testing.assert_allclose(getattr(batch, field), getattr(swapped, field)[::-1],
                                   rtol=1e-12, err_msg=field)
    # Each member uses its own (λ, yaw), not only its own state.
    assert float(run(swap, same).cost[0]) != float(batch.cost[0])
    assert float(batch.cost[0]) != float(batch.cost[1])


def test_switch_on_phases_repeat_each_condition(space):
    """`switch_on_phases=2`: the condition twice, switched on at the LCO's last sample (the
    one-phase state) and half a period before it."""
    settings = jf.LCOSettings(duration=20.0, window=2.0, samples=256)
    two = design.design_space(space.panel, space.basis, space.material, space.actuator_channel,
                              space.sensors, [1000.0], 0.0, 0.01, settings=settings,
                              switch_on_phases=2)
    np.testing.assert_array_equal(two.lams, [1000.0, 1000.0])
    np.testing.assert_allclose(two.x_on[0], space.x_on[0], rtol=1e-12)
    rom = design.design_reduced_model(space, jnp.where(jnp.asarray(space.candidates), 0.5, 0.0))
    developed = jf.lco_response(rom, 1000.0, 0.0, 0.01, settings)
    period = 2 * np.pi / float(developed.frequency_rad_s / rom.omega0)
    ts = np.asarray(developed.window.ts)
    i = int(np.argmin(np.abs(ts - (ts[-1] - period / 2))))
    np.testing.assert_allclose(two.x_on[1], np.concatenate([developed.window.q[i],
                                                            developed.window.q_dot[i]]),
                               rtol=1e-6, atol=1e-9 * float(jnp.max(jnp.abs(two.x_on))))
    with pytest.raises(ValueError, match="switch_on_phases"):
        design.design_space(space.panel, space.basis, space.material, space.actuator_channel,
                            space.sensors, [1000.0], switch_on_phases=0)


def test_budget_projection_is_the_euclidean_one():
    rng = np.random.default_rng(1)
    theta = rng.normal(0.4, 0.6, 12)
    mask = np.ones(12, dtype=bool)
    mask[[2, 7]] = False
    rho = np.asarray(design.project_to_budget(theta, 3.0, mask))
    free = np.flatnonzero(mask)
    ref = scipy.optimize.minimize(
        lambda r: np.sum((r - theta[free]) ** 2), np.full(free.size, 0.3),
        jac=lambda r: 2 * (r - theta[free]), bounds=[(0, 1)] * free.size,
        constraints={"type": "eq", "fun": lambda r: np.sum(r) - 3.0}, method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 500})
    np.testing.assert_allclose(rho[free], ref.x, atol=1e-6)
    assert np.all(rho[~mask] == 0.0) and abs(rho.sum() - 3.0) < 1e-9


def test_descent_stops_on_nan_and_keeps_the_last_good_design(tmp_path):
    def value_and_grad(x, beta, ramp):
        bad = x[0] < 0.5
        value = jnp.where(bad, jnp.nan, jnp.sum(x**2))
        return (value, (value, 0.0, 0.0)), 2 * x

    settings = design.OptimizeSettings(steps=50, learning_rate=0.2)
    x, history, stopped = design._descend(value_and_grad, jnp.array([1.0, 2.0]), lambda x: x,
                                          settings, None, "toy", False, "toy")
    assert "NaN" in stopped and len(history) >= 1
    # The design kept is the last one whose loss was finite (the one logged last).
    assert float(x[0]) >= 0.5
    np.testing.assert_allclose(history[-1]["loss"], float(jnp.sum(x**2)))
    # Checkpoints resume where they stopped.
    path = tmp_path / "ck.npz"
    short = design.OptimizeSettings(steps=3, learning_rate=0.2)
    ok = lambda x, beta, ramp: ((jnp.sum(x**2), (jnp.sum(x**2), 0.0, 0.0)), 2 * x)  # noqa: E731
    x3, h3, _ = design._descend(ok, jnp.array([1.0, 2.0]), lambda x: x, short, path, "k", False,
                                "toy")
    longer = design.OptimizeSettings(steps=5, learning_rate=0.2)
    x5, h5, _ = design._descend(ok, jnp.array([1.0, 2.0]), lambda x: x, longer, path, "k",
                                False, "toy")
    x5_direct, _, _ = design._descend(ok, jnp.array([1.0, 2.0]), lambda x: x, longer, None, "k",
                                      False, "toy")
    assert len(h5) == 5 and h5[:3] == h3
    np.testing.assert_allclose(x5, x5_direct, rtol=1e-12)
    with pytest.raises(ValueError, match="another design run"):
        design._descend(ok, jnp.array([1.0, 2.0]), lambda x: x, longer, path, "other", False,
                        "toy")
    # Continuation: the penalty and (on request) the RAMP q grow linearly to their final values.
    seen = []

    def record(x, beta, ramp):
        seen.append((float(beta), float(ramp)))
        return ok(x, beta, ramp)

    for continuation, ramps in ((False, [3.0, 3.0, 3.0]), (True, [0.0, 1.5, 3.0])):
        seen.clear()
        design._descend(record, jnp.array([1.0, 2.0]), lambda x: x,
                        design.OptimizeSettings(steps=3, penalty=0.5,
                                                ramp_continuation=continuation),
                        None, "k", False, "toy", ramp_final=3.0)
        assert seen == [(0.0, ramps[0]), (0.25, ramps[1]), (0.5, ramps[2])]


@pytest.mark.parametrize("kwargs, field", [
    ({"steps": 0}, "steps"), ({"learning_rate": float("nan")}, "learning_rate"),
    ({"learning_rate": -1.0}, "learning_rate"), ({"penalty": -1.0}, "penalty"),
    ({"log_energy_weight": -1.0}, "log_energy_weight"),
    ({"cost_weight": 0.0, "residual_weight": 0.0}, "must be positive")])
def test_bad_settings(kwargs, field):
    with pytest.raises(ValueError, match=field):
        design.OptimizeSettings(**kwargs)


@pytest.mark.parametrize("area", [0.0, 1.0, -0.2, 0.01])
def test_bad_area_budget(space, area):
    with pytest.raises(ValueError, match="area budget"):
        design.optimize_layout(space, area, progress=False)
