import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))  # tests/shapes.py

# The shared synthetic data set (``tiny_data``): split -> sample count, all made with one seed and config.
TINY_DATA_COUNTS = {"train": 4, "val": 2, "test": 3}
TINY_DATA_SEED = 5
TINY_DATA_CONFIG = dict(width=64, height=64, supersample=1, shard_size=2)


@pytest.fixture(scope="session")
def body():
    from mgt.body import get_body_model

    return get_body_model("anny")


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory, body):
    """Path of a small generated data set, made once per session: ``train`` (4), ``val`` (2) and ``test`` (3)
    samples of 64 x 64 pixels in shards of 2, seed 5 (the settings are in each split's ``manifest.json``;
    ``tiny_data_config`` gives the ``GenerateConfig``). Read-only: copy it before changing anything.
    """
    from mgt.data.generate import GenerateConfig, generate_split

    root = tmp_path_factory.mktemp("tiny_data")
    cfg = GenerateConfig(**TINY_DATA_CONFIG)
    for split, count in TINY_DATA_COUNTS.items():
        generate_split(root, split, count, seed=TINY_DATA_SEED, cfg=cfg, workers=1, progress=False)
    return root


@pytest.fixture(scope="session")
def tiny_data_config():
    """The ``GenerateConfig`` that ``tiny_data`` was made with (its seed: ``TINY_DATA_SEED``)."""
    from mgt.data.generate import GenerateConfig

    return GenerateConfig(**TINY_DATA_CONFIG)


@pytest.fixture(scope="session")
def tiny_sample(tiny_data):
    """Sample 0 of ``tiny_data``'s test split as arrays (``ShardDataset.raw``): image, mask, K, R, t, bodies..."""
    from mgt.data.dataset import ShardDataset

    s = ShardDataset(tiny_data, "test").raw(0)
    return {k: np.array(v) if isinstance(v, np.ndarray) else v for k, v in s.items()}  # plain arrays, not memmaps


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
