"""``flow2stereo convert-tf1 PREFIX OUT``: a TF1 checkpoint into our model folder."""
from __future__ import annotations

from flow2stereo_tf.atomic import check_out_dir
from flow2stereo_tf.config import Config


def add_arguments(parser):
    parser.add_argument("prefix", help="TF1 checkpoint prefix, e.g. models/KITTI/census_occlusion (the prefix of "
                             "census_occlusion.index + census_occlusion.data-00000-of-00001); a folder "
                             "holding one checkpoint, or its .index file, also work")
    parser.add_argument("out", help="output model folder (config.ini, model.json, model.weights.h5)")


def run(args) -> int:
    # TensorFlow loads here, not for ``flow2stereo --help``.
    from flow2stereo_tf.networks.model_io import architecture_of, save_model
    from flow2stereo_tf.networks.tf1_checkpoint import load_tf1_checkpoint

    check_out_dir(args.out, "OUT")
    model = load_tf1_checkpoint(args.prefix)
    arch = architecture_of(model)
    save_model(model, Config(), args.out)  # the folder's config gets the model's architecture
    print(f"converted {arch} checkpoint {args.prefix} ({model.count_params():,} parameters) -> {args.out}")
    return 0
