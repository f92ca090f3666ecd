"""The README's library tour runs as written."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_a_library_tour():
    blocks = _python_blocks()
    assert len(blocks) == 1 and "compare_layouts" in blocks[0]


@pytest.mark.tour
def test_readme_tour_runs(capsys):
    """The whole tour as written (about 16 min on 2 cores: the λ_max studies and the layout
    design; `make test-tour`)."""
    namespace = {}
    exec(compile(_python_blocks()[0], str(README), "exec"), namespace)
    comparison = namespace["comparison"]
    assert comparison.optimized_robust.lambda_max > comparison.gain_norm.lambda_cr
    assert namespace["lco"].status_name == "lco"
    assert all(r.outcome for r in namespace["limit"].record.runs)
