"""Killed runs and damaged files: a sweep killed (SIGKILL) at random points resumes to the
uninterrupted result; a damaged sweep file or study cache is detected and discarded with a
warning, never used; two processes writing one file never leave a partial one.

`make test` kills the sweep `KILLS` times (default 2); `make fuzz` sets JAXFLUTTER_KILLS higher
and also kills a gradient design run (each restart compiles its gradient: minutes).
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxflutter import _checkpoint, sweep

KILLS = int(os.environ.get("JAXFLUTTER_KILLS", "2"))
LONG_KILLS = "JAXFLUTTER_KILLS" in os.environ  # make fuzz

#: A small sweep in chunks of one λ (each chunk written as it finishes).
SWEEP = """
import sys
import numpy as np
import jaxflutter as jf
from jaxflutter.cases import build_reduced_model, load_case

case = load_case("isotropic-ss").replace(mesh=(6, 6))
_, rom = build_reduced_model(case)
jf.lco_sweep(rom, np.linspace(500.0, 1300.0, 8), 0.0, 0.01,
             jf.LCOSettings(duration=20.0, window=4.0, samples=256), chunk_size=1,
             out=sys.argv[1], progress=False)
"""


def _start(script: Path, out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(script), str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _done(path: Path) -> int:
    """Rows finished in a sweep file (written atomically: always whole)."""
    if not path.exists():
        return 0
    with np.load(path) as f:
        return int(f["done"])


def _seconds_per_unit(run: subprocess.Popen, progress, default: float) -> float:
    """Run `run` to its end and return the median time between its units of work (rows, steps:
    `progress()` counts them; compile time excluded)."""
    times = []
    while run.poll() is None:
        if progress() > len(times):
            times.append(time.monotonic())
        time.sleep(0.01)
    assert run.returncode == 0, run.stderr.read().decode()
    return float(np.median(np.diff(times))) if len(times) > 2 else default


def _kill_when(run: subprocess.Popen, progress, target: int, seconds: float, rng) -> None:
    """SIGKILL `run` once `progress()` reaches `target`, after a random part of `seconds`."""
    while run.poll() is None and progress() < target:
        time.sleep(0.01)
    time.sleep(rng.uniform(0.0, 1.0) * seconds)
    run.send_signal(signal.SIGKILL)
    run.wait()


@pytest.mark.fuzz
@pytest.mark.slow
def test_a_killed_sweep_resumes_to_the_uninterrupted_result(tmp_path):
    """Each kill comes at a random point of the sweep: once a random number of its rows are
    written, after a random part of a row's time more (in a chunk or while the file is
    written); the sweep is then rerun on the same file. After `KILLS` kills it runs to the end.
    Its arrays equal those of a run never killed, bit for bit (the same compiled programs on
    the same chunks)."""
    script = tmp_path / "sweep.py"
    script.write_text(SWEEP)
    reference = tmp_path / "reference.npz"
    row_seconds = _seconds_per_unit(_start(script, reference), lambda: _done(reference), 0.5)
    rng = random.Random(20261217)
    out = tmp_path / "killed.npz"
    at = []
    for _ in range(KILLS):
        target = min(_done(out) + rng.randint(1, 3), 7)
        _kill_when(_start(script, out), lambda: _done(out), target, row_seconds, rng)
        at.append(_done(out))
    run = _start(script, out)
    assert run.wait(timeout=600) == 0, run.stderr.read().decode()
    print(f"{KILLS} kills, after rows {at} of 8 (a row: {row_seconds:.2f} s)")
    assert not list(tmp_path.glob("*.tmp"))
    with np.load(reference) as a, np.load(out) as b:
        assert sorted(a.files) == sorted(b.files)
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert int(np.load(out)["done"]) == 8


#: A short gradient layout design on the 6 x 6 panel (tests/conftest.py's `design_space_6`),
#: checkpointed after every step; the final density saved to argv[2].
DESIGN = """
import sys
import numpy as np
import jaxflutter as jf
from jaxflutter import design
from jaxflutter.cases import load_case
from jaxflutter.piezo import patch_layout

mesh = (6, 6)
panel = load_case("isotropic-ss").panel.with_mesh(mesh)
sensors = patch_layout(mesh, jf.pzt5a(), [], [[(4, 2), (4, 3)]])
channel = np.where(np.arange(36) % 6 < 3, 0, 1)
channel[sensors.covered] = -1
basis = jf.aeroelastic_modes(jf.assemble(panel), 2, 0.0)
space = design.design_space(panel, basis, jf.pzt5a(), channel, sensors, [1000.0], 0.0, 0.01,
                            settings=jf.LCOSettings(duration=20.0, window=2.0, samples=256))
result = design.optimize_layout(space, 6 / 36, design.OptimizeSettings(steps=STEPS),
                                checkpoint=sys.argv[1], progress=False)
np.save(sys.argv[2], np.asarray(result.density))
"""


def _step(path: Path) -> int:
    """Steps finished in a design checkpoint (0 if none)."""
    if not path.exists():
        return 0
    return int(_checkpoint._read(path)[0]["step"])


@pytest.mark.fuzz
@pytest.mark.skipif(not LONG_KILLS, reason="make fuzz (JAXFLUTTER_KILLS): minutes per kill")
def test_a_killed_design_run_resumes_to_the_uninterrupted_result(tmp_path):
    """As the sweep: `optimize_layout` killed once a random number of steps are checkpointed,
    plus a random part of a step; rerun on the same checkpoint; the final density equals the
    uninterrupted run's bit for bit."""
    steps = 8
    script = tmp_path / "design.py"
    script.write_text(DESIGN.replace("STEPS", str(steps)))

    def start(checkpoint, result):
        return subprocess.Popen([sys.executable, str(script), str(checkpoint), str(result)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    step_seconds = _seconds_per_unit(start(tmp_path / "reference.ckpt", tmp_path / "reference.npy"),
                                     lambda: _step(tmp_path / "reference.ckpt"), 1.0)
    rng = random.Random(17)
    checkpoint, at = tmp_path / "killed.ckpt", []
    for _ in range(KILLS):
        target = min(_step(checkpoint) + rng.randint(1, 2), steps - 1)
        _kill_when(start(checkpoint, tmp_path / "killed.npy"), lambda: _step(checkpoint), target,
                   step_seconds, rng)
        at.append(_step(checkpoint))
    run = start(checkpoint, tmp_path / "killed.npy")
    assert run.wait(timeout=1800) == 0, run.stderr.read().decode()
    print(f"{KILLS} kills of the design run, after steps {at} of {steps}")
    np.testing.assert_array_equal(np.load(tmp_path / "reference.npy"),
                                  np.load(tmp_path / "killed.npy"))


def _sweep_file(tmp_path) -> tuple[Path, dict, str]:
    """A finished two-row sweep file written as `lco_sweep` writes it."""
    lam = np.array([500.0, 600.0])
    arrays = {"lam": lam, "yaw": np.zeros(2), "w_max_over_h": np.array([0.0, 0.5]),
              "w_max_over_h_panel": np.array([0.0, 0.6]),
              "frequency_rad_s": np.array([np.nan, 300.0]), "participation": np.ones((2, 2)),
              "outcome": np.array([0, 1], dtype=np.int32)}
    path = tmp_path / "sweep.npz"
    meta = {"outcome_names": list(sweep._OUTCOME_NAMES)}
    sweep._save(path, arrays, 2, "fingerprint", meta)
    return path, arrays, "fingerprint"


def _fresh(arrays):
    return {k: np.full_like(v, -1) if k not in ("lam", "yaw") else v.copy()
            for k, v in arrays.items()}


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage", "empty"])
def test_a_damaged_sweep_file_is_discarded_with_a_warning(tmp_path, damage):
    path, arrays, fingerprint = _sweep_file(tmp_path)
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "flip":  # one byte inside the first member's data: its CRC-32 fails
        data[80] ^= 0xFF
    elif damage == "garbage":
        data = bytearray(b"\x93NUMPY" + os.urandom(64))
    else:
        data = bytearray()
    path.write_bytes(bytes(data))
    fresh = _fresh(arrays)
    with pytest.warns(RuntimeWarning, match="damaged"):
        assert sweep._resume(path, fresh, fingerprint) == 0
    assert np.all(fresh["outcome"] == -1)  # nothing of the damaged file was used
    with pytest.raises(ValueError, match="damaged"):
        sweep.load_sweep(path)


def test_an_intact_sweep_file_resumes_and_another_sweeps_is_refused(tmp_path):
    path, arrays, fingerprint = _sweep_file(tmp_path)
    fresh = _fresh(arrays)
    assert sweep._resume(path, fresh, fingerprint) == 2
    np.testing.assert_array_equal(fresh["w_max_over_h"], arrays["w_max_over_h"])
    with pytest.raises(ValueError, match="different sweep"):
        sweep._resume(path, _fresh(arrays), "another fingerprint")


def test_study_cache_checksum(tmp_path):
    """`reproduce`'s per-row caches: reused when intact and made from the same inputs,
    recomputed (None) for other inputs, discarded with a warning when damaged."""
    path = tmp_path / "row.json"
    key = {"case": "isotropic-ss", "area": 0.2}
    result = {"lambda_max": 1016.4, "outcomes": ("suppressed", "diverged")}
    _checkpoint.save_result(path, key, result)
    assert _checkpoint.load_result(path, key) == json.loads(json.dumps(result))
    assert _checkpoint.load_result(path, {**key, "area": 0.3}) is None
    text = path.read_text()
    for damaged in (text[: len(text) // 2], text.replace("1016.4", "1016.5"),
                    json.dumps({"key": key, "result": result}), ""):
        path.write_text(damaged)
        with pytest.warns(RuntimeWarning, match="corrupt"):
            assert _checkpoint.load_result(path, key) is None


WRITER = """
import importlib.util, sys
spec = importlib.util.spec_from_file_location("io_module", sys.argv[1])
io_module = importlib.util.module_from_spec(spec)
spec.loader.exec_module(io_module)
data = bytes([int(sys.argv[3])]) * 2_000_000
for _ in range(40):
    io_module.atomic_write_bytes(sys.argv[2], data)
"""


def test_two_processes_writing_one_file_never_leave_a_partial_one(tmp_path):
    """Two writers of 2 MB files to one path, 40 times each, while it is read back: every read
    is one writer's whole file, and no temporary file is left."""
    import jaxflutter.io

    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    target = tmp_path / "shared.bin"
    writers = [subprocess.Popen([sys.executable, str(script), jaxflutter.io.__file__,
                                 str(target), str(fill)]) for fill in (1, 2)]
    reads = 0
    while any(w.poll() is None for w in writers):
        if target.exists():
            data = target.read_bytes()
            assert len(data) == 2_000_000 and data in (b"\x01" * 2_000_000,
                                                       b"\x02" * 2_000_000)
            reads += 1
    assert [w.returncode for w in writers] == [0, 0]
    assert [p.name for p in tmp_path.iterdir()] and not list(tmp_path.glob("*.tmp"))
    print(f"{reads} whole reads while two processes wrote")


def test_json_checkpoint_checksum(tmp_path):
    """The refinement's JSON checkpoint: read back when intact; an edited value or a cut file
    is discarded with a warning; another run's is refused."""
    path = tmp_path / "refine.json"
    data = {"key": "run", "score": float("inf"), "binary": [0, 1, 1], "history": []}
    _checkpoint.save_json(path, data)
    assert _checkpoint.load_json(path, "run", "refinement", ("binary",)) == data
    text = path.read_text()
    for damaged in (text.replace("[0, 1, 1]", "[1, 1, 1]"), text[:-5]):
        path.write_text(damaged)
        with pytest.warns(RuntimeWarning, match="corrupt"):
            assert _checkpoint.load_json(path, "run", "refinement", ("binary",)) is None
    _checkpoint.save_json(path, {**data, "key": "another run"})
    with pytest.raises(ValueError, match="another refinement"):
        _checkpoint.load_json(path, "run", "refinement", ("binary",))


def test_a_killed_writers_temporary_is_removed_by_the_next_write(tmp_path):
    """SIGKILL leaves a writer no chance to remove its temporary file; the next write of the
    same path removes it (its PID is gone), not a live writer's (the parent's PID)."""
    from jaxflutter.io import atomic_write_bytes

    target = tmp_path / "x.bin"
    dead = tmp_path / ".x.bin.999999999.abc.tmp"
    live = tmp_path / f".x.bin.{os.getppid()}.abc.tmp"
    dead.write_bytes(b"partial")
    live.write_bytes(b"in flight")
    atomic_write_bytes(target, b"whole")
    assert target.read_bytes() == b"whole" and not dead.exists() and live.exists()
