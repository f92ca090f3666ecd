"""Limit cycles of the reduced model: flat below λ_cr, a supercritical Hopf bifurcation above
it, the LCO frequency at onset, energy conservation of the conservative model, outcomes, and
vmapped/resumable sweeps."""

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest

import jaxflutter as jf
from jaxflutter import sweep as sweep_module
from jaxflutter.nonlinear import condensed_energy

CA = 0.01


@pytest.fixture(scope="module")
def lcr(aem2_8):
    return jf.critical_pressure(aem2_8, 0.0, CA)


def test_flat_below_and_lco_above_the_critical_pressure(aem2_8, lcr):
    below = jf.limit_cycle(aem2_8, 0.97 * lcr, 0.0, CA)
    assert bool(below.outcome == jf.Outcome.flat) and below.outcome_name == "flat"
    assert float(below.w_max_over_h) < 1e-4
    assert np.isnan(float(below.frequency_rad_s))
    above = jf.limit_cycle(aem2_8, 800.0, 0.0, CA)
    assert bool(above.outcome == jf.Outcome.lco) and above.status_name == "lco"
    assert 0.9 < float(above.w_max_over_h) < 1.3  # paper Fig. 2: about 1.1 at λ = 800
    assert float(above.w_max_over_h_panel) >= float(above.w_max_over_h) - 1e-12
    np.testing.assert_allclose(float(jnp.sum(above.participation)), 1.0, rtol=1e-12)
    # The transient a figure shows is the run `limit_cycle` measured: it starts at the settings'
    # initial deflection and ends in the measured window's last state.
    history = jf.lco_transient(aem2_8, 800.0, 0.0, CA, samples=500)
    assert bool(history.success) and history.q.shape == (500, 2)
    np.testing.assert_allclose(history.q[0], [jf.LCOSettings().initial_deflection, 0.0])
    np.testing.assert_allclose(history.q[-1], above.window.q[-1], rtol=1e-7, atol=1e-9)


def test_supercritical_hopf_amplitude_grows_like_sqrt(aem2_8, lcr):
    deltas = np.array([0.005, 0.01, 0.02, 0.04])
    lams = lcr * (1 + deltas)
    res = jf.lco_sweep(aem2_8, lams, 0.0, CA, progress=False)
    assert jf.outcome_name(res.outcome) == res.status_names() == ["lco"] * 4
    coefficient = res.w_max_over_h**2 / (lams - lcr)  # constant for A ∝ √(λ − λ_cr)
    np.testing.assert_allclose(coefficient, coefficient[0], rtol=1e-2)
    assert np.all(np.diff(res.w_max_over_h) > 0)
    # At onset the LCO frequency is the critical eigenvalue's.
    s = np.linalg.eigvals(np.asarray(aem2_8.linear_state_matrix(lcr, 0.0, CA)))
    onset = float(np.max(np.abs(s.imag)) * aem2_8.omega0)
    np.testing.assert_allclose(res.frequency_rad_s[0], onset, rtol=5e-3)
    assert np.all(np.diff(res.frequency_rad_s) > 0)  # hardening: the frequency rises


@pytest.mark.slow
def test_sweep_equals_single_runs_and_resumes(aem2_8, tmp_path, monkeypatch):
    lams = np.array([600.0, 700.0, 900.0, 1000.0])
    out = tmp_path / "sweep.npz"
    full = jf.lco_sweep(aem2_8, lams, 0.0, CA, chunk_size=2, out=out, progress=False)
    single = jf.limit_cycle(aem2_8, 700.0, 0.0, CA)
    # A batch shares its steps, so a member agrees with its single run to the solver tolerance.
    np.testing.assert_allclose(full.w_max_over_h[1], float(single.w_max_over_h), rtol=1e-7)
    # An interrupted sweep (only the first chunk on file) resumes with the second chunk only.
    with np.load(out) as f:
        saved = dict(f)
    saved["done"] = np.int64(2)
    saved["outcome"][2:] = -1
    np.savez(out, **saved)
    calls = []
    batch = sweep_module._batch
    monkeypatch.setattr(sweep_module, "_batch", lambda *a: calls.append(a[1]) or batch(*a))
    resumed = jf.lco_sweep(aem2_8, lams, 0.0, CA, chunk_size=2, out=out, progress=False)
    assert len(calls) == 1 and np.allclose(calls[0], lams[2:])
    np.testing.assert_array_equal(resumed.w_max_over_h, full.w_max_over_h)
    loaded, meta = jf.load_sweep(out)
    assert jf.outcome_name(loaded.outcome) == jf.outcome_name(full.outcome)
    assert [row["status"] for row in loaded.rows()] == jf.outcome_name(full.outcome)
    assert meta["ca"] == CA and "lco" in meta["outcome_names"]
    with pytest.raises(ValueError, match="out"):  # another sweep's file is never overwritten
        jf.lco_sweep(aem2_8, lams + 1.0, 0.0, CA, chunk_size=2, out=out, progress=False)
    # A file of the old format (int `status` codes, no outcome names) is refused, never
    # resumed from or read with other meanings.
    old = {k: v for k, v in saved.items() if k != "outcome"}
    old["status"] = np.ones(4, dtype=np.int64)
    meta_old = json.loads(str(saved["meta"]))
    meta_old.pop("outcome_names")
    old["meta"] = np.array(json.dumps(meta_old))
    np.savez(out, **old)
    with pytest.raises(ValueError, match="format"):
        jf.lco_sweep(aem2_8, lams, 0.0, CA, chunk_size=2, out=out, progress=False)
    with pytest.raises(ValueError, match="format"):
        jf.load_sweep(out)


@pytest.mark.slow
def test_conservative_model_conserves_the_fe_energy(isotropic_8):
    """λ = 0, C_a = 0, natural modes: the ROM is Hamiltonian; its energy, evaluated with the FE
    mass matrix and the FE condensed strain energy, must stay constant."""
    m = isotropic_8
    rom = jf.reduced_model(m, jf.natural_mode_basis(m, 3))
    ts = jnp.linspace(0.0, 2.0, 101)
    x0 = jnp.array([1.5, 0.4, -0.3, 0.0, 0.0, 0.0])  # large: the quartic energy matters
    tight = jf.LCOSettings(rtol=1e-12, atol=1e-14)  # so that the drift is below 1e-9
    traj = jf.simulate(rom, x0, ts, 0.0, 0.0, 0.0, tight)
    assert bool(traj.success)
    R, h, w0 = rom.basis.right, m.h, m.omega0

    def energy(q, p):
        v = h * w0 * R @ p
        return 0.5 * v @ m.mass @ v + condensed_energy(m, h * R @ q)

    e = np.array([float(energy(q, p)) for q, p in zip(traj.q[::10], traj.q_dot[::10])])
    quartic = float(condensed_energy(m, h * R @ x0[:3])) - 0.5 * float(
        (h * R @ x0[:3]) @ m.linear_stiffness @ (h * R @ x0[:3]))
    assert quartic > 0.1 * e[0]
    np.testing.assert_allclose(e, e[0], rtol=1e-9)


def test_diverging_run_is_reported_not_returned_as_a_number(aem2_8):
    softening = dataclasses.replace(aem2_8, cubic=-aem2_8.cubic)
    r = jf.limit_cycle(softening, 800.0, 0.0, CA)
    assert r.outcome_name == "diverged" and bool(jf.is_failure(r.outcome))
    assert np.isnan(float(r.w_max_over_h)) and np.isnan(float(r.frequency_rad_s))


def test_not_periodic_when_the_window_has_not_settled(aem2_8):
    short = jf.LCOSettings(duration=0.6, window=0.5)
    r = jf.limit_cycle(aem2_8, 800.0, 0.0, CA, short)
    assert r.outcome_name == "not_periodic" and not bool(jf.is_failure(r.outcome))


def test_bad_simulation_inputs(aem2_8):
    with pytest.raises(ValueError, match="lam"):
        jf.limit_cycle(aem2_8, -1.0, 0.0, CA)
    with pytest.raises(ValueError, match="lam"):
        jf.lco_sweep(aem2_8, [500.0, -2.0], 0.0, CA, progress=False)
    with pytest.raises(ValueError, match="window"):
        jf.LCOSettings(duration=1.0, window=2.0)
    with pytest.raises(ValueError, match="rtol"):
        jf.LCOSettings(rtol=0.0)
