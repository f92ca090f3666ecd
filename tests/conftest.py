import jax
import pytest

import jaxflutter as jf
from jaxflutter.cases import load_case

jax.config.update("jax_numpy_rank_promotion", "raise")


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
