"""Differentiable design: reverse-mode gradients of the closed-loop objectives w.r.t. element
densities and controller weights against central differences, a 0/1 design as a patch layout,
the budget projection against SciPy, and the optimisers (optax transformations and schedules),
their checkpoint, NaN stop and input checks."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import scipy.optimize

import jaxflutter as jf
from jaxflutter import control, design
from jaxflutter.piezo import layout_from_dict, layout_to_dict


@pytest.fixture(scope="module")
def space(design_space_6):
    return design_space_6


@pytest.mark.slow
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


@pytest.mark.slow
def test_objectives_on_a_truth_plant(space):
    """`plant_basis`: the controller stays on the design basis, the runs and objectives are
    the plant's. The design basis as its own plant gives the design model's objectives; a
    6-AEM plant switches on from its own LCO (12 states) and measures on itself (AEMs 3 and 4
    are y-antisymmetric, which this y-symmetric layout leaves at exactly zero: 6, not 4)."""
    rho = jnp.where(jnp.asarray(space.candidates), 0.5, 0.0)
    w0 = design.DesignWeights.from_control_weights(jf.ControlWeights(), 2)
    kw = dict(duration=0.2, final_window=0.1, samples=80)
    own = design.closed_loop_objectives(space, rho, w0, **kw)
    twin = eqx.tree_at(lambda s: s.plant_basis, space, space.basis,
                       is_leaf=lambda x: x is None)
    same = design.closed_loop_objectives(twin, rho, w0, **kw)
    for field in ("cost", "residual", "v_peak", "log_energy", "pass_score"):
        np.testing.assert_allclose(getattr(same, field), getattr(own, field), rtol=1e-9,
                                   err_msg=field)
    six = jf.aeroelastic_modes(jf.assemble(space.panel), 6, 0.0)
    short = jf.LCOSettings(duration=20.0, window=2.0, samples=256)  # the space's
    truth = design.design_space(space.panel, space.basis, space.material,
                                space.actuator_channel, space.sensors, space.lams, 0.0,
                                space.ca, settings=short, plant_basis=six)
    assert truth.x_on.shape == (1, 12)
    plant = design.design_plant_model(truth, rho)
    np.testing.assert_allclose(truth.x_on[0], design.switch_on_states(
        plant, truth.lams, truth.yaws, float(truth.ca), short)[0], rtol=1e-9)
    o = design.closed_loop_objectives(truth, rho, w0, **kw)
    assert bool(o.success[0]) and np.isfinite(float(o.cost[0]))
    assert abs(float(o.cost[0]) / float(own.cost[0]) - 1) > 1e-3  # another panel's runs


@pytest.mark.slow
def test_rest_growth_is_the_linearised_loop_on_the_plant(space, monkeypatch):
    """`rest_growth` on a 6-AEM truth plant: the leading real part of `closed_loop_spectrum`
    with the same controller (the design weights' LQR gain, the Kalman gain of their c_e);
    its derivative along a direction in (a density, log c_R, log c_e, the log per-mode
    weights: what `studies.rest_growth_gains` descends on) matches central differences; a loss
    of the rest growth alone is its mean, with no closed-loop run."""
    rho = jnp.where(jnp.asarray(space.candidates), 0.5, 0.0)
    w0 = design.DesignWeights.from_control_weights(jf.ControlWeights(), 2)
    six = jf.aeroelastic_modes(jf.assemble(space.panel), 6, 0.0)
    truth = eqx.tree_at(lambda s: s.plant_basis, space, six, is_leaf=lambda x: x is None)

    def growth(x):
        weights = design.DesignWeights(x[1], x[3:], x[2])
        return design.rest_growth(truth, rho.at[0].set(x[0]), weights)[0]

    x0 = jnp.concatenate([jnp.array([0.5, w0.log_c_r, w0.log_c_e]), w0.log_mode_weights])
    value_and_grad = jax.jit(jax.value_and_grad(growth))  # one compilation for both

    def value(x):
        return value_and_grad(x)[0]

    rom = design.design_reduced_model(truth, rho)
    gain = design.design_gain(rom, w0, 1000.0, 0.0, float(space.ca))
    direct = control.closed_loop_spectrum(rom, gain, 1000.0, 0.0, float(space.ca),
                                          weights=w0.to_control_weights(space.reference),
                                          plant=design.design_plant_model(truth, rho))
    np.testing.assert_allclose(float(value(x0)), float(direct[0].real), rtol=1e-9)
    assert float(value(x0)) > 0  # the 2-AEM controller spills over into the 6-AEM plant
    direction = jnp.array([0.3, -0.5, 0.8, 0.4, -0.6])
    h = 1e-5
    central = (value(x0 + h * direction) - value(x0 - h * direction)) / (2 * h)
    derivative = value_and_grad(x0)[1] @ direction
    np.testing.assert_allclose(float(derivative), float(central), rtol=1e-5)

    def no_runs(*args, **kwargs):
        raise AssertionError("the rest growth alone needs no closed-loop run")

    monkeypatch.setattr(design, "closed_loop_objectives", no_runs)
    settings = design.OptimizeSettings(cost_weight=0.0, residual_weight=0.0,
                                       rest_growth_weight=2.0)
    loss = design._loss_function(truth, settings, rho, w0)
    (total, measures), _ = design._value_and_grad(loss, "gains", w0, rho, jnp.zeros(()),
                                                  jnp.asarray(truth.actuation_ramp))
    np.testing.assert_allclose(float(total), 2.0 * float(value(x0)), rtol=1e-9)
    assert all(np.isnan(float(m)) for m in measures)


def test_a_nan_loss_stops_the_descent_naming_its_cause():
    """A NaN loss ends `_descend` with the last good design, and the message names what can
    make the loss NaN under the settings: a closed-loop run, or the rest growth's Kalman
    gain."""
    def nan_loss(params, beta, ramp):
        return (jnp.nan, (jnp.nan,) * 3), jnp.zeros(2)

    def stopped(**kwargs):
        settings = design.OptimizeSettings(steps=2, **kwargs)
        params, history, why = design._descend(nan_loss, jnp.ones(2), lambda p: p, settings,
                                               None, "", False, "")
        np.testing.assert_array_equal(params, jnp.ones(2))
        assert history == []
        return why

    assert "a closed-loop run failed" in stopped() and "Kalman" not in stopped()
    why = stopped(cost_weight=0.0, residual_weight=0.0, rest_growth_weight=1.0)
    assert "no stabilising Kalman gain" in why and "closed-loop run failed" not in why


def test_control_weights_carry_the_design_weights(space):
    """`DesignWeights.to_control_weights`: the same LQR gain through `jaxflutter.control`
    (per-mode `mode_weights`) as the design's, and back."""
    rho = jnp.where(jnp.asarray(space.candidates), 0.5, 0.0)
    rom = design.design_reduced_model(space, rho)
    tuned = design.DesignWeights(jnp.log(3e-4), jnp.log(jnp.array([2.0, 0.5])), jnp.log(500.0))
    weights = tuned.to_control_weights(space.reference)
    np.testing.assert_allclose(jf.controller_gain(rom, 1000.0, 0.0, 0.01, weights),
                               design.design_gain(rom, tuned, 1000.0, 0.0, 0.01), rtol=1e-10)
    back = design.DesignWeights.from_control_weights(weights, 2)
    for field in ("log_c_r", "log_mode_weights", "log_c_e"):
        np.testing.assert_allclose(getattr(back, field), getattr(tuned, field), rtol=1e-12)
    with pytest.raises(ValueError, match="mode_weights: 3 factors for a reduced model of 2"):
        jf.controller_gain(rom, 1000.0, 0.0, 0.01, jf.ControlWeights(mode_weights=(1, 1, 1)))
    with pytest.raises(ValueError, match="mode_weights"):
        jf.ControlWeights(mode_weights=(1.0, -1.0))


@pytest.mark.slow
def test_a_pass_rate_loss_is_minus_the_mean_pass_score(space):
    """A soft-pass-rate-only loss (`OptimizeSettings.pass_rate_weight`) is minus the weight
    times the mean pass score of the closed-loop objectives."""
    rho = jnp.where(jnp.asarray(space.candidates), 0.5, 0.0)
    w0 = design.DesignWeights.from_control_weights(jf.ControlWeights(), 2)
    kw = dict(duration=0.3, final_window=0.1, samples=120)
    only = design.OptimizeSettings(cost_weight=0.0, residual_weight=0.0, pass_rate_weight=2.0,
                                   **kw)
    value, _ = design._loss_function(space, only, rho, w0)(rho, w0, 0.0, 0.0)
    o = design.closed_loop_objectives(space, rho, w0, **kw)
    np.testing.assert_allclose(float(value), -2.0 * float(jnp.mean(o.pass_score)), rtol=1e-12)


@pytest.mark.slow
def test_one_compiled_gradient_serves_other_conditions_horizons_channels_and_bases(space):
    """The descents' gradient (`_value_and_grad`) traces the loss's float arrays, its horizon,
    its bases and the space's actuator channels: a loss at another λ and switch-on state,
    horizon, channel assignment and basis — the next stage of a continuation, the other
    layout of a design — reruns the compiled program with its own value, and so does a
    weak-typed start (`DesignWeights.from_control_weights`) after a strongly typed one.
    `descent_loss` is the loss itself."""
    rho = jnp.where(jnp.asarray(space.candidates), 0.5, 0.0)
    w0 = design.DesignWeights.from_control_weights(jf.ControlWeights(), 2)
    settings = design.OptimizeSettings(cost_weight=0.0, residual_weight=0.0,
                                       pass_rate_weight=1.0, duration=0.3, final_window=0.1,
                                       samples=120)
    strong = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=float), w0)
    first = design.descent_loss(space, rho, strong, settings)
    loss = design._loss_function(space, settings, rho, w0)
    np.testing.assert_allclose(first, float(loss(rho, w0, 0.0, 0.0)[0]), rtol=1e-12)
    compiled = design._compiled_value_and_grad._cache_size()
    channel = np.asarray(space.actuator_channel)
    other = eqx.tree_at(lambda s: (s.lams, s.x_on, s.actuator_channel, s.basis.right),
                        space, (1.1 * space.lams, 0.5 * space.x_on,
                                jnp.asarray(np.where(channel >= 0, 1 - channel, -1)),
                                1.01 * space.basis.right))
    second = design.descent_loss(other, rho, w0, dataclasses.replace(settings, duration=0.4))
    assert design._compiled_value_and_grad._cache_size() == compiled and second != first


def _run(ts, q, demanded):
    """A stand-in closed-loop run with one mode whose panel-wide deflection is q."""
    from types import SimpleNamespace

    return SimpleNamespace(ts=ts, q=q[:, None], w=q, voltage_demanded=demanded[:, None])


def test_pass_score_is_the_smooth_lambda_max_rule():
    """`pass_score` > 1/2 exactly where the λ_max rule's margin is positive: below the
    threshold, or returning to rest unsaturated; a run stopped at the divergence bound has a
    finite score that falls the earlier it stops, with its central-difference derivative."""
    rom = type("Rom", (), {"panel_output": jnp.ones((1, 1))})()
    ts = jnp.linspace(0.0, 22.0, 2201)
    wave = jnp.sin(2 * jnp.pi * ts)
    low = jnp.zeros_like(ts)

    def score(q, demanded=low):
        return float(design.pass_score(rom, _run(ts, q, demanded), 2.0, 820.0, 1e3))

    assert score(0.002 * wave) > 0.99  # below the tolerance
    assert score(wave) < 0.5  # a steady LCO: margin ln 0.9
    decaying = jnp.exp(-0.5 * ts) * 1e3 * wave  # above the tolerance at the end, halving
    assert score(decaying) > 0.5
    assert score(decaying, demanded=jnp.full_like(ts, 1000.0)) < 0.5  # but saturated

    def stopped(rate, stop):
        q = jnp.exp(rate * ts) * wave
        return design.pass_score(rom, _run(ts, jnp.where(ts < stop, q, jnp.inf), low),
                                 2.0, 820.0, 1e3)

    early, late = float(stopped(0.5, 10.0)), float(stopped(0.5, 15.0))
    assert 0.0 < early < late < 0.5 and np.isfinite(early)
    grad = float(jax.grad(stopped)(0.3, 15.0))
    h = 1e-6
    fd = (float(stopped(0.3 + h, 15.0)) - float(stopped(0.3 - h, 15.0))) / (2 * h)
    assert grad < 0 and np.isfinite(grad)
    np.testing.assert_allclose(grad, fd, rtol=1e-5)


@pytest.mark.slow
def test_soft_pass_rate_is_the_mean_score_of_the_switch_on_runs(space):
    """`soft_pass_rate`: one score per switch-on state of the λ_max test's over its horizon,
    and their mean (the score of one run: `test_fixed_step_loop_matches_the_adaptive_solution`,
    `test_pass_score_is_the_smooth_lambda_max_rule`)."""
    rom = design.design_reduced_model(space, jnp.where(jnp.asarray(space.candidates), 0.5, 0.0))
    options = dict(v_max=820.0, phases=2, settle_periods=3.0, window_periods=1.0,
                   samples_per_period=40)
    soft = design.soft_pass_rate(rom, 1000.0, 0.0, 0.01, **options)
    assert soft.scores.shape == (2,) and len(soft.outcomes) == 2
    np.testing.assert_allclose(soft.rate, soft.scores.mean())
    _, period, _ = jf.control.switch_on_points(rom, 1000.0, 0.0, 0.01, phases=2)
    np.testing.assert_allclose(soft.duration, 4.0 * float(period), rtol=1e-12)
    assert np.all((soft.scores > 0) & (soft.scores < 1))
    with pytest.raises(ValueError, match="samples_per_period"):
        design.soft_pass_rate(rom, 1000.0, v_max=820.0, samples_per_period=0)


@pytest.fixture(scope="module")
def spillover():
    """A two-channel layout on the 6 × 6 panel with its 2-AEM controller (c_R = 100) and the
    6-AEM truth plant: (case, layout, patched model, plant, weights)."""
    from jaxflutter import studies
    from jaxflutter.cases import load_case
    from jaxflutter.piezo import patch_layout

    case = load_case("isotropic-ss").replace(mesh=(6, 6), basis="aem:2")
    layout = patch_layout((6, 6), jf.pzt5a(), [[(1, 1), (1, 4)], [(2, 1), (2, 4)]],
                          [[(4, 2), (4, 3)]])
    patched = studies.patched_reduced_model(case, layout)
    return (case, layout, patched, patched.reduced_model("aem:6", 0.0),
            jf.ControlWeights(c_r=100.0, c_e=1e3, r_e_regularisation=1.0))


@pytest.mark.slow
def test_pass_score_has_a_gradient_where_the_run_diverges(spillover):
    """The 2-AEM controller on the 6-AEM truth plant at λ = 1000 (it spills over: the loop
    diverges): the design run stops at the divergence bound, its later samples not finite,
    and the derivative of its pass score in log c_R is finite and matches central
    differences (a state held at the bound inside the last step, no 0 × inf)."""
    case, layout, patched, plant, ekf = spillover
    lam, ca = 1000.0, float(case.ca)
    _, period, x_on = control.switch_on_points(plant, lam, 0.0, ca)
    w0 = design.DesignWeights.from_control_weights(ekf, 2)
    duration, window = 22.0 * float(period), 2.0 * float(period)
    v_max = float(layout.material.v_max)

    def run(log_c_r):
        weights = eqx.tree_at(lambda w: w.log_c_r, w0, log_c_r)
        gain = design.design_gain(patched.rom, weights, lam, 0.0, ca)
        return jf.closed_loop(patched.rom, gain, lam, 0.0, ca, v_max=v_max, weights=ekf,
                              duration=duration, settle_window=window, samples=440,
                              smooth=True, x_on=x_on[0], fixed_step=True, plant=plant)

    r = jax.jit(run)(w0.log_c_r)
    assert jf.outcome_name(r.outcome) == "diverged"
    finite = np.asarray(jnp.all(jnp.isfinite(r.q), axis=1))
    assert 0 < finite.sum() < finite.size

    @jax.jit
    @jax.value_and_grad
    def score(log_c_r):
        return design.pass_score(plant, run(log_c_r), window, v_max, 1e3)

    value, derivative = score(w0.log_c_r)
    assert 0.0 < float(value) < 0.5 and np.isfinite(float(derivative))
    h = 1e-5
    central = (score(w0.log_c_r + h)[0] - score(w0.log_c_r - h)[0]) / (2 * h)
    np.testing.assert_allclose(float(derivative), float(central), rtol=1e-5)


@pytest.mark.slow
def test_pass_rate_gains_descend_on_the_test_horizon(spillover):
    """`studies.pass_rate_gains` where every run diverges: its runs are the λ_max test's (22
    periods of the plant's LCO), its first loss is minus `soft_pass_rate` of the start weights
    on the plant, and one Adam step raises the rate (its `rate`, by `descent_loss`, is
    `soft_pass_rate` of the tuned weights)."""
    from jaxflutter import studies

    case, layout, patched, plant, ekf = spillover
    found = studies.pass_rate_gains(case, design_lambda=1000.0, plant_basis="aem:6",
                                    weights=ekf, phases=1, steps=1, patched=patched)
    start = design.soft_pass_rate(patched.rom, 1000.0, 0.0, float(case.ca),
                                  v_max=float(layout.material.v_max), weights=ekf, phases=1,
                                  plant=plant)
    assert start.outcomes == ("diverged",) and found.stopped is None
    np.testing.assert_allclose(found.duration, start.duration, rtol=1e-9)
    np.testing.assert_allclose(found.start_rate, start.rate, rtol=1e-6)
    assert found.loss == [-found.start_rate]
    assert found.start_rate < found.rate < 1.0 and found.weights.c_r != ekf.c_r
    tuned = design.soft_pass_rate(patched.rom, 1000.0, 0.0, float(case.ca),
                                  v_max=float(layout.material.v_max), weights=found.weights,
                                  phases=1, plant=plant)
    np.testing.assert_allclose(found.rate, tuned.rate, rtol=1e-6)
    assert studies.PassRateGains.from_dict(found.to_dict()) == found


@pytest.mark.slow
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
                              open_loop=jf.LCOSettings(closed_loop_rtol=1e-11,
                                                       closed_loop_atol=1e-13), **kw)
    assert bool(fixed.success) and bool(adaptive.success)
    scale = float(jnp.max(jnp.abs(adaptive.w)))
    np.testing.assert_allclose(fixed.w, adaptive.w, rtol=0, atol=1e-7 * scale)
    np.testing.assert_allclose(fixed.voltage_applied, adaptive.voltage_applied, rtol=0,
                               atol=1e-7 * space.v_max)
    with pytest.raises(ValueError, match="fixed_step"):
        jf.closed_loop(rom, gain, lam, 0.0, space.ca, fixed_step=True,
                       noise=jf.ClosedLoopNoise(0, process=0.01), **kw)
    # A step past Dopri8's stability interval (ρΔτ = 6 > 5.3) amplifies the loop's damped
    # modes: a failure, not a suppressed run.
    outside = jf.closed_loop(rom, gain, lam, 0.0, space.ca, fixed_step=6.0, **kw)
    assert outside.outcome_name == "step_unstable" and not bool(outside.success)
    assert bool(fixed.success) and fixed.outcome_name != "step_unstable"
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
    np.testing.assert_allclose(float(o.pass_score[0]), float(design.pass_score(
        rom, fixed, 0.1, space.v_max, jf.LCOSettings().divergence_bound)), rtol=1e-10)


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


@pytest.mark.slow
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
    for field in ("cost", "residual", "v_peak", "log_energy", "pass_score"):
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


def _layout_data(space, binary, material):
    """The layout file's data of a 0/1 design, written out by hand (as the CLI did)."""
    nx = space.sensors.mesh[0]
    channel = np.asarray(space.actuator_channel)
    chosen = np.flatnonzero(binary)
    groups = [[[int(e % nx), int(e // nx)] for e in chosen if channel[e] == c]
              for c in range(int(channel.max()) + 1)]
    return {"material": material, "fibre_angle": 0.0, "actuators": [g for g in groups if g],
            "sensors": [[[4, 2], [4, 3]]]}


def test_a_binary_design_is_a_patch_layout(space):
    """`DesignSpace.layout`: a 0/1 design as the layout file would give it (an empty channel
    dropped, the next renumbered), and the same physics: the panel, actuation and sensing the
    design's own model has at those densities."""
    both = np.isin(np.arange(36), [0, 7, 14, 5, 11])  # channel 0: 0, 7, 14; channel 1: 5, 11
    second = np.isin(np.arange(36), [5, 11, 17])      # channel 1 only
    for binary, used in ((both, [0, 1]), (second, [1])):
        layout = space.layout(binary)
        data = _layout_data(space, binary, "pzt5a")
        assert bool(eqx.tree_equal(layout, layout_from_dict(data, (6, 6), "pzt5a")))
        assert layout_to_dict(layout) == data
        assert layout.n_actuators == len(used)
        model = jf.assemble_with_patches(space.panel, layout)
        designed = design.design_panel_model(space, binary.astype(float))
        for field in ("mass", "linear_stiffness"):
            np.testing.assert_array_equal(getattr(model, field), getattr(designed, field))
        rom = jf.reduced_model(model, space.basis,
                               actuator_coupling=jf.actuator_coupling(model, layout),
                               sensor_coupling=jf.sensor_coupling(model, layout))
        own = design.design_reduced_model(space, binary.astype(float))
        np.testing.assert_allclose(rom.actuation, own.actuation[:, used], rtol=1e-12)
        np.testing.assert_allclose(rom.sensing, own.sensing, rtol=1e-12)
        np.testing.assert_allclose(own.actuation[:, [c for c in (0, 1) if c not in used]], 0.0)
    with pytest.raises(ValueError, match="not an actuator candidate"):
        space.layout(np.isin(np.arange(36), [0, 16]))  # 16 = (4, 2) is the sensor
    with pytest.raises(ValueError, match="no actuator"):
        space.layout(np.zeros(36))
    with pytest.raises(ValueError, match="0/1"):
        space.layout(np.where(both, 0.5, 0.0))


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


def test_default_schedules_are_the_old_continuation():
    """β and q per step: the default schedules give β = penalty × s/(S−1) and q = q_f, or q_f ×
    s/(S−1) with `ramp_continuation`, to the last bit; they are optax's linear schedule up to
    rounding; a schedule given replaces them, a negative one is refused."""
    for steps in (1, 2, 3, 7, 30, 57):
        span = max(steps - 1, 1)
        for penalty, ramp in ((0.5, 3.0), (0.3, 2.7), (0.123456789, 0.1)):
            for continuation in (False, True):
                settings = design.OptimizeSettings(steps=steps, penalty=penalty,
                                                   ramp_continuation=continuation)
                old = [(penalty * (s / span), ramp * (s / span if continuation else 1.0))
                       for s in range(steps)]
                assert settings.continuation(ramp) == old
            linear = optax.linear_schedule(0.0, penalty, span)
            np.testing.assert_allclose([float(design.linear_continuation(penalty, steps)(s))
                                        for s in range(steps + 2)],
                                       [float(linear(s)) for s in range(steps + 2)],
                                       rtol=0, atol=1e-15 * penalty)
    cosine = optax.cosine_decay_schedule(2.0, 4)
    given = design.OptimizeSettings(steps=5, penalty_schedule=optax.constant_schedule(0.2),
                                    ramp_schedule=cosine, ramp_continuation=True)
    assert given.continuation(9.0) == [(0.2, float(cosine(s))) for s in range(5)]
    with pytest.raises(ValueError, match="ramp_schedule.*step 1"):
        design.OptimizeSettings(steps=3, ramp_schedule=lambda s: 1.0 - 2.0 * s).continuation()
    with pytest.raises(ValueError, match="penalty_schedule"):
        design.OptimizeSettings(penalty_schedule=0.5)


def _quadratic(x, beta, ramp):
    return (jnp.sum(x**2), (jnp.sum(x**2), 0.0, 0.0)), 2 * x


def test_descent_takes_an_optax_optimizer_and_its_schedules():
    """`optimizer`: plain gradient descent x ← x − η 2x on Σx² is x₀ (1 − 2η)^k; the default
    is Adam at the learning rate, the same as passing it; β and q come from the schedules."""
    x0 = jnp.array([1.0, -2.0])
    settings = design.OptimizeSettings(steps=4, learning_rate=0.1)
    sgd, _, _ = design._descend(_quadratic, x0, lambda x: x, settings, None, "k", False, "toy",
                                optimizer=optax.sgd(0.1))
    np.testing.assert_allclose(sgd, x0 * 0.8**4, rtol=1e-14)
    default, h_default, _ = design._descend(_quadratic, x0, lambda x: x, settings, None, "k",
                                            False, "toy")
    adam, h_adam, _ = design._descend(_quadratic, x0, lambda x: x, settings, None, "k", False,
                                      "toy", optimizer=optax.adam(0.1))
    np.testing.assert_array_equal(default, adam)
    assert h_default == h_adam
    # A transformation that needs the loss (extra args) gets it: on a plateau it lowers the step.
    plateau = optax.chain(optax.sgd(0.1), optax.contrib.reduce_on_plateau(patience=0,
                                                                           factor=0.5))
    flat = lambda x, beta, ramp: ((jnp.asarray(1.0), (1.0, 0.0, 0.0)), jnp.ones(2))  # noqa: E731
    x, _, _ = design._descend(flat, x0, lambda x: x, settings, None, "k", False, "toy",
                              optimizer=plateau)
    assert float(x0[0] - x[0]) < 4 * 0.1  # smaller steps than plain descent's 4 × 0.1
    seen = []

    def record(x, beta, ramp):
        seen.append((beta, ramp))
        return _quadratic(x, beta, ramp)

    falling = optax.linear_schedule(1.0, 0.0, 3)
    design._descend(record, x0, lambda x: x, dataclasses.replace(settings,
                                                                 penalty_schedule=falling),
                    None, "k", False, "toy", ramp_final=2.0)
    assert seen == [(float(falling(s)), 2.0) for s in range(4)] and seen[0][0] == 1.0


def test_checkpoint_is_atomic_and_a_damaged_one_is_discarded(tmp_path):
    """The checkpoint is an equinox-serialised (params, optimiser state) with a header: no
    temporary file is left behind; a truncated or altered file is discarded with a warning (the
    run starts afresh and overwrites it); a file that is no checkpoint is refused."""
    x0 = jnp.array([1.0, -2.0])
    settings = design.OptimizeSettings(steps=3, learning_rate=0.1)
    direct, h_direct, _ = design._descend(_quadratic, x0, lambda x: x, settings, None, "k",
                                          False, "toy")
    path = tmp_path / "ck"
    design._descend(_quadratic, x0, lambda x: x, settings, path, "k", False, "toy")
    assert [p.name for p in tmp_path.iterdir()] == ["ck"]
    whole = path.read_bytes()
    flipped = bytearray(whole)
    flipped[-3] ^= 0xFF
    for damaged in (whole[: len(whole) - 5], whole[:10], bytes(flipped)):
        path.write_bytes(damaged)
        with pytest.warns(RuntimeWarning, match="corrupt"):
            x, h, _ = design._descend(_quadratic, x0, lambda x: x, settings, path, "k", False,
                                      "toy")
        np.testing.assert_array_equal(x, direct)
        assert h == h_direct and path.read_bytes() == whole
    path.write_bytes(b"PK\x03\x04 an old npz")
    with pytest.raises(ValueError, match="not a jaxflutter checkpoint"):
        design._descend(_quadratic, x0, lambda x: x, settings, path, "k", False, "toy")


@pytest.mark.slow
def test_optimizers_run_projected_descent_and_resume(space, tmp_path, monkeypatch):
    """`optimize_layout`, `optimize_gains` and `optimize_design` with an optax optimiser, on a
    stand-in loss (a quadratic bowl, for speed: the closed-loop loss's gradients are tested
    above). Gradient descent at step 1/2 on |ρ − t|² lands on t in one step, so the projected
    descent gives the budget projection Π(t) of the target, and the joint descent gives both
    targets at once; a rerun resumes from the checkpoint (Adam's state with it) to the same
    result; a run with another optimiser, or of another kind, refuses that checkpoint."""
    rng = np.random.default_rng(3)
    target = jnp.asarray(rng.uniform(-0.5, 1.5, 36))
    w_target = design.DesignWeights(jnp.asarray(2.0), jnp.array([0.5, -1.0]), jnp.asarray(-3.0))

    def bowl(space, settings, density0, weights0):
        def loss(density, weights, beta, ramp):
            value = jnp.sum((density - target) ** 2) + sum(
                jnp.sum((a - b) ** 2) for a, b in zip(jax.tree_util.tree_leaves(weights),
                                                      jax.tree_util.tree_leaves(w_target)))
            return value, (value, 0.0, 0.0)
        return loss

    monkeypatch.setattr(design, "_loss_function", bowl)
    settings = design.OptimizeSettings(steps=3, penalty=0.0)
    sgd = design.optimize_layout(space, 6 / 36, settings, optimizer=optax.sgd(0.5),
                                 progress=False)
    np.testing.assert_allclose(sgd.density, design.project_to_budget(target, 6.0,
                                                                     space.candidates),
                               atol=1e-12)
    gains = design.optimize_gains(space, sgd.density, settings, optimizer=optax.sgd(0.5),
                                  progress=False)
    assert bool(eqx.tree_equal(gains.weights, w_target, rtol=1e-12, atol=1e-12))
    both = design.optimize_design(space, 6 / 36, settings, optimizer=optax.sgd(0.5),
                                  progress=False)
    np.testing.assert_allclose(both.density, sgd.density, atol=1e-12)
    np.testing.assert_array_equal(both.binary, sgd.binary)
    assert bool(eqx.tree_equal(both.weights, w_target, rtol=1e-12, atol=1e-12))
    for run, path in ((lambda **k: design.optimize_layout(space, 6 / 36, settings, **k),
                       tmp_path / "layout.ckpt"),
                      (lambda **k: design.optimize_gains(space, sgd.density, settings, **k),
                       tmp_path / "gains.ckpt"),
                      (lambda **k: design.optimize_design(space, 6 / 36, settings, **k),
                       tmp_path / "design.ckpt")):
        direct = run(progress=False)
        first = run(checkpoint=path, progress=False)
        again = run(checkpoint=path, progress=False)  # resumed: nothing left to do
        for r in (first, again):
            np.testing.assert_array_equal(r.density, direct.density)
            assert bool(eqx.tree_equal(r.weights, direct.weights)) and r.history == direct.history
        with pytest.raises(ValueError, match="another design run"):
            run(checkpoint=path, progress=False, optimizer=optax.sgd(0.05))
    with pytest.raises(ValueError, match="another design run"):  # a layout-only run's
        design.optimize_design(space, 6 / 36, settings, checkpoint=tmp_path / "layout.ckpt",
                               progress=False)


@pytest.mark.parametrize("kwargs, field", [
    ({"steps": 0}, "steps"), ({"learning_rate": float("nan")}, "learning_rate"),
    ({"learning_rate": -1.0}, "learning_rate"), ({"penalty": -1.0}, "penalty"),
    ({"log_energy_weight": -1.0}, "log_energy_weight"),
    ({"pass_rate_weight": -1.0}, "pass_rate_weight"),
    ({"rest_growth_weight": -1.0}, "rest_growth_weight"),
    ({"cost_weight": 0.0, "residual_weight": 0.0}, "must be positive")])
def test_bad_settings(kwargs, field):
    with pytest.raises(ValueError, match=field):
        design.OptimizeSettings(**kwargs)


@pytest.mark.parametrize("area", [0.0, 1.0, -0.2, 0.01])
def test_bad_area_budget(space, area):
    with pytest.raises(ValueError, match="area budget"):
        design.optimize_layout(space, area, progress=False)


def test_objective_correlation_ranks_layouts_and_resumes(space, tmp_path, monkeypatch):
    """`objective_correlation` with a stand-in λ_max (larger for later elements; one layout
    not found): each objective's Spearman ρ is SciPy's over the layouts with a λ_max, and a
    rerun from the checkpoint makes no new λ_max run."""
    import scipy.stats

    from jaxflutter.control import LambdaMaxNotFound
    from jaxflutter.studies import _objectives

    candidates = np.flatnonzero(np.asarray(space.candidates))
    layouts = np.zeros((5, 36))
    for k in range(5):
        layouts[k, candidates[[k, 7 + 3 * k, 20 + k]]] = 1.0
    runs = []

    def stand_in(rom, lambda_cr, **kwargs):
        runs.append(lambda_cr)
        if len(runs) == 3:
            raise LambdaMaxNotFound("not suppressed at the first λ")
        return type("R", (), {"lambda_max": 2.0 * lambda_cr + len(runs)})()

    monkeypatch.setattr(_objectives, "robust_lambda_max", stand_in)
    objectives = {"lambda_cr": lambda rom, lcr, plant: lcr,
                  "minus": lambda rom, lcr, plant: -lcr}
    path = tmp_path / "corr.json"
    r = jf.studies.objective_correlation(space, layouts, objectives, checkpoint=path,
                                         progress=False)
    assert len(runs) == 5 and r.lambda_max[2] is None and "first λ" in r.errors[2]
    found = [k for k in range(5) if k != 2]
    expected = scipy.stats.spearmanr([r.lambda_cr[k] for k in found],
                                     [r.lambda_max[k] for k in found]).statistic
    np.testing.assert_allclose(r.rank_correlation["lambda_cr"], expected)
    np.testing.assert_allclose(r.rank_correlation["minus"], -expected)
    assert r.layouts[0] == tuple(candidates[[0, 7, 20]])
    again = jf.studies.objective_correlation(space, layouts, objectives, checkpoint=path,
                                             progress=False)
    assert len(runs) == 5 and again.to_dict() == r.to_dict()
    # With a truth plant, λ_max is judged on the layout's plant and the objectives get it.
    seen = []
    monkeypatch.setattr(_objectives, "robust_lambda_max", lambda rom, lcr, **kwargs: (
        seen.append(kwargs.get("plant")) or type("R", (), {"lambda_max": lcr})()))
    twin = eqx.tree_at(lambda s: s.plant_basis, space, space.basis, is_leaf=lambda x: x is None)
    given = {"with_plant": lambda rom, lcr, plant: lcr + plant.size}
    truth = jf.studies.objective_correlation(twin, layouts[:3], given, progress=False)
    assert truth.values["with_plant"] == [lcr + 2 for lcr in truth.lambda_cr]
    assert truth.settings["plant_modes"] == 2
    assert len(seen) == 3 and all(p is not None and p.size == 2 for p in seen)
    # NaN values are left out of their objective's ρ; λ_cr's own ρ is reported for scale.
    gappy = {"gappy": lambda rom, lcr, plant: float("nan") if lcr == max(truth.lambda_cr)
             else -lcr}
    r = jf.studies.objective_correlation(space, layouts, gappy, progress=False)
    kept = [k for k in range(5) if r.lambda_cr[k] != max(r.lambda_cr)]
    np.testing.assert_allclose(r.rank_correlation["gappy"], scipy.stats.spearmanr(
        [-r.lambda_cr[k] for k in kept], [r.lambda_max[k] for k in kept]).statistic)
    np.testing.assert_allclose(r.lambda_cr_rank_correlation, scipy.stats.spearmanr(
        r.lambda_cr, r.lambda_max).statistic)
    # Models of the caller's (e.g. each layout's own bases); one that cannot be built is kept
    # with its error.
    rom = design.design_reduced_model(space, layouts[0])

    def models(density):
        if density[candidates[1]] > 0:
            raise ValueError("the panel is unstable at λ = 0")
        return rom, None, 500.0 + density @ np.arange(36)

    r = jf.studies.objective_correlation(space, layouts, {"lcr": lambda rom, lcr, p: lcr},
                                         models=models, progress=False)
    assert r.settings["bases"] == "own" and r.lambda_max[1] is None
    assert "unstable at λ = 0" in r.errors[1] and np.isnan(r.values["lcr"][1])
    assert r.values["lcr"][0] == r.lambda_cr[0] == 500.0 + candidates[[0, 7, 20]].sum()


def test_correlation_layouts_keep_area_and_channels(space):
    """`correlation_layouts`: the reference first, then random layouts and layouts 1, 2, 3
    swaps from it, each with the reference's element count on every channel and only
    candidates; bad references are refused by name."""
    from jaxflutter.studies import correlation_layouts

    channel = np.asarray(space.actuator_channel)
    reference = np.zeros(36)
    for c in (0, 1):
        reference[np.flatnonzero(channel == c)[:2 + c]] = 1.0
    layouts = correlation_layouts(space, reference, random=6, perturbed=6, seed=1)
    assert layouts.shape == (13, 36)
    np.testing.assert_array_equal(layouts[0], reference)
    for d in layouts:
        assert set(np.unique(d)) <= {0.0, 1.0} and not np.any((d > 0) & (channel < 0))
        for c in (0, 1):
            assert np.sum((d > 0) & (channel == c)) == np.sum((reference > 0) & (channel == c))
    assert [int(np.sum((d > 0) & (reference == 0))) for d in layouts[7:]] == [1, 2, 3] * 2
    assert len({tuple(d) for d in layouts[1:7]}) == 6
    np.testing.assert_array_equal(
        layouts, correlation_layouts(space, reference, random=6, perturbed=6, seed=1))
    off = reference.copy()
    off[np.flatnonzero(channel < 0)[0]] = 1.0
    for bad, match in ((off, "not an actuator candidate"), (reference[:5], "reference"),
                       (0.5 * reference, "reference")):
        with pytest.raises(ValueError, match=match):
            correlation_layouts(space, bad)
    with pytest.raises(ValueError, match="random"):
        correlation_layouts(space, reference, random=-1)


def test_candidate_rest_margin_is_minus_the_separated_spectrum(space):
    """`candidate_objectives`' rest margin on the design model as its own plant: by the
    separation principle, minus the largest real part of eig(A − BK) ∪ eig(A − LC)."""
    from jaxflutter.studies import candidate_objectives

    density = jnp.asarray(np.where(space.candidates, 0.5, 0.0))
    rom = design.design_reduced_model(space, density)
    lam, weights = 900.0, jf.ControlWeights(c_r=100.0, c_e=1e3, r_e_regularisation=1.0)
    objectives = candidate_objectives(lam, v_max=820.0, weights=weights)
    assert sorted(objectives) == ["rest_margin", "soft_pass_rate", "suppression_margin"]
    A, B, C = (np.asarray(m) for m in (rom.linear_state_matrix(lam, 0.0, 0.0),
                                       rom.input_matrix(), rom.output_matrix()))
    K = np.asarray(control.controller_gain(rom, lam, weights=weights))
    L = np.asarray(control.kalman_gain(rom, lam, weights=weights))
    separated = np.concatenate([np.linalg.eigvals(A - B @ K), np.linalg.eigvals(A - L @ C)])
    np.testing.assert_allclose(objectives["rest_margin"](rom, 700.0, rom),
                               -separated.real.max(), rtol=1e-8)


def test_layout_correlation_study_judges_the_reference_first_and_resumes(spillover,
                                                                          tmp_path,
                                                                          monkeypatch):
    """`layout_correlation_study` with a stand-in λ_max and stand-in candidates: the
    reference layout is judged first (and only then), the candidates are evaluated at
    `above` × its λ_max, the reference is the first of the 1 + random + perturbed layouts,
    and a rerun from the checkpoints judges nothing."""
    from jaxflutter.studies import _objectives

    case, layout, _, _, weights = spillover
    judged, lams = [], []
    monkeypatch.setattr(_objectives, "robust_lambda_max", lambda rom, lcr, **kwargs: (
        judged.append(kwargs["plant"].size) or type("R", (), {"lambda_max": 2.0 * lcr})()))
    monkeypatch.setattr(_objectives, "candidate_objectives", lambda lam, **kwargs: (
        lams.append(lam) or {"lcr": lambda rom, lcr, plant: lcr}))
    path = tmp_path / "corr.json"
    r = jf.studies.layout_correlation_study(case, layout, plant_basis="aem:6", weights=weights,
                                            random=2, perturbed=2, above=1.5,
                                            checkpoint=path, progress=False)
    assert judged == [6] * 5 and r.plant_basis == "aem:6"
    assert r.correlation.settings["bases"] == "own"
    assert r.reference_lambda_max == r.correlation.lambda_max[0] == 2.0 * r.correlation.lambda_cr[0]
    np.testing.assert_allclose(lams, [1.5 * r.reference_lambda_max])
    assert r.design_lambda == lams[0] and len(r.correlation.layouts) == 5
    assert r.correlation.layouts[0] == tuple(np.flatnonzero(
        np.asarray(layout.actuator_channel) >= 0).tolist())
    again = jf.studies.layout_correlation_study(case, layout, plant_basis="aem:6",
                                                weights=weights, random=2, perturbed=2,
                                                above=1.5, checkpoint=path, progress=False)
    assert len(judged) == 5 and again.to_dict() == r.to_dict()
