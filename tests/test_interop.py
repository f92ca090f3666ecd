"""Exports: the linear reduced model as a python-control system (checked against python-control's
own LQR and our frequency response), and VTK files of mode shapes and layouts (read back)."""

import control as ct
import meshio
import numpy as np
import pytest

import jaxflutter as jf
from jaxflutter import interop
from jaxflutter.control import controller_gain, lqr_weights
from jaxflutter.piezo import patch_layout

CA = 0.01


@pytest.mark.slow
def test_state_space_for_python_control(controlled_rom):
    rom = controlled_rom
    lam = 1000.0
    sys_tau = interop.state_space(rom, lam, 0.0, CA, time="tau")
    assert sys_tau.ninputs == 2 and sys_tau.noutputs == 2 + 1 and sys_tau.nstates == 4
    # python-control's own LQR (SciPy/Slycot) on the exported model gives our gain.
    Q, R = lqr_weights(rom)
    K, _, _ = ct.lqr(sys_tau, np.asarray(Q), np.asarray(R))
    np.testing.assert_allclose(K, np.asarray(controller_gain(rom, lam, 0.0, CA)), rtol=1e-7)
    # In seconds: poles are ω0 × the τ-poles; the frequency response is the same system's.
    sys_s = interop.state_space(rom, lam, 0.0, CA)
    w0 = float(rom.omega0)
    np.testing.assert_allclose(np.sort_complex(sys_s.poles()),
                               np.sort_complex(w0 * sys_tau.poles()), rtol=1e-10)
    omega = 250.0  # rad/s
    A, B, C, D = interop.state_space_matrices(rom, lam, 0.0, CA, time="tau")
    direct = C @ np.linalg.solve(1j * omega / w0 * np.eye(4) - A, B)
    np.testing.assert_allclose(sys_s(1j * omega), direct, rtol=1e-9)
    with pytest.raises(ValueError, match="time"):
        interop.state_space_matrices(rom, lam, time="hours")


def test_vtk_mode_shapes_and_layout(tmp_path, isotropic_8):
    model = isotropic_8
    basis = jf.natural_mode_basis(model, 2, families=1)
    layout = patch_layout((8, 8), jf.pzt5a(), [[(0, 3), (0, 4)]], [[(5, 4)]])
    path = interop.write_vtk(tmp_path / "modes.vtu", model, basis.right, layout=layout)
    back = meshio.read(path)
    assert back.points.shape == (81, 3) and back.cells_dict["quad"].shape == (64, 4)
    # w at the nodes, independently: the FE deflection interpolation at the node points.
    w_nodes = np.asarray(jf.deflection_matrix(model, back.points[:, :2]) @ basis.right)
    np.testing.assert_allclose(back.point_data["mode_1"], w_nodes[:, 0], atol=1e-12)
    np.testing.assert_allclose(back.point_data["mode_2"], w_nodes[:, 1], atol=1e-12)
    np.testing.assert_array_equal(back.cell_data["actuator_channel"][0],
                                  np.asarray(layout.actuator_channel))
    assert back.cell_data["density"][0].sum() == 3
    with pytest.raises(ValueError, match="names"):
        interop.write_vtk(tmp_path / "x.vtu", model, basis.right, names=["one"])
    with pytest.raises(ValueError, match="rows"):
        interop.write_vtk(tmp_path / "x.vtu", model, np.ones((3, 1)))
