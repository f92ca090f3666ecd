"""The command line and case files: JSON output, and one clear message for bad input."""

import dataclasses
import json

import pytest

import jaxflutter as jf
from jaxflutter import cli, studies
from jaxflutter.cases import case_from_dict, load_case
from jaxflutter.io import read_layout
from jaxflutter.studies import compare_layouts, refine_start

SMALL_CASE = """
name = "small-panel"
[panel]
a = 20.0
b = 30.0
boundary = "simply_supported"
mesh = [4, 6]
plies = [
  { material = "my_alloy", thickness = 0.05 },
]
[flow]
yaw = 0.0
ca = 0.01
[materials.my_alloy]
E = 10.0e6
nu = 0.33
rho = 2.5e-4
"""


def _write(tmp_path, text, name="case.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.slow
def test_flutter_json_on_a_case_file(tmp_path, capsys):
    path = _write(tmp_path, SMALL_CASE)
    assert cli.main(["flutter", path, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("lambda_cr", "lambda_coalescence", "coalescence_omega_rad_s",
                "frequencies_rad_s", "inputs"):
        assert key in out
    assert len(out["frequencies_rad_s"]) == 6
    assert out["inputs"]["mesh"] == [4, 6] and out["inputs"]["name"] == "small-panel"
    assert out["lambda_coalescence"] <= out["lambda_cr"]


@pytest.mark.parametrize("edit, field", [
    (("thickness = 0.05", "thickness = -0.05"), "thickness"),
    (("a = 20.0", "a = 0.0"), "panel.a"),
    (("mesh = [4, 6]", "mesh = [0, 6]"), "panel.mesh"),
    (('"simply_supported"', '"hinged"'), "boundary"),
    (('material = "my_alloy"', 'material = "unobtainium"'), "material"),
    (("yaw = 0.0", "yaw = nan"), "flow.yaw"),
    (("ca = 0.01", "ca = -0.01"), "flow.ca"),
    (("nu = 0.33", "nu = 0.7"), "nu"),
    (("[flow]", "[flow]\nmach = 2.0"), "flow"),
    (("[flow]", "[model]\nbasis = \"aem:x\"\n[flow]"), "basis"),
    (("[flow]", "[patches]\nactuators = [[[9, 0]]]\n[flow]"), "outside"),
    (("[flow]", "[patches]\nmaterial = \"mfc\"\n[flow]"), "layout.actuators"),
])
def test_bad_case_file_gets_one_clear_message(tmp_path, capsys, edit, field):
    path = _write(tmp_path, SMALL_CASE.replace(*edit))
    assert cli.main(["flutter", path]) == 2
    err = capsys.readouterr().err.strip()
    assert field in err and "Traceback" not in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("args, field", [
    (["flutter", "no-such-case"], "unknown case"),
    (["flutter", "isotropic-ss", "--mesh", "0x4"], "--mesh"),
    (["flutter", "isotropic-ss", "--mesh", "twelve"], "--mesh"),
    (["flutter", "isotropic-ss", "--mesh", "100000x100000"], "GiB for the FE model"),
    (["flutter", "isotropic-ss", "--yaw", "nan"], "--yaw"),
    (["lco", "isotropic-ss", "--lam=-5"], "lam"),
    (["lco", "isotropic-ss", "--lam", "800", "--basis", "aem:two"], "basis"),
    (["lco", "isotropic-ss", "--lam", "800", "--basis", "nm:100000"], "basis"),
    (["sweep", "isotropic-ss", "--lam", "500:900"], "--lam"),
    (["sweep", "isotropic-ss", "--lam=-500:900:3"], "lam"),
    (["lco", "isotropic-ss", "--lam", "800", "--duration", "0"], "duration"),
    (["reproduce", "--quick", "--design"], "design"),
    (["reproduce", "--quick", "--correlation"], "correlation"),
])
def test_bad_cli_arguments(capsys, args, field):
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert field in err and len(err.splitlines()) == 1


def test_library_errors_name_the_field():
    al = jf.aluminum()
    lam = jf.Laminate([jf.Ply(al, 0.05)])
    with pytest.raises(ValueError, match="thickness"):
        jf.Ply(al, 0.0)
    with pytest.raises(ValueError, match="panel.a"):
        jf.Panel(-1.0, 1.0, lam)
    with pytest.raises(ValueError, match="panel.b"):
        jf.Panel(1.0, 0.0, lam)
    with pytest.raises(ValueError, match="panel.mesh"):
        jf.Panel(1.0, 1.0, lam, mesh=(0, 0))
    with pytest.raises(ValueError, match="panel.boundary"):
        jf.Panel(1.0, 1.0, lam, boundary="free")
    with pytest.raises(ValueError, match="plies"):
        jf.Laminate([])
    with pytest.raises(ValueError, match="material"):
        jf.material("balsa")
    with pytest.raises(ValueError, match="flow.yaw"):
        load_case("isotropic-ss").replace(yaw=float("nan"))
    with pytest.raises(ValueError, match="E"):
        jf.Isotropic("x", E=-1.0, nu=0.3, rho=1.0)


def test_presets_are_the_papers_panels():
    iso = load_case("isotropic-ss")
    assert (float(iso.panel.a), float(iso.panel.b), float(iso.panel.laminate.thickness)) == \
        (28.0, 28.0, 0.054)
    comp = load_case("composite-clamped-yaw")
    assert comp.panel.boundary == "clamped" and float(comp.yaw) == -60.0
    # The paper's set, our sign, as its span (the AEMs are numerically dependent at 12 × 12).
    assert comp.basis == "span:2@0,2@-90,1@-22.5,1@-45,1@-67.5"
    assert comp.replace(yaw=60.0).basis == "span:2@0,2@90,1@22.5,1@45,1@67.5"
    aems = comp.replace(basis="aem:2@0,2@-90,1@-22.5,1@-45,1@-67.5")
    assert aems.replace(yaw=60.0).basis == "aem:2@0,2@90,1@22.5,1@45,1@67.5"
    assert comp.replace(yaw=60.0, basis="aem:7").basis == "aem:7"
    assert [float(p.angle) for p in comp.panel.laminate.plies] == [-40.0, 40.0, -40.0]
    assert abs(float(comp.panel.laminate.thickness) - 0.048) < 1e-15


def test_case_from_dict_orthotropic_material():
    case = case_from_dict({
        "panel": {"a": 1.0, "b": 2.0, "boundary": "clamped", "mesh": [2, 2],
                  "plies": [{"material": "ply", "thickness": 0.01, "angle": 45.0}]},
        "materials": {"ply": {"E1": 20e6, "E2": 1e6, "G12": 0.5e6, "nu12": 0.25,
                              "rho": 1e-4}},
    })
    assert isinstance(case.panel.laminate.plies[0].material, jf.Orthotropic)


@pytest.mark.slow
def test_lco_and_sweep_json(tmp_path, capsys):
    assert cli.main(["lco", "isotropic-ss", "--mesh", "8x8", "--lam", "800", "--json",
                     "--plot", str(tmp_path / "lco.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("w_max_over_h", "w_max_over_h_panel", "frequency_rad_s", "participation",
                "status", "inputs"):
        assert key in out
    assert out["status"] == "lco" and 0.9 < out["w_max_over_h"] < 1.3
    assert len(out["participation"]) == 2 and (tmp_path / "lco.png").stat().st_size > 0
    sweep_file = tmp_path / "sweep.npz"
    assert cli.main(["sweep", "isotropic-ss", "--mesh", "8x8", "--lam", "400:800:3", "--json",
                     "--out", str(sweep_file), "--plot", str(tmp_path / "sweep.png")]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["lam"] for r in rows] == [400.0, 600.0, 800.0]
    assert [r["status"] for r in rows] == ["flat", "lco", "lco"]
    assert rows[0]["frequency_rad_s"] is None
    assert abs(rows[2]["w_max_over_h"] - out["w_max_over_h"]) < 1e-9
    assert sweep_file.exists() and (tmp_path / "sweep.png").exists()


LAYOUT = """
material = "pzt5a"
actuators = [ { i = [0, 1], j = [4, 7] }, { i = [8, 9], j = [4, 7] } ]
sensors = [ [[3, 5], [3, 6]], { i = [10, 11], j = [5, 6] } ]
"""


@pytest.mark.slow
def test_control_json_with_a_layout_file(tmp_path, capsys):
    layout = _write(tmp_path, LAYOUT, "layout.toml")
    assert cli.main(["control", "isotropic-ss", "--lam", "1400", "--actuator", "pzt5a",
                     "--layout", layout, "--json", "--plot", str(tmp_path / "c.png"),
                     "--duration", "30"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("w_max_over_h_open_loop", "w_max_over_h_controlled", "v_peak",
                "v_peak_demanded", "control_energy", "status"):
        assert key in out
    assert out["status"] == "suppressed" and out["w_max_over_h_controlled"] < 0.01
    assert out["v_peak"] == pytest.approx(820.0) and out["v_peak_demanded"] > 820.0
    assert out["control_energy"] > 0
    assert out["area_fraction"] == pytest.approx(22 / 144)  # the default layout, as a file
    assert (tmp_path / "c.png").stat().st_size > 0


@pytest.mark.parametrize("text, field", [
    ('material = "quartz"\nactuators = [[[0, 0]]]', "layout.material"),
    ('actuators = [[[20, 0]]]', "outside"),
    ('actuators = []', "layout.actuators"),
    ('actuators = [[[0, 0]]]\nvoltage = 3', "unknown"),
])
def test_bad_layout_files(tmp_path, capsys, text, field):
    layout = _write(tmp_path, text, "layout.toml")
    assert cli.main(["control", "isotropic-ss", "--lam", "800", "--actuator", "pzt5a",
                     "--layout", layout]) == 2
    err = capsys.readouterr().err.strip()
    assert field in err and len(err.splitlines()) == 1


def test_case_file_patches_section(tmp_path):
    from jaxflutter.cases import case_layout

    text = SMALL_CASE.replace("[flow]", '[patches]\nmaterial = "mfc"\nfibre_angle = 30.0\n'
                              'actuators = [{ i = [0, 1], j = [2, 3] }]\n'
                              'sensors = [[[3, 3]]]\nembedded_depth = 0.001\n[flow]')
    case = load_case(_write(tmp_path, text))
    layout = case_layout(case, "pzt5a")
    assert layout.material.name == "mfc" and float(layout.fibre_angle) == 30.0
    assert layout.embedded_depth == 0.001
    assert int(layout.covered.sum()) == 5 and layout.n_actuators == 1 and layout.n_sensors == 1
    assert case.replace(yaw=10.0).patches == case.patches


@pytest.mark.parametrize("extra, field", [
    (["--process-noise=-1"], "--process-noise"),
    (["--measurement-noise", "nan"], "--measurement-noise"),
])
def test_bad_control_noise(capsys, extra, field):
    assert cli.main(["control", "isotropic-ss", "--lam", "800", "--actuator", "pzt5a",
                     *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert field in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("extra, field", [
    (["--design-lam=-5"], "design_lam"),
    (["--layout", "no-such-layout.toml"], "layout"),
    (["--c-r", "0"], "--c-r"), (["--c-e", "nan"], "--c-e"),
    (["--r-e-regularisation=-1"], "--r-e-regularisation"),
])
def test_bad_lambda_max_arguments(capsys, extra, field):
    assert cli.main(["lambda-max", "isotropic-ss", "--actuator", "pzt5a", *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert field in err and len(err.splitlines()) == 1


def test_lambda_max_sweep_json_and_pass_rate_figure(tmp_path, capsys, monkeypatch):
    """`lambda-max --sweep K`: the robust study's record (its solve stubbed: the control tests
    check it) as JSON with every λ's pass rate and outcomes, and the pass-rate figure; the
    weight flags reach the solve, the others at their defaults."""
    from jaxflutter.studies import _lambda_max

    seen = {}

    def stub(rom, lambda_cr, **kwargs):
        seen.update(kwargs, lambda_cr=lambda_cr)
        points = tuple(jf.SweepPoint(lam, rate, 0.001, 700.0, outcomes)
                       for lam, rate, outcomes in (
                           (700.0, 1.0, ("suppressed",) * 3),
                           (750.0, 2 / 3, ("suppressed", "not_suppressed", "suppressed"))))
        return jf.RobustLambdaMax(700.0, 750.0, lambda_cr, 700.0 / lambda_cr,
                                  kwargs["phases"], 0.0, True, None, points)

    monkeypatch.setattr(_lambda_max, "robust_lambda_max", stub)
    figure = tmp_path / "pass.png"
    assert cli.main(["lambda-max", "isotropic-ss", "--actuator", "pzt5a", "--sweep", "3",
                     "--plant", "aem:3", "--json", "--plot", str(figure), "--c-e", "10"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert seen["phases"] == 3 and r["lambda_cr"] == seen["lambda_cr"]
    # On a truth plant the flags default to TRUTH_PLANT_WEIGHTS, not the paper's.
    assert seen["weights"] == dataclasses.replace(jf.TRUTH_PLANT_WEIGHTS, c_e=10.0)
    assert seen["plant"].size == 3 and r["choices"]["plant"] == "aem:3"
    assert r["lambda_max"] == 700.0 and r["choices"]["switch_on_states"] == 3
    assert [p["pass_rate"] for p in r["points"]] == [1.0, 2 / 3]
    assert r["points"][1]["outcomes"][1] == "not_suppressed"
    assert figure.stat().st_size > 0 and r["plot"] == str(figure)


def test_weights_grid_resumes_and_reports_each_weight_set(tmp_path, capsys, monkeypatch):
    """`weights` (`weights_study`, `robust_lambda_max` stubbed): one row per weight set of
    c_Q × c_R × c_e in that order with λ_max, the demanded peak voltage and control energy at
    λ_max; a weight set without a λ_max keeps its message; with `--checkpoint` a rerun solves
    nothing again; the figure is written; a bad grid is one line, exit 2."""
    from jaxflutter.studies import _lambda_max

    calls = []

    def stub(rom, lambda_cr, *, weights, plant, **kwargs):
        calls.append((weights.c_q, weights.c_r, weights.c_e, plant.size))
        if weights.c_r == 1e4 and weights.c_e == 10.0:
            raise jf.LambdaMaxNotFound("not suppressed at every switch-on state even at 1.1")
        lam = 700.0 + weights.c_r / weights.c_q + weights.c_e / 100
        point = jf.SweepPoint(lam, 1.0, 0.001, 70.0 * weights.c_e, ("suppressed",) * 2,
                              -0.1, 3.0 * weights.c_r)
        return jf.RobustLambdaMax(lam, 1.01 * lam, lambda_cr, lam / lambda_cr,
                                  kwargs["phases"], 0.0, True, None, (point,))

    monkeypatch.setattr(_lambda_max, "robust_lambda_max", stub)
    checkpoint, figure = tmp_path / "grid.json", tmp_path / "grid.png"
    # The lambda-max test's case and plant: the compiled model builds are shared.
    argv = ["weights", "isotropic-ss", "--actuator", "pzt5a", "--plant", "aem:3",
            "--c-r", "1,1e4", "--c-e", "10,1e3", "--sweep", "2", "--json",
            "--checkpoint", str(checkpoint), "--plot", str(figure)]
    assert cli.main(argv) == 0
    r = json.loads(capsys.readouterr().out)
    assert calls == [(1.0, 1.0, 10.0, 3), (1.0, 1.0, 1e3, 3), (1.0, 1e4, 10.0, 3),
                     (1.0, 1e4, 1e3, 3)]
    rows = r["rows"]
    assert [(row["c_r"], row["c_e"]) for row in rows] == [(1.0, 10.0), (1.0, 1e3),
                                                          (1e4, 10.0), (1e4, 1e3)]
    assert rows[2]["lambda_max"] is None and "not suppressed" in rows[2]["error"]
    assert rows[3]["lambda_max"] == 700.0 + 1e4 + 10 and rows[3]["r_e_regularisation"] == 1.0
    assert rows[3]["v_peak_demanded"] == 7e4 and rows[3]["control_energy"] == 3e4
    assert r["best"] == rows[3] and r["plant_basis"] == "aem:3" and r["phases"] == 2
    assert figure.stat().st_size > 0
    calls.clear()
    assert cli.main(argv) == 0 and not calls
    assert json.loads(capsys.readouterr().out)["rows"] == rows
    for extra, field in ((["--c-r", "1,-2"], "--c-r"), (["--c-e", "x"], "--c-e"),
                         (["--sweep", "0"], "--sweep")):
        assert cli.main(["weights", "isotropic-ss", "--actuator", "pzt5a", *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert field in err and len(err.splitlines()) == 1


def test_truth_plant_needs_the_sweep(capsys):
    assert cli.main(["lambda-max", "isotropic-ss", "--actuator", "pzt5a", "--plant", "aem:12"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--plant" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("extra, field", [
    (["--area", "0", "--steps", "3"], "area"),
    (["--area", "1.0", "--steps", "3"], "area"),
    (["--area", "0.2", "--steps", "0"], "--steps"),
    (["--area", "nan", "--steps", "3"], "--area"),
    (["--area", "0.2", "--steps", "3", "--design-fractions", "0.9,-1"], "design_fractions"),
    (["--area", "0.2", "--steps", "3", "--design-fractions", "0.9,x"], "--design-fractions"),
    (["--area", "0.2", "--steps", "3", "--ramp", "-1"], "actuation_ramp"),
    (["--area", "0.2", "--steps", "3", "--swap-rounds", "-1"], "swap_rounds"),
])
def test_bad_optimize_arguments(capsys, extra, field):
    assert cli.main(["optimize", "isotropic-ss", "--actuator", "pzt5a", *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert field in err and len(err.splitlines()) == 1


def test_bad_optimize_objective_is_refused_before_any_work():
    with pytest.raises(ValueError, match="objective"):  # argparse checks the CLI's choices
        compare_layouts(load_case("isotropic-ss"), "pzt5a", 0.2, 3, objective="speed")


def test_refinement_start_never_below_the_gain_norm_lambda_max():
    """`optimize --swap-rounds` starts from the better-scoring of (descent, gain-norm) layouts
    only among those whose phase-robust λ_max reaches the gain-norm one's; ties go to the
    gain-norm layout (last). Found: at Λ = 60° on the composite both scored inf, the descent
    layout (λ_max 484.8 < 502.4) was taken and the refinement kept it."""
    inf = float("inf")
    assert refine_start([0.1, 0.5], [900.0, 892.9], 892.9) == 0
    assert refine_start([0.1, 0.5], [880.0, 892.9], 892.9) == 1
    assert refine_start([inf, inf], [484.8, 502.4], 502.4) == 1
    assert refine_start([inf, inf], None, 502.4) == 1
    assert refine_start([0.2, float("nan")], None, 502.4) == 0
    assert refine_start([0.1, 0.1], [950.0, 892.9], 892.9) == 1
    with pytest.raises(ValueError, match="reference lambda_max"):
        refine_start([0.1], [1.0], 2.0)


def test_design_passes_its_flags_and_writes_the_layout(tmp_path, capsys, monkeypatch):
    """`design`: the flags reach `rest_growth_design` (the study stubbed: test_studies checks
    it), the designed layout is written with `--out`, and bad flags are one line, exit 2."""
    from types import SimpleNamespace

    from jaxflutter.piezo import patch_layout

    seen = {}
    designed = patch_layout((12, 12), jf.pzt5a(), [[(1, 1)]], [[(4, 4)]])

    def stub(case, layout, **kwargs):
        seen.update(kwargs, case=case, layout=layout)
        report = {"lambda_cr": 600.0, "design_lambda": 1200.0, "moved_elements": 2,
                  "rest_growth": {"gain_norm": 0.5, "designed": -1.0},
                  "judged": {"gain_norm": {"lambda_cr": 600.0, "lambda_max": 1100.0,
                                           "ratio": 1.83},
                             "designed": {"error": "not suppressed at the first λ"}},
                  "gains": {"designed": {"weights": {"c_r": 58.8, "c_e": 2197.0,
                                                     "mode_weights": [0.5, 2.0]},
                                         "start_limit": 2.5, "limit": 2.6, "wall_s": 70.0}}}
        # By the pass rate (`--gain-objective pass-rate`): the record `rest_growth_design`
        # writes, from the study's own classes.
        tuned = jf.ControlWeights(c_r=173.5, c_e=554.0, r_e_regularisation=1.0,
                                  mode_weights=(0.556, 1.772))
        stages = tuple(studies.PassRateGains(w, start, lam, 4, 3.0, r0, r1, [-r0], None, 45.0)
                       for w, start, lam, r0, r1 in (
                           (tuned, jf.TRUTH_PLANT_WEIGHTS, 513.92, 0.529, 0.761),
                           (tuned, tuned, 603.12, 0.412, 0.407)))
        report["gains"]["gain_norm"] = studies.PassRateStages(tuned, stages,
                                                              (591.29, 590.0)).to_dict()
        return SimpleNamespace(to_dict=lambda: json.loads(json.dumps(report)),
                               designed_layout=designed)

    monkeypatch.setattr(cli.studies, "rest_growth_design", stub)
    out = tmp_path / "designed.toml"
    assert cli.main(["design", "isotropic-ss", "--actuator", "pzt5a", "--basis", "aem:12",
                     "--c-r", "10", "--fraction", "2", "--rounds", "3", "--judge", "0",
                     "--gain-stages", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert seen["plant_basis"] == "aem:24" and seen["fraction"] == 2.0
    assert seen["rounds"] == 3 and seen["judge_phases"] is None and seen["gain_stages"] == 2
    assert ("gains tuned on the designed layout: rest-stable limit 2.5 -> 2.6 lambda_cr, "
            "c_r 58.8, c_e 2197, mode weights 0.5, 2") in text
    assert ("gains tuned on the gain_norm layout: lambda 513.92: soft pass rate 0.529 -> "
            "0.761; lambda 603.12: soft pass rate 0.412 -> 0.407, c_r 173.5, c_e 554, mode "
            "weights 0.556, 1.77 (90 s)") in text
    assert seen["checkpoint"] == "design-isotropic-ss-pzt5a.json"
    assert seen["weights"] == dataclasses.replace(jf.TRUTH_PLANT_WEIGHTS, c_r=10.0)
    assert seen["case"].basis == "aem:12"
    assert "lambda_max 1100.00" in text and "not suppressed at the first λ" in text
    assert read_layout(out, (12, 12), "pzt5a").n_actuators == 1
    for extra, field in ((["--rounds", "0"], "--rounds"), (["--judge=-1"], "--judge"),
                         (["--fraction", "x"], "--fraction"),
                         (["--gain-stages=-1"], "--gain-stages")):
        assert cli.main(["design", "isotropic-ss", "--actuator", "pzt5a", *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert field in err and len(err.splitlines()) == 1
