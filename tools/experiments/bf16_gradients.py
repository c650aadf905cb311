#!/usr/bin/env python
"""Do float32 and mixed_bfloat16 give the same stage-1 gradient?  One batch, both precisions.

    python -m tools.experiments.bf16_gradients --checkpoint RUN|random --world runs/x/world [--samples 2]

For each of the first samples of a synthetic world (``tools.lab.constraints.samples.load_samples``) the
12-pair stage-1 loss is differentiated with respect to the weights of the same network built
under float32 and under mixed_bfloat16 (float32 variables, bf16 compute).  Printed: both losses,
the cosine and norm ratio of the two gradient vectors, the mean |flow difference| of the 12 maps,
and the layers whose gradients agree least.  ``--checkpoint random`` uses seeded random weights
and L_p without masks, the first phase of training from scratch; a checkpoint uses the loss of
the default config (L_p with masks, L_q, L_t).
"""
from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import keras  # noqa: E402
import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402

from flow2stereo_tf.config import Config  # noqa: E402
from flow2stereo_tf.losses.confidence import confidence_masks  # noqa: E402
from flow2stereo_tf.losses.teacher import teacher_loss  # noqa: E402
from flow2stereo_tf.networks.all_pairs import forward_all_pairs  # noqa: E402
from flow2stereo_tf.networks.model_io import load_model  # noqa: E402
from flow2stereo_tf.networks.pwc_net import PWCFlow  # noqa: E402
from flow2stereo_tf.views import PAIRS  # noqa: E402
from tools.lab.constraints.samples import load_samples  # noqa: E402


def loss_and_gradients(model, images, loss_config):
    with tf.GradientTape() as tape:
        outs = forward_all_pairs(model, images)
        flows = {k: tf.cast(v["full_res"], tf.float32) for k, v in outs.items()}
        masks = confidence_masks({k: tf.stop_gradient(v) for k, v in flows.items()})
        loss = teacher_loss(images, flows, masks, loss_config)["total"]
    grads = tape.gradient(loss, model.trainable_variables)
    return float(loss), [g.numpy().astype(np.float64) for g in grads], {
        k: v.numpy() for k, v in flows.items()}


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    return float(a.ravel() @ b.ravel() / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-30))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="run / model folder, or 'random'")
    p.add_argument("--world", required=True)
    p.add_argument("--samples", type=int, default=2)
    p.add_argument("--worst", type=int, default=5, help="layers to list")
    args = p.parse_args(argv)
    data = load_samples(args.world, args.samples)
    size = data[0]["images"][1].shape[1:3]
    if args.checkpoint == "random":
        keras.utils.set_random_seed(0)
        source = PWCFlow()
        source([tf.zeros([1, *size, 3])] * 2)
        loss_config = Config().override({"loss.use_occlusion": False,
                                         "loss.weight_quadrilateral": 0.0,
                                         "loss.weight_triangle": 0.0}).loss
    else:
        source = load_model(args.checkpoint)
        loss_config = Config().loss
    models = {}
    for policy in ("float32", "mixed_bfloat16"):
        keras.mixed_precision.set_global_policy(policy)
        try:
            models[policy] = PWCFlow()
            models[policy]([tf.zeros([1, *size, 3])] * 2)
            models[policy].set_weights(source.get_weights())
        finally:
            keras.mixed_precision.set_global_policy("float32")
    names = [v.path for v in models["float32"].trainable_variables]
    for sample in data:
        images = [tf.constant(sample["images"][v]) for v in (1, 2, 3, 4)]
        l32, g32, f32 = loss_and_gradients(models["float32"], images, loss_config)
        l16, g16, f16 = loss_and_gradients(models["mixed_bfloat16"], images, loss_config)
        a, b = np.concatenate([g.ravel() for g in g32]), np.concatenate([g.ravel() for g in g16])
        flow_diff = float(np.mean([np.abs(f32[q] - f16[q]).mean() for q in PAIRS]))
        print(f"{sample['name']}: loss fp32 {l32:.4f} bf16 {l16:.4f}; gradient cosine "
              f"{cosine(a, b):.4f}, norm bf16/fp32 {np.linalg.norm(b) / np.linalg.norm(a):.3f}; "
              f"mean |flow difference| {flow_diff:.4f} px")
        for c, name in sorted((cosine(x, y), n) for x, y, n in zip(g32, g16, names))[:args.worst]:
            print(f"    {c:.3f}  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
