"""``flow2stereo eval``: evaluate a checkpoint and write the paper-style tables.

Example::

    flow2stereo eval --dataset kitti2015 --root /data/kitti --checkpoint runs/student

prints the flow (Table 3 columns) and stereo (Table 2 columns) numbers with the
protocol in the header, and writes ``eval_<dataset>.{json,csv,md,tex,txt}``
next to the checkpoint (or into ``--out``).

Inference size: ``--height``/``--width``, else the ``[eval]`` height/width that
``--config`` sets, else the dataset's default (``evaluation/size_policy.py``).
"""
from __future__ import annotations

import argparse
import os

from flow2stereo_tf.cli.options import add_checkpoint, add_config, add_dataset, add_no_progress
from flow2stereo_tf.config import choices
from flow2stereo_tf.errors import ConfigError, DataError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_dataset(parser, "benchmark training set to score: %(choices)s (synthetic = make-synthetic's "
                "tree)", ground_truth=True)
    add_checkpoint(parser)
    add_config(parser, "INI file whose [eval] section sets size, resizing, aggregation, rule")
    parser.add_argument("--json", default=None, help="also write the result JSON to this path")
    parser.add_argument("--out", default=None,
                        help="folder for the tables (default: next to the checkpoint)")
    parser.add_argument("--name", default=None, help="row name in the table (default: checkpoint name)")
    parser.add_argument("--aggregation", choices=choices("eval", "aggregation"), default=None,
                        help="override [eval] aggregation (default pooled, the KITTI 2015 devkit)")
    parser.add_argument("--outlier-rule", choices=choices("eval", "outlier_rule"), default=None,
                        help="override [eval] outlier_rule: paper = >3px and >5%%, absolute = >3px")
    parser.add_argument("--resize-method", choices=choices("eval", "resize_method"), default=None,
                        help="override [eval] resize_method (SelFlow's test code used nearest)")
    parser.add_argument("--height", type=int, default=None,
                        help="inference height, a multiple of 64, with --width; 0 x 0 = each "
                             "image's size rounded up to 64 (default: --config's [eval] size, "
                             "else 384x1280 for KITTI and the world's own size for synthetic)")
    parser.add_argument("--width", type=int, default=None,
                        help="inference width, a multiple of 64, with --height")
    parser.add_argument("--limit", type=int, default=0,
                        help="evaluate only the first N scenes (0 = all)")
    add_no_progress(parser)


def eval_config(args):
    """The EvalConfig from --config (or defaults) with the command-line overrides."""
    if (args.height is None) != (args.width is None):
        raise ConfigError("give both --height and --width, or neither")
    from flow2stereo_tf.evaluation.size_policy import evaluation_config
    size = None if args.height is None else (args.height, args.width)
    return evaluation_config(args.dataset, args.config, size, {
        "aggregation": args.aggregation, "outlier_rule": args.outlier_rule,
        "resize_method": args.resize_method})


def size_text(cfg, samples) -> str:
    """What the output says about the inference size, e.g. '64x192 (the images' own size ...)'."""
    from flow2stereo_tf.data.io import read_image
    from flow2stereo_tf.serving.predict import inference_size
    first = samples[0].paths.get("image_1") if samples else None
    h, w = read_image(first).shape[:2] if first else (0, 0)
    if cfg.height and cfg.width:
        source = f" from {h}x{w} images" if h else ""
        return f"{cfg.height}x{cfg.width} ({cfg.resize_method} resize{source})"
    size = "x".join(map(str, inference_size(h, w))) + " " if h else ""
    return f"{size}(the images' own size rounded up to a multiple of 64)"


def output_dir(checkpoint: str, out: str = None) -> str:
    """--out, else the checkpoint folder itself, else the folder holding the prefix."""
    if out:
        return out
    if os.path.isdir(checkpoint):
        return checkpoint
    return os.path.dirname(os.path.abspath(checkpoint))


def row_name(checkpoint: str) -> str:
    return os.path.basename(os.path.normpath(checkpoint)) or checkpoint


def run(args) -> int:
    from flow2stereo_tf.atomic import check_out_dir, check_out_file
    from flow2stereo_tf.data.datasets import eval_samples
    from flow2stereo_tf.evaluation.loop import evaluate_model
    from flow2stereo_tf.evaluation.tables import format_table, write_all, write_json
    from flow2stereo_tf.networks.model_io import load_two_frame_model

    # Output paths are checked first: a bad one must not cost a whole evaluation.
    check_out_dir(output_dir(args.checkpoint, args.out))
    if args.json:
        check_out_file(args.json, "--json")
    cfg = eval_config(args)
    samples = eval_samples(args.root, args.dataset)
    if args.limit < 0:
        raise DataError(f"--limit must be >= 0, got {args.limit}")
    if args.limit:
        samples = samples[:args.limit]
    model = load_two_frame_model(args.checkpoint, "eval")
    print(f"flow2stereo eval: {len(samples)} {args.dataset} images at {size_text(cfg, samples)}")
    result = evaluate_model(model, samples, cfg, progress=not args.no_progress,
                            dataset=args.dataset, label=args.checkpoint)
    name = args.name or row_name(args.checkpoint)
    rows = [(name, result)]
    print(format_table(rows, title=f"flow2stereo eval: {args.dataset}"))
    paths = write_all(output_dir(args.checkpoint, args.out), f"eval_{args.dataset}", rows,
                      title=f"{args.dataset} ({name})")
    if args.json:
        paths["json"] = write_json(args.json, result)
    print("wrote " + ", ".join(sorted(set(paths.values()))))
    return 0
