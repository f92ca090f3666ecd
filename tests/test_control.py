"""The EKF tracking an LCO from a wrong estimate, and the saturated LQR + EKF closed loop
suppressing the LCO of `isotropic-ss` at λ = 1400 (paper Fig. 5)."""

import dataclasses
import json

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import trapezoid

import jaxflutter as jf
from jaxflutter import control

CA = 0.01


@pytest.mark.slow  # a long integration check: make test-all
def test_ekf_tracks_the_lco_from_a_wrong_estimate(controlled_rom):
    rom = controlled_rom
    zero_gain = jnp.zeros((rom.actuation.shape[1], 2 * rom.size))  # no control: pure estimation
    r = control.closed_loop(rom, zero_gain, 800.0, 0.0, CA, v_max=820.0, duration=3.0,
                            samples=1500)
    assert bool(r.success)
    q = np.asarray(r.q)
    err = np.linalg.norm(q - np.asarray(r.q_estimate), axis=1) / np.max(np.linalg.norm(q, axis=1))
    assert err[0] > 0.5  # started from X̂ = 0
    period = 2 * np.pi * float(rom.omega0) / 232.0  # τ per LCO cycle at λ = 800
    first = float(r.ts[np.argmax(err < 0.01)])
    assert np.all(err[np.asarray(r.ts) >= first] < 0.01)
    assert first < 5 * period, f"< 1 % after {first / period:.1f} cycles"
    np.testing.assert_allclose(float(r.w_max_over_h_controlled), float(r.w_max_over_h_open_loop),
                               rtol=1e-3)  # the LCO itself is untouched


def test_lco_at_1400_is_suppressed_with_clipped_voltage(controlled_rom):
    rom = controlled_rom
    gain = control.controller_gain(rom, 1400.0, 0.0, CA)
    r = control.closed_loop(rom, gain, 1400.0, 0.0, CA, v_max=820.0)
    assert bool(r.success) and bool(r.suppressed) and r.outcome_name == "suppressed"
    assert float(r.w_max_over_h_open_loop) > 1.5
    np.testing.assert_allclose(float(r.v_peak), 820.0)  # the clip is active …
    assert float(r.v_peak_demanded) > 820.0  # … the controller asked for more
    # The control energy ∫ Σ V² dt (V² s) against SciPy's trapezoid, below the clip's bound.
    u, ts, omega0 = np.asarray(r.voltage_applied), np.asarray(r.ts), float(rom.omega0)
    energy = float(r.control_energy(rom.omega0))
    np.testing.assert_allclose(energy, trapezoid(np.sum(u**2, axis=1), ts) / omega0,
                               rtol=1e-12)
    assert 0 < energy < u.shape[1] * 820.0**2 * ts[-1] / omega0
    period = 2 * np.pi * float(rom.omega0) / 311.0  # τ per LCO cycle at λ = 1400
    after = np.asarray(r.ts) > 20 * period
    assert np.max(np.abs(np.asarray(r.w)[after])) < 0.01  # flat within 20 cycles


@pytest.mark.slow  # a long integration check: make test-all
def test_smooth_saturation_suppresses_below_the_clip(controlled_rom):
    """`smooth=True` (V_max tanh(V / V_max) in place of the clip) suppresses the same LCO
    with a peak below V_max."""
    gain = control.controller_gain(controlled_rom, 1400.0, 0.0, CA)
    smooth = control.closed_loop(controlled_rom, gain, 1400.0, 0.0, CA, v_max=820.0,
                                 smooth=True, duration=5.0)
    assert float(smooth.v_peak) < 820.0 and bool(smooth.suppressed)



def test_other_weights_reuse_the_compiled_controller_and_loop(controlled_rom):
    """The weights are traced arguments of the compiled solves, as λ is (`_weights_fields`):
    a second set, with per-mode factors where the first has none, reruns the compiled LQR gain
    and closed loop, each with its own result, rather than compiling them again (minutes on a
    12 × 12 truth plant: the robust λ_max judge of each tuned controller); no factors is
    factors 1, to the bit."""
    rom = controlled_rom
    ones = jf.ControlWeights(c_r=1e-3, mode_weights=(1.0, 1.0))
    for with_ones, without in zip(control.lqr_weights(rom, ones), control.lqr_weights(
            rom, dataclasses.replace(ones, mode_weights=None))):
        np.testing.assert_array_equal(with_ones, without)  # (Q, R) to the bit
    sets = (jf.ControlWeights(c_r=1e-3),
            jf.ControlWeights(c_r=2e-3, c_e=500.0, p0=2.0, mode_weights=(2.0, 0.5)))
    peaks, compiled = [], []
    for w in sets:
        gain = control.controller_gain(rom, 1400.0, 0.0, CA, w)
        run = control.closed_loop(rom, gain, 1400.0, 0.0, CA, v_max=820.0, weights=w,
                                  duration=0.5, settle_window=0.2, samples=100)
        peaks.append(float(run.v_peak_demanded))
        compiled.append((control._controller_gain._cached._cache_size(),
                         control._closed_loop._cached._cache_size()))
    assert compiled[1] == compiled[0] and peaks[0] != peaks[1]
    scaled = control.controller_gain(rom, 1400.0, 0.0, CA, dataclasses.replace(
        sets[1], c_q=10.0, c_r=2e-2))  # K depends on c_Q / c_R alone, traced or not
    np.testing.assert_allclose(scaled, control.controller_gain(rom, 1400.0, 0.0, CA, sets[1]),
                               rtol=1e-8)


def test_noise_samples_have_the_stated_intensity(controlled_rom):
    _, R_e = control.kalman_weights(controlled_rom)
    noise = control.ClosedLoopNoise(3, process=0.2, measurement=0.5, interval=0.01)
    ts, values = noise.samples(400.0, 2, R_e)
    assert ts.shape == (40001,) and values.shape == (40001, 4)
    np.testing.assert_allclose(float(ts[-1]), 400.0)
    cov = np.cov(np.asarray(values).T) * 0.01  # × Δτ: the white-noise intensity
    np.testing.assert_allclose(np.diag(cov[:2, :2]), 0.2**2, rtol=0.05)
    np.testing.assert_allclose(cov[2:, 2:], 0.5**2 * np.asarray(R_e), rtol=0.05)
    assert abs(cov[0, 1]) < 0.05 * 0.2**2 and np.all(np.abs(cov[:2, 2:]) < 0.05 * np.sqrt(
        0.2**2 * 0.5**2 * np.diag(np.asarray(R_e))))
    again = control.ClosedLoopNoise(3, process=0.2, measurement=0.5).samples(400.0, 2, R_e)[1]
    other = control.ClosedLoopNoise(4, process=0.2, measurement=0.5).samples(400.0, 2, R_e)[1]
    np.testing.assert_array_equal(again, values)
    assert not np.allclose(other, values)
    for field, kwargs in (("process", {"process": -1.0}), ("measurement", {"measurement": -1.0}),
                          ("interval", {"interval": 0.0})):
        with pytest.raises(ValueError, match=field):
            control.ClosedLoopNoise(0, **kwargs)


@pytest.mark.slow  # a long integration check: make test-all
def test_closed_loop_under_noise(controlled_rom):
    """Zero noise is the noiseless run; process noise at σ_p = 0.01 is rejected; the residual
    motion under measurement noise grows linearly with σ_m (the loop is linear near w = 0)."""
    rom = controlled_rom
    gain = control.controller_gain(rom, 1400.0, 0.0, CA)
    options = dict(v_max=820.0, duration=3.0, samples=1500)  # the EKF test's run: compiled once
    quiet = control.closed_loop(rom, gain, 1400.0, 0.0, CA, **options)

    def run(process, measurement):
        return control.closed_loop(rom, gain, 1400.0, 0.0, CA, **options,
                               noise=control.ClosedLoopNoise(7, process, measurement))

    silent = run(0.0, 0.0)
    np.testing.assert_allclose(np.asarray(silent.w), np.asarray(quiet.w), atol=1e-6)
    shaken = run(0.01, 0.0)
    assert bool(shaken.suppressed)
    rms = []
    for sigma in (1e-3, 2e-3):
        r = run(0.0, sigma)
        assert bool(r.success)
        late = np.asarray(r.ts) > 2.0
        rms.append(np.sqrt(np.mean(np.asarray(r.w)[late] ** 2)))
    assert rms[0] > 1e-3  # measurement noise drives the loop …
    np.testing.assert_allclose(rms[1] / rms[0], 2.0, rtol=0.05)  # … linearly


@pytest.mark.slow  # a long integration check: make test-all
def test_suppression_sweep_matches_single_runs(controlled_rom):
    """The vectorised λ check (`lambda_max(check_points=…)`) gives the single runs' results,
    and a run lasts 22 LCO periods."""
    rom = controlled_rom
    options = dict(samples=1500)
    sweep = control.suppression_sweep(rom, [1400.0, 2600.0], v_max=820.0, ca=CA, **options)
    singles = []
    for k, lam in enumerate((1400.0, 2600.0)):
        gain = control.controller_gain(rom, lam, 0.0, CA)
        single = control.suppression_run(rom, gain, lam, 0.0, CA, v_max=820.0, **options)
        singles.append(single)
        assert bool(sweep.suppressed[k]) == bool(single.suppressed)
        assert jf.outcome_name(sweep.outcome)[k] == single.outcome_name
        # Batched and single solves agree to the closed loop's tolerance (rtol 1e-6).
        np.testing.assert_allclose(float(sweep.w_max_over_h_controlled[k]),
                                   float(single.w_max_over_h_controlled), rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(float(sweep.v_peak_demanded[k]),
                                   float(single.v_peak_demanded), rtol=1e-5)
    assert bool(sweep.suppressed[0])
    np.testing.assert_allclose(float(singles[0].ts[-1]) * 311.0 / float(rom.omega0) / (2 * np.pi),
                               22.0, rtol=0.1)  # 22 periods of the LCO at λ = 1400 (311 rad/s)


@pytest.mark.slow  # a long integration check: make test-all
def test_switch_on_phases_judge_the_worst_run(controlled_rom):
    """`switch_on_phases=2`: the controller switched on at the developed LCO's last sample and
    half a period earlier; suppressed only if both runs are, the worst run's amplitude and the
    larger demanded peak (checked against the two single runs)."""
    rom, lam = controlled_rom, 1400.0
    gain = control.controller_gain(rom, lam, 0.0, CA)
    two = control.suppression_run(rom, gain, lam, 0.0, CA, v_max=820.0, samples=1500,
                                       switch_on_phases=2)
    developed = jf.lco_response(rom, lam, 0.0, CA)
    period = 2 * np.pi / float(developed.frequency_rad_s / rom.omega0)
    ts = np.asarray(developed.window.ts)
    singles = []
    for t_on in (ts[-1], ts[-1] - period / 2):
        i = int(np.argmin(np.abs(ts - t_on)))
        x_on = jnp.concatenate([developed.window.q[i], developed.window.q_dot[i]])
        singles.append(control.closed_loop(rom, gain, lam, 0.0, CA, v_max=820.0,
                                           duration=jnp.asarray(22 * period),
                                           settle_window=jnp.asarray(2 * period),
                                           samples=1500, x_on=x_on))
    np.testing.assert_allclose(float(two.w_max_over_h_controlled),
                               max(float(r.w_max_over_h_controlled) for r in singles),
                               rtol=1e-5)  # the closed loop's tolerance is rtol 1e-6
    np.testing.assert_allclose(float(two.v_peak_demanded),
                               max(float(r.v_peak_demanded) for r in singles), rtol=1e-5)
    assert bool(two.suppressed) == all(bool(r.suppressed) for r in singles)
    assert two.outcome_name == ("suppressed" if bool(two.suppressed) else "not_suppressed")
    assert float(singles[0].w[0]) != float(singles[1].w[0])  # two different switch-on states
    with pytest.raises(ValueError, match="switch_on_phases"):
        control.suppression_run(rom, gain, lam, 0.0, CA, v_max=820.0, switch_on_phases=0)


@pytest.mark.slow  # a long integration check: make test-all
def test_lambda_max_brackets_the_suppression_boundary(controlled_rom, monkeypatch):
    """λ_max of the default layout: suppressed at λ_max, not at the failing bracket point, and
    the ratio is λ_max / λ_cr (coarse bisection; the options reuse the compiled single run)."""
    rom = controlled_rom
    lam_cr = jf.critical_pressure(rom, 0.0, CA)
    result = control.lambda_max(rom, lam_cr, v_max=820.0, ca=CA, rtol=0.05, samples=1500)
    assert result.lambda_max < result.lambda_fail <= 1.05 * result.lambda_max + 1e-9
    assert result.lambda_max > 1400.0  # the Fig. 5 case is suppressed
    np.testing.assert_allclose(result.ratio, result.lambda_max / lam_cr)
    runs = {run.lam: run for run in result.runs}
    assert runs[result.lambda_max].outcome == "suppressed"
    assert not runs[result.lambda_fail].suppressed
    # Every run says why it was (not) suppressed, consistently with its flag.
    for run in result.runs:
        assert run.suppressed == (run.outcome == "suppressed")
        assert run.outcome in ("suppressed", "not_suppressed", "diverged", "max_steps_reached",
                               "solver_failed", "open_loop_diverged")
    record = json.loads(json.dumps(result.to_dict()))
    assert record["runs"][0] == result.runs[0]._asdict() and record["check"] == []
    checked = dataclasses.replace(result, check=(jf.LambdaMaxCheck(1400.0, True, "suppressed"),))
    assert checked.to_dict()["check"] == [{"lam": 1400.0, "suppressed": True,
                                           "outcome": "suppressed"}]
    with pytest.raises(ValueError, match="not suppressed"):
        control.lambda_max(rom, lam_cr, v_max=820.0, ca=CA, start=8.0, samples=1500)
    # A boundary where the reduced model does not flutter (below its λ_cr) is refused.
    monkeypatch.setattr(control, "suppression_boundary",
                        lambda *a, **k: (0.5 * lam_cr, 0.6 * lam_cr, []))
    with pytest.raises(ValueError, match="does not flutter"):
        control.lambda_max(rom, lam_cr, v_max=820.0, ca=CA, samples=1500)


def test_closed_loop_outcomes_name_how_the_run_ended(controlled_rom):
    """A softening plant (cubic stiffness reversed) above λ_cr with no control blows up: the
    closed loop is stopped at the divergence bound (diverged); switched on from its open loop,
    which diverges first, it is open_loop_diverged. Neither is a success."""
    rom = dataclasses.replace(controlled_rom, cubic=-controlled_rom.cubic)
    zero_gain = jnp.zeros((rom.actuation.shape[1], 2 * rom.size))
    # Runs compiled above: from x_on, the switch-on test's (traced duration, 1500 samples);
    # from the open loop, the Fig. 5 run's (the defaults).
    options = dict(v_max=820.0, duration=jnp.asarray(10.0), settle_window=jnp.asarray(2.0),
                   samples=1500)
    x_on = jnp.zeros(2 * rom.size).at[0].set(0.1)
    blown = control.closed_loop(rom, zero_gain, 1400.0, 0.0, CA, **options, x_on=x_on)
    assert blown.outcome_name == "diverged"
    assert not bool(blown.success) and not bool(blown.suppressed)
    q = np.abs(np.asarray(blown.q[:, 0]))
    assert not np.isfinite(q[-1]) and q[np.isfinite(q)][-1] > 10 * q[0]  # grew, then stopped
    never = control.closed_loop(rom, zero_gain, 1400.0, 0.0, CA, v_max=820.0)
    assert never.outcome_name == "open_loop_diverged"
    assert not bool(never.success) and not bool(never.suppressed)
    assert np.isnan(float(never.w_max_over_h_open_loop))


def test_control_needs_actuators_and_sensors(controlled_rom):
    n = controlled_rom.size
    bare = eqx.tree_at(lambda r: (r.actuation, r.sensing), controlled_rom,
                       (jnp.zeros((n, 0)), jnp.zeros((0, n))))  # as built without couplings
    with pytest.raises(ValueError, match="actuators"):
        control.controller_gain(bare, 800.0)
    with pytest.raises(ValueError, match="sensors"):
        control.kalman_weights(bare)
    with pytest.raises(ValueError, match="c_r"):
        control.ControlWeights(c_r=0.0)
    gain = jnp.zeros((1, 2 * n))
    for kwargs, field in (({"v_max": 0.0}, "v_max"), ({"v_max": -820.0}, "v_max"),
                          ({"v_max": 820.0, "settle_window": 20.0}, "settle_window")):
        with pytest.raises(ValueError, match=field):
            control.closed_loop(bare, gain, 800.0, **kwargs)


def test_suppression_boundary_brackets_and_bisects():
    threshold = 1234.5
    lo, hi, calls = control.suppression_boundary(lambda lam: lam <= threshold, 600.0, rtol=1e-4)
    assert lo <= threshold < hi and (hi - lo) <= 1e-4 * lo
    assert calls[0] == (600.0, True) and len(calls) < 30
    lo, hi, _ = control.suppression_boundary(lambda lam: False, 600.0)
    assert lo is None and hi == 600.0
    with pytest.raises(ValueError, match="lam_limit"):
        control.suppression_boundary(lambda lam: True, 600.0, lam_limit=1e4)
    with pytest.raises(ValueError, match="lam_start"):
        control.suppression_boundary(lambda lam: True, -1.0)


@pytest.mark.slow  # a long integration check: make test-all
def test_robust_lambda_max_is_the_last_lambda_every_switch_on_state_passes(controlled_rom):
    """`robust_lambda_max`: every λ tried below λ_max passes at all switch-on states, λ_fail
    does not and lies within rtol; the runs at λ_fail are the single closed loops switched on
    at those states, judged panel-wide; the record names every run's outcome."""
    rom = controlled_rom
    lam_cr = jf.critical_pressure(rom, 0.0, CA)
    r = jf.robust_lambda_max(rom, lam_cr, v_max=820.0, ca=CA, phases=2, points=6,
                             growth=1.25, rtol=0.05, samples=1500)
    assert r.lambda_max < r.lambda_fail <= 1.05 * r.lambda_max + 1e-9
    np.testing.assert_allclose(r.ratio, r.lambda_max / lam_cr)
    rates = {p.lam: p.pass_rate for p in r.points}
    assert all(rate == 1.0 for lam, rate in rates.items() if lam <= r.lambda_max)
    assert rates[r.lambda_fail] < 1.0
    # Suppressed means returned to rest: the loop linearised there is stable.
    assert all(p.rest_growth < 0 for p in r.points if p.lam <= r.lambda_max)
    fail = next(p for p in r.points if p.lam == r.lambda_fail)
    gain = control.controller_gain(rom, r.lambda_fail, 0.0, CA)
    np.testing.assert_allclose(fail.rest_growth, float(control.closed_loop_spectrum(
        rom, gain, r.lambda_fail, 0.0, CA)[0].real), rtol=1e-9)
    developed, period, states = control.switch_on_points(rom, r.lambda_fail, 0.0, CA, phases=2)
    energies = []
    for x_on, name in zip(states, fail.outcomes):
        single = control.closed_loop(rom, gain, r.lambda_fail, 0.0, CA, v_max=820.0,
                                     duration=22 * period, settle_window=2 * period,
                                     samples=1500, x_on=x_on)
        energies.append(float(single.control_energy(rom.omega0)))
        panel = float(single.w_max_over_h_panel_controlled)
        assert panel >= float(single.w_max_over_h_controlled) - 1e-12
        returning = bool(control._decaying(single, 2 * period, 820.0, control.DECAY_RATIO))
        expected = ("suppressed" if panel < control.SUPPRESSED_TOLERANCE or returning
                    else "not_suppressed")
        assert name == (expected if bool(single.success) else single.outcome_name)
    # The sweep's control energy is the largest of those single runs' (NaN if one failed).
    if all(name in ("suppressed", "not_suppressed") for name in fail.outcomes):
        # To the closed loop's tolerance (rtol 1e-6): batched and single solves step apart.
        np.testing.assert_allclose(fail.control_energy, max(energies), rtol=1e-5)
    else:
        assert np.isnan(fail.control_energy)
    assert all(p.control_energy > 0 for p in r.points if p.lam <= r.lambda_max)
    # The sweep runs only the λ it is told to (the others are placeholders) and gives the
    # record's outcomes there, in one batch (as the sweep above: the 2-AEM loop is small) and
    # one λ at a time (as on a truth plant).
    assert control._lambdas_per_batch(rom, rom, 6, 2) == 6
    options = (("decay_ratio", control.DECAY_RATIO), ("samples", 1500))
    lams = np.full(6, r.lambda_fail)
    lams[:5] = [p.lam for p in r.points[:5]]
    for batch in (6, 1):
        outcome, w, _, _ = control._switch_on_sweep(
            rom, jnp.asarray(lams), jnp.arange(6) == 5, None, 0.0, CA,
            control._weights_fields(control.ControlWeights(), rom.size), 820.0, 2, 0.0, options,
            batch=batch)
        names = np.asarray(jf.outcome_name(outcome), dtype=object)
        assert np.all(names[:5] == "not_stabilisable") and np.all(np.isnan(np.asarray(w)[:5]))
        assert tuple(names[5]) == fail.outcomes
    record = json.loads(json.dumps(r.to_dict()))
    assert len(record["points"]) == len(r.points) and record["phases"] == 2
    assert all(len(p["outcomes"]) == 2 and "rest_growth" in p for p in record["points"])
    # Actuators that reach no mode: no stabilising gain, each run's outcome says so.
    deaf = eqx.tree_at(lambda m: m.actuation, rom, jnp.zeros_like(rom.actuation))
    with pytest.raises(ValueError,
                       match=r"outcomes there: not_stabilisable x 2; .* grows at nan"):
        jf.robust_lambda_max(deaf, lam_cr, v_max=820.0, ca=CA, phases=2, points=6,
                             growth=1.25, rtol=0.05, samples=1500)
    for kwargs, field in (({"phases": 0}, "phases"), ({"growth": 1.0}, "growth"),
                          ({"points": 0}, "points"), ({"decay_ratio": 1.0}, "decay_ratio")):
        with pytest.raises(ValueError, match=field):
            jf.robust_lambda_max(rom, lam_cr, v_max=820.0, ca=CA, **kwargs)


def test_lqr_gain_depends_on_the_ratio_of_its_weights_alone(controlled_rom):
    """Q = c_Q diag(ω̂, ω̂), R = c_R I: scaling both scales P and leaves K = R⁻¹BᵀP, so a
    grid over c_Q repeats one over c_R (`jaxflutter.studies.weights_study`)."""
    base = control.controller_gain(controlled_rom, 1400.0, 0.0, CA)
    scaled = control.controller_gain(controlled_rom, 1400.0, 0.0, CA,
                                     jf.ControlWeights(c_q=10.0, c_r=1e-3))
    np.testing.assert_allclose(scaled, base, rtol=1e-8)


def test_robust_lambda_max_does_not_run_a_lambda_whose_rest_state_is_unstable(controlled_rom,
                                                                              monkeypatch):
    """A λ whose loop is unstable about rest is not suppressed, whatever the runs would show:
    it is masked out of the batch (not run) and recorded `rest_unstable` at every switch-on
    state; λ_max is the last λ below it."""
    from jaxflutter.outcome import Outcome, outcome_from_index, outcome_index

    rom, lam_cr = controlled_rom, 586.36
    threshold = 1.5 * lam_cr
    batches = []

    def everything_passes(rom_, lams, active, *args, batch):
        batches.append((np.asarray(lams), np.asarray(active)))
        index = int(outcome_index(Outcome.suppressed))
        shape = (len(lams), 2)
        return (outcome_from_index(np.full(shape, index)), np.zeros(shape), np.zeros(shape),
                np.ones(shape))

    monkeypatch.setattr(control, "_switch_on_sweep", everything_passes)
    monkeypatch.setattr(control, "_rest_growth", lambda rom_, plant, lam, *a: lam - threshold)
    r = jf.robust_lambda_max(rom, lam_cr, v_max=820.0, ca=CA, phases=2, points=6,
                             growth=1.25, rtol=0.05)
    assert r.lambda_max < threshold <= r.lambda_fail <= 1.05 * r.lambda_max
    # Every sweep is 6 λ (one compiled solve); the refinement's 4 (the fewest spacing the
    # bracket within rtol: 1.25 ** (1 / 5) < 1.05) are padded with inactive repeats.
    fresh = [np.r_[True, lams[1:] != lams[:-1]] for lams, _ in batches]
    assert [int(f.sum()) for f in fresh] == [6, 4]
    assert all(lams.shape == active.shape == (6,) and np.all(active == (lams < threshold) & f)
               for (lams, active), f in zip(batches, fresh))
    for p in r.points:
        if p.lam >= threshold:
            assert p.outcomes == ("rest_unstable",) * 2 and p.pass_rate == 0.0
        else:
            assert p.outcomes == ("suppressed",) * 2


def test_a_continuation_sweep_stops_past_its_first_failure(controlled_rom, monkeypatch):
    """Where the first sweep passes everywhere, the next runs in chunks (whole batches of at
    least `SWEEP_PAST_FAILURE` λ) and stops once that many λ past its first failure have run;
    λ_max and the refinement are those of the whole sweep (the first failure is the same)."""
    from jaxflutter.outcome import Outcome, outcome_from_index, outcome_index

    lam_cr, threshold = 586.36, 14.0 * 586.36
    active_counts = []

    def passes_below(rom_, lams, active, *args, batch):
        lams, active = np.asarray(lams), np.asarray(active)
        assert batch == 1
        active_counts.append(int(active.sum()))
        ok, bad = (int(outcome_index(o)) for o in (Outcome.suppressed, Outcome.not_suppressed))
        index = np.where(lams < threshold, ok, bad)[:, None].repeat(2, axis=1)
        shape = (len(lams), 2)
        return outcome_from_index(index), np.zeros(shape), np.zeros(shape), np.ones(shape)

    monkeypatch.setattr(control, "_switch_on_sweep", passes_below)
    monkeypatch.setattr(control, "_rest_growth", lambda *a: -1.0)
    monkeypatch.setattr(control, "_lambdas_per_batch", lambda *a: 1)
    r = jf.robust_lambda_max(controlled_rom, lam_cr, v_max=820.0, ca=CA, phases=2, points=12,
                             growth=1.25, rtol=0.05)
    # 12 λ up to 1.1 × 1.25 ** 11 = 12.8 λ_cr pass; the next sweep's first λ (16 λ_cr) fails:
    # 4 λ, then 4 more (7 past it), then the 4 of the refinement.
    assert control.SWEEP_PAST_FAILURE == 4
    assert active_counts == [12, 4, 4, 4] and len(r.points) == 24
    assert r.lambda_max < threshold <= r.lambda_fail <= 1.05 * r.lambda_max
    np.testing.assert_allclose(max(p.lam for p in r.points), 1.1 * lam_cr * 1.25 ** 19)


@pytest.mark.slow  # a long integration check: make test-all
def test_robust_lambda_max_on_a_truth_plant_whose_rest_state_is_unstable(controlled_rom,
                                                                          patched,
                                                                          monkeypatch):
    """The 2-AEM controller on a 6-AEM truth plant: the loop is unstable about rest from
    1.1 λ_cr on (+14 per τ there), so no closed-loop run is made; the error says why and
    carries the λ tried."""
    from jaxflutter.piezo import actuator_coupling, sensor_coupling

    _, layout, model = patched
    truth = jf.reduced_model(model, jf.modal_basis(model, "aem:6"),
                             actuator_coupling=actuator_coupling(model, layout),
                             sensor_coupling=sensor_coupling(model, layout))

    def not_to_be_run(*args):
        raise AssertionError("a λ whose rest state is unstable was run")

    monkeypatch.setattr(control, "_switch_on_sweep", not_to_be_run)
    with pytest.raises(jf.LambdaMaxNotFound, match=r"rest_unstable x 2; .* grows at 14") as e:
        jf.robust_lambda_max(controlled_rom, 586.36, v_max=820.0, ca=CA, phases=2, points=3,
                             plant=truth)
    # The error keeps the record: each λ of the sweep, its rest growth and outcomes.
    assert len(e.value.points) == 3 and all(
        p.outcomes == ("rest_unstable",) * 2 and p.rest_growth > 10 for p in e.value.points)


def test_suppression_margin_is_the_riccati_level_set_against_the_lco(controlled_rom):
    """`suppression_margin` against SciPy's CARE: on the level set xᵀ P x = c* the LQR
    voltage reaches V_max and nowhere exceeds it; the extent is the developed LCO's largest
    xᵀ P x; the margin scales as V_max²."""
    import scipy.linalg

    rom, lam, v_max = controlled_rom, 1.5 * 586.36, 820.0
    m = jf.suppression_margin(rom, lam, 0.0, CA, v_max=v_max)
    A, B = np.asarray(rom.linear_state_matrix(lam, 0.0, CA)), np.asarray(rom.input_matrix())
    Q, R = (np.asarray(a) for a in control.lqr_weights(rom))
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ P)
    c = float(m.level)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((2000, A.shape[0]))
    x *= np.sqrt(c / np.einsum("ti,ij,tj->t", x, P, x))[:, None]  # on the level set
    assert np.abs(x @ K.T).max() <= v_max * (1 + 1e-9)
    # Each channel's maximiser on the level set, x = √c P⁻¹kᵢ / √(kᵢ P⁻¹ kᵢ): one reaches V_max.
    best = [np.sqrt(c) * np.linalg.solve(P, k) / np.sqrt(k @ np.linalg.solve(P, k)) for k in K]
    np.testing.assert_allclose([b @ P @ b for b in best], c, rtol=1e-10)
    np.testing.assert_allclose(max(np.abs(K @ b).max() for b in best), v_max, rtol=1e-8)
    developed = jf.lco_response(rom, lam, 0.0, CA)
    states = np.concatenate([developed.window.q, developed.window.q_dot], axis=1)
    np.testing.assert_allclose(float(m.extent),
                               np.einsum("ti,ij,tj->t", states, P, states).max(), rtol=1e-8)
    np.testing.assert_allclose(float(m.margin), c / float(m.extent), rtol=1e-12)
    double = jf.suppression_margin(rom, lam, 0.0, CA, v_max=2 * v_max)
    np.testing.assert_allclose(float(double.margin), 4 * float(m.margin), rtol=1e-10)
    with pytest.raises(ValueError, match="v_max"):
        jf.suppression_margin(rom, lam, 0.0, CA, v_max=0.0)


def test_robust_lambda_max_is_stable(controlled_rom):  # in CI: the λ_max definition's check
    """The default λ_max (K = 8 switch-on states, the decay rule) of the 2-AEM isotropic
    controller (PZT5A) moves by < 2 % when the switch-on states are shifted by half their
    spacing and when λ_cr is perturbed by 1e-9 relative (measured: 2915.88, shifted 2910.62
    (−0.18 %), perturbed 2913.52 (−0.08 %);
    with the threshold rule alone it was 1016.44 and 1048.68, +3.2 %). The two variants are
    searched from 0.9 × the default's λ_max with 6-point sweeps (the same growth and rtol):
    their first failure is bracketed as finely, at a quarter of the default search's runs;
    below that start the default's record passes everywhere."""
    rom = controlled_rom
    lam_cr = jf.critical_pressure(rom, 0.0, CA)
    base = jf.robust_lambda_max(rom, lam_cr, v_max=820.0, ca=CA)
    assert all(p.pass_rate == 1.0 for p in base.points if p.lam < 0.9 * base.lambda_max)
    near = dict(v_max=820.0, ca=CA, points=6, start=0.9 * base.lambda_max / float(lam_cr))
    shifted = jf.robust_lambda_max(rom, lam_cr, phase_offset=0.5, **near).lambda_max
    perturbed = jf.robust_lambda_max(rom, lam_cr * (1 + 1e-9), **near).lambda_max
    print(f"robust lambda_max {base.lambda_max:.2f}, shifted {shifted:.2f}, "
          f"perturbed {perturbed:.2f}")
    assert abs(shifted / base.lambda_max - 1) < 0.02
    assert abs(perturbed / base.lambda_max - 1) < 0.02


@pytest.mark.slow  # a long integration check: make test-all
def test_truth_plant_is_the_panel_the_controller_acts_on(controlled_rom, patched):
    """`plant=`: the controller stays on its 2-AEM model; the open loop, the sensors' charges
    and the measures are the plant's (the paper's 6 × 1 NMs). With no control the plant runs
    as its own LCO."""
    from jaxflutter.piezo import actuator_coupling, sensor_coupling

    rom = controlled_rom
    _, layout, model = patched
    twin = jf.reduced_model(model, rom.basis, actuator_coupling=actuator_coupling(model, layout),
                            sensor_coupling=sensor_coupling(model, layout))
    gain = control.controller_gain(rom, 1400.0, 0.0, CA)
    options = dict(v_max=820.0, duration=8.0, settle_window=2.0, samples=800)
    own = control.closed_loop(rom, gain, 1400.0, 0.0, CA, **options)
    same = control.closed_loop(rom, gain, 1400.0, 0.0, CA, plant=twin, **options)
    np.testing.assert_allclose(np.asarray(same.q), np.asarray(own.q), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(same.voltage_demanded),
                               np.asarray(own.voltage_demanded), rtol=1e-9, atol=1e-9)

    truth = jf.reduced_model(model, jf.modal_basis(model, "nm:6x1"),
                             actuator_coupling=actuator_coupling(model, layout),
                             sensor_coupling=sensor_coupling(model, layout))
    zero = jnp.zeros_like(gain)
    r = control.closed_loop(rom, zero, 1000.0, 0.0, CA, plant=truth, **options)
    lco_truth = jf.lco_response(truth, 1000.0, 0.0, CA)
    lco_design = jf.lco_response(rom, 1000.0, 0.0, CA)
    assert r.q.shape[1] == 6 and r.q_estimate.shape[1] == 2
    np.testing.assert_allclose(float(r.w_max_over_h_open_loop), float(lco_truth.w_max_over_h),
                               rtol=1e-9)
    np.testing.assert_allclose(float(r.w_max_over_h_controlled),  # the output point's
                               float(lco_truth.w_max_over_h), rtol=2e-3)
    assert abs(float(lco_design.w_max_over_h) / float(lco_truth.w_max_over_h) - 1) > 0.01
    bare = jf.reduced_model(model, rom.basis)
    with pytest.raises(ValueError, match="plant: 0 actuator channels"):
        control.closed_loop(rom, gain, 1000.0, 0.0, CA, plant=bare, **options)


def _sorted(eigenvalues):
    eigenvalues = np.asarray(eigenvalues)
    return eigenvalues[np.lexsort((eigenvalues.imag, np.round(eigenvalues.real, 6)))]


@pytest.mark.slow  # a long integration check: make test-all
def test_closed_loop_spectrum_separates_on_the_design_model_and_adds_uncoupled_modes(
        controlled_rom, patched):
    """The steady Kalman gain equals SciPy's; on its own model the loop's eigenvalues are
    those of A − B K and A − L C (separation principle); a truth plant that adds modes the
    patches neither drive nor sense and the flow does not couple (the y-antisymmetric family
    under the y-symmetric layout) adds exactly their open-loop eigenvalues."""
    import scipy.linalg

    from jaxflutter.piezo import actuator_coupling, sensor_coupling

    rom, lam = controlled_rom, 1400.0
    _, layout, model = patched
    gain = control.controller_gain(rom, lam, 0.0, CA)
    L = np.asarray(control.kalman_gain(rom, lam, 0.0, CA))
    A, B, C = (np.asarray(m) for m in (rom.linear_state_matrix(lam, 0.0, CA),
                                        rom.input_matrix(), rom.output_matrix()))
    Q_e, R_e = (np.asarray(m) for m in control.kalman_weights(rom))
    P = scipy.linalg.solve_continuous_are(A.T, C.T, Q_e, R_e)
    np.testing.assert_allclose(L, P @ C.T @ np.linalg.inv(R_e), rtol=1e-8,
                               atol=1e-10 * np.abs(L).max())
    own = control.closed_loop_spectrum(rom, gain, lam, 0.0, CA)
    assert np.all(np.diff(np.asarray(own).real) <= 0)  # largest real part first
    separated = np.concatenate([np.linalg.eigvals(A - B @ np.asarray(gain)),
                                np.linalg.eigvals(A - L @ C)])
    scale = np.abs(separated).max()
    np.testing.assert_allclose(_sorted(own), _sorted(separated), rtol=0, atol=1e-9 * scale)
    assert np.asarray(own).real.max() < 0  # the design model is stabilised at 1400

    antisymmetric = jf.natural_mode_basis(model, 3, families=(2,))
    truth = jf.reduced_model(model, jf.combine_bases(model, [rom.basis, antisymmetric]),
                             actuator_coupling=actuator_coupling(model, layout),
                             sensor_coupling=sensor_coupling(model, layout))
    assert np.abs(np.asarray(truth.input_matrix())[[2, 3, 4, 7, 8, 9]]).max() < 1e-9
    extra = np.asarray(truth.linear_state_matrix(lam, 0.0, CA))[np.ix_([2, 3, 4, 7, 8, 9],
                                                                      [2, 3, 4, 7, 8, 9])]
    with_extra = control.closed_loop_spectrum(rom, gain, lam, 0.0, CA, plant=truth)
    np.testing.assert_allclose(_sorted(with_extra),
                               _sorted(np.concatenate([separated, np.linalg.eigvals(extra)])),
                               rtol=0, atol=1e-9 * scale)
    with pytest.raises(ValueError, match="plant: 0 actuator channels"):
        control.closed_loop_spectrum(rom, gain, lam, 0.0, CA,
                                     plant=jf.reduced_model(model, rom.basis))


@pytest.mark.slow  # a long integration check: make test-all
def test_spillover_study_linearises_the_loop_on_design_model_and_truth_plant(controlled_rom,
                                                                             patched):
    """`spillover_study`: the rest growth on the design model (stabilised: negative) and on a
    6-AEM truth plant of the same patched panel, each the leading real part of
    `closed_loop_spectrum`; the 2-AEM controller with the default weights destabilises the
    rest state of the 6-AEM plant at 1.2 λ_cr (measured +20.5 per τ at λ = 704); with exact
    state feedback instead of the filter, A − B K on the design model and the gain fed the
    plant's first two coordinates on the truth plant."""
    from jaxflutter.piezo import actuator_coupling, sensor_coupling

    case, layout, model = patched
    lam_cr, prebuilt = 586.36, jf.studies.PatchedModel(layout, model, controlled_rom)
    study = jf.studies.spillover_study(case, patched=prebuilt, lambda_cr=lam_cr,
                                       plants=("aem:6",), fractions=(1.2, 2.0))
    assert all(g < 0 for g in study.rest_growth["aem:2"])
    assert study.limit("aem:2") == 2.0 and study.limit("aem:6") is None
    truth = jf.reduced_model(model, jf.modal_basis(model, "aem:6"),
                             actuator_coupling=actuator_coupling(model, layout),
                             sensor_coupling=sensor_coupling(model, layout))
    lam = 1.2 * lam_cr
    gain = control.controller_gain(controlled_rom, lam, 0.0, CA)
    direct = control.closed_loop_spectrum(controlled_rom, gain, lam, 0.0, CA, plant=truth)
    np.testing.assert_allclose(study.rest_growth["aem:6"][0], float(direct[0].real), rtol=1e-9)
    assert study.rest_growth["aem:6"][0] > 10
    # The unstable eigenvalue is a truncated mode: above the design model's band.
    np.testing.assert_allclose(study.rest_frequency["aem:6"][0], abs(float(direct[0].imag)),
                               rtol=1e-9)
    band = np.abs(np.linalg.eigvals(np.asarray(
        controlled_rom.linear_state_matrix(lam, 0.0, CA))).imag).max()
    np.testing.assert_allclose(study.design_band[0], band, rtol=1e-9)
    assert study.rest_frequency["aem:6"][0] > 1.2 * band
    # Exact state feedback: A − B K on the design model; on the plant, the gain fed the
    # plant's first two coordinates, which are the design model's own AEMs.
    A = np.asarray(controlled_rom.linear_state_matrix(lam, 0.0, CA))
    B = np.asarray(controlled_rom.input_matrix())
    np.testing.assert_allclose(study.state_feedback_growth["aem:2"][0],
                               np.linalg.eigvals(A - B @ np.asarray(gain)).real.max(),
                               rtol=1e-9)
    picked = np.zeros((2, 6))
    picked[[0, 1], [0, 1]] = 1.0
    direct = np.linalg.eigvals(np.asarray(truth.linear_state_matrix(lam, 0.0, CA))
                               - np.asarray(truth.input_matrix()) @ np.asarray(gain)
                               @ np.kron(np.eye(2), picked)).real.max()
    np.testing.assert_allclose(study.state_feedback_growth["aem:6"][0], direct, rtol=1e-7)
    record = json.loads(json.dumps(study.to_dict()))
    assert record["limits"] == {"aem:2": 2.0, "aem:6": None}
    # Here the filter is what fails first: fed the exact state, the loop holds at 1.2 λ_cr
    # (measured −1.01 per τ) and fails only at 2 λ_cr (+6.55).
    assert record["state_feedback_limits"] == {"aem:2": 2.0, "aem:6": 1.2}
    with pytest.raises(ValueError, match="fractions"):
        jf.studies.spillover_study(case, patched=prebuilt, lambda_cr=lam_cr, fractions=(0.0,))


@pytest.mark.slow  # a long integration check: make test-all
def test_rest_growth_is_the_simulated_closed_loop_growth_on_a_truth_plant(controlled_rom,
                                                                          patched):
    """The 2-AEM controller (c_R = 1, c_e = 1e-3, ε = 1) on a 16-AEM truth plant at
    1.1 λ_cr: the EKF loop simulated from a state far below any nonlinearity (1e-200, with an
    absolute tolerance below it) grows at the leading real part of `closed_loop_spectrum`
    once the filter's covariance has settled (measured 5.0042 against 5.0070 per τ)."""
    from jaxflutter.piezo import actuator_coupling, sensor_coupling

    rom = controlled_rom
    _, layout, model = patched
    truth = jf.reduced_model(model, jf.modal_basis(model, "aem:16"),
                             actuator_coupling=actuator_coupling(model, layout),
                             sensor_coupling=sensor_coupling(model, layout))
    weights = control.ControlWeights(c_r=1.0, c_e=1e-3, r_e_regularisation=1.0)
    lam = 1.1 * 586.36
    gain = control.controller_gain(rom, lam, 0.0, CA, weights)
    growth = float(control.closed_loop_spectrum(rom, gain, lam, 0.0, CA, weights=weights,
                                                plant=truth)[0].real)
    assert growth > 1  # the rest state is unstable on the truth plant, not on the design model
    assert float(control.closed_loop_spectrum(rom, gain, lam, 0.0, CA,
                                              weights=weights)[0].real) < 0
    r = control.closed_loop(rom, gain, lam, 0.0, CA, v_max=820.0, weights=weights,
                            x_on=jnp.zeros(2 * truth.size).at[0].set(1e-200), duration=16.0,
                            settle_window=1.0, samples=801, plant=truth,
                            open_loop=jf.LCOSettings(closed_loop_atol=1e-250))
    ts, q = np.asarray(r.ts), np.asarray(r.q)
    late = ts >= 8.0
    slope = np.polyfit(ts[late], np.log(np.max(np.abs(q[late]), axis=1)), 1)[0]
    np.testing.assert_allclose(slope, growth, rtol=0.02)
