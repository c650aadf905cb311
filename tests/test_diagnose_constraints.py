"""tools/experiments/diagnose_constraints.py on a tiny world and a random-init model: schema, floors, zero gradient."""
import json
import shutil

import pytest

from tools.lab.constraints.samples import load_samples


def _tool():
    from tools.experiments import diagnose_constraints
    return diagnose_constraints


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.data.synthetic import render_world
    from flow2stereo_tf.networks.model_io import build_model, save_model

    tmp = tmp_path_factory.mktemp("diagnose")
    world = str(tmp / "world")
    render_world(world, scenes=1, size=(64, 128), seed=0, difficulty="easy", correspondences="first")
    config = Config()
    model = build_model(config)
    model([tf_zeros(), tf_zeros()])  # create the weights
    ckpt = save_model(model, config, str(tmp / "model"))
    out = str(tmp / "diagnose.json")
    tool = _tool()
    # Two of the three mask sources keep the test short; "teacher" masks take the "exact" path.
    assert tool.main(["--checkpoint", ckpt, "--world", world, "--samples", "1", "--json", out,
                      "--mask-sources", "own,exact"]) == 0
    with open(out, encoding="utf-8") as f:
        return tool, json.load(f), world


def tf_zeros():
    import tensorflow as tf
    return tf.zeros([1, 64, 128, 3])


def test_schema(report):
    tool, r, _ = report
    assert r["sample_source"] == "npz" and len(r["samples"]) == 1 and r["image_size"] == [64, 128]
    assert r["settings"]["mask_sources"] == ["own", "exact"]
    for point in tool.POINTS:
        for source in ("own", "exact"):
            g = r["gradients"][point][source]
            for term in tool.TERMS:
                assert set(g["terms"][term]["norm"]) == {"overall", "stereo", "flow", "cross"}
                assert set(g["terms"][term]["cos_to_exact"]) == {"overall", "stereo", "flow", "cross"}
            assert set(g["ratio_to_photometric"]) == set(tool.TERMS[1:])
            assert set(r["losses"][point][source]) >= {"photometric", "quadrilateral_sum",
                                                       "triangle_sum", "quadrilateral_mean",
                                                       "triangle_mean", "total_sum", "total_mean"}
    # No direction to the exact maps at the exact maps; defined elsewhere.
    assert r["gradients"]["exact"]["own"]["terms"]["photometric"]["cos_to_exact"]["overall"] is None
    assert r["gradients"]["zero"]["own"]["terms"]["photometric"]["cos_to_exact"]["overall"] is not None
    for kind in ("stereo", "flow", "cross"):
        s = r["confident_share"][kind]
        assert 0.0 <= s["teacher_confident"] <= 1.0 and 0.5 < s["exact_visible"] <= 1.0
    for key in ("teacher_flows", "exact_flows", "exact_flows_exact_masks"):
        for fam in ("quadrilateral", "triangle"):
            s = r["residuals"][key][fam]
            assert s["components"] > 0 and s["p50"] <= s["p90"] <= s["p99"]
    # The recomputed residuals reproduce losses.geometric_terms.
    assert r["residuals"]["recomputed_vs_geometric_terms_max_abs_diff"] < 1e-4


def test_exact_maps_sit_at_the_floors(report):
    _, r, _ = report
    psi0 = 0.01 ** 0.4
    assert abs(r["floors"]["psi0"] - psi0) < 1e-12
    # Exact maps under their fb masks x exact visibility x one-surface bilinear footprints.
    v = r["losses"]["exact"]["exact"]
    assert abs(v["quadrilateral_sum"] - 4 * psi0) < 1e-2
    assert abs(v["triangle_sum"] - 8 * psi0) < 1e-2
    assert abs(v["quadrilateral_mean"] - psi0) < 1e-2 / 4
    assert abs(v["triangle_mean"] - psi0) < 1e-2 / 8


def test_lq_gradient_vanishes_at_zero_flow(report):
    _, r, _ = report
    for source in ("own", "exact"):
        g = r["gradients"]["zero"][source]["terms"]
        assert abs(r["losses"]["zero"][source]["quadrilateral_sum"] - 4 * 0.01 ** 0.4) < 1e-5
        for term in ("quadrilateral_sum", "quadrilateral_mean", "triangle_sum", "triangle_mean"):
            assert g[term]["norm"]["overall"] < 1e-6
        # L_p does pull away from zero flow.
        assert g["photometric"]["norm"]["overall"] > 1e-4


def test_world_without_correspondence_files_is_rerendered(report, tmp_path):
    """A world rendered with correspondences = none: the samples are re-rendered from world.json."""
    import numpy as np

    tool, _, world = report
    copy = str(tmp_path / "world")
    shutil.copytree(world, copy, ignore=shutil.ignore_patterns("*.npz"))
    (stored,), (rendered,) = load_samples(world, 1), load_samples(copy, 1)
    assert stored["source"] == "npz" and rendered["source"] == "rendered"
    assert rendered["name"] == stored["name"]
    for v in (1, 2, 3, 4):
        np.testing.assert_array_equal(rendered["images"][v], stored["images"][v])
    for p in stored["exact"]:
        np.testing.assert_array_equal(rendered["exact"][p], stored["exact"][p])
        np.testing.assert_array_equal(rendered["valid"][p], stored["valid"][p])
