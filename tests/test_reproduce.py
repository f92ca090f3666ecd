"""The main job writes its summary (quick mode)."""

import json
import re

import numpy as np
import pytest

from jaxflutter import cli


@pytest.mark.slow
def test_reproduce_quick_writes_summary(tmp_path):
    assert cli.main(["reproduce", "--quick", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "summary.md").read_text()
    summary = json.loads((tmp_path / "summary.json").read_text())
    rows = summary["flutter"]
    assert {r["case"] for r in rows} == {"isotropic-ss", "composite-clamped",
                                         "composite-clamped-yaw"}
    assert "isotropic-ss" in text and "512" in text
    iso = next(r for r in rows if r["case"] == "isotropic-ss")
    assert abs(iso["lambda_coalescence"] / 512.6 - 1) < 0.01
    lco = summary["isotropic_lco"]
    two = {r["lam"]: r for r in lco["sweeps"]["2 AEMs"]}
    assert all(r["status"] == "lco" for r in two.values())
    assert 0.3 < two[550.0]["w_max_over_h"] < two[1400.0]["w_max_over_h"] < 2.5
    assert {(r["target"], r["basis"]) for r in lco["table1"]} == {
        (0.57, "AEM"), (0.57, "NM"), (1.07, "AEM"), (1.07, "NM")}
    for r in lco["table1"]:
        assert abs(r["w_max_over_h"] - r["target"]) < 0.02
        assert abs(sum(r["participation"]) - 1) < 1e-9
    for fig in ("fig1_aem_vs_lco.png", "fig2_lco_amplitude.png", "fig3_lco_800.png"):
        assert (tmp_path / fig).stat().st_size > 0


def test_design_table_from_stubbed_runs(tmp_path, monkeypatch):
    """The `reproduce --design` table (never run whole in the suite) from stubbed truth-plant
    designs: one row per `DESIGN_ROWS` entry with its controller basis, every design's
    change against the gain-norm layout, a failed design, a failed row, and the cache."""
    from jaxflutter import reproduce

    calls, written = [], []

    class Placed:
        layout = "the gain-norm layout"

    def judged(lam, v, energy):
        return {"lambda_cr": 400.0, "lambda_max": lam, "ratio": lam / 400.0,
                "lambda_fail": lam + 1, "v_peak_demanded_at_lambda_max": v,
                "control_energy_at_lambda_max": energy}

    def design(case, layout, **kwargs):
        calls.append((case.name, float(case.yaw), case.basis, layout, kwargs["plant_basis"],
                      kwargs["gain_stages"], kwargs["gain_objective"]))
        assert kwargs["weights"] == reproduce.TRUTH_PLANT_WEIGHTS
        assert kwargs["checkpoint"].parent == tmp_path
        if case.name == "composite-clamped-yaw":
            raise ValueError("the gain-norm layout has no λ_max on the plant")
        judgements = {"gain_norm": judged(600.0, 40.0, 2.0),
                      "designed": judged(660.0, 50.0, 3.0),
                      "gain_norm_tuned": {"error": "not suppressed at the first λ"},
                      "designed_tuned": judged(690.0, 60.0, 4.0)}
        if kwargs["gain_objective"] == "pass-rate":  # every stage judged: the best is the row's
            judgements |= {"gain_norm_tuned": judged(610.0, 41.0, 2.1),
                           "gain_norm_tuned_2": judged(630.0, 42.0, 2.2),
                           "gain_norm_tuned_3": judged(620.0, 43.0, 2.3),
                           "designed_tuned_2": judged(700.0, 70.0, 5.0)}
        result = {"lambda_cr": 400.0, "rest_stable_limit": 1.5, "inputs": case.inputs(),
                  "judged": judgements,  # `RestGrowthDesign.to_dict`'s: the case's inputs
                  "wall_s": {"search": 60.0, "gain_norm": 30.0, "designed_gains": 90.0}}
        return type("D", (), {"designed_layout": "designed", "to_dict": lambda self: result})()

    monkeypatch.setattr(reproduce, "placement_study", lambda case, actuator, area: Placed())
    monkeypatch.setattr(reproduce, "rest_growth_design", design)
    monkeypatch.setattr(reproduce, "write_layout", lambda path, layout: written.append(path))
    data, lines = reproduce._design_study(tmp_path)
    rows = [line for line in lines if line.startswith("| ") and "---" not in line][1:]
    assert len(rows) == len(reproduce.DESIGN_ROWS) == len(calls) == len(data)
    assert [c[2] for c in calls] == ["aem:6", "aem:6", "aem:6", reproduce.PATCHED_YAW_BASIS]
    assert all(c[3:6] == ("the gain-norm layout", reproduce.TRUTH_PLANT,
                          reproduce.DESIGN_GAIN_STAGES) for c in calls)
    assert [c[6] for c in calls] == ["rest-growth", "rest-growth", "pass-rate", "rest-growth"]
    assert len(written) == 3
    assert sum("failed: the gain-norm layout has no λ_max on the plant" in r for r in rows) == 1
    assert sum("| 400.0 | 1.5 | 600.0 | rest-growth | 660.0 (+10.0%) | failed: not suppressed "
               "at the first λ | 690.0 (+15.0%) | 40 V / 2 → 60 V / 4 | 3.0 |" in r
               for r in rows) == 2
    assert sum("| 400.0 | 1.5 | 600.0 | pass-rate | 660.0 (+10.0%) | 630.0 (+5.0%) | "
               "700.0 (+16.7%) | 40 V / 2 → 70 V / 5 |" in r for r in rows) == 1
    header = next(line for line in lines if line.startswith("| case"))
    assert all(r.count("|") == header.count("|") for r in rows)
    again, _ = reproduce._design_study(tmp_path)  # cached: no new runs
    assert len(calls) == len(rows) and again == data


def test_correlation_table_from_stubbed_studies(tmp_path, monkeypatch):
    """The `reproduce --correlation` table from stubbed correlation studies: one row per
    `CORRELATION_ROWS` entry with its controller basis, ρ and p of every candidate, a failed
    row, and the cache (a rerun computes nothing)."""
    from jaxflutter import reproduce

    calls = []

    class Placed:
        layout = "the gain-norm layout"

    def study(case, layout, **kwargs):
        calls.append((case.name, float(case.yaw), case.basis, layout, kwargs["plant_basis"]))
        assert kwargs["weights"] == reproduce.TRUTH_PLANT_WEIGHTS
        assert kwargs["checkpoint"].parent == tmp_path
        if case.name == "composite-clamped-yaw":
            raise ValueError("the reference layout has no robust λ_max")
        names = ("soft_pass_rate", "rest_margin", "suppression_margin")
        correlation = {"lambda_max": [500.0, None, 450.0, 520.0],
                       "rank_correlation": dict(zip(names, (0.61, -0.2, float("nan")))),
                       "p_value": dict(zip(names, (0.001, 0.3, float("nan")))),
                       "lambda_cr_rank_correlation": 0.4, "lambda_cr_p_value": 0.02}
        return type("S", (), {"to_dict": lambda self: {
            "reference_lambda_max": 500.0, "design_lambda": 510.0,
            "plant_basis": kwargs["plant_basis"], "correlation": correlation}})()

    monkeypatch.setattr(reproduce, "placement_study", lambda case, actuator, area: Placed())
    monkeypatch.setattr(reproduce, "layout_correlation_study", study)
    data, lines = reproduce._correlation_study(tmp_path)
    rows = [line for line in lines if line.startswith("| ") and "---" not in line][1:]
    assert len(rows) == len(reproduce.CORRELATION_ROWS) == len(calls) == len(data)
    assert [c[2] for c in calls] == ["aem:6", "aem:6", "aem:6", reproduce.PATCHED_YAW_BASIS]
    assert all(c[3] == "the gain-norm layout" and c[4] == reproduce.TRUTH_PLANT for c in calls)
    assert sum("failed: the reference layout has no robust λ_max" in r for r in rows) == 1
    assert sum("| 3 of 4 | 500.0 (450.0–520.0) | 510.0 | +0.61 (0.001) | -0.20 (0.3) | — (—) "
               "| +0.40 (0.02) |" in r for r in rows) == 3
    assert all(r.count("|") == rows[0].count("|") for r in rows)
    again, _ = reproduce._correlation_study(tmp_path)
    assert len(calls) == len(rows) and again == data


def test_control_table_lists_spillover_from_stubbed_cases(tmp_path, monkeypatch):
    """The control study's tables (default mode: hours of runs, never whole in the suite) from
    stubbed cases: one λ_max row per case with the robust λ_max on both plants (a failed one
    listed with its reason; the truth plant with the paper's weights and with
    `TRUTH_PLANT_WEIGHTS`) and, per case, a spillover row for the design model and each truth
    plant (and its exact-state-feedback row), with — where the design model has no stabilising
    gain, the frequency of an unstable leading eigenvalue and the design model's band."""
    from jaxflutter import reproduce

    fractions = reproduce.SPILLOVER_FRACTIONS

    def fake(out, name, actuator, area, yaw=None, basis=None):
        design = "aem:2" if name == "isotropic-ss" else "aem:6"
        growth = {design: [-1.0] * len(fractions),
                  **{p: [25.0] * (len(fractions) - 1) + [float("nan")]
                     for p in reproduce.SPILLOVER_PLANTS}}
        return {"placement": {"area_fraction": area},
                "redesigned": {"inputs": {"yaw": 0.0 if yaw is None else yaw, "basis": design},
                               "lambda_cr": 500.0, "lambda_max": 1500.0, "ratio": 3.0,
                               "consistent": True, "lambda_max_conservative": None},
                "lambda_cr_bare": 450.0,
                "robust": {"lambda_max": 1400.0, "ratio": 2.8, "lambda_fail": 1450.0,
                           "points": [{"lam": 1400.0, "outcomes": ["suppressed"] * 8},
                                      {"lam": 1450.0, "outcomes": ["open_loop_diverged"] * 6
                                       + ["not_suppressed"] * 2}]},
                "fixed": {"error": "fails at 1.1"},
                "truth": {"error": "not suppressed at every switch-on state", "plant": "aem:12"},
                "truth_weights": {"lambda_max": 700.0, "ratio": 1.4},
                "spillover": {"basis": design, "rest_growth": growth,
                              "rest_frequency": {k: [335.0] * len(fractions) for k in growth},
                              "design_band": [97.0] * len(fractions),
                              "state_feedback_growth": {k: [-2.0] * len(fractions)
                                                        for k in growth}},
                "patch_effect": {"placed": {"bare": 450.0, "mass": 430.0, "stiffness": 520.0,
                                            "both": 500.0, "area_fraction": area},
                                 "default": {"bare": 450.0, "mass": 495.0, "stiffness": 600.0,
                                             "both": 620.0, "area_fraction": area}},
                "default_layout": {"ratio": 2.5, "lambda_cr": 620.0},
                "paper_horizons": [{"ratio": 2.2}, {"ratio": 2.7}],
                "patch_depths": {"placed": [650.0, 600.0, 580.0, 560.0, 540.0],
                                 "default": [600.0, 590.0, 570.0, 550.0, 530.0]},
                "shuffled_lambda_cr": {"lambda_cr": [380.0, 560.0, 700.0],
                                       "errors": ["no flutter boundary found"]},
                "paper_weights": [{"error": "not suppressed even at 1.1 x lambda_cr"}]
                + [{"ratio": 3.0 + k} for k in range(len(reproduce.PAPER_WEIGHT_VARIANTS) - 1)]}

    monkeypatch.setattr(reproduce, "_control_case", fake)
    data, lines = reproduce._control_study(tmp_path, False)
    cases = [r for r in reproduce.CONTROL_ROWS if r[4]]
    table = [line for line in lines if line.startswith("| ") and "450.0 | 500.0" in line]
    assert len(table) == len(cases)
    assert all(re.search(r"\| 1400.0 \(2.80\) \| failed \[\d+\] \| 700.0 \(1.40\) \|", r)
               and r.count("|") == 16 for r in table)
    header = next(line for line in lines if line.startswith("| case | actuator | yaw"))
    assert header.count("|") == 16 and "truth-plant weights" in header
    failed = [line for line in lines if line.startswith("- ") and "plant aem:12:" in line]
    assert len(failed) == len(cases) and all("not suppressed" in f for f in failed)
    start = lines.index("### Spillover: the same controllers on truth plants")
    end = lines.index("### Differences from the paper, and the experiments behind them")
    rows = [line for line in lines[start:end] if line.startswith("| ") and "---" not in line][1:]
    assert len(rows) == len(cases) * (1 + 2 * len(reproduce.SPILLOVER_PLANTS))
    assert sum(r.endswith(", exact state | " + " | ".join(["-2"] * len(fractions)) + " |")
               for r in rows) == len(cases) * len(reproduce.SPILLOVER_PLANTS)
    assert sum("(design) | " + " | ".join(["-1 (band 97)"] * len(fractions)) in r
               for r in rows) == len(cases)
    assert sum(r.endswith("+25 at 335 | — |") for r in rows) == len(cases) * len(
        reproduce.SPILLOVER_PLANTS)
    assert all(r.count("|") == rows[0].count("|") for r in rows)
    # The stages' wall times: — for rows cached without them (as these stubs are).
    start = next(i for i, line in enumerate(lines) if line.startswith("Wall time of each row"))
    times = [line for line in lines[start:start + 4 + len(cases)] if line.startswith("| ")]
    assert len(times) == 2 + len(cases) and all(
        t.count("|") == len(reproduce.CONTROL_STAGES) + 6 for t in times)
    assert all(t.endswith(" | ".join(["—"] * (len(reproduce.CONTROL_STAGES) + 1)) + " |")
               for t in times[2:])
    # The differences from the paper: λ_cr split per layout, λ_max against the weights, and the
    # truth plant, each a row per case; the paper's figures placed against our spans.
    differences = lines[end:]
    split = [line for line in differences if "| 450.0 | 430.0 | 520.0 | 500.0 | 612 |" in line
             or "| 450.0 | 495.0 | 600.0 | 620.0 | 612 |" in line]
    assert len(split) == 2 * len(cases)
    shuffled = [line for line in differences if "placed at random ×3, 1 without a boundary | "
                "0.153 | 450.0 | | | 380.0…700.0 (median 560.0) | 612 |" in line]
    assert len(shuffled) == len(cases)
    assert any("mass alone moves λ_cr by -4 % to +10 %" in line
               and "isotropic-ss, pzt5a, Λ = 0°: 380.0…700.0 against 612 (inside)" in line
               for line in differences)
    last = 3.0 + len(reproduce.PAPER_WEIGHT_VARIANTS) - 2  # the stubs' last variant ratio
    by_weights = [line for line in differences if line.startswith("| isotropic-ss")
                  and "| — [" in line and "] | 3.00 | 3.00 | 4.00 |" in line
                  and f"| {last:.2f} | 2.20 | 2.70 | 2.50 (λ_cr 620.0) | 2.54 |" in line]
    assert len(by_weights) == len(cases)
    assert sum(line.startswith("- [") and "c_R = 1e-05: not suppressed even at 1.1" in line
               for line in differences) == len(cases)
    assert any(f"3.00…{last:.2f} against 2.54 (outside)" in line
               and "2.20…3.00 against 2.54 (inside)" in line for line in differences)
    truth = [line for line in differences if "| 2.80 | open_loop_diverged × 6, not_suppressed × 2 "
             "| none found | +25 / -2 | 1.40 | 2.54 |" in line]
    assert len(truth) == len(cases)
    depths = [line for line in differences if line.startswith("| isotropic-ss | pzt5a | 0 | ")
              and ("| 650.0 | 600.0 | 580.0 | 560.0 | 540.0 | 612 |" in line
                   or "| 600.0 | 590.0 | 570.0 | 550.0 | 530.0 | 612 |" in line)]
    assert len(depths) == 2 * len(cases)
    assert any("Over the mountings:" in line and "NFCG: 540.0…650.0 against 612 (inside)" in line
               and "default: 530.0…600.0 against 612 (outside)" in line for line in differences)


def test_fig13_lines_from_stubbed_runs(tmp_path, monkeypatch):
    """`--all`'s Fig. 13 lines (the yaw-robustness check) from stubbed runs: each run on the
    basis and on the truth plant (named by `TRUTH_PLANT`, also for rows cached when a run
    overwrote the name), a failed truth-plant run's missing measures as —."""
    from jaxflutter import reproduce

    def case(out, name, actuator, area, yaw=None, basis=None):
        return {}

    def run(status, w):
        return {"status": status, "w_max_over_h_open_loop": 1.7, "w_max_over_h_controlled": w,
                "v_peak": float("-inf") if w != w else 900.0, "v_peak_demanded": 900.0,
                "linear_max_real": 13.8 if w != w else -2.0}

    def robustness(out, layout_file, yaw_design, yaw_test, lam=600.0):
        runs = {k: {**run("suppressed", 1e-6), "truth_plant": run("diverged", float("nan"))}
                for k in ("unchanged", "redesigned", "at_design_yaw")}
        # As rows cached before the fix: the headline run's "truth_plant" (a run) overwrote
        # the plant's name.
        return {"lam": lam, "basis": "span:2@0", "basis_size": 7, "truth_plant": "aem:12",
                **runs["unchanged"], "runs_by_c_r": {"0.0001": runs, "0.001": runs}}

    monkeypatch.setattr(reproduce, "_control_case", case)
    monkeypatch.setattr(reproduce, "_yaw_robustness", robustness)
    monkeypatch.setattr(reproduce, "CONTROL_ROWS", ())
    _, lines = reproduce._control_study(tmp_path, True)
    runs = [line for line in lines if line.startswith("  - ")]
    assert len(runs) == 2 * 2 * 3 * 2  # yaw pairs × c_R × runs × plants
    truth = [line for line in runs if "plant aem:12:" in line]
    assert len(truth) == len(runs) // 2
    assert all("1.7000 → — (diverged), peak voltage — V (demanded 900 V)" in line
               and line.endswith("max Re s 13.8.") for line in truth)
    headers = [line for line in lines if line.startswith("Paper Fig. 13")]
    assert len(headers) == 2 and all("on the truth plant aem:12 at the yaw" in h
                                     for h in headers)


def test_all_studies_are_cached_for_a_rerun(tmp_path):
    """`--all`'s long studies are cached by their inputs: a rerun with the same inputs makes
    no new computation and reads the same result; other inputs recompute."""
    from jaxflutter import reproduce

    calls = []

    def compute():
        calls.append(1)
        return {"w": [1.5, float("nan")]}, ["| a | b |"]

    first = reproduce._cached(tmp_path, "study", {"quick": True}, compute)
    again = reproduce._cached(tmp_path, "study", {"quick": True}, compute)
    assert len(calls) == 1 and json.dumps(first) == json.dumps(again)
    data, lines = again
    assert lines == ["| a | b |"] and np.isnan(data["w"][1])
    reproduce._cached(tmp_path, "study", {"quick": False}, compute)
    assert len(calls) == 2


def test_a_control_row_resumes_at_its_first_unfinished_stage(tmp_path, monkeypatch):
    """A `reproduce --all` control row (hours) caches each stage as it ends: killed in one
    stage, the rerun computes only that stage and those after it, on the layout the finished
    placement stage wrote; each stage's wall time is in the row; a third run reads the row."""
    from types import SimpleNamespace

    from jaxflutter import plotting, reproduce
    from jaxflutter.cases import case_layout, load_case
    from jaxflutter.piezo import layout_to_dict

    layout = case_layout(load_case("isotropic-ss"), "pzt5a")
    calls, kill = [], {"spillover_study"}

    def stub(name, value=None):
        def run(*args, **kwargs):
            calls.append(name)
            if name in kill:
                kill.discard(name)
                raise KeyboardInterrupt  # the row killed in this stage
            return value(*args, **kwargs) if callable(value) else value
        return run

    def study(result):
        return SimpleNamespace(to_dict=lambda: result, record=None)

    def robust(case, *, patched, lambda_cr, plant_basis, weights):
        if plant_basis is not None and weights == reproduce.ControlWeights():
            raise ValueError("not suppressed at every switch-on state at 1.1 λ_cr")
        return study({"lambda_max": 1400.0 if plant_basis is None else 700.0})

    def patched(case, given):
        assert layout_to_dict(given) == layout_to_dict(layout)
        return SimpleNamespace(lambda_cr=lambda case: 500.0)

    def fixed_or_redesigned(case, *, patched, lambda_cr=None, check_points=0, design_lam=None,
                            weights=reproduce.ControlWeights(), settle_periods=None):
        if lambda_cr is None:  # the paper's procedure: default layout, weights, horizons
            if weights.c_r == 1e-5:
                raise ValueError("not suppressed even at 1.1 x lambda_cr")
            return study({"lambda_max": 1000.0 / weights.c_r ** 0.1, "ratio": 2.0,
                          "settle_periods": settle_periods})
        assert lambda_cr == 500.0 and design_lam in (None, 1500.0)
        return study({"lambda_max": 1500.0 if design_lam is None else 1200.0})

    placed = SimpleNamespace(layout=layout, nfcg=None, nkfeg=None, design_lam=768.0,
                             to_dict=lambda: {"design_lam": 768.0, "area_fraction": 0.153,
                                              "elements": 22, "symmetric": True,
                                              "layout": layout_to_dict(layout)})
    run = SimpleNamespace(response=None, v_max=820.0, lam=1500.0, outcome="suppressed",
                          to_dict=lambda: {"lam": 1500.0, "w_max_over_h_open_loop": 1.9,
                                           "w_max_over_h_controlled": 1e-4, "v_peak": 800.0,
                                           "v_peak_demanded": 900.0, "status": "suppressed"})
    for module, name, value in (
            (reproduce, "placement_study", placed), (reproduce, "assemble", None),
            (reproduce, "flutter_boundary", SimpleNamespace(lambda_cr=450.0)),
            (reproduce, "patched_reduced_model", patched),
            (reproduce, "lambda_max_study", fixed_or_redesigned),
            (reproduce, "robust_lambda_max_study", robust),
            (reproduce, "spillover_study", study({"basis": "aem:2"})),
            (reproduce, "control_study", run),
            (reproduce, "patch_effect_study", study({"bare": 450.0, "both": 500.0})),
            (reproduce, "assemble_with_patches", None),
            (plotting, "plot_placement", None),
            (plotting, "plot_pass_rate", None), (plotting, "plot_control", None)):
        monkeypatch.setattr(module, name, stub(name, value))

    def row():
        return reproduce._control_case(tmp_path, "isotropic-ss", "pzt5a", 0.153)

    with pytest.raises(KeyboardInterrupt):
        row()
    assert calls.count("robust_lambda_max_study") == 3 and calls[-1] == "spillover_study"
    del calls[:]
    result = row()
    n_weights = len(reproduce.PAPER_WEIGHT_VARIANTS)
    n_horizons = len(reproduce.PAPER_SETTLE_PERIODS)
    assert calls == ["patched_reduced_model", "spillover_study", "control_study",
                     "plot_control", "patch_effect_study", "patch_effect_study",
                     "patched_reduced_model", "lambda_max_study"] + ["lambda_max_study"] * (
        n_weights + n_horizons) + ["assemble_with_patches", "flutter_boundary"] * (
        reproduce.SHUFFLED_LAYOUTS)
    assert result["redesigned"]["lambda_max"] == 1500.0
    assert result["fixed"]["lambda_max"] == 1200.0
    assert result["robust"]["lambda_max"] == 1400.0 and "error" in result["truth"]
    assert result["truth_weights"]["lambda_max"] == 700.0
    assert result["history"]["status"] == "suppressed"
    assert list(result["wall_s"]) == list(reproduce.CONTROL_STAGES)
    assert all(t >= 0 for t in result["wall_s"].values())
    assert result["patch_effect"]["default"]["both"] == 500.0
    assert "error" in result["paper_weights"][0] and result["paper_weights"][1]["ratio"] == 2.0
    assert [x["settle_periods"] for x in result["paper_horizons"]] == list(
        reproduce.PAPER_SETTLE_PERIODS)
    assert result["shuffled_lambda_cr"] == {"lambda_cr": [450.0] * reproduce.SHUFFLED_LAYOUTS,
                                            "errors": []}
    del calls[:]
    assert json.dumps(row()) == json.dumps(result) and calls == []

    # A row cached before its last stage was added: only that stage runs.
    saved = tmp_path / "isotropic-ss_pzt5a.json"
    older = json.loads(saved.read_text())
    del older["result"]["shuffled_lambda_cr"], older["result"]["wall_s"]["shuffled_layouts"]
    reproduce.save_result(saved, older["key"], older["result"])
    (tmp_path / "isotropic-ss_pzt5a_shuffled_layouts.json").unlink()
    resumed = reproduce._control_case(tmp_path, "isotropic-ss", "pzt5a", 0.153)
    assert list(resumed.pop("wall_s")) == list(result["wall_s"])
    assert resumed == {k: v for k, v in result.items() if k != "wall_s"}
    assert calls == ["patched_reduced_model"] + ["assemble_with_patches", "flutter_boundary"] * (
        reproduce.SHUFFLED_LAYOUTS)

    # Other inputs of one experiment (here the horizons) recompute that stage alone.
    del calls[:]
    monkeypatch.setattr(reproduce, "PAPER_SETTLE_PERIODS", (6.0,))
    again = reproduce._control_case(tmp_path, "isotropic-ss", "pzt5a", 0.153)
    assert calls == ["patched_reduced_model", "lambda_max_study"]
    assert [x["settle_periods"] for x in again["paper_horizons"]] == [6.0]


def test_control_rows_are_shared_with_another_process_by_locks(tmp_path, monkeypatch):
    """`reproduce(jobs=…)`'s processes share the control rows: a row another process holds
    (its lock file locked) is taken last, after waiting for its lock, so its cached result is
    read instead of computed twice; the rows come back in their order; `jobs` is checked."""
    import threading

    from jaxflutter import reproduce

    rows = reproduce.CONTROL_ROWS[:3]
    other = reproduce._lock(tmp_path / f"{reproduce._control_row_tag(rows[0])}.lock", True)
    # Released by the stub below after two rows; if the rows were taken in their order, the
    # first wait would never end but for this timer (the order check then fails, not hangs).
    timer = threading.Timer(10.0, other.close)
    timer.daemon = True
    timer.start()
    assert reproduce._lock(tmp_path / f"{reproduce._control_row_tag(rows[0])}.lock",
                           False) is None
    order = []

    def case(out, name, actuator, area, yaw=None, basis=None):
        order.append((name, actuator, yaw, basis))
        if len(order) == 2:
            other.close()  # the other process has finished its row
        return {"row": len(order)}

    monkeypatch.setattr(reproduce, "_control_case", case)
    data = reproduce._control_rows(tmp_path, rows, progress=False)
    assert order == [r[:4] for r in (rows[1], rows[2], rows[0])]
    assert list(data) == [reproduce._control_row_tag(r) for r in rows]
    assert [d["row"] for d in data.values()] == [3, 1, 2]
    timer.cancel()
    with pytest.raises(ValueError, match="jobs"):
        reproduce.reproduce(tmp_path, jobs=0)


def test_design_and_correlation_rows_are_shared_by_locks(tmp_path, monkeypatch):
    """The `--design` and `--correlation` rows are shared as the control rows are: one another
    process holds is taken last, after its lock is released; the helper's worker takes them
    after its control rows; they come back in their order."""
    import threading

    from jaxflutter import reproduce

    items = reproduce._beyond_items(design=True, correlation=True)
    assert [k for k, _ in items] == ["design"] * 4 + ["correlation"] * 4
    held = items[0]
    other = reproduce._lock(tmp_path / f"{reproduce._beyond_tag(held)}.lock", True)
    timer = threading.Timer(10.0, other.close)  # the order check fails rather than hangs
    timer.daemon = True
    timer.start()
    order = []

    def stub(kind):
        def compute(out, *row):
            order.append((kind, row))
            if len(order) == len(items) - 1:
                other.close()  # the other process has finished its row
            return {kind: row}
        return compute

    monkeypatch.setattr(reproduce, "_design_case", stub("design"))
    monkeypatch.setattr(reproduce, "_correlation_case", stub("correlation"))
    data = reproduce._beyond_rows(tmp_path, items, progress=False)
    timer.cancel()
    assert order == items[1:] + items[:1]
    assert list(data) == [reproduce._beyond_tag(i) for i in items]
    assert data[reproduce._beyond_tag(held)] == {"design": held[1]}
    assert reproduce._beyond_tag(held) == "design_isotropic-ss_pzt5a_aem6"
    # A helper runs its control rows, then these.
    calls = []
    monkeypatch.setattr(reproduce, "_control_rows", lambda *a, **k: calls.append("control"))
    monkeypatch.setattr(reproduce, "_beyond_rows",
                        lambda out, its, progress: calls.append([k for k, _ in its]))
    reproduce._control_worker(tmp_path, True, None, design=False, correlation=True)
    assert calls == ["control", ["correlation"] * 4]


def test_a_process_with_no_row_left_takes_a_yaw_check_instead_of_waiting(tmp_path,
                                                                         monkeypatch):
    """`_control_rows` with the Fig. 13 checks: while another process holds a row, the checks
    are taken before waiting for it; a check whose row's placement is not written yet waits
    for that row; the rows and checks come back in their order."""
    import threading

    from jaxflutter import reproduce

    rows = reproduce.CONTROL_ROWS[:2]
    other = reproduce._lock(tmp_path / f"{reproduce._control_row_tag(rows[0])}.lock", True)
    timer = threading.Timer(10.0, other.close)  # the order check fails rather than hangs
    timer.daemon = True
    timer.start()
    order = []

    def case(out, name, actuator, area, yaw=None, basis=None):
        order.append((name, basis))
        return {"row": basis}

    def robustness(out, layout_file, yaw_design, yaw_test):
        order.append(yaw_design)
        if len(order) == 3:
            other.close()  # the other process has finished its row
        return {"check": yaw_design}

    monkeypatch.setattr(reproduce, "_control_case", case)
    monkeypatch.setattr(reproduce, "_yaw_robustness", robustness)
    data = reproduce._control_rows(tmp_path, rows, reproduce.YAW_CHECKS, progress=False)
    timer.cancel()
    assert order == [(rows[1][0], rows[1][3]), 60.0, -60.0, (rows[0][0], rows[0][3])]
    assert list(data) == [reproduce._control_row_tag(r) for r in rows] + [
        reproduce._yaw_check_key(*c) for c in reproduce.YAW_CHECKS]

    # The check of a row whose placement another process is still running waits for it.
    tag = reproduce._control_tag("composite-clamped-yaw", "mfc", 60.0)
    held = reproduce._lock(tmp_path / f"{tag}.lock", True)

    def place():
        (tmp_path / f"{tag}_layout.toml").write_text("placed")
        held.close()

    threading.Timer(0.5, place).start()
    del order[:]
    assert reproduce._yaw_check(tmp_path, 60.0, 30.0) == {"check": 60.0}
    assert json.loads((tmp_path / "yaw30_with_yaw60_controller.json").read_text())[
        "key"]["layout"] == "placed"


def test_a_paper_figure_is_inside_a_span_within_the_tolerances():
    """`_span`: inside within the relative tolerance of our figures and the paper's rounding,
    outside beyond them; values of None left out; no paper figure, no verdict."""
    from jaxflutter.reproduce import _span

    assert _span("x", [2.274, None], 2.26, rtol=5e-3, rounding=0.005) == (
        "x: 2.27…2.27 against 2.26 (inside)")
    assert _span("x", [2.274], 2.26).endswith("(outside)")
    assert _span("x", [2.30, 2.40], 2.26, rtol=5e-3, rounding=0.005).endswith("(outside)")
    assert _span("x", [140.4, 312.45], 275, ".1f") == "x: 140.4…312.4 against 275 (inside)"
    assert _span("x", [1.0], None) is None and _span("x", [None], 2.0) is None
