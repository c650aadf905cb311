"""One command for the first GPU machine: what the project does there, one record.

    python -m tools.gpu_check --json OUT [--steps 300] [--repeats 5] [--work DIR]

Rows, in this order, each with its own provenance, OUT rewritten after every row (a run cut
short keeps the rows it finished):

* ``device``: the GPUs TensorFlow sees (name, compute capability), the CUDA / cuDNN build;
* ``forward_{fp32_tf32,fp32_no_tf32,mixed_float16,xla}_384x1280``: the forward of one pair,
  batch 1, median of --repeats calls after a warm-up: float32 with TF32 on (TensorFlow's
  default on Ampere and later) and off (``tf.config.experimental
  .enable_tensor_float_32_execution``), the mixed_float16 policy, float32 under XLA;
* ``stage1_step_fp32_320x896``: the stage-1 step (12 pairs, L_p + L_q + L_t with masks, Adam),
  with its peak memory (``get_memory_info(...)["peak"]`` after ``reset_memory_stats``);
* ``stage1_step_{fp16,bf16}_320x896``: the same step built under mixed_float16 (Adam in
  ``keras.optimizers.LossScaleOptimizer``, dynamic loss scaling, as training builds it: the loss
  scaled, overflowing steps skipped) and under mixed_bfloat16, both with the float32 flow path
  (``networks.precision``); with the loss scale after the timed steps and how many were skipped;
* ``mirrored_step_fp32_320x896``: the same step on 2 replicas (``MirroredStrategy`` over the
  first two GPUs, batch 1 each), where there are 2 GPUs;
* ``teacher_{float32,mixed_float16,mixed_bfloat16}``: the CPU recipe's 300-step synthetic teacher
  (``recipes.teacher_config`` at the "short" scale: L_p at 64x192 on a 12-scene world), trained
  and evaluated through ``tools.lab.runs``, with its flow and stereo EPEs and minutes (does
  16 bits learn as float32 does on a GPU? On a CPU with AVX512_BF16, with the float32 flow path,
  bf16 teachers did: docs/runs/bf16_training_ab.json).

Sized to take about 10 minutes on one H100 (not yet run on one).  Without a GPU it prints one
line and exits 2.  The row builders take a device string and sizes / step counts, so tests
run them on "/CPU:0" at tiny sizes.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import keras  # noqa: E402
import tensorflow as tf  # noqa: E402

from flow2stereo_tf.config import Config  # noqa: E402
from flow2stereo_tf.data.datasets import eval_samples  # noqa: E402
from flow2stereo_tf.demo.provenance import provenance  # noqa: E402
from flow2stereo_tf.demo.records import write_record  # noqa: E402
from flow2stereo_tf.demo.world import ensure_world  # noqa: E402
from flow2stereo_tf.networks.layers import resolve_correlation  # noqa: E402
from flow2stereo_tf.training import recipes  # noqa: E402
from flow2stereo_tf.training.optimizer import make_optimizer  # noqa: E402
from tools.lab.bench.flops import pwc_flops  # noqa: E402
from tools.lab.bench.rows import sid  # noqa: E402
from tools.lab.bench.steps import bench_model, stage1_setup, stage1_step, training_optimizer  # noqa: E402
from tools.lab.bench.timing import median_ms  # noqa: E402
from tools.lab.options import sizes_arg  # noqa: E402
from tools.lab.runs import metrics, train_and_evaluate  # noqa: E402

STEP_PRECISIONS = {"fp16": "mixed_float16", "bf16": "mixed_bfloat16"}
NO_GPU = "gpu_check: no GPU visible to TensorFlow here (CPU only); nothing measured"
FORWARDS = {"fp32_tf32": ("float32", True, False), "fp32_no_tf32": ("float32", False, False),
            "mixed_float16": ("mixed_float16", True, False), "xla": ("float32", True, True)}


def row(row_id: str, **fields) -> dict:
    return {"id": row_id, **fields, "provenance": provenance()}


def device_row(devices) -> dict:
    details = []
    for gpu in tf.config.list_physical_devices("GPU"):
        info = tf.config.experimental.get_device_details(gpu)
        details.append({"name": info.get("device_name", gpu.name),
                        "compute_capability": list(info.get("compute_capability") or [])})
    build = tf.sysconfig.get_build_info()
    return row("device", devices=list(devices), gpus=details,
               cuda=build.get("cuda_version"), cudnn=build.get("cudnn_version"))


def memory_name(device: str) -> str:
    return device.strip("/").replace("device:", "")


def forward_rows(device: str, size=(384, 1280), repeats: int = 5, variants=tuple(FORWARDS)):
    h, w = size
    a, b = (tf.random.uniform([1, h, w, 3], seed=s) for s in (1, 2))
    rows, gflop = [], pwc_flops(h, w) / 1e9
    for name in variants:
        policy, tf32, xla = FORWARDS[name]
        tf.config.experimental.enable_tensor_float_32_execution(tf32)
        try:
            with tf.device(device):
                model = bench_model("", "auto", policy)
                fn = tf.function(lambda m=model: m([a, b])["full_res"], jit_compile=xla)
                ms = median_ms(fn, repeats, warmup=2)
        finally:
            tf.config.experimental.enable_tensor_float_32_execution(True)
        rows.append(row(f"forward_{name}_{sid(size)}", ms=ms, gflops=gflop / (ms / 1e3), policy=policy,
                        tf32=tf32, jit_compile=xla, correlation=resolve_correlation("auto"),
                        repeats=repeats))
    return rows


def step_peak_mb(step, device: str):
    """Peak allocator MB of one more ``step()``; None where the device keeps none
    (TensorFlow's CPU allocator keeps one on some builds and machines, none on others)."""
    try:
        tf.config.experimental.reset_memory_stats(memory_name(device))
        step().numpy()
        peak = tf.config.experimental.get_memory_info(memory_name(device))["peak"]
    except (ValueError, tf.errors.OpError):
        return None
    return peak / 2 ** 20 if peak > 0 else None


def stage1_row(device: str, size=(320, 896), repeats: int = 3) -> dict:
    with tf.device(device):
        model, images = stage1_setup(None, size)
        step = stage1_step(model, images, True, training_optimizer())
        ms = median_ms(step, repeats, warmup=1)
        peak = step_peak_mb(step, device)
    return row(f"stage1_step_fp32_{sid(size)}", ms=ms, gflops=3 * pwc_flops(*size, pairs=12) / 1e9 / (ms / 1e3),
               peak_mb=peak, repeats=repeats, note="GFLOP/s: fwd+bwd = 3x fwd FLOPs")


def precision_step_rows(device: str, size=(320, 896), repeats: int = 3, precisions=tuple(STEP_PRECISIONS)):
    """``stage1_step_{fp16,bf16}_S``: the stage-1 step under mixed_float16 (loss-scaled Adam) and
    mixed_bfloat16, as training builds the optimizer (``make_optimizer(..., precision)``)."""
    rows = []
    for short in precisions:
        precision = STEP_PRECISIONS[short]
        with tf.device(device):
            model = bench_model("", "auto", precision)
            images = [tf.random.uniform([1, *size, 3], seed=i) for i in range(4)]
            opt = make_optimizer(Config().override({"train.learning_rate": 1e-4}).train, precision)
            step = stage1_step(model, images, True, opt)  # loss-scaled under mixed_float16
            before = int(opt.iterations.numpy())
            ms = median_ms(step, repeats, warmup=1)
            peak = step_peak_mb(step, device)
        calls = repeats + 2  # the warm-up, the timed calls, the peak call
        scaled = isinstance(opt, keras.optimizers.LossScaleOptimizer)
        applied = int(opt.iterations.numpy()) - before
        rows.append(row(f"stage1_step_{short}_{sid(size)}", ms=ms,
                        gflops=3 * pwc_flops(*size, pairs=12) / 1e9 / (ms / 1e3), peak_mb=peak,
                        precision=precision, repeats=repeats, loss_scaled=scaled,
                        loss_scale=float(opt.dynamic_scale.numpy()) if scaled else None,
                        steps_run=calls, steps_applied=applied if scaled else None,
                        note="GFLOP/s: fwd+bwd = 3x fwd FLOPs; float32 flow path"))
    return rows


def mirrored_row(devices, size=(320, 896), repeats: int = 3) -> dict:
    """The stage-1 step on len(devices) replicas, batch 1 each; gradients summed by the strategy."""
    strategy = tf.distribute.MirroredStrategy(list(devices))
    h, w = size
    with strategy.scope():
        model, images = stage1_setup(None, size)
        model([images[0], images[1]])  # variables made here, in cross-replica context
        opt = training_optimizer()
        opt.build(model.trainable_variables)  # as the training loop does, before strategy.run
        replica_step = stage1_step(model, images, True, opt)
    step = tf.function(lambda: strategy.reduce(tf.distribute.ReduceOp.SUM, strategy.run(replica_step),
                                               axis=None), autograph=False)
    ms = median_ms(step, repeats, warmup=1)
    flops = 3 * pwc_flops(h, w, pairs=12) * len(devices)
    return row(f"mirrored_step_fp32_{sid(size)}", ms=ms, gflops=flops / 1e9 / (ms / 1e3),
               replicas=strategy.num_replicas_in_sync, peak_mb=step_peak_mb(step, devices[0]),
               repeats=repeats, note=f"{len(devices)} x batch 1; peak of the first device")


def teacher_row(device: str, precision: str, world: str, out: str, steps: int = 300,
                scenes: int = 12, size=(64, 192)) -> dict:
    """The CPU recipe's teacher (L_p, "short" scale) for ``steps`` steps in ``precision``."""
    scale = dataclasses.replace(recipes.get_scale("short"), teacher_steps=steps, scenes=scenes,
                                world_size=size, crop=size)
    ensure_world(world, scale, seed=0, correspondences="none")
    cfg = recipes.teacher_config(scale, world, seed=0).override({"train.precision": precision})
    start = time.perf_counter()
    with tf.device(device):
        result = train_and_evaluate(cfg, os.path.join(out, precision), eval_samples(world, "synthetic"),
                                    label="model", dataset="")
    keras.mixed_precision.set_global_policy("float32")
    m = metrics(result)
    return row(f"teacher_{precision}", minutes=(time.perf_counter() - start) / 60, steps=steps,
               flow_epe_all=m["flow"]["EPE-all"], stereo_epe_all=m["stereo"]["EPE-all"], metrics=m)


def run_all(args, gpus):
    devices = [g.name.replace("physical_device:", "") for g in gpus]
    rows = []
    work = args.work or tempfile.mkdtemp(prefix="gpu_check_")

    def add(new):
        for r in new if isinstance(new, list) else [new]:
            shown = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()
                     if k not in ("provenance", "metrics")}
            print(shown, flush=True)
            rows.append(r)
        if args.json:
            write_record(args.json, {"what": "tools/gpu_check.py", "rows": rows})

    add(device_row(devices))
    add(forward_rows(devices[0], args.size, args.repeats))
    add(stage1_row(devices[0], args.train_size, min(args.repeats, 3)))
    add(precision_step_rows(devices[0], args.train_size, min(args.repeats, 3)))
    if len(devices) >= 2:
        add(mirrored_row(devices[:2], args.train_size, min(args.repeats, 3)))
    for precision in ("float32", "mixed_float16", "mixed_bfloat16"):
        add(teacher_row(devices[0], precision, os.path.join(work, "world"), work, args.steps))
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", default="", metavar="OUT", help="the record, rewritten after every row")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--steps", type=int, default=300, help="teacher training steps per precision")
    p.add_argument("--size", type=sizes_arg("--size", single=True), default=(384, 1280))
    p.add_argument("--train-size", type=sizes_arg("--train-size", single=True), default=(320, 896))
    p.add_argument("--work", default="", help="folder for the world and the teacher runs (default: a temporary one)")
    args = p.parse_args(argv)
    gpus = tf.config.list_physical_devices("GPU")
    if not gpus:
        print(NO_GPU, file=sys.stderr)
        return 2
    run_all(args, gpus)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
