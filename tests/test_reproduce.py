"""The main job writes its summary (quick mode)."""

import json

import pytest

from jaxflutter import cli


@pytest.mark.slow
def test_reproduce_quick_writes_summary(tmp_path):
    assert cli.main(["reproduce", "--quick", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "summary.md").read_text()
    rows = json.loads((tmp_path / "summary.json").read_text())
    assert {r["case"] for r in rows} == {"isotropic-ss", "composite-clamped",
                                         "composite-clamped-yaw"}
    assert "isotropic-ss" in text and "512" in text
    iso = next(r for r in rows if r["case"] == "isotropic-ss")
    assert abs(iso["lambda_coalescence"] / 512.6 - 1) < 0.01
