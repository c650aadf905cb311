#!/usr/bin/env python
"""A short stage-1 training (L_p + L_q + L_t) on the synthetic world, on CPU, and its effect.

Renders a tiny synthetic world (or uses --root), trains the teacher with
configs/synthetic_tiny.ini for a few hundred steps on small crops, and prints
one table: the training loss at the start and the end, and the EPE-noc of the
1->3 optical flow and of the 1->2 disparity (d = -u) against the world's exact
correspondences (``correspondences/SSSSSS_TT.npz``, ``valid_I_J`` as the noc
mask), for the zero-flow baseline, the untrained network and the trained one.
EPE is the mean over the evaluated samples of each image's EPE-noc
(flow2stereo_tf.evaluate.flow_metrics / disparity_metrics), at full image size.

    python tools/train_synthetic_short.py --out /tmp/short --steps 300
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/synthetic_short", help="run folder (the world goes in OUT/world)")
    p.add_argument("--root", help="an existing synthetic world (default: render one)")
    p.add_argument("--scenes", type=int, default=4)
    p.add_argument("--size", default="128x256", help="world image size HxW")
    p.add_argument("--crop", default="64x128", help="training crop HxW")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--no-occlusion-steps", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    return p.parse_args(argv)


def hxw(text):
    h, w = text.lower().split("x")
    return int(h), int(w)


def load_rgb(path):
    import cv2
    return cv2.cvtColor(cv2.imread(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0


def eval_samples(root):
    """(I1, I2, I3, npz) for every sample with exact correspondences."""
    tree = os.path.join(root, "data_scene_flow_multiview", "training")
    out = []
    for npz in sorted(glob.glob(os.path.join(root, "correspondences", "*.npz"))):
        scene, t = os.path.basename(npz)[:-4].split("_")
        t = int(t)
        im = lambda cam, f: load_rgb(os.path.join(tree, cam, f"{scene}_{f:02d}.png"))  # noqa: E731
        out.append((im("image_2", t), im("image_3", t), im("image_2", t + 1), np.load(npz)))
    if not out:
        raise SystemExit(f"no correspondences/*.npz under {root}")
    return out


def evaluate(model, samples):
    """Mean per-image EPE-noc of flow 1->3 and disparity 1->2 for a model (None = zero flow)."""
    from flow2stereo_tf.evaluate import disparity_metrics, flow_metrics
    flow_epe, disp_epe = [], []
    for i1, i2, i3, gt in samples:
        if model is None:
            f13 = np.zeros_like(gt["flow_1_3"])
            f12 = np.zeros_like(gt["flow_1_2"])
        else:
            f13 = model([i1[None], i3[None]])["full_res"][0].numpy()
            f12 = model([i1[None], i2[None]])["full_res"][0].numpy()
        v13, v12 = gt["valid_1_3"].astype(bool), gt["valid_1_2"].astype(bool)
        flow_epe.append(flow_metrics(f13, gt["flow_1_3"], v13, v13)["EPE-noc"])
        disp_epe.append(disparity_metrics(-f12[..., 0], -gt["flow_1_2"][..., 0], v12, v12)["EPE-noc"])
    return float(np.mean(flow_epe)), float(np.mean(disp_epe))


def main(argv=None):
    args = parse_args(argv)
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    from flow2stereo_tf.checkpoint import build_model, load_model
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.train import train
    from flow2stereo_tf.train_cli import parse_overrides

    root = args.root
    if root is None:
        from flow2stereo_tf.data.synthetic import render_world
        root = os.path.join(args.out, "world")
        if not os.path.isdir(os.path.join(root, "correspondences")):
            t = time.perf_counter()
            render_world(root, scenes=args.scenes, size=hxw(args.size), seed=args.seed,
                         correspondences="first")
            print(f"rendered {args.scenes} scenes at {args.size} in {time.perf_counter() - t:.0f} s")
    ch, cw = hxw(args.crop)
    config = Config.from_ini(os.path.join(REPO, "configs", "synthetic_tiny.ini")).override({
        "data.root": root, "data.crop_height": ch, "data.crop_width": cw,
        "train.steps": args.steps, "train.learning_rate": args.lr, "train.seed": args.seed,
        "train.no_occlusion_steps": args.no_occlusion_steps,
        "train.checkpoint_every": max(args.steps // 2, 1)})
    config = config.override(parse_overrides(args.overrides))
    run_dir = os.path.join(args.out, "run")

    samples = eval_samples(root)
    import keras
    keras.utils.set_random_seed(config.train.seed)
    untrained = build_model(config)  # the same initial weights as the run (same seed)
    t = time.perf_counter()
    result = train(config, run_dir)
    seconds = time.perf_counter() - t
    trained = load_model(run_dir)

    rows = [r for r in result.metrics]
    k = max(1, len(rows) // 5)
    loss_start = np.mean([r["loss"] for r in rows[:k]])
    loss_end = np.mean([r["loss"] for r in rows[-k:]])
    zero, init, final = evaluate(None, samples), evaluate(untrained, samples), evaluate(trained, samples)
    rate = result.steps_per_sec
    print()
    print(f"stage 1 (L_p + L_q + L_t) on {len(samples)} synthetic samples ({root}); "
          f"{result.final_step - result.start_step} steps at {args.crop} crops, lr {args.lr:g}, "
          f"{seconds:.0f} s ({rate:.2f} steps/s after the first)")
    print(f"training loss: mean of the first {k} logged steps {loss_start:.3f} -> last {k} {loss_end:.3f}")
    print()
    print(f"| {'model':<28} | {'flow 1->3 EPE-noc (px)':>22} | {'disparity 1->2 EPE-noc (px)':>27} |")
    print(f"|{'-' * 30}|{'-' * 24}|{'-' * 29}|")
    for name, (f, d) in (("zero flow", zero), ("untrained (step 0)", init),
                         (f"trained (step {result.final_step})", final)):
        print(f"| {name:<28} | {f:>22.3f} | {d:>27.3f} |")
    summary = {"steps": result.final_step, "seconds": seconds, "steps_per_sec": rate,
               "loss_start": float(loss_start), "loss_end": float(loss_end),
               "epe_noc": {"zero": zero, "untrained": init, "trained": final}}
    with open(os.path.join(args.out, "summary.json"), "w", encoding="utf-8") as f:
        json.dump(summary, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
