"""Every example runs (small settings)."""

import runpy
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).parent.parent / "examples"


@pytest.mark.parametrize("script, args, expect", [
    pytest.param("flutter_boundary.py", ["4"], "lambda_cr", marks=pytest.mark.slow),
    pytest.param("lco_sweep.py", ["6", "8"], "W_max/h", marks=pytest.mark.slow),
    pytest.param("yawed_flow.py", ["6", "aem:2@0,2@90,1@45"], "multi-yaw basis",
                 marks=pytest.mark.slow),
    pytest.param("closed_loop.py", ["1400"], "suppressed: True", marks=pytest.mark.slow),
    pytest.param("layout_optimisation.py", ["6", "1"], "actuator elements kept",
                 marks=pytest.mark.slow),
    pytest.param("ply_tailoring.py", ["4", "2", "1"], "gradient ascent", marks=pytest.mark.slow),
])
def test_example_runs(script, args, expect, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [script, *args])
    runpy.run_path(str(EXAMPLES / script), run_name="__main__")
    assert expect in capsys.readouterr().out
