import os
import shutil
import tempfile

# Each xdist worker on its own share of the cores, set before JAX starts its thread pools:
# two workers' pools on the same cores fight over them (the suite ran 1.3x slower per test).
if "PYTEST_XDIST_WORKER" in os.environ and hasattr(os, "sched_setaffinity"):
    _cores = sorted(os.sched_getaffinity(0))
    _n = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    _share = _cores[int(os.environ["PYTEST_XDIST_WORKER"].removeprefix("gw")) % _n::_n]
    if _n <= len(_cores) and _share:
        os.sched_setaffinity(0, _share)

import jax  # noqa: E402
import numpy as np
import pytest
from hypothesis import settings

import jaxflutter as jf
from jaxflutter.cases import load_case

jax.config.update("jax_numpy_rank_promotion", "raise")

# A compilation cache for this session only (cold, as on a user's first run): a function
# re-jitted with the same computation — a new closure, an example, a CLI run, a subprocess
# or an xdist worker (which inherit the environment) — compiles once per session, not once
# per test. The process that made it removes it.
OWN_CACHE = "JAXFLUTTER_TEST_JIT_CACHE" not in os.environ
if OWN_CACHE:
    os.environ["JAXFLUTTER_TEST_JIT_CACHE"] = tempfile.mkdtemp(prefix="jaxflutter-test-jit-")
JIT_CACHE = os.environ["JAXFLUTTER_TEST_JIT_CACHE"]
os.environ["JAX_COMPILATION_CACHE_DIR"] = JIT_CACHE
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.3"
jax.config.update("jax_compilation_cache_dir", JIT_CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.3)

# Fuzzing (tests/test_fuzz.py): "ci", bounded and derandomised (the same inputs on every run,
# so a red CI is reproducible), for `make test`; "fuzz", many random inputs, for `make fuzz`.
# The deadline is the per-input bound that turns a hang into a failure.
settings.register_profile("ci", max_examples=60, deadline=5000, derandomize=True,
                          database=None, print_blob=True)
settings.register_profile("fuzz", max_examples=2000, deadline=5000, print_blob=True)
settings.load_profile(os.environ.get("JAXFLUTTER_FUZZ_PROFILE", "ci"))

#: Seconds per unit of work (a test module: setup and calls, one core each; or an example),
#: in `make test` (`FAST_SECONDS`) and what its slow tests add in `make test-all`
#: (`SLOW_SECONDS`): `pytest -n 2 --durations=0` of each suite on this 2-core machine,
#: 2026-12-21 (test_control: the λ_max stability check, 169 s, moved from the slow set). The
#: xdist scheduler (`--dist loadgroup`, Makefile) hands out units in collection order, so the
#: longest go first and no long module is left running alone at the end; re-measure when a
#: module's cost changes a lot.
FAST_SECONDS = {"test_control": 345, "test_design": 130, "test_sparse": 64, "test_simulate": 54,
                "test_rom": 52, "test_fuzz": 40, "test_cli": 40, "test_faults": 37,
                "test_riccati": 31, "test_sensitivity": 30, "test_piezo": 24,
                "test_nonlinear": 22, "test_flutter": 18, "test_element": 14,
                "test_studies": 12, "test_placement": 11, "test_modes": 7, "test_assembly": 6,
                "test_outcome": 5, "test_interop": 2, "test_resume": 2}
SLOW_SECONDS = {"test_control": 1011, "test_design": 1008, "test_refine": 383,
                "test_studies": 273, "layout_optimisation.py": 181, "test_reproduce": 178,
                "test_resume": 135, "test_sharding": 107, "test_simulate": 72, "test_cli": 57,
                "test_nonlinear": 51, "test_sensitivity": 50, "test_rom": 42, "yawed_flow.py": 37,
                "closed_loop.py": 37, "test_element": 28, "test_outcome": 26,
                "ply_tailoring.py": 26, "test_riccati": 17, "flutter_boundary.py": 13,
                "lco_sweep.py": 11}
#: Modules that share a session fixture run on the same worker, so that it is built once:
#: `design_space_6` (design, refine), `patched` and `controlled_rom` (control, piezo).
SAME_WORKER = {"test_refine": "test_design", "test_piezo": "test_control"}


def _unit(item) -> str:
    """The unit of work an item belongs to: its module (module fixtures are built once), or
    the example it runs."""
    module = item.path.stem
    if module == "test_examples" and hasattr(item, "callspec"):
        return item.callspec.params["script"]
    return SAME_WORKER.get(module, module)


@pytest.hookimpl(trylast=True)  # after `-m` has deselected: only what runs is costed
def pytest_collection_modifyitems(config, items):
    slow = {_unit(item) for item in items if item.get_closest_marker("slow")}
    cost = {}
    for table, only in ((FAST_SECONDS, None), (SLOW_SECONDS, slow)):
        for unit, seconds in table.items():
            unit = SAME_WORKER.get(unit, unit)
            if only is None or unit in only:
                cost[unit] = cost.get(unit, 0) + seconds
    for item in items:
        item.add_marker(pytest.mark.xdist_group(_unit(item)))
    items.sort(key=lambda item: -cost.get(_unit(item), 0))  # stable: order within a unit kept


def pytest_sessionfinish(session, exitstatus):
    if OWN_CACHE:
        shutil.rmtree(JIT_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def isotropic_case():
    return load_case("isotropic-ss")


@pytest.fixture(scope="session")
def composite_case():
    return load_case("composite-clamped")


@pytest.fixture(scope="session")
def isotropic_8(isotropic_case):
    return jf.assemble(isotropic_case.panel.with_mesh((8, 8)))


@pytest.fixture(scope="session")
def composite_8(composite_case):
    return jf.assemble(composite_case.panel.with_mesh((8, 8)))


@pytest.fixture(scope="session")
def isotropic_8_coalescence(isotropic_8):
    return jf.lambda_coalescence(isotropic_8)


@pytest.fixture(scope="session")
def aem2_8(isotropic_8, isotropic_8_coalescence):
    """2 AEMs (Λ = 0, default λ0) of the 8 × 8 isotropic panel and their reduced model."""
    basis = jf.aeroelastic_modes(isotropic_8, 2, 0.0, lambda_coalescence=isotropic_8_coalescence)
    return jf.reduced_model(isotropic_8, basis)


@pytest.fixture(scope="session")
def patched():
    """`isotropic-ss` (12 × 12) with the default PZT5A layout: (case, layout, FEModel)."""
    from jaxflutter.cases import default_layout
    from jaxflutter.piezo import assemble_with_patches

    case = load_case("isotropic-ss")
    layout = default_layout(case, "pzt5a")
    return case, layout, assemble_with_patches(case.panel, layout)


@pytest.fixture(scope="session")
def controlled_rom(patched):
    """2 AEMs of the patched panel with its actuator and sensor couplings."""
    from jaxflutter.piezo import actuator_coupling, sensor_coupling

    _, layout, model = patched
    basis = jf.aeroelastic_modes(model, 2, 0.0)
    return jf.reduced_model(model, basis, actuator_coupling=actuator_coupling(model, layout),
                            sensor_coupling=sensor_coupling(model, layout))


@pytest.fixture(scope="session")
def design_space_6():
    """A design space on the 6 × 6 isotropic panel (2 AEMs of the bare panel): PZT5A actuator
    candidates on two channels (columns 0–2, 3–5), one sensor pair at (4, 2), (4, 3), one
    condition λ = 1000, short open-loop settings."""
    from jaxflutter import design
    from jaxflutter.piezo import patch_layout

    mesh = (6, 6)
    panel = load_case("isotropic-ss").panel.with_mesh(mesh)
    sensors = patch_layout(mesh, jf.pzt5a(), [], [[(4, 2), (4, 3)]])
    channel = np.where(np.arange(36) % 6 < 3, 0, 1)
    channel[sensors.covered] = -1
    basis = jf.aeroelastic_modes(jf.assemble(panel), 2, 0.0)
    return design.design_space(panel, basis, jf.pzt5a(), channel, sensors, [1000.0], 0.0, 0.01,
                               settings=jf.LCOSettings(duration=20.0, window=2.0, samples=256))
