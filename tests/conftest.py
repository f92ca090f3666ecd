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
