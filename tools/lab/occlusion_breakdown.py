"""Where a flow's error lies: non-occluded, in-frame occluded and out-of-frame occluded pixels.

The paper's stage-2 proxy that makes the largest difference, the random crop, hallucinates
*out-of-frame* occlusions: a pixel whose match leaves the patch keeps the teacher's full-image
flow as its target.  The occluded pixels of an evaluation pair (``flow_occ`` valid, ``flow_noc``
not) are split by where the ground-truth match lands: ``occ-out-of-frame`` when p + w(p) leaves
the image (the crop proxy's case, most of KITTI's occlusion), ``occ-in-frame`` when it stays
inside (hidden behind another surface).  The out-of-frame pixels are binned again by how far
their match lands outside (``OUTSIDE_BINS``), and :func:`patch_bins` bins the pixels a training
patch hallucinates the same way: those whose target match lands in the frame but outside the patch.
"""
from __future__ import annotations

import numpy as np

REGIONS = ("noc", "occ-in-frame", "occ-out-of-frame")
# How far outside the frame (or patch) a match lands, in pixels: (low, high] bins.
OUTSIDE_BINS = ((0.0, 2.0), (2.0, 5.0), (5.0, 10.0), (10.0, np.inf))


def bin_name(low: float, high: float) -> str:
    return f">={low:g}" if np.isinf(high) else f"{low:g}-{high:g}"


def outside_distance(flow: np.ndarray, top: float, left: float, bottom: float,
                     right: float) -> np.ndarray:
    """[H, W] Euclidean distance (px) from each match p + w(p) to the rectangle
    [left, right] x [top, bottom] of the grid flow [H, W, 2] is on (0 inside it)."""
    h, w = flow.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    tx, ty = xs + flow[..., 0], ys + flow[..., 1]
    dx = np.maximum(np.maximum(left - tx, tx - right), 0.0)
    dy = np.maximum(np.maximum(top - ty, ty - bottom), 0.0)
    return np.hypot(dx, dy)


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
    t+1 (an ``evaluation.loop.SamplePredictor``, e.g. ``pair_predictor(flow_fn)``).

    ``"out-of-frame bins"``: the out-of-frame pixels by how far the ground-truth match lands
    outside the frame (``OUTSIDE_BINS``), each bin's EPE and share of the out-of-frame pixels.
    """
    err_sum = {r: 0.0 for r in REGIONS}
    count = {r: 0 for r in REGIONS}
    bin_err = [0.0] * len(OUTSIDE_BINS)
    bin_count = [0] * len(OUTSIDE_BINS)
    for d in scenes:
        regions = occlusion_regions(d["flow_gt"], d["flow_valid_occ"], d["flow_valid_noc"])
        flow = np.asarray(predict(d, "flow"), np.float64)
        epe = np.linalg.norm(flow - d["flow_gt"], axis=-1)
        for r, mask in regions.items():
            err_sum[r] += float(epe[mask].sum())
            count[r] += int(mask.sum())
        h, w = epe.shape
        distance = outside_distance(d["flow_gt"], 0, 0, h - 1, w - 1)
        out = regions["occ-out-of-frame"]
        for k, (low, high) in enumerate(OUTSIDE_BINS):
            mask = out & (distance > low) & (distance <= high)
            bin_err[k] += float(epe[mask].sum())
            bin_count[k] += int(mask.sum())
    total = sum(count.values())
    result = {r: {"EPE": err_sum[r] / count[r] if count[r] else None,
                  "share": count[r] / total if total else None, "pixels": count[r]}
              for r in REGIONS}
    n_out = sum(bin_count)
    result["out-of-frame bins"] = {
        bin_name(*b): {"EPE": bin_err[k] / bin_count[k] if bin_count[k] else None,
                       "share": bin_count[k] / n_out if n_out else None, "pixels": bin_count[k]}
        for k, b in enumerate(OUTSIDE_BINS)}
    return result


def patch_bins(targets, frame, crop, patch, draws: int, seed: int = 0) -> dict:
    """The pixels a training patch hallucinates, binned by how far their target lands outside it.

    Stage 2 cuts a random ``crop`` (h, w) of the ``frame`` and a random ``patch`` of the crop
    (uniform offsets, as the data pipeline and the crop proxy task); a confident target pixel
    of the patch whose match p + w~(p) lands outside the patch, inside the frame, is supervised
    towards a place the student does not see.  ``targets`` yields (flow [H, W, 2], confident
    [H, W] bool) of whole frames; each is cut ``draws`` times.  Returns {"share": hallucinated /
    confident patch pixels, "pixels", "bins": {bin: {"share", "pixels"}}}.
    """
    rng = np.random.default_rng(seed)
    (fh, fw), (ch, cw), (ph, pw) = frame, crop, patch
    bin_count = [0] * len(OUTSIDE_BINS)
    confident_total = 0
    for flow, confident in targets:
        inside_frame = outside_distance(flow, 0, 0, fh - 1, fw - 1) == 0
        for _ in range(draws):
            y0 = rng.integers(0, fh - ch + 1) + rng.integers(0, ch - ph + 1)
            x0 = rng.integers(0, fw - cw + 1) + rng.integers(0, cw - pw + 1)
            window = (slice(y0, y0 + ph), slice(x0, x0 + pw))
            distance = outside_distance(flow, y0, x0, y0 + ph - 1, x0 + pw - 1)[window]
            ok = confident[window] & inside_frame[window]
            confident_total += int(confident[window].sum())
            for k, (low, high) in enumerate(OUTSIDE_BINS):
                bin_count[k] += int((ok & (distance > low) & (distance <= high)).sum())
    n = sum(bin_count)
    return {"share": n / confident_total if confident_total else None, "pixels": n,
            "bins": {bin_name(*b): {"share": bin_count[k] / n if n else None,
                                    "pixels": bin_count[k]}
                     for k, b in enumerate(OUTSIDE_BINS)}}
