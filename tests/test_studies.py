"""The study layer: objects in, frozen results out; mirror symmetry derived from the panel;
atomic files and layout TOML."""

import dataclasses
import json
import os

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import jaxflutter as jf
from jaxflutter import design, io, refine, studies
from jaxflutter.cases import load_case
from jaxflutter.flutter import REFINE_RTOL
from jaxflutter.laminate import Laminate, Ply
from jaxflutter.piezo import patch_layout


def test_mirror_symmetry_is_derived_from_laminate_and_yaw():
    iso, comp = load_case("isotropic-ss"), load_case("composite-clamped")
    assert iso.mirror_symmetric and iso.replace(yaw=180.0).mirror_symmetric
    assert not iso.replace(yaw=60.0).mirror_symmetric
    assert not iso.replace(yaw=-15.0).mirror_symmetric
    assert not comp.mirror_symmetric  # the ±40° plies couple shear with bending (D16, D26)
    ge = jf.material("graphite_epoxy")
    cross_ply = Laminate([Ply(ge, 0.016, 0.0), Ply(ge, 0.016, 90.0), Ply(ge, 0.016, 0.0)])
    assert jf.Panel(30.0, 24.0, cross_ply, "clamped", (4, 4)).mirror_symmetric
    angle_ply = Laminate([Ply(ge, 0.016, 45.0)])
    assert not jf.Panel(30.0, 24.0, angle_ply, "clamped", (4, 4)).mirror_symmetric


def test_atomic_write_keeps_the_old_file_when_the_write_fails(tmp_path, monkeypatch):
    path = tmp_path / "result.json"
    io.atomic_write_text(path, "old")

    def fail(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        io.atomic_write_text(path, "new")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]  # no temporary left


def test_atomic_write_gives_the_mode_a_plain_write_would(tmp_path):
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    written = io.atomic_write_text(tmp_path / "atomic.txt", "x")
    assert (written.stat().st_mode & 0o777) == (plain.stat().st_mode & 0o777)


def test_fingerprint_is_canonical():
    a = io.fingerprint({"case": {"a": 1.0, "mesh": [8, 8]}, "area": 0.153})
    assert a == io.fingerprint({"area": 0.153, "case": {"mesh": [8, 8], "a": 1.0}})
    assert a != io.fingerprint({"area": 0.154, "case": {"mesh": [8, 8], "a": 1.0}})


def test_layout_toml_round_trip(tmp_path):
    layout = patch_layout((6, 4), jf.material("mfc"), [[(0, 1), (0, 2)], [(5, 1)]],
                          [[(3, 1), (3, 2)]], fibre_angle=30.0)
    path = io.write_layout(tmp_path / "layout.toml", layout)
    text = path.read_text()
    assert 'material = "mfc"' in text and "actuators" in text  # real TOML, not JSON lines
    back = io.read_layout(path, (6, 4))
    for field in ("density", "actuator_channel", "sensor_channel"):
        np.testing.assert_array_equal(getattr(back, field), getattr(layout, field))
    assert float(back.fibre_angle) == 30.0 and back.material.name == "mfc"


def test_read_layout_names_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("actuators = [[[0, 0]]")
    with pytest.raises(ValueError, match="layout: cannot read .*bad.toml"):
        io.read_layout(bad, (4, 4), "pzt5a")


def test_flutter_study_is_the_flutter_boundary_with_its_inputs():
    case = load_case("isotropic-ss").replace(mesh=(4, 4))
    study = studies.flutter_study(case)
    direct = jf.flutter_boundary(jf.assemble(case.panel), 0.0, float(case.ca))
    assert study.boundary == direct
    record = json.loads(json.dumps(study.to_dict()))
    assert record["lambda_cr"] == direct.lambda_cr and record["inputs"]["mesh"] == [4, 4]
    assert len(record["frequencies_rad_s"]) == 6
    with pytest.raises(dataclasses.FrozenInstanceError):
        study.case = "other"


@pytest.mark.slow
def test_placement_study_is_symmetric_where_the_case_is():
    case = load_case("isotropic-ss").replace(mesh=(6, 6))
    study = studies.placement_study(case, "pzt5a", 12 / 36)
    assert study.symmetric
    covered = study.layout.covered.reshape(6, 6)  # (ny, nx): rows are y
    np.testing.assert_array_equal(covered, covered[::-1])
    assert study.to_dict()["elements"] == 12
    with pytest.raises(ValueError, match="area"):
        studies.placement_study(case, "pzt5a", 0.0)
    with pytest.raises(ValueError, match="actuator"):
        studies.placement_study(case, "quartz", 12 / 36)


def test_patch_effect_splits_lambda_cr_into_mass_and_stiffness():
    """`patch_effect_study` against exact results on a 6 × 6 plate covered whole with layers of
    the host's own aluminium, at C_a = 0 (λ_cr is then the undamped coalescence, which a
    uniform mass leaves unchanged): mass only gives the bare λ_cr; stiffness only and both
    give the thicker plate's, ((h + 2 h_p)/h)³ times the bare (λ is scaled by the bare D).
    `both` is the patched panel's own λ_cr; a partial layout moves λ_cr by its mass."""
    case = load_case("isotropic-ss").replace(mesh=(6, 6), ca=0.0)
    h = float(case.panel.laminate.thickness)
    aluminium = jf.Isotropic("aluminium_layer", E=10.5e6, nu=0.31, rho=2.588e-4)
    layer = jf.Piezoelectric(aluminium, d1=-7.51e-9, d2=-7.51e-9, v_max=820.0, thickness=0.009)
    actuators = [[(i, j) for i in range(6) for j in range(6) if (i, j) != (5, 5)]]
    whole = studies.patch_effect_study(case, patch_layout((6, 6), layer, actuators, [[(5, 5)]]))
    assert whole.area_fraction == 1.0
    rtol = 4 * REFINE_RTOL  # the boundaries' own refinement tolerance
    np.testing.assert_allclose(whole.mass, whole.bare, rtol=rtol)
    thicker = ((h + 2 * 0.009) / h) ** 3
    np.testing.assert_allclose(whole.stiffness, thicker * whole.bare, rtol=rtol)
    np.testing.assert_allclose(whole.both, thicker * whole.bare, rtol=rtol)

    damped = load_case("isotropic-ss").replace(mesh=(6, 6))
    layout = patch_layout((6, 6), jf.pzt5a(), [[(0, 2), (0, 3)], [(4, 2), (4, 3)]], [[(2, 2)]])
    effect = studies.patch_effect_study(damped, layout)
    np.testing.assert_allclose(effect.both, studies.patched_reduced_model(damped, layout)
                               .lambda_cr(damped), rtol=1e-10)
    np.testing.assert_allclose(effect.bare, jf.flutter_boundary(
        jf.assemble(damped.panel), 0.0, float(damped.ca)).lambda_cr, rtol=1e-10)
    assert abs(effect.mass / effect.bare - 1) > 1e-3
    assert effect.to_dict()["both"] == effect.both


def test_richardson_estimate_recovers_the_limit():
    meshes = [8, 16, 32]
    values = [3.0 + 5.0 / m**2 for m in meshes]  # order 2
    assert jf.studies.richardson_estimate(values, meshes) == pytest.approx(3.0, rel=1e-9)
    values = [2.0 - 1.0 / m**1.5 for m in meshes]
    assert jf.studies.richardson_estimate(values, meshes) == pytest.approx(2.0, rel=1e-9)
    assert jf.studies.richardson_estimate([1.0, 2.0, 1.5], meshes) == 1.5  # not monotone


def test_convergence_study_is_a_flutter_study_per_mesh(isotropic_case):
    study = jf.studies.convergence_study(isotropic_case, (4, 6, 8))
    assert study.meshes == (4, 6, 8)
    assert [s.inputs["mesh"] for s in study.studies] == [[4, 4], [6, 6], [8, 8]]
    lams = [s.boundary.lambda_coalescence for s in study.studies]
    assert study.extrapolated["lambda_coalescence"] == pytest.approx(
        jf.studies.richardson_estimate(lams, study.meshes))
    assert set(study.to_dict()) == {"case", "meshes", "studies", "extrapolated"}
    with pytest.raises(ValueError, match="meshes"):
        jf.studies.convergence_study(isotropic_case, (8, 4, 16))


def test_graded_mesh_for_an_accuracy_is_the_one_of_fewest_nodes():
    conv = jf.studies.DirectionalConvergence("x", "lambda_coalescence", 100.0, 4.0, 1e5, -1e4,
                                             {})
    assert conv.error_estimate((10, 5)) == pytest.approx((1e5 / 1e4 + 1e4 / 625) / 100)
    nx, ny = conv.mesh_for(1e-3)
    assert conv.error_estimate((nx, ny)) <= 1e-3
    fewer = [(a, b) for a in range(2, 129) for b in range(2, 129)
             if (a + 1) * (b + 1) < (nx + 1) * (ny + 1)]
    assert all(conv.error_estimate(m) > 1e-3 for m in fewer)
    assert nx > ny  # the x error dominates
    n, n2 = conv.mesh_for(1e-3, square=True)
    assert n == n2 and conv.error_estimate((n, n)) <= 1e-3 < conv.error_estimate((n - 1, n - 1))
    with pytest.raises(ValueError, match="rtol"):
        conv.mesh_for(1e-12, max_elements=16)


def test_directional_constants_recover_an_exact_additive_error(composite_case, monkeypatch):
    """On λ(nx, ny) = 100 + 5e4 nx^-4 − 3e3 ny^-4 exactly, the fit returns its constants."""
    from jaxflutter.studies import _flutter

    monkeypatch.setattr(_flutter, "assemble", lambda panel: panel.mesh)
    monkeypatch.setattr(_flutter, "lambda_coalescence",
                        lambda mesh, yaw: 100.0 + 5e4 * mesh[0]**-4.0 - 3e3 * mesh[1]**-4.0)
    conv = jf.studies.directional_convergence(composite_case, (8, 12, 16))
    assert conv.converged == pytest.approx(100.0, rel=1e-9)
    assert conv.order == pytest.approx(4.0, rel=1e-9)
    assert conv.c_x == pytest.approx(5e4, rel=1e-6)
    assert conv.c_y == pytest.approx(-3e3, rel=1e-6)


def test_composite_coalescence_error_is_mostly_along_the_flow(composite_case):
    """The clamped composite's coalescing modes (8, 9) vary faster along x: its x constant
    dominates, the y one has the other sign, and the bound holds on a mesh not fitted to."""
    conv = jf.studies.directional_convergence(composite_case, (8, 12, 16))
    assert 3.0 < conv.order < 5.5  # BFS eigenvalues: h^4
    assert conv.c_x > 3 * abs(conv.c_y) and conv.c_y < 0
    lam = jf.lambda_coalescence(jf.assemble(composite_case.panel.with_mesh((24, 12))))
    assert abs(lam / conv.converged - 1) <= conv.error_estimate((24, 12))
    assert set(conv.to_dict()["values"]) == {"8x8", "12x12", "16x16", "8x16", "12x16",
                                             "16x8", "16x12"}
    with pytest.raises(ValueError, match="quantity"):
        jf.studies.directional_convergence(composite_case, quantity="omega")
    with pytest.raises(ValueError, match="meshes"):
        jf.studies.directional_convergence(composite_case, (8, 16))
    # λ_cr on 6/8/12: the 12 x 6 mesh brings another critical mode in (λ_cr 197 against 248).
    with pytest.raises(ValueError, match="asymptotic range"):
        jf.studies.directional_convergence(composite_case, (6, 8, 12), quantity="lambda_cr")


@pytest.mark.slow
def test_layout_design_space_starts_from_the_layout_itself():
    """`layout_design_space` keeps the layout's material, fibre angle, sensors and embedding:
    its 0/1 densities of an embedded MFC layout on a 6 × 6 composite give the patched model's
    own reduced matrices (before, the sensors' layout dropped the embedding and the fibre
    angle: the design space bonded the patches on the faces, another, thicker panel, and the
    sensors' charges were those of 0° fibres)."""
    from jaxflutter.piezo import actuator_coupling, assemble_with_patches, sensor_coupling

    case = load_case("composite-clamped").replace(mesh=(6, 6), basis="aem:2")
    layout = jf.patch_layout((6, 6), jf.mfc(), [[(1, 1), (1, 2)], [(4, 1), (4, 2)]],
                             [[(3, 3)]], fibre_angle=30.0, embedded_depth=0.0)
    model = assemble_with_patches(case.panel, layout)
    rom = jf.reduced_model(model, jf.aeroelastic_modes(model, 2, 0.0),
                           actuator_coupling=actuator_coupling(model, layout),
                           sensor_coupling=sensor_coupling(model, layout))
    patched = jf.studies.PatchedModel(layout, model, rom)
    lam = 1.5 * float(jf.critical_pressure(rom, 0.0, float(case.ca)))
    space, act = jf.studies.layout_design_space(
        case, patched, [lam], settings=jf.LCOSettings(duration=20.0, window=2.0, samples=256))
    np.testing.assert_array_equal(act, np.asarray(layout.actuator_channel) >= 0)
    assert space.layout(act).embedded_depth == 0.0
    assert float(space.layout(act).fibre_angle) == 30.0
    same = design.design_reduced_model(space, jnp.asarray(act, dtype=float))
    for name in ("actuation", "sensing"):
        np.testing.assert_allclose(getattr(same, name), getattr(rom, name), rtol=1e-9,
                                   atol=1e-12 * float(jnp.max(jnp.abs(getattr(rom, name)))))
    for lam_ in (0.0, lam):
        np.testing.assert_allclose(same.linear_state_matrix(lam_, 0.0, float(case.ca)),
                                   rom.linear_state_matrix(lam_, 0.0, float(case.ca)),
                                   rtol=1e-9, atol=1e-9)


@pytest.mark.slow  # the real search: 150 s of compiling; make test-all
def test_rest_growth_design_refines_past_the_rest_stable_limit_and_judges_both(monkeypatch,
                                                                              tmp_path):
    """`rest_growth_design` on the 6 × 6 panel (2-AEM controller, 6-AEM truth plant): the design
    λ is the first `REST_SCAN` point where the start's loop is unstable about rest on the plant
    (its rest growth there is positive, one point below negative); the refined layout keeps the
    area, channels and sensors and has a lower growth, found by swaps each the lowest exact
    growth of its gradient-ranked batch; each layout is judged on its own model (the judge
    stubbed), a `LambdaMaxNotFound` recorded as its message; a swap whose bases fail is not
    judged; a start without a Kalman gain is refused; with a checkpoint a rerun repeats
    nothing."""
    from types import SimpleNamespace

    from jaxflutter import control
    from jaxflutter.studies import _rest_growth

    case = load_case("isotropic-ss").replace(mesh=(6, 6), basis="aem:2")
    layout = patch_layout((6, 6), jf.pzt5a(), [[(1, 1), (1, 4)], [(2, 1), (2, 4)]],
                          [[(4, 2), (4, 3)]])
    weights = jf.ControlWeights(c_r=100.0, c_e=1e3, r_e_regularisation=1.0)
    judged = []

    def judge(case, on, **kwargs):
        judged.append((on, kwargs))
        if len(judged) == 2:
            raise control.LambdaMaxNotFound("not suppressed at the first λ")
        point = jf.SweepPoint(900.0, 1.0, 0.001, 40.0, ("suppressed",) * 3, -0.1, 12.0)
        record = jf.RobustLambdaMax(900.0, 905.0, 631.0, 900.0 / 631.0, 3, 0.0, True, None,
                                    (point,))
        # Each judge reports its own λ_cr, so the test can tell whose a later stage reuses.
        return SimpleNamespace(lambda_cr=631.0 + len(judged), patched=kwargs["patched"],
                               record=record)

    monkeypatch.setattr(_rest_growth, "robust_lambda_max_study", judge)
    checkpoint = tmp_path / "design.json"
    r = studies.rest_growth_design(case, layout, plant_basis="aem:6", weights=weights,
                                   rounds=2, moves=3, judge_phases=3, checkpoint=checkpoint)
    patched = studies.patched_reduced_model(case, layout)
    plant = patched.reduced_model("aem:6", 0.0)

    def growth(fraction):
        lam = fraction * r.lambda_cr
        gain = jf.controller_gain(patched.rom, lam, 0.0, float(case.ca), weights)
        return float(jf.closed_loop_spectrum(patched.rom, gain, lam, 0.0, float(case.ca),
                                             weights=weights, plant=plant)[0].real)

    fraction = r.design_lambda / r.lambda_cr
    assert fraction == pytest.approx(r.rest_stable_limit + 0.1)
    assert growth(fraction) > 0 > growth(r.rest_stable_limit)
    np.testing.assert_allclose(r.refinement.start_growth, growth(fraction), rtol=1e-8)
    assert r.refinement.growth < 0 < r.refinement.start_growth
    # The search (`refine_by_rest_growth`): the growths it judged are `rest_growth`'s on each
    # layout's own bases, each kept swap the lowest of its batch and lower than the round before.
    dw = design.DesignWeights.from_control_weights(weights, 2)

    @eqx.filter_jit
    def growth_on(rho, bases):
        own = eqx.tree_at(lambda s: (s.basis, s.plant_basis), r.space, bases)
        return jnp.max(design.rest_growth(own, rho, dw))

    def exact(binary):  # on the layout's own bases
        rho = jnp.asarray(binary, float)
        model = design.design_panel_model(r.space, rho)
        return growth_on(rho, tuple(jf.modal_basis(model, b, 0.0) for b in ("aem:2", "aem:6")))

    current = np.asarray(layout.actuator_channel) >= 0
    value = r.refinement.start_growth
    for h in r.refinement.history:
        assert h["growth"] == value and len(h["judged"]) == 3
        off, on, g = h["judged"][0]
        np.testing.assert_allclose(
            g, float(exact(refine._swapped(current, off, on))), rtol=1e-9)
        lowest = min(h["judged"], key=lambda j: j[2])
        if h["swap"] is None:
            assert lowest[2] >= value and r.refinement.stopped and h is r.refinement.history[-1]
            break
        assert h["swap"] == lowest[:2] and lowest[2] < value
        current, value = refine._swapped(current, *h["swap"]), lowest[2]
    np.testing.assert_array_equal(current, np.asarray(r.designed_layout.actuator_channel) >= 0)
    np.testing.assert_allclose(r.refinement.growth, float(exact(current)), rtol=1e-9)
    before, after = (np.asarray(x.actuator_channel) for x in (layout, r.designed_layout))
    assert (before >= 0).sum() == (after >= 0).sum() and set(before) == set(after)
    np.testing.assert_array_equal(r.designed_layout.sensor_channel, layout.sensor_channel)
    assert judged[0][0] is layout and judged[0][1]["patched"] is not None
    assert judged[1][0] is r.designed_layout and judged[1][1]["patched"] is None
    assert all(k["plant_basis"] == "aem:6" and k["phases"] == 3 for _, k in judged)
    d = r.to_dict()
    assert d["judged"]["gain_norm"]["v_peak_demanded_at_lambda_max"] == 40.0
    assert d["judged"]["gain_norm"]["control_energy_at_lambda_max"] == 12.0
    assert d["judged"]["designed"] == {"error": "not suppressed at the first λ"}
    assert d["moved_elements"] == int(((before >= 0) & (after < 0)).sum()) > 0
    assert d["judged"]["gain_norm"]["lambda_max"] == 900.0 and set(d["wall_s"]) == {
        "search", "gain_norm", "designed"}
    json.dumps(d)
    # Resumed: neither the search nor a judge runs again; the same result.
    monkeypatch.setattr(_rest_growth, "refine_by_rest_growth", None)
    again = studies.rest_growth_design(case, layout, plant_basis="aem:6", weights=weights,
                                       rounds=2, moves=3, judge_phases=3, checkpoint=checkpoint)
    assert len(judged) == 2
    assert json.dumps(again.to_dict()) == json.dumps(json.loads(json.dumps(d)))
    def failing(model):  # the start's own bases, then none for any swap
        if failing.calls:
            raise ValueError("lam0: the aeroelastic frequencies are complex")
        failing.calls += 1
        return r.space.basis, r.space.plant_basis

    failing.calls = 0
    none = refine.refine_by_rest_growth(r.space, current, rounds=1, moves=2,
                                        bases_of=failing, progress=False)
    assert [np.isnan(g) for *_, g in none.history[0]["judged"]] == [True, True]
    assert none.history[0]["swap"] is None and "no swap among the 2" in none.stopped
    monkeypatch.setattr(refine, "rest_growth", lambda *a, **k: jnp.full(1, jnp.nan))
    with pytest.raises(ValueError, match="binary: the starting layout's rest growth"):
        refine.refine_by_rest_growth(r.space, current)
    with pytest.raises(ValueError, match="judge_phases"):
        studies.rest_growth_design(case, layout, judge_phases=0)
    with pytest.raises(ValueError, match="fraction"):
        studies.rest_growth_design(case, layout, fraction=-1.0)
    with pytest.raises(ValueError, match="gain_stages"):
        studies.rest_growth_design(case, layout, gain_stages=-1)

    # The gains (`rest_growth_gains`), tuned at the REST_SCAN λ just past the start's
    # rest-stable limit: the descent starts from the start's exact rest growth there and
    # lowers it, the tuned weights (per-mode factors included) give that lower growth through
    # `jaxflutter.control`, and a stage is kept only if it raises the limit.
    gains = studies.rest_growth_gains(case, layout, plant_basis="aem:6", weights=weights,
                                      stages=1, steps=3, patched=patched,
                                      lambda_cr=r.lambda_cr)
    assert gains.start_limit == r.rest_stable_limit and len(gains.stages) == 1
    stage = gains.stages[0]
    assert stage["design_fraction"] == pytest.approx(fraction)
    np.testing.assert_allclose(stage["loss"][0], growth(fraction), rtol=1e-8)
    w = stage["weights"]
    tuned = jf.ControlWeights(**{**w, "mode_weights": tuple(w["mode_weights"])})
    lam = fraction * r.lambda_cr
    tuned_growth = float(jf.closed_loop_spectrum(
        patched.rom, jf.controller_gain(patched.rom, lam, 0.0, float(case.ca), tuned), lam,
        0.0, float(case.ca), weights=tuned, plant=plant)[0].real)
    assert tuned_growth < stage["loss"][0] and tuned.mode_weights != (1.0, 1.0)
    np.testing.assert_allclose(stage["rest_growth"][studies.REST_SCAN.index(
        stage["design_fraction"])], tuned_growth, rtol=1e-8)
    assert stage["kept"] == (stage["limit"] is not None and stage["limit"] > gains.start_limit)
    assert (gains.weights, gains.limit) == ((tuned, stage["limit"]) if stage["kept"]
                                            else (weights, gains.start_limit))
    again = studies.RestGrowthGains.from_dict(json.loads(json.dumps(gains.to_dict())))
    assert again.weights == gains.weights
    assert json.dumps(again.to_dict()) == json.dumps(gains.to_dict())
    # In the design (`gain_stages`; the search stubbed by the one above): each layout tuned on
    # its own model and λ_cr, then judged with its own tuned weights (each tuning returns
    # different ones) on that model and λ_cr; resumed, nothing is tuned or judged again.
    tunings = []
    tuned_for = [dataclasses.replace(tuned, c_r=tuned.c_r * k) for k in (2.0, 3.0)]

    def tune(case, **kwargs):
        tunings.append(kwargs)
        return dataclasses.replace(gains, weights=tuned_for[len(tunings) - 1])

    monkeypatch.setattr(_rest_growth, "rest_growth_gains", tune)
    searched = json.loads(checkpoint.read_text())["search"]
    monkeypatch.setattr(_rest_growth, "_search", lambda *a: (searched, r.space))
    checkpoint = tmp_path / "design_gains.json"
    for _ in range(2):
        both = studies.rest_growth_design(case, layout, plant_basis="aem:6", weights=weights,
                                          rounds=2, moves=3, judge_phases=3, gain_stages=1,
                                          checkpoint=checkpoint)
    assert len(tunings) == 2 and len(judged) == 6
    assert tunings[0]["patched"] is judged[2][1]["patched"] and tunings[0]["stages"] == 1
    np.testing.assert_array_equal(tunings[1]["patched"].layout.actuator_channel,
                                  both.designed_layout.actuator_channel)
    assert [k["weights"] for _, k in judged[2:]] == [weights, weights, *tuned_for]
    assert [on for on, _ in judged[4:]] == [layout, both.designed_layout]
    # λ_cr: the search's to the first judge, then each layout's as its first judge reported it.
    assert judged[2][1]["lambda_cr"] == r.lambda_cr and judged[3][1]["lambda_cr"] is None
    assert ([t["lambda_cr"] for t in tunings] == [k["lambda_cr"] for _, k in judged[4:]]
            == [631.0 + 3, 631.0 + 4])
    assert tunings[1]["patched"] is judged[5][1]["patched"]
    assert set(both.judged) == {"gain_norm", "designed", "gain_norm_tuned", "designed_tuned"}
    assert [both.gains[n].weights for n in ("gain_norm", "designed")] == tuned_for
    assert json.loads(json.dumps(both.to_dict()))["gains"]["gain_norm"]["weights"][
        "mode_weights"] == list(tuned.mode_weights)
    # By the soft pass rate (`gain_objective="pass-rate"`, `pass_rate_gains` stubbed): each
    # stage designs at PASS_RATE_ABOVE × the judged λ_max of the weights before it, from
    # them, and is judged with its own weights; the first stage whose λ_max does not rise ends
    # the tuning, and the weights kept are the best judged; a layout without a λ_max is not
    # tuned; resumed, nothing is descended or judged again.
    def by_weights(case, on, **kwargs):  # λ_max 900, 910, 920 for c_R 100, 200, 400, then 890
        judged.append((on, kwargs))
        if on is not layout:
            raise control.LambdaMaxNotFound("not suppressed at the first λ")
        doublings = round(np.log2(kwargs["weights"].c_r / weights.c_r))
        lmax = 900.0 + 10.0 * doublings if doublings < 3 else 890.0
        point = jf.SweepPoint(lmax, 1.0, 0.001, 40.0, ("suppressed",) * 3, -0.1, 12.0)
        record = jf.RobustLambdaMax(lmax, lmax + 5.0, 631.0, lmax / 631.0, 3, 0.0, True, None,
                                    (point,))
        return SimpleNamespace(lambda_cr=631.0, patched=kwargs["patched"], record=record)

    descents = []

    def by_rate(case, **kwargs):
        descents.append(kwargs)
        start = kwargs["weights"]
        return studies.PassRateGains(dataclasses.replace(start, c_r=2.0 * start.c_r), start,
                                     kwargs["design_lambda"], 4, 3.0, 0.5, 0.7, [-0.5, -0.6],
                                     None, 10.0)

    monkeypatch.setattr(_rest_growth, "robust_lambda_max_study", by_weights)
    monkeypatch.setattr(_rest_growth, "pass_rate_gains", by_rate)
    checkpoint = tmp_path / "design_pass_rate.json"
    del judged[:]
    for _ in range(2):
        rated = studies.rest_growth_design(case, layout, plant_basis="aem:6", weights=weights,
                                           rounds=2, moves=3, judge_phases=3, gain_stages=4,
                                           gain_objective="pass-rate", checkpoint=checkpoint)
    assert len(descents) == 3 and len(judged) == 5
    np.testing.assert_allclose([d["design_lambda"] for d in descents],
                               [studies.PASS_RATE_ABOVE * x for x in (900.0, 910.0, 920.0)])
    assert [d["weights"].c_r for d in descents] == [100.0, 200.0, 400.0]
    assert all(d["patched"] is judged[0][1]["patched"] for d in descents)
    assert [d["checkpoint"] for d in descents] == [  # each descent resumable on its own
        tmp_path / f"design_pass_rate.json.gain_norm_{k}.descent" for k in (1, 2, 3)]
    assert set(rated.judged) == {"gain_norm", "designed", "gain_norm_tuned",
                                 "gain_norm_tuned_2", "gain_norm_tuned_3"}
    assert [k["weights"].c_r for _, k in judged[2:]] == [200.0, 400.0, 800.0]
    kept = rated.gains["gain_norm"]
    assert kept.weights.c_r == 400.0 and kept.lambda_max == (910.0, 920.0, 890.0)
    assert set(rated.gains) == {"gain_norm"} and isinstance(rated.judged["designed"], str)
    d = json.loads(json.dumps(rated.to_dict()))
    assert d["gains"]["gain_norm"]["objective"] == "pass-rate"
    assert [s["design_lambda"] for s in d["gains"]["gain_norm"]["stages"]] == [
        d_["design_lambda"] for d_ in descents]
    again = studies.PassRateGains.from_dict(d["gains"]["gain_norm"]["stages"][0])
    assert again == by_rate(case, weights=weights, design_lambda=descents[0]["design_lambda"])
    with pytest.raises(ValueError, match="gain_objective"):
        studies.rest_growth_design(case, layout, gain_stages=1, gain_objective="cost")
    with pytest.raises(ValueError, match="judge_phases"):
        studies.rest_growth_design(case, layout, gain_stages=1, gain_objective="pass-rate",
                                   judge_phases=None)
