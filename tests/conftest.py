import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))  # tests/shapes.py


@pytest.fixture(scope="session")
def body():
    from mgt.body import get_body_model

    return get_body_model("anny")


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
