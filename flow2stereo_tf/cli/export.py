"""``flow2stereo export``: a checkpoint as a TF SavedModel (default) or an ONNX file.

Examples::

    flow2stereo export --checkpoint runs/student --out models/flow2stereo/1
    flow2stereo export --checkpoint runs/student --out flow2stereo.onnx --format onnx

The SavedModel has the signatures ``flow``, ``flow_uint8``, ``disparity``,
``disparity_uint8`` (``serving_default`` = ``flow``); see docs/serving.md.
ONNX needs the optional extra: ``pip install -e .[onnx]``.
"""
from __future__ import annotations

import argparse
import os

from flow2stereo_tf.errors import Flow2StereoError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True,
                        help="model folder, training run, exported SavedModel, TF2 checkpoint "
                             "prefix or TF1 DDFlow prefix")
    parser.add_argument("--out", required=True,
                        help="SavedModel folder (for TF Serving: MODEL_BASE/1) or .onnx file")
    parser.add_argument("--format", choices=("savedmodel", "onnx"), default="savedmodel",
                        help="savedmodel (default) or onnx (needs: pip install -e .[onnx])")
    parser.add_argument("--height", type=int, default=0,
                        help="fixed inference height, a multiple of 64 (default 0: each input's "
                             "height rounded up to a multiple of 64)")
    parser.add_argument("--width", type=int, default=0,
                        help="fixed inference width, a multiple of 64 (default 0: rounded up)")
    parser.add_argument("--precision", choices=("float32", "mixed_bfloat16", "mixed_float16", "auto"),
                        default="float32",
                        help="compute precision baked into the export (default float32, right for "
                             "any server; auto = this machine's inference choice; "
                             "assets/serving.json's recommended_precision gives it per kind of server)")
    parser.add_argument("--resize-method", choices=("bilinear", "nearest"), default="bilinear",
                        help="resize to and from the inference size (default bilinear, as predict)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a SavedModel under --out that another checkpoint or other settings made")
    parser.add_argument("--no-keras-weights", action="store_true",
                        help="savedmodel: do not also store assets/model.weights.h5 (saves ~17 MB)")
    parser.add_argument("--opset", type=int, default=None,
                        help="onnx: ONNX opset (default 17)")
    parser.add_argument("--onnx-input-dtype", choices=("float32", "uint8"), default="float32",
                        help="onnx: input dtype, float32 in [0, 1] (default) or uint8")


def _size(args):
    from flow2stereo_tf.serving.predict import check_inference_size
    if bool(args.height) != bool(args.width):
        raise Flow2StereoError("give both --height and --width, or neither")
    return check_inference_size(args.height, args.width, "--height/--width")


def _run_onnx(model, config, args, size) -> str:
    from flow2stereo_tf.serving.onnx_export import DEFAULT_OPSET, export_onnx, unchecked_inputs
    from flow2stereo_tf.storage.identity import model_identity
    path = export_onnx(model, args.out, opset=args.opset or DEFAULT_OPSET, config=config,
                       input_dtype=args.onnx_input_dtype, size=size,
                       resize_method=args.resize_method,
                       source=model_identity(args.checkpoint), overwrite=args.overwrite)
    print(f"onnx        {path}")
    # The SavedModel refuses these inputs; the ONNX graph cannot (its Assert ops are dropped).
    for note in unchecked_inputs(args.onnx_input_dtype):
        print(f"not checked {note}")
    return path


def run(args) -> int:
    # TensorFlow loads here, not for ``flow2stereo --help``.
    from flow2stereo_tf.networks.model_io import load_model
    from flow2stereo_tf.serving.saved_model import export_saved_model
    from flow2stereo_tf.storage.identity import model_identity
    from flow2stereo_tf.storage.models import config_near, model_folder

    size = _size(args)
    if args.format == "onnx":
        from flow2stereo_tf.serving.onnx_export import require_tf2onnx
        require_tf2onnx()  # the install hint now, not after loading the model
        if os.path.isdir(args.out):
            raise Flow2StereoError(f"--out {args.out} is a folder; give the .onnx file to write")
        if args.precision not in ("float32", "auto"):
            raise Flow2StereoError("--format onnx exports float32 (ONNX Runtime's CPU kernels have "
                                   "no bfloat16 convolutions); drop --precision")
    elif args.opset is not None:
        raise Flow2StereoError("--opset applies to --format onnx only")
    model = load_model(args.checkpoint,
                       precision="float32" if args.format == "onnx" else args.precision)
    config = config_near(model_folder(args.checkpoint))  # a SavedModel's is in its assets/
    if args.format == "onnx":
        _run_onnx(model, config, args, size)
        return 0
    out = export_saved_model(model, args.out, config=config, size=size,
                             resize_method=args.resize_method,
                             with_weights=not args.no_keras_weights,
                             precision_asked=args.precision,
                             source=model_identity(args.checkpoint), overwrite=args.overwrite)
    print(f"savedmodel  {out}")
    print("signatures  flow, flow_uint8, disparity, disparity_uint8 (serving_default = flow)")
    print(f"precision   {model.dtype_policy.name} (assets/serving.json: what to export for which "
          "kind of server, and why)")
    return 0
