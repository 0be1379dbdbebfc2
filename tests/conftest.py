import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def model():
    """The shipped box_uniform forward model (tests that need another define their own)."""
    from pokeplan.model import load_model

    return load_model("box_uniform")


@pytest.fixture(scope="session")
def spec(model):
    """The object box_uniform was trained for."""
    from pokeplan.objects import ObjectSpec

    return ObjectSpec.from_dict(model.object_spec)
