"""``flow2stereo predict``: flow (and disparity) for an image pair or whole stereo sequences.

Example::

    flow2stereo predict frame10.png frame11.png --checkpoint runs/student --out pred/
    flow2stereo predict left.png right.png --checkpoint runs/student --out pred/ --stereo
    flow2stereo predict my_video/ --checkpoint runs/student --out pred/        # my_video/{left,right}/
    flow2stereo predict cam_left/ cam_right/ --checkpoint runs/student --out pred/

A pair writes ``flow.flo`` (Middlebury), ``flow.png`` (KITTI 16-bit) and ``flow_color.png``
(Baker et al. colour wheel); with ``--stereo`` the pair is read as (left, right) and
``disparity.png`` (KITTI 16-bit) and ``disparity_color.png`` (KITTI devkit colours) as well.
A sequence writes the same formats per frame into ``flow/``, ``flow_color/``, ``disparity/``
and ``disparity_color/``, and resumes where a killed run stopped; its ``predict.json`` says
which model and settings made the frames, and a rerun with others is refused unless
``--overwrite``.  Both are one call, :func:`flow2stereo_tf.serving.predict_files.predict_to_files`
(the same for Python users); this module only parses the arguments and prints the result.
"""
from __future__ import annotations

import argparse
import sys

from flow2stereo_tf.config import choices


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("image1", help="first image (left image with --stereo), or a folder of stereo "
                                       "frames (left/ and right/, or several such sequence folders), "
                                       "or the left folder of a sequence")
    parser.add_argument("image2", nargs="?", default=None,
                        help="second image (right image with --stereo), or the right folder")
    parser.add_argument("--checkpoint", required=True,
                        help="model folder, training run, exported SavedModel, TF2 checkpoint "
                             "prefix or TF1 prefix")
    parser.add_argument("--out", required=True,
                        help="output folder (created, with its parents, if missing)")
    parser.add_argument("--stereo", action="store_true",
                        help="the images are a rectified stereo pair: also write the disparity "
                             "(always on for folders of stereo frames)")
    parser.add_argument("--config", default=None,
                        help="INI file whose [eval] section sets the inference size and resizing")
    parser.add_argument("--height", type=int, default=None,
                        help="inference height, a multiple of 64, with --width (default: --config's "
                             "[eval] size, else each pair's size rounded up to a multiple of 64)")
    parser.add_argument("--width", type=int, default=None,
                        help="inference width, a multiple of 64, with --height (0 x 0 = round up)")
    parser.add_argument("--precision", choices=choices("train", "precision"), default="auto",
                        help="compute precision (default auto: the choice of this kind of machine in "
                             "flow2stereo_tf/hardware.py's table: mixed_bfloat16 on AMX / AVX512_BF16, "
                             "else float32; --verbose says "
                             "which and why)")
    parser.add_argument("--resize-method", choices=choices("eval", "resize_method"), default=None,
                        help="override [eval] resize_method")
    parser.add_argument("--batch-size", type=int, default=4,
                        help="frames of a sequence per network call (default 4; each frame is up to "
                             "two pairs: flow and stereo)")
    parser.add_argument("--disparity-pfm", action="store_true",
                        help="also write each disparity as float32 PFM (disparity.pfm, "
                             "disparity/<t>.pfm): no clip at 255.996 px, no 1/256 px steps")
    parser.add_argument("--overwrite", action="store_true",
                        help="recompute every frame of a sequence folder (default: keep the complete "
                             "frames, if the same model and settings made them, else refuse)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar for sequences")
    parser.add_argument("--verbose", action="store_true",
                        help="say what the auto settings resolved to on this machine, and why")


def _options(args):
    """predict's options from the flags and --config (the size validated here, before any work)."""
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.errors import ConfigError
    from flow2stereo_tf.serving.predict import check_inference_size
    from flow2stereo_tf.serving.predict_files import PredictOptions
    if (args.height is None) != (args.width is None):
        raise ConfigError("give both --height and --width, or neither")
    if args.batch_size < 1:
        raise ConfigError(f"--batch-size must be at least 1, got {args.batch_size}")
    cfg = (Config.from_ini(args.config) if args.config else Config()).eval
    # Without a config, any pair runs at its own size rounded up to 64 (KITTI
    # 375x1242 -> 384x1280, the paper's size) instead of being stretched.
    if args.height is not None:
        height, width, what = args.height, args.width, "--height/--width"
    elif args.config:
        height, width, what = cfg.height, cfg.width, f"[eval] height/width of {args.config}"
    else:
        height, width, what = 0, 0, "inference size"
    return PredictOptions(stereo=args.stereo, size=check_inference_size(height, width, what),
                          resize_method=args.resize_method or cfg.resize_method,
                          precision=args.precision, batch_size=args.batch_size,
                          disparity_pfm=args.disparity_pfm,
                          overwrite=args.overwrite, progress=not args.no_progress,
                          log=(lambda line: print(line, file=sys.stderr)) if args.verbose else None)


def _print_sequence_result(result, out: str) -> None:
    undone = "".join(f", {n} {what}" for n, what in ((result.partial, "in part"), (result.failed, "not at all"))
                     if n)
    print(f"predict: wrote {result.written} frame(s){undone}, skipped {result.skipped} already "
          f"complete, of {result.frames}, in {out}")
    problems = result.problems
    if problems:
        shown = "; ".join(problems[:3]) + (f"; ... and {len(problems) - 3} more" if len(problems) > 3 else "")
        print(f"predict: {len(problems)} frame problem(s): {shown}", file=sys.stderr)


def run(args) -> int:
    from flow2stereo_tf.serving.predict_files import predict_to_files

    # Every user mistake is reported before the (slow) model load and inference.
    inputs = [args.image1] + ([args.image2] if args.image2 else [])
    result = predict_to_files(args.checkpoint, inputs, args.out, _options(args))
    if result.already_complete:
        print(f"predict: all {result.frames} frame(s) already complete in {args.out}")
        return 0
    if result.kind == "sequences":
        _print_sequence_result(result, args.out)
    else:
        for kind, path in result.paths.items():
            print(f"{kind:11s} {path}")
    if result.mean_abs_v is not None:
        print(f"rectification check: mean |v| of the left -> right flow {result.mean_abs_v:.3f} px")
    for warning in (result.warning, result.swap_warning):
        if warning:
            print(f"predict: {warning}", file=sys.stderr)
    return 0
