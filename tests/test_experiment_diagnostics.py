"""tools.lab.occlusion_breakdown (tools/occlusion_breakdown.py) and the learning curves of tools/experiments/branch_curves.py on hand-made inputs with known answers."""
import json
import os

import numpy as np
import pytest


@pytest.fixture(scope="module")
def breakdown_tool():
    from tools import occlusion_breakdown as script
    from tools.lab import occlusion_breakdown
    assert script.breakdown is occlusion_breakdown.breakdown  # the tool's
    return occlusion_breakdown


@pytest.fixture(scope="module")
def curves_tool():
    """The learning curves of tools/experiments/branch_curves.py (the checkpoints' steps, the cached curve)."""
    from tools.lab import checkpoints, curves

    class Curves:
        checkpoint_steps = staticmethod(checkpoints.checkpoint_steps)
        run_curve = staticmethod(curves.run_curve)
    return Curves


def test_occlusion_regions_split_by_where_the_match_lands(breakdown_tool):
    # 3 x 4 image, flow u = +2 everywhere: columns 2 and 3 land at x = 4, 5 > W - 1 = 3.
    flow = np.zeros((3, 4, 2), np.float32)
    flow[..., 0] = 2.0
    valid_occ = np.ones((3, 4), bool)
    valid_noc = np.ones((3, 4), bool)
    valid_noc[:, 1:] = False           # columns 1-3 occluded
    valid_occ[2, 3] = False            # one pixel without ground truth at all
    r = breakdown_tool.occlusion_regions(flow, valid_occ, valid_noc)
    assert r["noc"].sum() == 3 and r["noc"][:, 0].all()
    assert r["occ-in-frame"].sum() == 3 and r["occ-in-frame"][:, 1].all()   # lands at x = 3
    assert r["occ-out-of-frame"].sum() == 5                                 # 6 minus the invalid one
    assert not r["occ-out-of-frame"][2, 3]
    # The regions are disjoint.
    total = sum(m.astype(int) for m in r.values())
    assert total.max() == 1


def test_occlusion_regions_vertical_and_negative_motion(breakdown_tool):
    flow = np.zeros((4, 2, 2), np.float32)
    flow[..., 1] = -1.5                # row 0 and row 1 (y - 1.5 < 0) leave through the top
    valid = np.ones((4, 2), bool)
    r = breakdown_tool.occlusion_regions(flow, valid, np.zeros((4, 2), bool))
    np.testing.assert_array_equal(r["occ-out-of-frame"][:, 0], [True, True, False, False])
    assert r["noc"].sum() == 0


def _scene(gt, noc):
    """An EvalSample.load() dict with only the keys the breakdown reads."""
    return {"image_1": np.zeros((2, 3, 3), np.uint8), "image_3": np.zeros((2, 3, 3), np.uint8),
            "flow_gt": gt, "flow_valid_occ": np.ones((2, 3), bool), "flow_valid_noc": noc}


def test_breakdown_averages_over_pixels_of_all_samples(breakdown_tool):
    gt = np.zeros((2, 3, 2), np.float32)
    gt[:, 2, 0] = 5.0                  # the last column leaves the frame
    noc = np.ones((2, 3), bool)
    noc[:, 2] = False
    pred = np.zeros((2, 3, 2), np.float32)
    pred[0, 0] = (3.0, 4.0)            # EPE 5 at one noc pixel of the first sample
    scenes = [_scene(gt, noc), _scene(gt, noc)]
    out = breakdown_tool.breakdown(lambda d, kind: pred, scenes)
    assert out["noc"]["pixels"] == 8 and out["noc"]["EPE"] == pytest.approx(10.0 / 8)
    assert out["occ-out-of-frame"]["EPE"] == pytest.approx(5.0)
    assert out["occ-in-frame"]["EPE"] is None and out["occ-in-frame"]["pixels"] == 0
    assert out["noc"]["share"] == pytest.approx(8 / 12)


def test_curve_evaluates_each_checkpoint_once(curves_tool, tmp_path):
    ckpts = tmp_path / "checkpoints"
    ckpts.mkdir()
    for step in (500, 250, 1000):
        (ckpts / f"ckpt-{step}.index").write_text("")
        (ckpts / f"ckpt-{step}.data-00000-of-00001").write_text("")
    (ckpts / "checkpoint").write_text("")
    assert curves_tool.checkpoint_steps(str(tmp_path)) == [250, 500, 1000]
    calls = []

    def evaluate(run, prefix):
        calls.append(os.path.basename(prefix))
        step = int(prefix.rsplit("-", 1)[1])
        return {"flow": {"EPE-noc": step / 1000}, "stereo": {"D1-all": 1.0}}

    points = curves_tool.run_curve(str(tmp_path), evaluate)
    assert [p["step"] for p in points] == [250, 500, 1000]
    assert points[1]["flow"]["EPE-noc"] == 0.5
    assert calls == ["ckpt-250", "ckpt-500", "ckpt-1000"]
    # A new checkpoint: only it is evaluated; the cache keeps the others.
    (ckpts / "ckpt-1250.index").write_text("")
    points = curves_tool.run_curve(str(tmp_path), evaluate)
    assert calls[3:] == ["ckpt-1250"] and len(points) == 4
    with open(tmp_path / "curve.json", encoding="utf-8") as f:
        assert [p["step"] for p in json.load(f)] == [250, 500, 1000, 1250]
