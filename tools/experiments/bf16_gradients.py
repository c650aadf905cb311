#!/usr/bin/env python
"""Where does 16-bit training lose the signal?  One stage-1 step's gradients, float32 vs 16 bits.

    python -m tools.experiments.bf16_gradients [--checkpoint random|RUN] [--world DIR | --size 64x192]
        [--samples 1] [--policy mixed_bfloat16] [--variants none,flow_convs,warp,cost_volume,all]
        [--json OUT]

The same weights (``--checkpoint random``: seeded random weights, as at the start of training,
with L_p and no masks, the first phase of training from scratch; a checkpoint: the default
config's loss) and the same inputs (the first samples of a synthetic world; without ``--world``
a 2-scene world of ``--size`` is rendered into ``--work``) go through one network built under
float32 and one per ``--variants`` entry built under ``--policy``.  A variant names the pieces of
the flow path kept float32 (``networks.precision.FLOW_PATH_PIECES``): ``none`` is every op in
16 bits but the flows between levels (the network before the float32 flow path), ``all`` the
shipped network.

Measured per variant, against float32: the loss, the gradient's cosine, norm ratio and relative
error ``|g16 - g32| / |g32|`` for all weights and per stage (feature pyramid, each level's
estimator, context network), the least-agreeing layers, each level's flow difference, and the
forward-backward check's occluded share and the pixels whose decision flips.  From the float32
run: each level's flow magnitudes and the 16-bit step at them, the error of 16-bit sample
coordinates, and the error of a cost volume whose inputs and channel sum are 16-bit.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import keras  # noqa: E402
import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402

from flow2stereo_tf.config import Config  # noqa: E402
from flow2stereo_tf.losses.confidence import confidence_masks  # noqa: E402
from flow2stereo_tf.losses.teacher import teacher_loss  # noqa: E402
from flow2stereo_tf.networks.all_pairs import forward_all_pairs  # noqa: E402
from flow2stereo_tf.networks.layers import LEVELS  # noqa: E402
from flow2stereo_tf.networks.model_io import load_model  # noqa: E402
from flow2stereo_tf.networks.precision import float32_pieces  # noqa: E402
from flow2stereo_tf.networks.pwc_net import PWCFlow  # noqa: E402
from flow2stereo_tf.ops.correlation import cost_volume, l2_normalize  # noqa: E402
from flow2stereo_tf.ops.occlusion import occlusion  # noqa: E402
from flow2stereo_tf.views import PAIRS  # noqa: E402

DTYPES = {"mixed_bfloat16": tf.bfloat16, "mixed_float16": tf.float16}
MANTISSA_BITS = {"mixed_bfloat16": 8, "mixed_float16": 11}  # with the implicit bit
STAGES = ("feature_extractor",) + tuple(f"estimator_level_{lv}" for lv in LEVELS) + ("context_network",)
OUTPUTS = tuple(f"level_{lv}" for lv in LEVELS) + ("refined", "full_res")


def loss_and_gradients(model, images, loss_config, use_masks: bool):
    with tf.GradientTape() as tape:
        outs = forward_all_pairs(model, images)
        flows = {k: tf.cast(v["full_res"], tf.float32) for k, v in outs.items()}
        masks = confidence_masks({k: tf.stop_gradient(v) for k, v in flows.items()})
        loss = teacher_loss(images, flows, masks, loss_config)["total"]
    grads = tape.gradient(loss, model.trainable_variables)
    levels = {key: np.stack([outs[q][key].numpy() for q in PAIRS]) for key in OUTPUTS}
    return float(loss), [g.numpy().astype(np.float64) for g in grads], levels


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    return float(a.ravel() @ b.ravel() / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-30))


def agreement(ref: np.ndarray, other: np.ndarray) -> dict:
    """cosine, |other| / |ref| and |other - ref| / |ref| of two gradient vectors."""
    n = np.linalg.norm(ref) + 1e-30
    return {"cosine": cosine(ref, other), "norm_ratio": float(np.linalg.norm(other) / n),
            "relative_error": float(np.linalg.norm(other - ref) / n)}


def stage_of(path: str) -> str:
    for stage in STAGES:
        if f"{stage}/" in path:
            return stage
    return "other"


def step_at(magnitude: float, mantissa_bits: int) -> float:
    """The spacing of a 16-bit float with ``mantissa_bits`` significant bits at ``magnitude``."""
    if magnitude <= 0:
        return 0.0
    return float(2.0 ** (np.floor(np.log2(magnitude)) - (mantissa_bits - 1)))


def flow_magnitudes(levels: dict, bits: int) -> dict:
    out = {}
    for key, f in levels.items():
        mag = np.sqrt((f.astype(np.float64) ** 2).sum(-1))
        out[key] = {"mean_px": float(mag.mean()), "p99_px": float(np.percentile(mag, 99)),
                    "max_px": float(mag.max()), "step_16bit_at_mean_px": step_at(float(mag.mean()), bits)}
    return out


def coordinate_error(levels: dict, dtype) -> dict:
    """Mean and max |x16 - x| of the sample coordinates x = column + u, if they were 16-bit."""
    out = {}
    for key in ("level_2", "full_res"):
        u = levels[key][..., 0].astype(np.float32)
        x = np.arange(u.shape[-1], dtype=np.float32) + u
        x16 = tf.cast(tf.cast(x, dtype), tf.float32).numpy()
        err = np.abs(x16 - x)
        out[key] = {"width": int(u.shape[-1]), "mean_px": float(err.mean()), "max_px": float(err.max())}
    return out


def cost_volume_error(model, images, dtype) -> dict:
    """Per level: a cost volume of the float32 features (normalised, summed in float32) against
    one whose normalised inputs and channel sum are ``dtype`` (zero flow: the level-6 case)."""
    feats = model.pyramid(tf.concat([images[0], images[1]], axis=0))
    out = {}
    for level, f in feats.items():
        x1, x2 = l2_normalize(f[:1]), l2_normalize(f[1:])
        ref = cost_volume(x1, x2, 4, False, model.correlation_implementation).numpy()
        low = cost_volume(tf.cast(x1, dtype), tf.cast(x2, dtype), 4, False,
                          model.correlation_implementation)
        err = np.abs(tf.cast(low, tf.float32).numpy() - ref)
        out[f"level_{level}"] = {"mean_abs": float(np.abs(ref).mean()), "mean_error": float(err.mean()),
                                 "max_error": float(err.max()),
                                 "relative_error": float(err.mean() / (np.abs(ref).mean() + 1e-30))}
    return out


def occluded(levels: dict) -> np.ndarray:
    f = levels["full_res"]
    index = {q: k for k, q in enumerate(PAIRS)}
    occ = []
    for (i, j) in PAIRS:
        fw, bw = f[index[(i, j)]], f[index[(j, i)]]
        occ.append(occlusion(tf.constant(fw), tf.constant(bw))[0].numpy())
    return np.stack(occ)


def build(policy: str, size, pieces, source) -> PWCFlow:
    keras.mixed_precision.set_global_policy(policy)
    try:
        model = PWCFlow(float32_flow_path=pieces)
        model([tf.zeros([1, *size, 3])] * 2)
        model.set_weights(source.get_weights())
        return model
    finally:
        keras.mixed_precision.set_global_policy("float32")


def compare(g32, g16, names, worst: int) -> dict:
    a, b = np.concatenate([g.ravel() for g in g32]), np.concatenate([g.ravel() for g in g16])
    stages = {}
    for stage in STAGES:
        idx = [k for k, n in enumerate(names) if stage_of(n) == stage]
        stages[stage] = agreement(np.concatenate([g32[k].ravel() for k in idx]),
                                  np.concatenate([g16[k].ravel() for k in idx]))
    layers = sorted((agreement(x, y)["relative_error"], n) for x, y, n in zip(g32, g16, names))
    return {"all": agreement(a, b), "stages": stages,
            "worst_layers": [{"layer": n, "relative_error": e} for e, n in layers[::-1][:worst]]}


def load_inputs(args):
    from tools.lab.constraints.samples import load_samples
    world = args.world
    if not world:
        from flow2stereo_tf.demo.world import ensure_world
        from flow2stereo_tf.training import recipes
        world = os.path.join(args.work or tempfile.mkdtemp(prefix="bf16_gradients_"), "world")
        scale = dataclasses.replace(recipes.get_scale("short"), scenes=2, world_size=args.size,
                                    crop=args.size)
        ensure_world(world, scale, seed=0, correspondences="first")
    return world, load_samples(world, args.samples)


def size_arg(text: str):
    h, w = text.lower().split("x")
    return int(h), int(w)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="random", help="run / model folder, or 'random' (default)")
    p.add_argument("--world", default="", help="a synthetic world; default: render a 2-scene one")
    p.add_argument("--size", type=size_arg, default=(64, 192), help="size of the rendered world")
    p.add_argument("--work", default="", help="folder for the rendered world (default: temporary)")
    p.add_argument("--samples", type=int, default=1)
    p.add_argument("--policy", choices=tuple(DTYPES), default="mixed_bfloat16")
    p.add_argument("--variants", default="none,flow_convs,warp,cost_volume,all",
                   help="comma-separated; each 'none', 'all' or pieces joined by '+'")
    p.add_argument("--worst", type=int, default=5, help="layers to list")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default="", help="write the record here")
    args = p.parse_args(argv)
    world, data = load_inputs(args)
    size = data[0]["images"][1].shape[1:3]
    if args.checkpoint == "random":
        keras.utils.set_random_seed(args.seed)
        source = PWCFlow()
        source([tf.zeros([1, *size, 3])] * 2)
        loss_config = Config().override({"loss.use_occlusion": False,
                                         "loss.weight_quadrilateral": 0.0,
                                         "loss.weight_triangle": 0.0}).loss
    else:
        source = load_model(args.checkpoint)
        loss_config = Config().loss
    dtype, bits = DTYPES[args.policy], MANTISSA_BITS[args.policy]
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    reference = build("float32", size, True, source)
    names = [v.path for v in reference.trainable_variables]
    record = {"what": "tools/experiments/bf16_gradients.py: one stage-1 step's gradients, float32 vs "
                      f"{args.policy} (the same weights and inputs)",
              "checkpoint": args.checkpoint, "seed": args.seed, "world": world, "size": list(size),
              "policy": args.policy, "loss": "L_p, no masks" if args.checkpoint == "random"
              else "default config (L_p with masks, L_q, L_t)", "samples": []}
    for sample in data:
        images = [tf.constant(sample["images"][v]) for v in (1, 2, 3, 4)]
        l32, g32, f32 = loss_and_gradients(reference, images, loss_config, False)
        occ32 = occluded(f32)
        entry = {"name": sample["name"], "loss_float32": l32,
                 "flow_magnitudes": flow_magnitudes(f32, bits),
                 "coordinates_if_16bit": coordinate_error(f32, dtype),
                 "cost_volume_if_16bit": cost_volume_error(reference, images, dtype),
                 "occluded_share_float32": float(occ32.mean()), "variants": {}}
        print(f"{sample['name']}: loss float32 {l32:.5f}; occluded share {occ32.mean():.4f}")
        for key, m in entry["flow_magnitudes"].items():
            print(f"    |flow| {key:9s} mean {m['mean_px']:.4g} px, p99 {m['p99_px']:.4g}, max "
                  f"{m['max_px']:.4g}; 16-bit step at the mean {m['step_16bit_at_mean_px']:.3g} px")
        for key, m in entry["cost_volume_if_16bit"].items():
            print(f"    cost volume {key}: 16-bit relative error {m['relative_error']:.4f}")
        for variant in variants:
            pieces = float32_pieces(variant.replace("+", ","))
            model = build(args.policy, size, pieces, source)
            l16, g16, f16 = loss_and_gradients(model, images, loss_config, False)
            occ16 = occluded(f16)
            result = {"float32_pieces": sorted(pieces), "loss": l16,
                      "loss_relative_change": (l16 - l32) / abs(l32),
                      **compare(g32, g16, names, args.worst),
                      "flow_difference": {k: {"mean_px": float(np.abs(f16[k] - f32[k]).mean()),
                                              "relative": float(np.abs(f16[k] - f32[k]).mean()
                                                                / (np.abs(f32[k]).mean() + 1e-30))}
                                          for k in OUTPUTS},
                      "occluded_share": float(occ16.mean()),
                      "occlusion_flips": float((occ16 != occ32).mean())}
            entry["variants"][variant] = result
            a = result["all"]
            print(f"  {variant:24s} loss {l16:.5f}; gradient cosine {a['cosine']:.4f}, norm "
                  f"{a['norm_ratio']:.3f}, relative error {a['relative_error']:.4f}; "
                  f"occlusion flips {result['occlusion_flips']:.4f}", flush=True)
            for stage, s in result["stages"].items():
                print(f"      {stage:20s} cosine {s['cosine']:.4f}  relative error {s['relative_error']:.4f}")
            for w in result["worst_layers"]:
                print(f"      worst layer {w['layer']:45s} relative error {w['relative_error']:.4f}")
            for key in OUTPUTS:
                d = result["flow_difference"][key]
                print(f"      flow {key:9s} |d| {d['mean_px']:.3g} px ({d['relative']:.3%})")
        record["samples"].append(entry)
    if args.json:
        from flow2stereo_tf.demo.records import write_record
        write_record(args.json, record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
