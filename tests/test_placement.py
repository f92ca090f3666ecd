"""Gain-norm placement: symmetric maps on the symmetric panel, exact area budgets, bad input."""

import numpy as np
import pytest

import jaxflutter as jf
from jaxflutter import cli, placement


@pytest.fixture(scope="module")
def maps(isotropic_8, aem2_8):
    pz = jf.pzt5a()
    return (np.asarray(placement.nfcg_map(isotropic_8, aem2_8, pz, 800.0, 0.0, 0.01)),
            np.asarray(placement.nkfeg_map(isotropic_8, aem2_8, pz, 800.0, 0.0, 0.01)))


def test_maps_are_symmetric_about_the_centre_line(maps):
    for values in maps:
        grid = values.reshape(8, 8)  # (j, i)
        np.testing.assert_allclose(grid, grid[::-1], rtol=1e-9)
        assert np.all(values > 0)
    nfcg = maps[0].reshape(8, 8)
    # The trailing edge (i = 7) of a simply supported panel has little control authority.
    assert nfcg[:, 7].max() < nfcg.max() / 5


def test_nfcg_row_norm_is_the_per_element_gain(isotropic_8, aem2_8):
    """NFCG_e is the norm of row e of the all-candidates LQR gain (independent check)."""
    pz = jf.pzt5a()
    act, _ = placement._candidate_io(isotropic_8, aem2_8, pz, 0.0)
    n = aem2_8.size
    B = np.concatenate([np.zeros((n, act.shape[0])), np.asarray(act).T])
    A = np.asarray(aem2_8.linear_state_matrix(800.0, 0.0, 0.01))
    Q, _ = jf.control.lqr_weights(aem2_8)
    K = np.asarray(jf.lqr_gain(A, B, Q, 1e-4 * np.eye(B.shape[1])))
    np.testing.assert_allclose(placement.nfcg_map(isotropic_8, aem2_8, pz, 800.0, 0.0, 0.01),
                               np.linalg.norm(K, axis=1), rtol=1e-8)


@pytest.mark.parametrize("area", [1 / 64, 10 / 64, 0.3])
def test_selection_respects_the_area_budget_exactly(maps, area):
    nfcg, nkfeg = maps
    chosen = placement.select_elements(nfcg, (8, 8), area)
    assert chosen.size == round(area * 64)
    # The largest values (mirror elements tie to round-off: either may be taken).
    np.testing.assert_allclose(np.sort(nfcg[chosen]), np.sort(nfcg)[-chosen.size:], rtol=1e-9)
    layout, data = placement.layout_from_maps((8, 8), jf.pzt5a(), nfcg, nkfeg, 12 / 64)
    assert int(layout.covered.sum()) == 12
    cover = np.asarray(layout.covered).reshape(8, 8)
    np.testing.assert_array_equal(cover, cover[::-1])  # symmetric on request (default)
    assert not np.any((np.asarray(layout.actuator_channel) >= 0)
                      & (np.asarray(layout.sensor_channel) >= 0))


def test_bad_placement_input(maps, isotropic_8, aem2_8):
    nfcg, _ = maps
    for area in (0.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="area fraction"):
            placement.select_elements(nfcg, (8, 8), area)
    with pytest.raises(ValueError, match="smaller than one element"):
        placement.select_elements(nfcg, (8, 8), 0.001)
    with pytest.raises(ValueError, match="design lambda"):
        placement.nfcg_map(isotropic_8, aem2_8, jf.pzt5a(), 0.0)
    assert cli.main(["placement", "isotropic-ss", "--actuator", "pzt5a", "--area", "1.5"]) == 2
