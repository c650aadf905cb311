"""Where a flow's error lies: non-occluded, in-frame occluded and out-of-frame occluded pixels.

The paper's stage-2 proxy that makes the largest difference, the random crop, hallucinates
*out-of-frame* occlusions: a pixel whose match leaves the patch keeps the teacher's full-image
flow as its target.  The occluded pixels of an evaluation pair (``flow_occ`` valid, ``flow_noc``
not) are split by where the ground-truth match lands: ``occ-out-of-frame`` when p + w(p) leaves
the image (the crop proxy's case, most of KITTI's occlusion), ``occ-in-frame`` when it stays
inside (hidden behind another surface).
"""
from __future__ import annotations

import numpy as np

REGIONS = ("noc", "occ-in-frame", "occ-out-of-frame")


def occlusion_regions(flow_gt: np.ndarray, valid_occ: np.ndarray, valid_noc: np.ndarray):
    """{"noc", "occ-in-frame", "occ-out-of-frame"} -> [H, W] bool masks.

    flow_gt [H, W, 2] (u, v) in pixels; a pixel's match is (x + u, y + v); out of frame when
    that lies outside [0, W - 1] x [0, H - 1].
    """
    h, w = valid_occ.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    tx, ty = xs + flow_gt[..., 0], ys + flow_gt[..., 1]
    outside = (tx < 0) | (tx > w - 1) | (ty < 0) | (ty > h - 1)
    occluded = valid_occ & ~valid_noc
    return {"noc": valid_noc & valid_occ, "occ-in-frame": occluded & ~outside,
            "occ-out-of-frame": occluded & outside}


def breakdown(predict, scenes) -> dict:
    """Pixel-averaged EPE per region over all scenes (``EvalSample.load()`` dicts), and each
    region's share of the valid pixels; ``predict(scene, "flow")`` is the flow left t -> left
    t+1 (an ``evaluation.loop.SamplePredictor``, e.g. ``pair_predictor(flow_fn)``)."""
    err_sum = {r: 0.0 for r in REGIONS}
    count = {r: 0 for r in REGIONS}
    for d in scenes:
        regions = occlusion_regions(d["flow_gt"], d["flow_valid_occ"], d["flow_valid_noc"])
        flow = np.asarray(predict(d, "flow"), np.float64)
        epe = np.linalg.norm(flow - d["flow_gt"], axis=-1)
        for r, mask in regions.items():
            err_sum[r] += float(epe[mask].sum())
            count[r] += int(mask.sum())
    total = sum(count.values())
    return {r: {"EPE": err_sum[r] / count[r] if count[r] else None,
                "share": count[r] / total if total else None, "pixels": count[r]}
            for r in REGIONS}
