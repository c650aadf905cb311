"""Shared test fixtures: where the TF1 golden files are, and a quiet TF."""
import json
import os

import numpy as np
import pytest

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

_HERE = os.path.dirname(os.path.abspath(__file__))
# The subset of the TF1 goldens that the tests read ships in the repository
# (tests/data/tf1_golden/MANIFEST.md; refresh with tools/refresh_test_goldens.py).
# FLOW2STEREO_GOLDEN_DIR may point at another (e.g. the full) golden folder.
GOLDEN_DIR = os.environ.get("FLOW2STEREO_GOLDEN_DIR") or os.path.join(_HERE, "data", "tf1_golden")


def golden_path(*parts):
    return os.path.join(GOLDEN_DIR, *parts)


@pytest.fixture(scope="session")
def golden_dir():
    """The TF1 golden folder. Missing goldens fail the test, never skip it: they are in the repo."""
    if not os.path.isfile(os.path.join(GOLDEN_DIR, "MANIFEST.md")):
        pytest.fail(f"TF1 goldens not found at {GOLDEN_DIR}: they ship in tests/data/tf1_golden/ "
                    "(a broken checkout?); FLOW2STEREO_GOLDEN_DIR overrides the folder", pytrace=False)
    return GOLDEN_DIR


@pytest.fixture(scope="session")
def golden_spread(golden_dir):
    with open(os.path.join(golden_dir, "numerical_spread.json"), encoding="utf-8") as f:
        return json.load(f)


@pytest.fixture(scope="session")
def tf1_model(golden_dir):
    import flow2stereo_tf as f2s
    return f2s.load_tf1_checkpoint(os.path.join(golden_dir, "ddflow_ckpt", "model"))


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
