"""Shared test fixtures: where the TF1 golden files are, a quiet TF, and the gaps between two
code paths (``draw``, ``gap``, ``planted``; tools/dev/tolerance_sweep.py sweeps them)."""
import json
import os

import numpy as np
import pytest

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

_HERE = os.path.dirname(os.path.abspath(__file__))
# The subset of the TF1 goldens that the tests read ships in the repository
# (tests/data/tf1_golden/MANIFEST.md; refresh with python -m tools.dev.refresh_test_goldens).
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
def rng(draw):
    return np.random.default_rng(1234 + draw)


# ------------------------------------------------------------------ two code paths
# A test that compares floats from two code paths (or two devices) checks each difference with
# ``gap.check`` and takes its seeds or scene from ``draw``.  A plain run runs draw 0 and asserts.
# tools/dev/tolerance_sweep.py runs only those tests, over draws 0..N-1 (--draws N), and writes every
# checked difference to a JSON file (--gap-record); with --plant it runs the tests that can plant
# the bug they exist for (the ``planted`` fixture), and records the difference the bug makes.

def pytest_addoption(parser):
    group = parser.getgroup("gaps", "differences between two code paths (tools/dev/tolerance_sweep.py)")
    group.addoption("--draws", type=int, default=0,
                    help="run only the tests that check a gap, each over draws 0..N-1")
    group.addoption("--gap-record", default="", help="write every checked gap to this JSON file")
    group.addoption("--plant", action="store_true",
                    help="run only the tests that can plant their bug, with it planted; record, "
                         "do not assert")


def pytest_generate_tests(metafunc):
    draws = metafunc.config.getoption("draws")
    if draws and {"gap", "draw"} <= set(metafunc.fixturenames):  # golden inputs: one draw
        metafunc.parametrize("draw", range(draws), scope="module", ids=lambda d: f"draw{d}")


def pytest_collection_modifyitems(config, items):
    if not (config.getoption("draws") or config.getoption("plant")):
        return
    needed = "planted" if config.getoption("plant") else "gap"
    kept = [item for item in items if needed in getattr(item, "fixturenames", ())]
    config.hook.pytest_deselected(items=[item for item in items if item not in kept])
    items[:] = kept


@pytest.fixture(scope="session")
def draw():
    """Which seeds / scene a gap test uses: 0 unless tools/dev/tolerance_sweep.py asks for others."""
    return 0


@pytest.fixture
def planted(request):
    """True when the test is to plant the bug it exists for (``--plant``)."""
    return bool(request.config.getoption("plant"))


_GAPS = []


class Gap:
    """``check(quantity, measured, bound, flips)``: assert ``measured <= bound`` (not when the bug
    is planted) and record it; ``flips`` says which discrete decisions could differ between the
    two paths (thresholds, argmax, integer rounding) and how the test holds them."""

    def __init__(self, request):
        self.request = request

    def check(self, quantity: str, measured: float, bound: float, flips: str) -> None:
        node = self.request.node
        params = {k: v for k, v in getattr(node, "callspec", None).params.items() if k != "draw"} \
            if hasattr(node, "callspec") else {}
        _GAPS.append({"test": node.nodeid.split("[")[0], "params": {k: str(v) for k, v in params.items()},
                      "quantity": quantity, "draw": self.request.getfixturevalue("draw"),
                      "measured": float(measured), "bound": float(bound), "flips": flips,
                      "planted": bool(self.request.config.getoption("plant"))})
        if not self.request.config.getoption("plant"):
            assert measured <= bound, f"{quantity}: {measured:.3g} > bound {bound:.3g}"

    def quantised(self, quantity: str, got, want, step: float, slack: float, flips: str) -> None:
        """``|got - want| <= step / 2 + slack`` where ``got`` was rounded to a grid of ``step``
        (a file format): the checked gap is what exceeds half a step, bound ``slack``."""
        excess = float(np.max(np.abs(np.asarray(got, np.float64) - want), initial=0.0)) - step / 2
        self.check(f"{quantity}, beyond half a {step:g} px step", max(excess, 0.0), slack, flips)

    def allclose(self, quantity: str, got, want, rtol: float, atol: float, flips: str) -> None:
        """``np.testing.assert_allclose(got, want, rtol, atol)`` as a checked gap: the largest
        |got - want| / (atol + rtol |want|), bound 1."""
        got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
        assert got.shape == want.shape, (quantity, got.shape, want.shape)
        ratio = float(np.max(np.abs(got - want) / (atol + rtol * np.abs(want)), initial=0.0))
        self.check(f"{quantity} (allclose rtol {rtol:g}, atol {atol:g})", ratio, 1.0, flips)


@pytest.fixture
def gap(request):
    return Gap(request)


def pytest_sessionfinish(session):
    path = session.config.getoption("gap_record")
    if path:
        with open(path, "w", encoding="utf-8") as f:
            json.dump(_GAPS, f, indent=1)
