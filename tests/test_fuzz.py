"""Fuzzed inputs (hypothesis): case files, layout files and every command's arguments.

Each input either reaches the computation or ends in exit status 2 with one line that names a
field — never a traceback, never a hang (hypothesis's `deadline` bounds each input). The
computation is stubbed: the first FE assembly stops the run, after the mesh-size check that a
real assembly makes first (`_Reached`), so only the input layer is fuzzed here. `make test` runs
a bounded, derandomised number of examples per property (profile "ci", tests/conftest.py);
`make fuzz` many more (profile "fuzz").
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import sys
import tempfile
from unittest import mock

import pytest
import tomli_w
from hypothesis import given
from hypothesis import strategies as st

from jaxflutter import assembly, cli

pytestmark = pytest.mark.fuzz


class _Reached(Exception):
    """The input was valid: the run got as far as its first FE assembly."""


def _assemble_stub(panel, **kwargs):
    assembly.check_mesh_fits(*panel.mesh)
    raise _Reached


@contextlib.contextmanager
def _computation_stubbed():
    """Every module's `assemble` (and the paper study) replaced by `_Reached`."""
    import jaxflutter.reproduce

    original = assembly.assemble
    with contextlib.ExitStack() as stack:
        for name, module in list(sys.modules.items()):
            if name.startswith("jaxflutter") and getattr(module, "assemble", None) is original:
                stack.enter_context(mock.patch.object(module, "assemble", _assemble_stub))
        stack.enter_context(mock.patch.object(jaxflutter.reproduce, "reproduce",
                                              mock.Mock(side_effect=_Reached)))
        yield


def _run(argv) -> tuple[int | str, str]:
    """(exit status, or "reached"; what went to stderr) of `jaxflutter argv`, in a scratch
    folder (a fuzzed path must not land in the checkout)."""
    err = io.StringIO()
    with (tempfile.TemporaryDirectory() as folder, contextlib.chdir(folder),
          contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()),
          _computation_stubbed()):
        try:
            code = cli.main(argv)
        except _Reached:
            code = "reached"
        except SystemExit as stop:  # argparse
            code = stop.code
    return code, err.getvalue()


#: Every field name of the case, layout and argument schemas: an error line names one.
FIELDS = ("case", "panel", "mesh", "plies", "material", "thickness", "angle", "boundary",
          "flow", "yaw", "ca", "model", "basis", "patches", "layout", "actuators", "sensors",
          "fibre_angle", "embedded_depth", "materials", "argument", "arguments", "--", "lam",
          "area", "duration", "steps", "design_lam", "design_fractions", "sweep", "phases",
          "check", "process-noise", "measurement-noise", "seed",
          "out", "checkpoint", "ramp", "swap_rounds", "devices", "objective", "E", "nu", "rho",
          "meshes", "actuator", "actuation_ramp", "switch_on_phases", "G", "E1", "E2", "G12",
          "nu12")


def _assert_clean(code, err: str, command: str) -> None:
    if code == "reached":
        return
    lines = err.strip().splitlines()
    assert code == 2, (code, err)
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"jaxflutter {command}: error: "), err
    message = lines[0].split(": error: ", 1)[1]
    # A field as a word of its own ("ca" in "can't" is none).
    assert any(re.search(rf"(?<![A-Za-z_]){re.escape(f)}(?![A-Za-z_])", message)
               for f in FIELDS), err


# --- values a user (or a corrupted file) might put anywhere ----------------------------------

_SPECIAL = st.sampled_from([0, -1, 1, 2**63 - 1, -(2**63), 0.0, -0.0, 1e300, -1e300, 1e-300,
                            float("nan"), float("inf"), float("-inf"), "", " ", "nan", "12x12",
                            "pzt5a", "mfc", "aem:2", "clamped", "é∂ƒ", "\n", "\x00", True, False])
_SCALARS = st.one_of(_SPECIAL, st.integers(min_value=-(2**63), max_value=2**63 - 1),
                     st.floats(), st.text(max_size=12), st.booleans(), st.dates())
_VALUES = st.recursive(_SCALARS, lambda inner: st.lists(inner, max_size=4)
                       | st.dictionaries(st.text(max_size=6), inner, max_size=3), max_leaves=6)

CASE = {
    "name": "fuzz",
    "panel": {"a": 20.0, "b": 30.0, "boundary": "simply_supported", "mesh": [4, 6],
              "plies": [{"material": "my_alloy", "thickness": 0.05, "angle": 0.0},
                        {"material": "graphite_epoxy", "thickness": 0.01, "angle": 45.0}]},
    "flow": {"yaw": 0.0, "ca": 0.01},
    "model": {"basis": "aem:2"},
    "materials": {"my_alloy": {"E": 1.0e7, "nu": 0.33, "rho": 2.5e-4}},
    "patches": {"material": "pzt5a", "actuators": [{"i": [0, 1], "j": [1, 2]}],
                "sensors": [[[3, 3], [3, 4]]]},
}
LAYOUT = {"material": "mfc", "fibre_angle": 30.0, "embedded_depth": 0.002,
          "actuators": [{"i": [0, 1], "j": [4, 7]}, [[8, 4], [8, 5]]],
          "sensors": [[[3, 5], [3, 6]]]}


def _paths(tree, prefix=()):
    """Every path (tuple of keys/indices) into a nested dict/list, containers included."""
    yield prefix
    items = tree.items() if isinstance(tree, dict) else (
        enumerate(tree) if isinstance(tree, list) else ())
    for key, value in items:
        yield from _paths(value, (*prefix, key))


def _mutated(data, base):
    """`base` after 1–3 random edits: a key or list entry deleted, a value replaced by any
    value, or an unknown key added to a table."""
    import copy

    tree = copy.deepcopy(base)
    for _ in range(data.draw(st.integers(1, 3))):
        paths = [p for p in _paths(tree) if p]
        if not paths:
            break
        path = data.draw(st.sampled_from(paths))
        parent = tree
        for key in path[:-1]:
            parent = parent[key]
        kind = data.draw(st.sampled_from(["delete", "replace", "replace", "add"]))
        if kind == "delete":
            del parent[path[-1]]
        elif kind == "replace":
            parent[path[-1]] = data.draw(_VALUES)
        elif isinstance(parent, dict):
            parent[data.draw(st.text(min_size=1, max_size=8))] = data.draw(_VALUES)
    return tree


def _write(folder, name, content) -> str:
    path = os.path.join(folder, name)
    with open(path, "wb") as f:
        f.write(content if isinstance(content, bytes) else content.encode("utf-8"))
    return path


# --- properties ------------------------------------------------------------------------------

@given(st.data())
def test_fuzzed_case_files(data):
    text = tomli_w.dumps(_mutated(data, CASE))
    with tempfile.TemporaryDirectory() as folder:
        code, err = _run(["flutter", _write(folder, "case.toml", text)])
    _assert_clean(code, err, "flutter")


@given(st.one_of(st.binary(max_size=200), st.text(max_size=200),
                 st.sampled_from(["", "\n", "[panel]", "panel = 3", "[[panel]]\na = 1"])))
def test_fuzzed_bytes_as_case_file(content):
    with tempfile.TemporaryDirectory() as folder:
        code, err = _run(["flutter", _write(folder, "case.toml", content)])
    _assert_clean(code, err, "flutter")


@given(st.data())
def test_fuzzed_layout_files(data):
    text = tomli_w.dumps(_mutated(data, LAYOUT))
    with tempfile.TemporaryDirectory() as folder:
        code, err = _run(["control", "isotropic-ss", "--lam", "800", "--actuator", "mfc",
                          "--layout", _write(folder, "layout.toml", text)])
    _assert_clean(code, err, "control")


@given(st.one_of(st.binary(max_size=200), st.text(max_size=200)))
def test_fuzzed_bytes_as_layout_file(content):
    with tempfile.TemporaryDirectory() as folder:
        code, err = _run(["lambda-max", "isotropic-ss", "--actuator", "pzt5a",
                          "--layout", _write(folder, "layout.toml", content)])
    _assert_clean(code, err, "lambda-max")


def _options(command: str) -> tuple[list[str], list[str]]:
    """(options that take a value, flags) of a subcommand, read off the parser."""
    sub = next(a for a in cli.build_parser()._actions if a.dest == "command")
    valued, flags = [], []
    for action in sub.choices[command]._actions:
        if action.option_strings and action.dest != "help":
            (flags if action.nargs == 0 else valued).append(action.option_strings[0])
    return valued, flags


COMMANDS = ("flutter", "lco", "sweep", "control", "placement", "lambda-max", "optimize",
            "reproduce")
_ARGUMENTS = st.one_of(
    st.sampled_from(["0", "-1", "1", "3", "0.2", "800", "1e400", "-1e-300", "nan", "inf",
                     "-inf", "", " ", "12x12", "0x4", "4x", "99999999x99999999", "500:900:3",
                     "1:2:0", "0:1:999999999999", "8,16", "8,,16", "aem:2", "nm:100000",
                     "aem:2@0,1@90", "pzt5a", "mfc", "cost", "é", "--lam", "a b"]),
    st.integers().map(str), st.floats().map(repr), st.text(max_size=10))


@pytest.mark.parametrize("command", COMMANDS)
@given(data=st.data())
def test_fuzzed_arguments(command, data):
    valued, flags = _options(command)
    argv = [command]
    if command != "reproduce":
        argv.append(data.draw(st.one_of(st.sampled_from(list(cli.CASES)), _ARGUMENTS)))
    for option in data.draw(st.lists(st.sampled_from(valued), max_size=5)):
        argv += [option, data.draw(_ARGUMENTS)]
    argv += data.draw(st.lists(st.sampled_from(flags), max_size=2)) if flags else []
    code, err = _run(argv)
    _assert_clean(code, err, command)
