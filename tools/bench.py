"""The benchmark suite: one table, every figure measured in this one run.

    python tools/bench.py [--repeats 5] [--size 384x1280] [--train-size 320x896]
                          [--checkpoint RUN_OR_MODEL] [--world SYNTHETIC_ROOT] [--skip ...]

Rows (each skippable with --skip NAME[,NAME]):

* ``ceilings``  fp32 / bf16 3x3 conv and matmul throughput of this device;
* ``forward``   PWCFlow forward at --size, batch 1: fp32 (shifted and extract_patches
                cost volumes), mixed_bfloat16, XLA (jit_compile); GFLOP/s and % of the
                fp32 conv ceiling;
* ``bf16_epe``  how much bf16 changes the flow: EPE between the bf16 and fp32 outputs
                and the change of EPE against exact ground truth (synthetic world,
                --checkpoint to use a trained model; default: a random net);
* ``stage1``    one stage-1 training step (12 pairs, forward+backward+Adam) with the
                shared pyramid vs 12 independent pair calls, at --train-size;
* ``stage2``    one stage-2 student step at batch 4 (patch of the stage-2 config);
* ``data``      tf.data training pipeline samples/s (375x1242 PNGs, --train-size crops)
                vs the training consumption (samples/s of the stage-1 step);
* ``opencv``    OpenCV DIS-medium flow and StereoSGBM at --size, as a reference point.

It runs unchanged on a GPU and reports the device.  Speed is never asserted in
tests; record results in docs/performance.md.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402
import keras  # noqa: E402

from benchlib import (conv_ceiling_gflops, device_description, interleaved_ms,  # noqa: E402
                      ceiling_conv_fns, matmul_ceiling_gflops, median_ms, print_table,
                      pwc_flops, pyramid_flops)

import flow2stereo_tf as f2s  # noqa: E402
from flow2stereo_tf.config import Config  # noqa: E402


def _parse(s):
    h, w = s.lower().split("x")
    return int(h), int(w)


def _model(checkpoint, correlation="auto", policy="float32"):
    keras.mixed_precision.set_global_policy(policy)
    try:
        if checkpoint:
            src = f2s.load_model(checkpoint)
            model = f2s.PWCFlow(correlation=correlation)
            model.set_weights(src.get_weights())
        else:
            keras.utils.set_random_seed(0)
            model = f2s.PWCFlow(correlation=correlation)
        return model
    finally:
        keras.mixed_precision.set_global_policy("float32")


FORWARD_BASE = "fp32, matmul cost volume (auto)"


def forward_rows(args):
    """Forward variants and the fp32 conv ceiling, timed in interleaved rounds.

    Interleaving makes a slow spell of this (possibly shared) machine hit every
    variant and the ceiling alike, so "% of the conv ceiling" compares figures
    from the same seconds.
    """
    h, w = args.size
    a = tf.random.uniform([1, h, w, 3], seed=1)
    b = tf.random.uniform([1, h, w, 3], seed=2)
    gflop = pwc_flops(h, w) / 1e9
    variants = [(FORWARD_BASE, "matmul", "float32", False),
                ("fp32, shifted cost volume", "shifted", "float32", False),
                ("fp32, extract_patches cost volume", "extract_patches", "float32", False),
                ("mixed_bfloat16 (matmul cost volume)", "matmul", "mixed_bfloat16", False),
                ("mixed_bfloat16, shifted cost volume", "shifted", "mixed_bfloat16", False),
                ("fp32 + XLA (jit_compile)", "matmul", "float32", True)]
    fns = {}
    for name, corr, policy, xla in variants:
        model = _model(args.checkpoint, corr, policy)
        fns[name] = tf.function(lambda m=model: m([a, b])["full_res"], jit_compile=xla)
    # The ceiling: the fastest of a few lone convs (the network's own shapes and the
    # ceilings row's), interleaved with the forwards like everything else.
    convs = ceiling_conv_fns(tf.float32)
    fns.update({"ceiling " + k: fn for k, (fn, _) in convs.items()})
    times = interleaved_ms(fns, args.repeats, rewarm={"ceiling " + k for k in convs})
    rates = {k: flops / (times.pop("ceiling " + k) * 1e-3) / 1e9 for k, (_, flops) in convs.items()}
    best = max(rates, key=rates.get)
    ceiling = rates[best]
    rows = [(f"fp32 conv ceiling: {best}", "", f"{ceiling:.0f}",
             "others " + ", ".join(f"{v:.0f}" for k, v in rates.items() if k != best))]
    for name, ms in times.items():
        if ms != ms:  # nan: failed
            rows.append((f"forward {h}x{w} b1: {name}", "failed", "", ""))
            continue
        rows.append((f"forward {h}x{w} b1: {name}", f"{ms:.1f}", f"{gflop / (ms / 1e3):.0f}",
                     f"{gflop / (ms / 1e3) / ceiling:.0%} of the fp32 conv ceiling"))
    base = times[FORWARD_BASE]
    for name, ms in times.items():
        if name != FORWARD_BASE and ms == ms:
            rows.append((f"  speed-up of '{name}' vs {FORWARD_BASE}", f"{base / ms:.2f}x", "", ""))
    return rows


def bf16_epe_rows(args):
    from flow2stereo_tf.data.kitti import eval_samples
    from flow2stereo_tf.evaluate import flow_metrics
    from flow2stereo_tf.predict import predict_flow

    root = args.world
    tmp = None
    if not root:
        from flow2stereo_tf.data.synthetic import render_world
        tmp = tempfile.mkdtemp(prefix="bench_world_")
        root = tmp
        render_world(root, scenes=2, size=(128, 384), seed=5, correspondences="none")
    try:
        fp32 = _model(args.checkpoint, "matmul", "float32")
        bf16 = _model(args.checkpoint, "matmul", "mixed_bfloat16")
        diffs, epe32, epe16 = [], [], []
        for s in eval_samples(root, "synthetic")[:4]:
            d = s.load()
            f32 = predict_flow(fp32, d["image_left_t"], d["image_left_t1"])
            f16 = predict_flow(bf16, d["image_left_t"], d["image_left_t1"])
            diffs.append(np.linalg.norm(f32 - f16, axis=-1).mean())
            epe32.append(flow_metrics(f32, d["flow_gt"], d["flow_valid_occ"], d["flow_valid_noc"])["EPE-all"])
            epe16.append(flow_metrics(f16, d["flow_gt"], d["flow_valid_occ"], d["flow_valid_noc"])["EPE-all"])
        e32, e16 = float(np.mean(epe32)), float(np.mean(epe16))
        which = "trained" if args.checkpoint else "random-init"
        return [(f"bf16 vs fp32 ({which} net, synthetic): mean |flow_bf16 - flow_fp32|",
                 f"{np.mean(diffs):.3f} px", "", ""),
                ("  EPE-all vs exact GT: fp32 -> bf16", f"{e32:.3f} -> {e16:.3f}",
                 "", f"change {100 * (e16 - e32) / e32:+.2f}%")]
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)


def shared_pyramid_flop_bound(h: int, w: int) -> float:
    """FLOPs of 12 pair calls / FLOPs of 4 pyramids + 12 estimator passes.

    The pyramid is ~8 % of a pair's FLOPs (two images), so computing each view's
    pyramid once saves at most ~7 % of the work; more speed-up than this can only
    come from larger batches running at higher efficiency, not from less work.
    """
    pair = pwc_flops(h, w)
    pyramid = pyramid_flops(h, w)
    return 12 * pair / (4 * pyramid + 12 * (pair - 2 * pyramid))


def stage1_rows(args, sizes):
    from flow2stereo_tf.geometry import forward_all_pairs, forward_pairs_separately
    from flow2stereo_tf.losses import confidence_masks, teacher_loss
    cfg = Config()
    rows, rate = [], None
    for h, w in sizes:
        model = _model(args.checkpoint)
        opt = keras.optimizers.Adam(1e-4)
        images = [tf.random.uniform([1, h, w, 3], seed=i) for i in range(4)]

        def make(forward):
            @tf.function(autograph=False)
            def step():
                with tf.GradientTape() as tape:
                    outs = forward(model, images)
                    flows = {k: v["full_res"] for k, v in outs.items()}
                    masks = confidence_masks({k: tf.stop_gradient(v) for k, v in flows.items()})
                    loss = teacher_loss(images, flows, masks, cfg.loss)["total"]
                grads = tape.gradient(loss, model.trainable_variables)
                opt.apply_gradients(zip(grads, model.trainable_variables))
                return loss
            return step

        reps = max(2, args.repeats // 2)
        times = interleaved_ms({"shared": make(forward_all_pairs),
                                "separate": make(forward_pairs_separately)}, reps, warmup=1)
        shared, separate = times["shared"], times["separate"]
        gflop = 3 * pwc_flops(h, w, pairs=12) / 1e9
        rows += [(f"stage-1 step {h}x{w}: shared pyramid, 12 pairs batched", f"{shared:.0f}",
                  f"{gflop / (shared / 1e3):.0f}", ""),
                 (f"stage-1 step {h}x{w}: 12 separate pair calls", f"{separate:.0f}", "", ""),
                 (f"  shared pyramid speed-up {h}x{w}", f"{separate / shared:.2f}x", "",
                  f"FLOP bound {shared_pyramid_flop_bound(h, w):.3f}x")]
        if (h, w) == tuple(args.train_size):
            rate = 1e3 / shared
    return rows, rate


def stage2_rows(args):
    from flow2stereo_tf.geometry import PAIRS
    from flow2stereo_tf.proxies import conf_key, flow_key
    from flow2stereo_tf.stage2 import SEED_KEY, StudentTask
    h, w = args.train_size
    # The paper's patch/crop ratio (224x640 of 320x896), so smaller crops still crop.
    ph, pw = max(16, h * 7 // 10 // 16 * 16), max(16, w * 5 // 7 // 16 * 16)
    cfg = Config().override({"train.stage": 2, "train.batch_size": 4,
                             "self_supervision.patch_height": ph,
                             "self_supervision.patch_width": pw,
                             "self_supervision.init_from_teacher": False,
                             "self_supervision.noise_probability": 1.0,
                             "self_supervision.scale_probability": 0.0})
    task = StudentTask(cfg)
    model = _model(args.checkpoint)
    opt = keras.optimizers.Adam(1e-4)
    batch = {f"image_{v}": tf.random.uniform([4, h, w, 3], seed=v) for v in range(1, 5)}
    for p in PAIRS:
        batch[flow_key(p)] = tf.random.normal([4, h, w, 2])
        batch[conf_key(p)] = tf.ones([4, h, w, 1])
    batch[SEED_KEY] = tf.random.uniform([4, 2], maxval=2 ** 30, dtype=tf.int64)

    @tf.function(autograph=False)
    def step():
        with tf.GradientTape() as tape:
            loss = tf.reduce_mean(task.per_example_losses(model, batch, {}, 4)["total"])
        grads = tape.gradient(loss, model.trainable_variables)
        opt.apply_gradients(zip(grads, model.trainable_variables))
        return loss

    ms = median_ms(step, max(2, args.repeats // 2), warmup=1)
    return [(f"stage-2 step batch 4, {h}x{w} crop -> {ph}x{pw} patch, 12 pairs", f"{ms:.0f}", "",
             f"{4e3 / ms:.2f} samples/s")]


def data_rows(args, train_rate):
    from bench_data import make_tree
    from flow2stereo_tf.data.kitti import find_multiview_samples
    from flow2stereo_tf.data.pipeline import train_dataset
    h, w = args.train_size
    root = tempfile.mkdtemp(prefix="bench_data_")
    try:
        make_tree(root, 2, 375, 1242)
        samples = find_multiview_samples(root, ("training",))
        cfg = Config().override({"data.crop_height": h, "data.crop_width": w})
        it = iter(train_dataset(samples, cfg, seed=0, batch_size=1))
        for _ in range(3):
            next(it)
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < args.data_seconds:
            next(it)
            n += 1
        rate = n / (time.perf_counter() - t0)
        del it  # stop the prefetching threads before their files are deleted
    finally:
        shutil.rmtree(root, ignore_errors=True)
    rows = [(f"tf.data pipeline, 4 x 375x1242 PNG -> {h}x{w} crops", "", "", f"{rate:.1f} samples/s")]
    if train_rate:
        rows.append(("  stage-1 training consumption (batch 1)", "", "", f"{train_rate:.2f} samples/s"))
        rows.append(("  pipeline / consumption", f"{rate / train_rate:.1f}x", "", ""))
    return rows


def opencv_rows(args):
    import cv2
    h, w = args.size
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur((rng.random((h, w + 8)) * 255).astype(np.uint8), (5, 5), 1.0)
    a, b = base[:, 4:4 + w].copy(), base[:, 1:1 + w].copy()
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    sgbm = cv2.StereoSGBM_create(0, 128, 5, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    ms_dis = median_ms(lambda: dis.calc(a, b, None), args.repeats, warmup=1)
    ms_sgbm = median_ms(lambda: sgbm.compute(a, b), args.repeats, warmup=1)
    return [(f"OpenCV DIS-medium flow {h}x{w}", f"{ms_dis:.1f}", "", f"{cv2.getNumThreads()} threads"),
            (f"OpenCV StereoSGBM-3way 128 disp {h}x{w}", f"{ms_sgbm:.1f}", "", "")]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--size", type=_parse, default=(384, 1280))
    p.add_argument("--train-size", type=_parse, default=(320, 896))
    p.add_argument("--small-train-size", type=lambda s: [_parse(x) for x in s.split(",")],
                   default=[(64, 192)], help="more stage-1 step sizes, comma-separated")
    p.add_argument("--checkpoint", default="", help="a trained model for the bf16 EPE row")
    p.add_argument("--world", default="", help="synthetic world root for the bf16 EPE row")
    p.add_argument("--data-seconds", type=float, default=8.0)
    p.add_argument("--skip", default="", help="comma-separated rows to skip")
    args = p.parse_args()
    skip = set(filter(None, args.skip.split(",")))

    class Rows(list):
        """Rows also printed as they are measured, so an interrupted run still reports."""
        def __iadd__(self, new):
            for r in new:
                print("  " + " | ".join(str(c) for c in r), flush=True)
            self.extend(new)
            return self

    print(f"device: {device_description()}; TF {tf.__version__}; "
          f"{time.strftime('%Y-%m-%d %H:%M')}")
    rows = Rows()
    if "ceilings" not in skip:
        rows += [("fp32 3x3 conv [4,96,320,64]->128 (ceiling)", "",
                  f"{conv_ceiling_gflops(tf.float32, args.repeats):.0f}", ""),
                 ("fp32 matmul 2048^2 (ceiling)", "", f"{matmul_ceiling_gflops(tf.float32, 2048, args.repeats):.0f}", ""),
                 ("bf16 3x3 conv [4,96,320,64]->128", "", f"{conv_ceiling_gflops(tf.bfloat16, args.repeats):.0f}", ""),
                 ("bf16 matmul 2048^2", "", f"{matmul_ceiling_gflops(tf.bfloat16, 2048, args.repeats):.0f}", "")]
    if "forward" not in skip:
        rows += forward_rows(args)
    if "bf16_epe" not in skip:
        rows += bf16_epe_rows(args)
    train_rate = None
    if "stage1" not in skip:
        r, train_rate = stage1_rows(args, [tuple(args.train_size)] + list(args.small_train_size))
        rows += r
    if "stage2" not in skip:
        rows += stage2_rows(args)
    if "data" not in skip:
        rows += data_rows(args, train_rate)
    if "opencv" not in skip:
        rows += opencv_rows(args)
    print_table(["what", "ms (median)", "GFLOP/s", "note"], rows)


if __name__ == "__main__":
    main()
