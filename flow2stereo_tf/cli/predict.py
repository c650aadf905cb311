"""``flow2stereo predict``: flow (and disparity) for one image pair.

Example::

    flow2stereo predict frame10.png frame11.png --checkpoint runs/student --out pred/
    flow2stereo predict left.png right.png --checkpoint runs/student --out pred/ --stereo

writes ``flow.flo`` (Middlebury), ``flow.png`` (KITTI 16-bit) and
``flow_color.png`` (Baker et al. colour wheel); with ``--stereo`` the pair is
read as (left, right) and ``disparity.png`` (KITTI 16-bit, d = max(-u, 0)) and
``disparity_color.png`` (KITTI devkit colours) are written as well.
"""
from __future__ import annotations

import argparse
import os
from typing import Dict, Optional

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("image1", help="first image (left image with --stereo)")
    parser.add_argument("image2", help="second image (right image with --stereo)")
    parser.add_argument("--checkpoint", required=True,
                        help="model folder, training run, exported SavedModel, TF2 checkpoint "
                             "prefix or TF1 prefix")
    parser.add_argument("--out", required=True,
                        help="output folder (created, with its parents, if missing)")
    parser.add_argument("--stereo", action="store_true",
                        help="the images are a rectified stereo pair: also write the disparity")
    parser.add_argument("--config", default=None,
                        help="INI file whose [eval] section sets the inference size and resizing")
    parser.add_argument("--height", type=int, default=None,
                        help="inference height, a multiple of 64, with --width (default: --config's "
                             "[eval] size, else each pair's size rounded up to a multiple of 64)")
    parser.add_argument("--width", type=int, default=None,
                        help="inference width, a multiple of 64, with --height (0 x 0 = round up)")
    parser.add_argument("--precision", choices=("auto", "float32", "mixed_bfloat16", "mixed_float16"),
                        default="auto",
                        help="compute precision (default auto: bfloat16 on CPUs with AMX, 2.7x faster "
                             "at 384x1280 with the same EPE; float32 elsewhere)")
    parser.add_argument("--resize-method", choices=("bilinear", "nearest"), default=None,
                        help="override [eval] resize_method")


def write_outputs(out_dir: str, flow, disparity=None, prefix: str = "") -> Dict[str, str]:
    """Write flow [H,W,2] (and disparity [H,W]) files into out_dir; returns {kind: path}."""
    from flow2stereo_tf.data.io import write_disp_png, write_flo, write_flow_png
    from flow2stereo_tf.visualize import disparity_to_color, flow_to_color, write_png
    os.makedirs(out_dir, exist_ok=True)
    base = os.path.join(out_dir, prefix)
    paths = {"flo": base + "flow.flo", "flow_png": base + "flow.png",
             "flow_color": base + "flow_color.png"}
    write_flo(paths["flo"], flow)
    write_flow_png(paths["flow_png"], flow)
    write_png(paths["flow_color"], flow_to_color(flow))
    if disparity is not None:
        d = np.asarray(disparity, np.float32)
        paths["disp_png"] = base + "disparity.png"
        paths["disp_color"] = base + "disparity_color.png"
        write_disp_png(paths["disp_png"], d, valid=np.isfinite(d) & (d >= 0))
        write_png(paths["disp_color"], disparity_to_color(d))
    return paths


def _inference_args(args) -> dict:
    """predict_flow's size and resize_method from the flags and --config (validated here)."""
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.errors import ConfigError
    from flow2stereo_tf.serving.predict import check_inference_size
    if (args.height is None) != (args.width is None):
        raise ConfigError("give both --height and --width, or neither")
    cfg = (Config.from_ini(args.config) if args.config else Config()).eval
    # Without a config, any pair runs at its own size rounded up to 64 (KITTI
    # 375x1242 -> 384x1280, the paper's size) instead of being stretched.
    if args.height is not None:
        height, width, what = args.height, args.width, "--height/--width"
    elif args.config:
        height, width, what = cfg.height, cfg.width, f"[eval] height/width of {args.config}"
    else:
        height, width, what = 0, 0, "inference size"
    return {"size": check_inference_size(height, width, what),
            "resize_method": args.resize_method or cfg.resize_method}


def run(args) -> int:
    from flow2stereo_tf.data.io import read_image
    from flow2stereo_tf.errors import ShapeError

    # Every user mistake is reported before the (slow) model load and inference.
    kw = _inference_args(args)
    from flow2stereo_tf.cli.paths import check_out_dir
    check_out_dir(args.out)
    image1, image2 = read_image(args.image1), read_image(args.image2)
    if image1.shape != image2.shape:
        raise ShapeError(f"{args.image1} is {image1.shape[1]}x{image1.shape[0]} but "
                         f"{args.image2} is {image2.shape[1]}x{image2.shape[0]}")
    from flow2stereo_tf import load_model, predict_flow
    model = load_model(args.checkpoint, precision=args.precision)
    flow = predict_flow(model, image1, image2, **kw)
    disparity: Optional[np.ndarray] = None
    if args.stereo:
        disparity = np.maximum(-flow[..., 0], 0.0)  # same as predict_disparity
    paths = write_outputs(args.out, flow, disparity)
    for kind, path in paths.items():
        print(f"{kind:11s} {path}")
    return 0
