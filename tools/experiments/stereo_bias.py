"""Signed stereo error by disparity: does a model, or a targets folder, over- or underestimate it?

    python -m tools.experiments.stereo_bias --world WORLD [--model NAME=RUN ...]
        [--targets NAME=DIR ...] [--eval-size 64x256[,HxW...]] [--window 45x136[,HxW...]]
        [--samples 40] [--json docs/runs/stage2_stereo_bias.json]

For each ``--model`` and each ``--eval-size``: the disparity ``d = max(-u, 0)`` of its left ->
right flow on WORLD's evaluation split at that size (``predict_disparity``, the evaluation's
resizing; a bias that the resize makes would change with the width), on the
non-occluded ground-truth pixels, binned by the exact disparity (:data:`BINS`): each bin's share
of the pixels, EPE, mean signed error ``d - d_gt`` and mean relative signed error
``(d - d_gt) / d_gt`` (a scale error shows as the same relative error in every bin; in the first
bin the clip at 0 makes the error positive).  For each ``--targets`` folder (stage 2's teacher
targets): the same of its left -> right stereo maps (pairs 1->2 and 3->4, ``d = -u``) against the
world's exact maps, on the pixels the targets mark confident and the world sees, for the first
``--samples`` training samples.  So a bias a student shows can be told apart from one its targets
carry.  For each ``--window`` and model: the same bins of its left -> right maps on the centred
HxW window of those training samples, at the frame's own scale (no resize, any size: the network
takes it as it takes a patch in training), against the world's exact maps on the visible pixels; so
a model can be read at the windows it trained on (the crop, stage 2's patch) and at others, with
the content's scale held fixed.  Not timings: any load is fine.
"""
from __future__ import annotations

import argparse
import sys
from typing import Dict, List, Tuple

import numpy as np

from tools.lab.options import named_path, sizes_arg

BINS: Tuple[Tuple[float, float], ...] = ((0, 2), (2, 5), (5, 10), (10, 20), (20, float("inf")))
LEFT_TO_RIGHT = ((1, 2), (3, 4))


def bin_rows(estimate: np.ndarray, exact: np.ndarray) -> List[dict]:
    """[N] estimated and exact disparities -> one row per bin of :data:`BINS` (by ``exact``):
    share, pixels, EPE, mean signed error, mean relative signed error (empty bins omitted)."""
    rows = []
    for lo, hi in BINS:
        k = (exact >= lo) & (exact < hi)
        if not k.any():
            continue
        err = estimate[k] - exact[k]
        rows.append({"bin": f"{lo:g}-{hi:g}" if np.isfinite(hi) else f">={lo:g}",
                     "share": round(float(k.mean()), 4), "pixels": int(k.sum()),
                     "EPE": round(float(np.abs(err).mean()), 4),
                     "signed": round(float(err.mean()), 4),
                     "relative": round(float(np.mean(err / np.maximum(exact[k], 1e-3))), 4)})
    return rows


def model_rows(model, scenes: List[dict], size: Tuple[int, int]) -> dict:
    """The bins of ``model``'s disparity on ``scenes`` (loaded EvalSamples) at inference ``size``."""
    from flow2stereo_tf import predict_disparity
    estimate, exact = [], []
    for d in scenes:
        disparity = predict_disparity(model, d["image_1"], d["image_2"], size=size)
        valid = d["disp_valid_noc"]
        estimate.append(disparity[valid])
        exact.append(d["disp_gt"][valid])
    estimate, exact = np.concatenate(estimate), np.concatenate(exact)
    return {"EPE-noc": round(float(np.abs(estimate - exact).mean()), 4),
            "bins": bin_rows(estimate, exact)}


def center_window(array: np.ndarray, size: Tuple[int, int]) -> np.ndarray:
    """[H, W, ...] -> the centred [h, w, ...] window (offsets (H - h) // 2, (W - w) // 2)."""
    h, w = size
    if h > array.shape[0] or w > array.shape[1]:
        raise ValueError(f"window {h}x{w} is larger than the frame {array.shape[0]}x{array.shape[1]}")
    y, x = (array.shape[0] - h) // 2, (array.shape[1] - w) // 2
    return array[y:y + h, x:x + w]


def training_truth(world_root: str, samples: int):
    """(sample, {pair: exact flow}, {pair: visible}, [4 images uint8]) of the first ``samples``
    training samples of a synthetic world, each scene drawn again once from the world's seed."""
    from flow2stereo_tf.data.datasets import training_samples
    from flow2stereo_tf.data.synthetic import read_world
    from tools.lab.oracle_targets import ground_truth_targets, world_scene
    world = read_world(world_root)
    scenes: Dict[str, object] = {}
    for sample in list(training_samples("synthetic", world_root))[:samples]:
        if sample.scene not in scenes:
            scenes[sample.scene] = world_scene(world, sample.scene)
        yield (sample, *ground_truth_targets(scenes[sample.scene], sample.frame))


def training_stereo(world_root: str, samples: int) -> List[tuple]:
    """(left, right float [H,W,3] in [0, 1], exact disparity [H,W], visible [H,W]) of the left ->
    right pairs 1->2 and 3->4 of :func:`training_truth`'s samples."""
    return [(images[i - 1].astype(np.float32) / 255.0, images[j - 1].astype(np.float32) / 255.0,
             -gt[(i, j)][..., 0], visible[(i, j)])
            for _, gt, visible, images in training_truth(world_root, samples) for i, j in LEFT_TO_RIGHT]


def window_rows(model, pairs: List[tuple], size: Tuple[int, int]) -> dict:
    """The bins of ``model``'s disparity on the centred ``size`` window of each of ``pairs``
    (:func:`training_stereo`'s), at the frame's scale: the model's full-resolution output."""
    import tensorflow as tf
    estimate, exact = [], []
    for left, right, disparity, visible in pairs:
        left, right, disparity, visible = (center_window(a, size) for a in (left, right, disparity, visible))
        flow = model([tf.constant(left[None]), tf.constant(right[None])], training=False)["full_res"]
        estimate.append(np.maximum(-flow.numpy()[0, ..., 0], 0.0)[visible])
        exact.append(disparity[visible])
    estimate, exact = np.concatenate(estimate), np.concatenate(exact)
    return {"EPE": round(float(np.abs(estimate - exact).mean()), 4), "bins": bin_rows(estimate, exact)}


def targets_rows(folder: str, world_root: str, samples: int) -> dict:
    from flow2stereo_tf.training.stage2 import read_targets, targets_path
    estimate, exact = [], []
    for sample, gt, visible, _ in training_truth(world_root, samples):
        flows, masks = read_targets(targets_path(folder, sample.name))
        for pair in LEFT_TO_RIGHT:
            mask = np.asarray(masks[pair])
            confident = (mask[..., 0] if mask.ndim == 3 else mask) > 0.5
            keep = confident & visible[pair]
            estimate.append(-flows[pair][..., 0][keep])
            exact.append(-gt[pair][..., 0][keep])
    estimate, exact = np.concatenate(estimate), np.concatenate(exact)
    return {"folder": folder, "samples": samples, "EPE": round(float(np.abs(estimate - exact).mean()), 4),
            "bins": bin_rows(estimate, exact)}


def _line(name: str, row: dict) -> str:
    cells = " | ".join(f"{b['bin']}: {b['share']:.0%} EPE {b['EPE']:.3f} signed {b['signed']:+.3f} "
                       f"({b['relative']:+.1%})" for b in row["bins"])
    return f"{name}: {cells}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--world", required=True, help="a synthetic world (make-synthetic / warm_teacher)")
    p.add_argument("--model", type=named_path, action="append", default=[], help="NAME=RUN_OR_MODEL_FOLDER")
    p.add_argument("--targets", type=named_path, action="append", default=[], help="NAME=TARGETS_FOLDER")
    p.add_argument("--eval-size", type=sizes_arg("--eval-size"), default=[(64, 256)],
                   help="the evaluation's inference sizes HxW,...")
    p.add_argument("--window", type=sizes_arg("--window"), default=[],
                   help="centred training-sample windows HxW,... (at the frame's scale) to read the models at")
    p.add_argument("--samples", type=int, default=40,
                   help="training samples per targets folder and for --window")
    p.add_argument("--json", default="", help="write the record here")
    args = p.parse_args(argv)
    if not args.model and not args.targets:
        p.error("give --model NAME=RUN or --targets NAME=DIR")
    sizes = args.eval_size
    models, targets = {}, {}
    model_runs = args.model
    if model_runs:
        from flow2stereo_tf import load_model
        from flow2stereo_tf.data.datasets import eval_samples
        scenes = [sample.load() for sample in eval_samples(args.world, "synthetic")]  # once for all
        stereo = training_stereo(args.world, args.samples) if args.window else []
        frame = stereo[0][0].shape[:2] if stereo else (0, 0)
        too_big = [f"{h}x{w}" for h, w in args.window if h > frame[0] or w > frame[1]]
        if too_big:
            p.error(f"--window {','.join(too_big)} larger than the frame {frame[0]}x{frame[1]}")
    for name, run in model_runs:
        model, models[name] = load_model(run), {}
        for h, w in sizes:
            row = models[name][f"{h}x{w}"] = {"run": run, **model_rows(model, scenes, (h, w))}
            print(_line(f"model {name} at {h}x{w} (EPE-noc {row['EPE-noc']:.3f})", row), flush=True)
        for h, w in args.window:
            row = models[name].setdefault("windows", {})[f"{h}x{w}"] = window_rows(model, stereo, (h, w))
            print(_line(f"model {name}, training window {h}x{w} (EPE {row['EPE']:.3f})", row), flush=True)
    for name, folder in args.targets:
        targets[name] = targets_rows(folder, args.world, args.samples)
        print(_line(f"targets {name} (EPE {targets[name]['EPE']:.3f})", targets[name]), flush=True)
    if args.json:
        from flow2stereo_tf.demo.records import write_record
        write_record(args.json, {"what": "signed stereo error by exact disparity, of models on the "
                                 "evaluation split (and on centred training-sample windows) and of "
                                 "stage-2 targets on the training samples",
                                 "world": args.world, "eval_sizes": [list(v) for v in sizes],
                                 "windows": [list(v) for v in args.window], "samples": args.samples,
                                 "models": models,
                                 "targets": targets})
    return 0


if __name__ == "__main__":
    sys.exit(main())
