"""Binary layout refinement: the swap ranking against a brute-force enumeration, the batched
λ_max test against single `suppression_run`s, and the search's invariants, checkpoint
(atomic, a corrupt one discarded), one compiled test for every layout's own basis, and input
checks."""

import itertools
import json

import numpy as np
import pytest

import jaxflutter as jf
from jaxflutter import control, design, refine
from jaxflutter.piezo import patch_layout

MESH = (6, 6)
SETTINGS = jf.LCOSettings(duration=20.0, window=2.0, samples=256)
# The refinement's test λ and guard: the start layout fails at LAM (W/h 1.9), passes at GUARD.
LAM, GUARD = 3000.0, 2000.0


@pytest.fixture(scope="module")
def space(design_space_6):
    return design_space_6


def _layout(space, elements):
    binary = np.zeros(36, dtype=bool)
    binary[list(elements)] = True
    assert np.all(space.candidates[binary])
    return binary


def test_swaps_ranked_by_first_order_change_keep_every_channel(space):
    rng = np.random.default_rng(1)
    g = rng.normal(size=36)
    binary = _layout(space, [0, 7, 14, 10])  # channel 0: 0, 7, 14; channel 1: 10 alone
    channel = np.asarray(space.actuator_channel)
    orbits = refine._orbits(space, symmetric=False)
    swaps = refine.ranked_swaps(g, binary, channel, orbits)
    on, off = np.flatnonzero(binary), np.flatnonzero(space.candidates & ~binary)
    expected = [((a,), (b,)) for a, b in itertools.product(on, off)
                if not (a == 10 and channel[b] == 0)]  # moving 10 to channel 0 empties 1
    assert sorted(swaps) == sorted(expected)
    change = [g[b[0]] - g[a[0]] for a, b in swaps]
    assert np.all(np.diff(change) >= 0)


def test_symmetric_swaps_move_mirror_pairs(space):
    orbits = refine._orbits(space, symmetric=True)
    mirror = design._mirror(space)
    assert all(len(o) == 2 and mirror[o[0]] == o[1] for o in orbits)  # 6 rows: no mirror line
    binary = _layout(space, [0, 30, 8, 26])
    g = np.arange(36, dtype=float)
    swaps = refine.ranked_swaps(g, binary, np.asarray(space.actuator_channel), orbits)
    for a, b in swaps:
        assert binary[list(a)].all() and not binary[list(b)].any()
    a, b = swaps[0]  # Σg of an orbit is 30 + 2 × its column: off the column-2 pair, on column 0
    assert a == (8, 26) and b in ((6, 24), (12, 18))


@pytest.fixture(scope="module")
def refined(space, tmp_path_factory):
    path = tmp_path_factory.mktemp("refine") / "refine.json"
    start = _layout(space, [0, 6, 12, 5, 11, 17])
    settings = refine.RefineSettings(rounds=1, moves=2, phases=2, gradient_phases=1,
                                     samples=400, settings=SETTINGS)
    result = refine.refine_layout(space, start, LAM, settings, guards=(GUARD,),
                                  basis_of=_own_basis, lambda_max_of=_stand_in_lambda_max,
                                  checkpoint=path, progress=False)
    return start, settings, path, result


def _own_basis(model):
    return jf.aeroelastic_modes(model, 2, 0.0)


def _stand_in_lambda_max(binary):
    """A stand-in for λ_max (minus the sum of the element numbers), so the swaps it lets
    through are known without a λ_max run per swap: of the two best swaps, both passing the
    guard, it vetoes the first (17 → 19) and lets the second (17 → 13) through."""
    return -float(np.flatnonzero(binary).sum())


@pytest.mark.slow  # a long integration check: make test-all
def test_refinement_keeps_area_channels_and_a_better_score(space, refined):
    start, settings, path, result = refined
    assert result.binary.sum() == start.sum()
    channel = np.asarray(space.actuator_channel)
    assert set(channel[result.binary]) == set(channel[start])
    (entry,) = result.history
    assert entry["lambda"] == result.lam == LAM
    assert entry["score"] > 0.01 and np.isfinite(entry["log_energy"])  # a gradient, a batch
    at_guard = []  # layouts to test at the guard: the vetoed (must fail), the kept (must pass)
    for swap, why in entry["vetoed"]:  # better at LAM, but failing at the guard or in λ_max
        (off,), (on,) = swap
        vetoed = start.copy()
        vetoed[off], vetoed[on] = False, True
        if why == GUARD:
            at_guard.append((vetoed, False))
        else:
            assert why.startswith("lambda_max")
            assert _stand_in_lambda_max(vetoed) < _stand_in_lambda_max(start)
    assert any(str(why).startswith("lambda_max") for _, why in entry["vetoed"])
    assert entry["lambda_max"] == result.lambda_max == _stand_in_lambda_max(result.binary)
    assert result.lambda_max >= _stand_in_lambda_max(start)
    if entry["swap"] is None:  # no better swap that passes the guard: the layout stays
        assert np.array_equal(result.binary, start)
        assert entry["best_swap_score"] >= entry["score"] or entry["vetoed"]
    else:
        (off,), (on,) = entry["swap"]
        assert start[off] and not start[on] and result.binary[on] and not result.binary[off]
        assert entry["best_swap_score"] <= result.score < entry["score"]
        at_guard.append((result.binary, True))
    if at_guard:
        layouts, passes = zip(*at_guard)
        guarded = refine.layout_margin(space, np.stack(layouts), GUARD, 2, SETTINGS, _own_basis)
        assert list(np.asarray(guarded.suppressed)) == list(passes)
    # The scores are the λ_max test's on each layout's own basis: the batched test (one
    # vmapped solve, three layouts padded to four), the search's own record (the start judged
    # alone), and a direct `suppression_run` of the start built as `lambda-max` builds it
    # (patch layout → patched panel → its AEMs → ROM).
    margin = refine.layout_margin(space, np.stack([start, result.binary, start]), LAM, 2,
                                  SETTINGS, _own_basis)
    # Batched and single solves round differently and the adaptive steps amplify it: they
    # agree to the closed loop's integration tolerance (rtol 1e-6; measured 2.0e-6 relative,
    # 1.4e-8 at rtol 1e-8), not to round-off.
    np.testing.assert_allclose(margin.score, [entry["score"], result.score, entry["score"]],
                               rtol=1e-5)
    layout = patch_layout(MESH, jf.pzt5a(), [[(0, 0), (0, 1), (0, 2)], [(5, 0), (5, 1), (5, 2)]],
                          [[(4, 2), (4, 3)]])
    model = jf.assemble_with_patches(space.panel, layout)
    rom = jf.reduced_model(model, _own_basis(model),
                           actuator_coupling=jf.actuator_coupling(model, layout),
                           sensor_coupling=jf.sensor_coupling(model, layout))
    gain = jf.controller_gain(rom, LAM, 0.0, space.ca, space.reference)
    r = control.suppression_run(rom, gain, LAM, 0.0, space.ca, v_max=space.v_max,
                                weights=space.reference, open_loop=SETTINGS, switch_on_phases=2)
    np.testing.assert_allclose(float(margin.w_max_over_h_controlled[0]),  # two assemblies
                               float(r.w_max_over_h_panel_controlled), rtol=1e-5)
    assert bool(margin.suppressed[0]) == bool(r.suppressed)


@pytest.mark.slow  # a long integration check: make test-all
def test_refinement_resumes_from_its_checkpoint(space, refined):
    start, settings, path, result = refined
    again = refine.refine_layout(space, start, LAM, settings, guards=(GUARD,),
                                 basis_of=_own_basis, lambda_max_of=_stand_in_lambda_max,
                                 checkpoint=path,
                                 progress=False)  # nothing left to do: the same result
    assert np.array_equal(again.binary, result.binary) and again.history == result.history
    assert (again.lam, again.score, again.lambda_max) == (result.lam, result.score,
                                                          result.lambda_max)
    assert sorted(p.name for p in path.parent.iterdir()) == ["refine.json"]  # no temporary
    other = path.with_name("other.json")
    other.write_text(json.dumps({"key": "another run"}))
    with pytest.raises(ValueError, match="checkpoint"):
        refine.refine_layout(space, start, LAM, settings, guards=(GUARD,), checkpoint=other,
                             progress=False)


class _Judged(Exception):
    pass


@pytest.mark.slow  # a long integration check: make test-all
def test_a_truncated_checkpoint_is_discarded(space, refined, monkeypatch):
    """A checkpoint cut short is not JSON: the run warns and starts afresh from its start
    layout (not the checkpoint's), judging it first."""
    start, settings, path, result = refined
    cut = path.with_name("cut.json")
    cut.write_bytes(path.read_bytes()[:-20])
    judged = []

    def margin_function(*args):
        def judge(densities, lam):
            judged.append(np.asarray(densities, dtype=bool))
            raise _Judged
        return judge

    monkeypatch.setattr(refine, "_margin_function", margin_function)
    with pytest.warns(RuntimeWarning, match="corrupt"), pytest.raises(_Judged):
        refine.refine_layout(space, start, LAM, settings, guards=(GUARD,), basis_of=_own_basis,
                             lambda_max_of=_stand_in_lambda_max, checkpoint=cut,
                             progress=False)
    np.testing.assert_array_equal(judged[0], start[None])


@pytest.mark.slow  # a long integration check: make test-all
def test_own_bases_share_one_compiled_test(space, refined, monkeypatch):
    """A layout judged on its own basis (its own condition number) runs the λ_max test that
    `refined` compiled (own bases, 2 phases, SETTINGS) without tracing it again, and gets its
    own model's score."""
    start, _, _, result = refined
    other = _layout(space, [1, 7, 13, 3, 9, 15])
    conditions = [float(_own_basis(design.design_panel_model(space, b.astype(float))).condition)
                  for b in (start, other)]
    assert conditions[0] != conditions[1]
    traces = []
    gain = refine.controller_gain
    monkeypatch.setattr(refine, "controller_gain",
                        lambda *a: (traces.append(len(a)), gain(*a))[1])
    margin = refine.layout_margin(space, other[None], LAM, 2, SETTINGS, _own_basis)
    assert traces == []
    assert margin.score[0] != result.history[0]["score"]  # the start layout's score at LAM


@pytest.mark.slow  # a long integration check: make test-all
def test_a_layout_whose_model_does_not_flutter_fails(space):
    """Modes (1, 1) and (1, 2) share one x half-wave, so the flow barely couples them: that
    model is stable at LAM and 'suppresses' trivially; the test counts it as failed."""
    def no_flutter_basis(model):
        return jf.natural_mode_basis(model, 1, families=(1, 2))

    start = _layout(space, [0, 6, 12, 5, 11, 17])
    m = refine.layout_margin(space, start[None], LAM, 2, SETTINGS, no_flutter_basis)
    assert float(m.w_max_over_h_controlled[0]) < 1e-10  # nothing fluttered to suppress
    assert not m.flutters[0] and not m.suppressed[0] and m.score[0] == np.inf
    own = refine.layout_margin(space, start[None], LAM, 2, SETTINGS, _own_basis)
    assert own.flutters[0]


@pytest.mark.parametrize("kwargs, field", [({"rounds": 0}, "rounds"), ({"moves": 0}, "moves"),
                                           ({"lambda_growth": 1.0}, "lambda_growth"),
                                           ({"phases": 1.5}, "phases")])
def test_bad_refine_settings(kwargs, field):
    with pytest.raises(ValueError, match=field):
        refine.RefineSettings(**kwargs)


def test_bad_start_layout(space):
    with pytest.raises(ValueError, match="binary"):
        refine.refine_layout(space, np.ones(36, dtype=bool), LAM, progress=False)
    with pytest.raises(ValueError, match="binary"):
        refine.refine_layout(space, np.ones(35, dtype=bool), LAM, progress=False)

