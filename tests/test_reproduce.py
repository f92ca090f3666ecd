"""The main job writes its summary (quick mode)."""

import json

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
