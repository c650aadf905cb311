"""The benchmark suite: one table, every figure measured in this one run.

    python tools/bench.py [--repeats 5] [--size 384x1280[,HxW...]] [--train-size 320x896]
                          [--small-train-size 128x384,64x192]
                          [--correlations shifted,extract_patches]
                          [--checkpoint RUN_OR_MODEL] [--world SYNTHETIC_ROOT]
                          [--data-scenes 2] [--data-batches 1] [--data-parallel -1]
                          [--data-seconds 8] [--skip GROUP,...] [--only ID_PREFIX,...]
                          [--json OUT.json]

Every row has a stable id (S is the size actually run, HxW); ``--only`` runs the rows whose
id starts with one of the prefixes (plus the rows they are computed from), ``--skip``
leaves out whole groups:

* ``ceilings``  ``lone_{conv,matmul}_{fp32,bf16}``: 3x3 conv [4,96,320,64]->128 and
                2048^2 matmul throughput of this device;
* ``forward``   PWCFlow forward at each --size, batch 1, timed in interleaved rounds with
                ``conv_ceiling_fp32`` (the fastest of four lone convs, three of them the
                network's own shapes): ``forward_fp32_S`` (matmul cost volume),
                ``forward_bf16_S`` (mixed_bfloat16), ``forward_xla_S`` (fp32 + jit_compile),
                ``forward_auto_S`` (the inference defaults: precision and correlation "auto"), and for each
                of --correlations ``forward_IMPL_S`` / ``forward_IMPL_bf16_S``; GFLOP/s,
                ``ceiling_ratio`` (of the fp32 conv ceiling) and ``speedup_VARIANT_S``
                (against forward_fp32_S);
* ``bf16_epe``  ``bf16_flow_change`` / ``bf16_epe_change``: how much bf16 changes the flow
                (synthetic world, --checkpoint to use a trained model; default random net);
* ``stage1``    ``stage1_step_fp32_S``: one stage-1 training step (12 pairs,
                forward+backward+Adam) with the shared pyramid, ``stage1_separate_fp32_S``
                with 12 independent pair calls, ``stage1_speedup_S``, at --train-size and
                --small-train-size; ``stage1_lowmem_fp32_S`` the same step with
                ``[model] recompute = estimators`` and ``[loss] recompute = true`` and
                ``stage1_lowmem_cost_S`` its time ratio; the step rows carry ``peak_mb``
                (group ``peak_mb`` in --skip turns that measurement off);
* ``stage2``    ``stage2_step_fp32_S``: one stage-2 student step at batch 4 in one pass,
                ``stage2_step_micro1_fp32_S`` in 4 passes of 1 (``train.micro_batch_size
                = 1``), at each --stage2-size, with ``peak_mb`` (subprocess, the step's first run after tracing);
* ``data``      ``data_pipeline_bB_S`` (``_pP_`` for data.parallel_calls P): tf.data
                training pipeline samples/s on a temporary tree of --data-scenes KITTI-size
                (375x1242) multi-view scenes, --train-size crops; ``data_consumption_S``
                and ``data_headroom_bB_S`` (pipeline / stage-1 consumption);
* ``opencv``    ``opencv_dis_S``, ``opencv_sgbm_S``: OpenCV DIS-medium flow and StereoSGBM
                at the first --size, as a reference point.

``--json OUT`` writes every printed row ({id, label, ms, gflops, ceiling_ratio, peak_mb,
value, unit, note}; null where a row has no such number) with the device, CPU flags and TF
version.  It runs unchanged on a GPU and reports the device.  Speed is never asserted in
tests; record results in docs/performance.md.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import keras  # noqa: E402
import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402

import flow2stereo_tf as f2s  # noqa: E402
from flow2stereo_tf.config import Config, parse_size, parse_sizes  # noqa: E402
from flow2stereo_tf.errors import ConfigError  # noqa: E402
from flow2stereo_tf.hardware import native_dilation_supported  # noqa: E402

from benchlib import (  # noqa: E402
    ceiling_conv_fns,
    conv_ceiling_gflops,
    cpu_flags,
    device_description,
    interleaved_ms,
    make_multiview_tree,
    matmul_ceiling_gflops,
    median_ms,
    pipeline_rate,
    print_table,
    pwc_flops,
    pyramid_flops,
)

GROUPS = ("ceilings", "forward", "bf16_epe", "stage1", "peak_mb", "stage2", "data", "opencv")
ROW_KEYS = ("id", "label", "ms", "gflops", "ceiling_ratio", "peak_mb", "value", "unit", "note")
CORRELATIONS = ("auto", "matmul", "shifted", "extract_patches")


def _num(x, digits):
    """A finite float rounded to ``digits`` decimals, else None (JSON null, never NaN)."""
    if x is None:
        return None
    x = float(x)
    return round(x, digits) if math.isfinite(x) else None


def row(id, label, ms=None, gflops=None, ceiling_ratio=None, peak_mb=None, value=None,
        unit=None, note=""):
    return {"id": id, "label": label, "ms": _num(ms, 3), "gflops": _num(gflops, 2),
            "ceiling_ratio": _num(ceiling_ratio, 4), "peak_mb": _num(peak_mb, 1),
            "value": _num(value, 4), "unit": unit, "note": note}


def sid(size) -> str:
    return f"{size[0]}x{size[1]}"


class Selection:
    """Which row ids to run: all, or those starting with one of ``--only``'s prefixes."""

    def __init__(self, only: str, skip: str):
        self.prefixes = [p for p in only.split(",") if p]
        self.skip = set(filter(None, skip.split(",")))

    def __call__(self, row_id: str) -> bool:
        return not self.prefixes or any(row_id.startswith(p) for p in self.prefixes)

    def group(self, name: str, ids) -> bool:
        return name not in self.skip and any(self(i) for i in ids)


def _model(checkpoint, correlation="auto", policy="float32", recompute="none"):
    keras.mixed_precision.set_global_policy(policy)
    try:
        if checkpoint:
            src = f2s.load_model(checkpoint)
            model = f2s.PWCFlow(correlation=correlation, recompute=recompute)
            model.set_weights(src.get_weights())
        else:
            keras.utils.set_random_seed(0)  # the same weights for every recompute setting
            model = f2s.PWCFlow(correlation=correlation, recompute=recompute)
        return model
    finally:
        keras.mixed_precision.set_global_policy("float32")


def lone_rows(args, want):
    rows = []
    for dtype, tag in ((tf.float32, "fp32"), (tf.bfloat16, "bf16")):
        if want(f"lone_conv_{tag}"):
            rows.append(row(f"lone_conv_{tag}", f"{tag} 3x3 conv [4,96,320,64]->128",
                            gflops=conv_ceiling_gflops(dtype, args.repeats)))
        if want(f"lone_matmul_{tag}"):
            rows.append(row(f"lone_matmul_{tag}", f"{tag} matmul 2048^2",
                            gflops=matmul_ceiling_gflops(dtype, 2048, args.repeats)))
    return rows


def forward_variants(correlations):
    """{variant: (label, correlation, policy, jit_compile)}; forward_fp32 is the reference."""
    from flow2stereo_tf.hardware import resolve_precision
    from flow2stereo_tf.networks.layers import resolve_correlation
    v = {"fp32": ("fp32, matmul cost volume", "matmul", "float32", False),
         "bf16": ("mixed_bfloat16, matmul cost volume", "matmul", "mixed_bfloat16", False),
         "xla": ("fp32 + XLA (jit_compile), matmul cost volume", "matmul", "float32", True),
         # What predict / load_model(precision="auto") run here, with the default cost volume.
         "auto": (f"the defaults: precision auto (-> {resolve_precision('auto', purpose='inference')}), "
                  f"correlation auto (-> {resolve_correlation('auto')})", "auto",
                  resolve_precision("auto", purpose="inference"), False)}
    for impl in correlations:
        if impl not in ("matmul", "auto"):  # those are the rows above
            v[impl] = (f"fp32, {impl} cost volume", impl, "float32", False)
            v[impl + "_bf16"] = (f"mixed_bfloat16, {impl} cost volume", impl, "mixed_bfloat16", False)
    return v


def forward_ids(args):
    return (["conv_ceiling_fp32"]
            + [f"{kind}_{v}_{sid(s)}" for s in args.size for v in forward_variants(args.correlations)
               for kind in ("forward", "speedup") if (kind, v) != ("speedup", "fp32")])


def forward_rows(args, want):
    """Forward variants and the fp32 conv ceiling, timed in interleaved rounds.

    Interleaving makes a slow spell of this (possibly shared) machine hit every
    variant and the ceiling alike, so "% of the conv ceiling" compares figures
    from the same seconds.  Sizes are interleaved too.
    """
    variants = forward_variants(args.correlations)
    needed = {}  # (variant, size)
    for size in args.size:
        for v in variants:
            if want(f"forward_{v}_{sid(size)}"):
                needed[(v, size)] = True
            if v != "fp32" and want(f"speedup_{v}_{sid(size)}"):
                needed[(v, size)] = needed[("fp32", size)] = True
    fns = {}
    models = {}
    for size in args.size:
        h, w = size
        a = tf.random.uniform([1, h, w, 3], seed=1)
        b = tf.random.uniform([1, h, w, 3], seed=2)
        for v, (_, corr, policy, xla) in variants.items():
            if (v, size) in needed:
                if v not in models:
                    models[v] = _model(args.checkpoint, corr, policy)
                fns[(v, size)] = tf.function(lambda m=models[v], a=a, b=b: m([a, b])["full_res"],
                                             jit_compile=xla)
    # The ceiling: the fastest of a few lone convs (the network's own shapes and the
    # ceilings row's), interleaved with the forwards like everything else.
    convs = ceiling_conv_fns(tf.float32)
    fns.update({("ceiling", k): fn for k, (fn, _) in convs.items()})
    times = interleaved_ms(fns, args.repeats, rewarm={("ceiling", k) for k in convs})
    rates = {k: flops / (times.pop(("ceiling", k)) * 1e-3) / 1e9 for k, (_, flops) in convs.items()}
    best = max(rates, key=lambda k: rates[k] if rates[k] == rates[k] else -1.0)
    ceiling = rates[best]
    rows = [row("conv_ceiling_fp32", "fp32 conv ceiling: fastest lone conv", gflops=ceiling,
                ms=convs[best][1] / (ceiling * 1e9) * 1e3,
                note=f"{best}; others " + ", ".join(f"{r:.0f}" for k, r in rates.items() if k != best))]
    for size in args.size:
        gflop = pwc_flops(*size) / 1e9
        for v, (label, *_) in variants.items():
            if (v, size) not in times:
                continue
            ms = times[(v, size)]
            ok = ms == ms
            rate = gflop / (ms / 1e3) if ok else None
            rows.append(row(f"forward_{v}_{sid(size)}", f"forward {sid(size)} b1: {label}",
                            ms=ms, gflops=rate, ceiling_ratio=rate / ceiling if ok else None,
                            note="" if ok else "failed"))
        base = times.get(("fp32", size), float("nan"))
        for v, (label, *_) in variants.items():
            ms = times.get((v, size), float("nan"))
            if v != "fp32" and want(f"speedup_{v}_{sid(size)}"):
                rows.append(row(f"speedup_{v}_{sid(size)}", f"  speed-up of '{label}' vs fp32 matmul {sid(size)}",
                                value=base / ms, unit="x"))
    return rows


def bf16_epe_rows(args, want):
    from flow2stereo_tf.data.datasets import eval_samples
    from flow2stereo_tf.evaluation.metrics import flow_metrics
    from flow2stereo_tf.serving.predict import predict_flow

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
            f32 = predict_flow(fp32, d["image_1"], d["image_3"])
            f16 = predict_flow(bf16, d["image_1"], d["image_3"])
            diffs.append(np.linalg.norm(f32 - f16, axis=-1).mean())
            epe32.append(flow_metrics(f32, d["flow_gt"], d["flow_valid_occ"], d["flow_valid_noc"])["EPE-all"])
            epe16.append(flow_metrics(f16, d["flow_gt"], d["flow_valid_occ"], d["flow_valid_noc"])["EPE-all"])
        e32, e16 = float(np.mean(epe32)), float(np.mean(epe16))
        which = "trained" if args.checkpoint else "random-init"
        return [row("bf16_flow_change", f"bf16 vs fp32 ({which} net, synthetic): mean |flow_bf16 - flow_fp32|",
                    value=np.mean(diffs), unit="px"),
                row("bf16_epe_change", "  EPE-all vs exact GT, fp32 -> bf16", value=100 * (e16 - e32) / e32,
                    unit="%", note=f"{e32:.3f} -> {e16:.3f}")]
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


def training_optimizer():
    """The optimizer training builds (``make_optimizer``: the fused Adam), at lr 1e-4."""
    from flow2stereo_tf.training.optimizer import make_optimizer
    return make_optimizer(Config().override({"train.learning_rate": 1e-4}).train, "float32")


def stage1_step(model, images, shared: bool, opt, loss_recompute: bool = False, loss_fn=None):
    """One stage-1 teacher step (12 pairs, forward + backward + Adam) as a tf.function.

    ``loss_fn(images, flows, masks)``: the scalar loss; default the default config's
    ``teacher_loss`` (L_p + L_q + L_t with masks), as training computes it.
    """
    from flow2stereo_tf.losses.confidence import confidence_masks
    from flow2stereo_tf.losses.teacher import teacher_loss
    from flow2stereo_tf.networks.all_pairs import forward_all_pairs, forward_pairs_separately
    forward = forward_all_pairs if shared else forward_pairs_separately
    if loss_fn is None:
        loss_cfg = Config().override({"loss.recompute": loss_recompute}).loss
        loss_fn = lambda im, f, m: teacher_loss(im, f, m, loss_cfg)["total"]  # noqa: E731

    @tf.function(autograph=False)
    def step():
        with tf.GradientTape() as tape:
            outs = forward(model, images)
            flows = {k: v["full_res"] for k, v in outs.items()}
            masks = confidence_masks({k: tf.stop_gradient(v) for k, v in flows.items()})
            loss = loss_fn(images, flows, masks)
        grads = tape.gradient(loss, model.trainable_variables)
        opt.apply_gradients(zip(grads, model.trainable_variables))
        return loss
    return step


def autodiff_census_step(model, images):
    """``stage1_step`` traced with autodiff through the census chain: the photometric loss's
    ``census_distance_to_grey`` is swapped for ``soft_hamming(t_ref, census_transform_grey(grey))``
    while the step is traced (same numbers, TF's own gradients)."""
    import flow2stereo_tf.losses.photometric as photometric
    from flow2stereo_tf.ops.census import census_transform_grey, soft_hamming
    fused = photometric.census_distance_to_grey
    photometric.census_distance_to_grey = lambda t_ref, grey, r=3: soft_hamming(
        t_ref, census_transform_grey(grey, r))
    try:
        step = stage1_step(model, images, True, training_optimizer())
        step.get_concrete_function()  # trace now, with the autodiff census
    finally:
        photometric.census_distance_to_grey = fused
    return step


def _stage1_setup(checkpoint, size, recompute="none"):
    h, w = size
    return (_model(checkpoint, recompute=recompute),
            [tf.random.uniform([1, h, w, 3], seed=i) for i in range(4)])


# The low-memory stage-1 step: [model] recompute = estimators and [loss] recompute = true
# (at 320x896 it peaked at 4.76 GB against 4.80 GB with recompute = all, at less time).
LOWMEM = {"recompute": "estimators", "loss_recompute": True}


def _memory_device():
    return "GPU:0" if tf.config.list_physical_devices("GPU") else "CPU:0"


def tf_peak_mb(step):
    """Peak allocator memory (MB) of one ``step()`` above what was allocated before, from
    tf.config.experimental.get_memory_info; None where the device does not track it
    (TF's CPU allocator reports 0)."""
    device = _memory_device()
    try:
        tf.config.experimental.reset_memory_stats(device)
    except Exception:
        pass
    try:
        before = tf.config.experimental.get_memory_info(device)["current"]
        step().numpy()
        peak = tf.config.experimental.get_memory_info(device)["peak"]
    except Exception:
        return None
    return (peak - before) / 2 ** 20 if peak > 0 else None


def run_peak_child(spec: str) -> "float | None":
    """PEAK_MB printed by ``bench.py --peak-child SPEC`` in a fresh subprocess."""
    cmd = [sys.executable, os.path.abspath(__file__), "--peak-child", spec]
    res = subprocess.run(cmd, capture_output=True, text=True)
    for line in reversed(res.stdout.splitlines()):
        if line.startswith("PEAK_MB "):
            return float(line.split()[1])
    print(f"  peak-memory subprocess failed ({res.returncode}): {res.stderr[-500:]}", file=sys.stderr)
    return None


def _proc_status_kib(field: str) -> int:
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise OSError(f"no {field} in /proc/self/status")


def steady_step_peak_mb(step) -> float:
    """Peak resident memory (MB) of the first run of ``step()`` above the memory before it.

    The graph is traced first (``get_concrete_function``: Python memory that is not the
    step's); the run's peak is the kernel's high-water mark VmHWM, reset just before it
    (``/proc/self/clear_refs`` = 5, Linux).  A later run would read lower: the allocator keeps
    the first run's freed memory resident and reuses it.  Where the reset is unavailable:
    ru_maxrss after the run minus VmRSS before it.
    """
    step.get_concrete_function()
    before = _proc_status_kib("VmRSS")
    try:
        with open("/proc/self/clear_refs", "w", encoding="ascii") as f:
            f.write("5")
        step().numpy()
        after = _proc_status_kib("VmHWM")
    except OSError:
        step().numpy()
        after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return (after - before) / 1024


def peak_child(spec: str) -> int:
    kind, _, size = spec.partition(":")
    if kind.startswith("stage2-"):
        return stage2_peak_child(int(kind.split("-")[1]), parse_size(size, "--peak-child"))
    lowmem = kind == "lowmem"
    model, images = _stage1_setup("", parse_size(size, "--peak-child"),
                                  LOWMEM["recompute"] if lowmem else "none")
    step = stage1_step(model, images, kind != "separate", training_optimizer(),
                       loss_recompute=lowmem)
    print(f"PEAK_MB {steady_step_peak_mb(step):.1f}")
    return 0


PEAK_METHOD = {"tf": "tf.config.experimental.get_memory_info peak over the step, in process",
               "rss": "VmHWM of the step's first run (traced before) minus VmRSS before it (high-water "
                      "mark reset through /proc/self/clear_refs), fresh subprocess per row"}


def stage1_ids(args):
    return [f"{k}_{sid(s)}" for s in stage1_sizes(args)
            for k in ("stage1_step_fp32", "stage1_separate_fp32", "stage1_speedup",
                      "stage1_lowmem_fp32", "stage1_lowmem_cost", "stage1_dilation_speedup",
                      "stage1_census_speedup", "stage1_ceiling_fp32", "stage1_step_bf16",
                      "stage1_bf16_speedup")]


def stage1_sizes(args):
    return list(dict.fromkeys([tuple(args.train_size)] + [tuple(s) for s in args.small_train_size]))


def stage1_rows(args, want, sizes, meta):
    rows, rate = [], None
    for size in sizes:
        h, w = size
        s = sid(size)
        lowmem = want(f"stage1_lowmem_fp32_{s}") or want(f"stage1_lowmem_cost_{s}")
        s2b = want(f"stage1_dilation_speedup_{s}")
        census = want(f"stage1_census_speedup_{s}")
        bf16 = want(f"stage1_step_bf16_{s}") or want(f"stage1_bf16_speedup_{s}")
        run = {"shared": want(f"stage1_step_fp32_{s}") or want(f"stage1_speedup_{s}") or lowmem
               or s2b or census or bf16,
               "separate": want(f"stage1_separate_fp32_{s}") or want(f"stage1_speedup_{s}"),
               "lowmem": lowmem, "s2b": s2b, "census": census, "bf16": bf16}
        if not any(run.values()):
            continue
        model, images = _stage1_setup(args.checkpoint, size)
        opt = training_optimizer()
        steps = {k: stage1_step(model, images, k == "shared", opt) for k, on in run.items()
                 if on and k in ("shared", "separate")}
        if run["s2b"]:
            # The same step with the context network's dilated convs as SpaceToBatch + Conv2D
            # (the form before native dilation, and the ONNX export's).
            s2b_model = _model("")
            s2b_model.set_weights(model.get_weights())
            s2b_model.context_network.set_dilation_form("space_to_batch")
            steps["s2b"] = stage1_step(s2b_model, images, True, training_optimizer())
        if run["census"]:
            # The same step with autodiff through the census chain (census_transform then
            # soft_hamming) instead of census_distance_to_grey's hand-written backward.
            steps["census_autodiff"] = autodiff_census_step(model, images)
        if run["bf16"]:
            # The same step under mixed_bfloat16 ([train] precision): bf16 convs and cost
            # volume, float32 flows, warps and losses (networks/precision.py).
            bf16_model = _model("", policy="mixed_bfloat16")
            bf16_model.set_weights(model.get_weights())
            steps["bf16"] = stage1_step(bf16_model, images, True, training_optimizer())
        if run["lowmem"]:
            low_model = _model("", recompute=LOWMEM["recompute"])
            low_model.set_weights(model.get_weights())
            steps["lowmem"] = stage1_step(low_model, images, True, training_optimizer(),
                                          loss_recompute=LOWMEM["loss_recompute"])
        # The in-run conv ceiling, interleaved with the steps (the fastest lone conv), so
        # "of the conv ceiling" compares like with like on a shared machine.
        convs = ceiling_conv_fns(tf.float32)
        timed = {**steps, **{("ceiling", k): fn for k, (fn, _) in convs.items()}}
        times = interleaved_ms(timed, max(2, args.repeats // 2), warmup=1,
                               rewarm={("ceiling", k) for k in convs})
        rates = [flops / (times.pop(("ceiling", k)) * 1e-3) / 1e9 for k, (_, flops) in convs.items()]
        ceiling = max((r for r in rates if r == r), default=None)
        peaks = {}
        if "peak_mb" not in args.skip_set:
            for k in ("shared", "separate", "lowmem"):  # not the SpaceToBatch copy: timing only
                if k not in steps:
                    continue
                step = steps[k]
                peaks[k] = None if meta.get("peak_mb_method") == "rss" else tf_peak_mb(step)
                if peaks[k] is None:
                    meta["peak_mb_method"] = "rss"
                    peaks[k] = run_peak_child(f"{k}:{sid(size)}")
                else:
                    meta["peak_mb_method"] = "tf"
        gflop = 3 * pwc_flops(h, w, pairs=12) / 1e9  # fwd + bwd counted as 3x the forward

        def of_ceiling(ms):
            return gflop / (ms / 1e3) / ceiling if ceiling and ms == ms else None

        if ceiling:
            rows.append(row(f"stage1_ceiling_fp32_{s}", f"  fp32 conv ceiling interleaved with the {s} steps",
                            gflops=ceiling, note="fastest lone conv"))
        shared, separate = times.get("shared"), times.get("separate")
        if shared is not None:
            rows.append(row(f"stage1_step_fp32_{s}", f"stage-1 step {s}: shared pyramid, 12 pairs batched",
                            ms=shared, gflops=gflop / (shared / 1e3), ceiling_ratio=of_ceiling(shared),
                            peak_mb=peaks.get("shared"), note="GFLOP/s: fwd+bwd = 3x fwd FLOPs"))
        if separate is not None:
            rows.append(row(f"stage1_separate_fp32_{s}", f"stage-1 step {s}: 12 separate pair calls",
                            ms=separate, gflops=gflop / (separate / 1e3),
                            ceiling_ratio=of_ceiling(separate), peak_mb=peaks.get("separate")))
        low = times.get("lowmem")
        if low is not None:
            rows.append(row(f"stage1_lowmem_fp32_{s}", f"stage-1 step {s}: [model] recompute = {LOWMEM['recompute']}, "
                            "[loss] recompute = true", ms=low, gflops=gflop / (low / 1e3),
                            peak_mb=peaks.get("lowmem"),
                            note="GFLOP/s counts the plain step's FLOPs"))
            ratio = (f"peak {peaks['lowmem'] / peaks['shared']:.2f}x" if peaks.get("lowmem")
                     and peaks.get("shared") else "")
            rows.append(row(f"stage1_lowmem_cost_{s}", f"  low-memory step time / plain step {s}",
                            value=low / shared, unit="x", note=ratio))
        if times.get("s2b") is not None:
            rows.append(row(f"stage1_dilation_speedup_{s}",
                            f"  native dilated convs speed-up {s} (vs SpaceToBatch)",
                            value=times["s2b"] / shared, unit="x",
                            note="native" if native_dilation_supported() else
                            "SpaceToBatch both (no native dilated gradient in this TF build)"))
        if times.get("census_autodiff") is not None:
            rows.append(row(f"stage1_census_speedup_{s}",
                            f"  census hand-written backward speed-up {s} (vs autodiff)",
                            value=times["census_autodiff"] / shared, unit="x"))
        if times.get("bf16") is not None:
            bf = times["bf16"]
            rows.append(row(f"stage1_step_bf16_{s}", f"stage-1 step {s}: mixed_bfloat16",
                            ms=bf, gflops=gflop / (bf / 1e3), note="GFLOP/s: fwd+bwd = 3x fwd FLOPs"))
            rows.append(row(f"stage1_bf16_speedup_{s}", f"  bf16 speed-up {s} (fp32 step / bf16 step)",
                            value=shared / bf, unit="x",
                            note="AMX" if "amx_bf16" in cpu_flags() else "no AMX: bf16 emulated"))
        if shared is not None and separate is not None:
            rows.append(row(f"stage1_speedup_{s}", f"  shared pyramid speed-up {s}", value=separate / shared,
                            unit="x", note=f"FLOP bound {shared_pyramid_flop_bound(h, w):.3f}x"))
        if size == tuple(args.train_size) and shared is not None:
            rate = 1e3 / shared
        del model, steps
    return rows, rate


STAGE2_MICRO = {"stage2_step_fp32": 0, "stage2_step_micro1_fp32": 1}


def stage2_ids(args):
    return [f"{k}_{sid(s)}" for s in args.stage2_size for k in STAGE2_MICRO]


def _stage2_setup(checkpoint, size):
    from flow2stereo_tf.training.tasks.student import BATCH_SEED_KEY, SEED_KEY, StudentTask
    from flow2stereo_tf.views import PAIRS, conf_key, flow_key
    h, w = size
    # The paper's patch/crop ratio (224x640 of 320x896), so smaller crops still crop.
    ph, pw = max(16, h * 7 // 10 // 16 * 16), max(16, w * 5 // 7 // 16 * 16)
    cfg = Config().override({"train.stage": 2, "train.batch_size": 4,
                             "self_supervision.patch_height": ph,
                             "self_supervision.patch_width": pw,
                             "self_supervision.init_from_teacher": False,
                             "self_supervision.noise_probability": 1.0,
                             "self_supervision.scale_probability": 0.0})
    batch = {f"image_{v}": tf.random.uniform([4, h, w, 3], seed=v) for v in range(1, 5)}
    for p in PAIRS:
        batch[flow_key(p)] = tf.random.normal([4, h, w, 2])
        batch[conf_key(p)] = tf.ones([4, h, w, 1])
    batch[SEED_KEY] = tf.random.uniform([4, 2], maxval=2 ** 30, dtype=tf.int64)
    batch[BATCH_SEED_KEY] = tf.tile(batch[SEED_KEY][:1], [4, 1])
    return StudentTask(cfg), _model(checkpoint), batch, (ph, pw)


def stage2_step(task, model, batch, micro: int, opt):
    """One student step at batch 4 in passes of ``micro`` examples (0 = one pass), as the loop
    runs it (``training.micro_batch.accumulate_micro_batches``)."""
    from flow2stereo_tf.training.micro_batch import accumulate_micro_batches, micro_batch_size
    micro = micro_batch_size(micro, 4)
    variables = model.trainable_variables

    def loss_and_grads(chunk):
        with tf.GradientTape() as tape:
            loss = tf.reduce_sum(task.per_example_losses(model, chunk, {}, micro)["total"]) / 4.0
        return {"total": loss}, tape.gradient(loss, variables)

    @tf.function(autograph=False)
    def step():
        terms, grads = accumulate_micro_batches(loss_and_grads, batch, 4, micro)
        opt.apply_gradients(zip(grads, variables))
        return terms["total"]

    return step


def stage2_peak_child(micro: int, size) -> int:
    task, model, batch, _ = _stage2_setup("", size)
    step = stage2_step(task, model, batch, micro, training_optimizer())
    print(f"PEAK_MB {steady_step_peak_mb(step):.1f}")
    return 0


def stage2_rows(args, want):
    rows = []
    for size in args.stage2_size:
        s = sid(size)
        ids = [k for k in STAGE2_MICRO if want(f"{k}_{s}")]
        if not ids:
            continue
        task, model, batch, (ph, pw) = _stage2_setup(args.checkpoint, size)
        opt = training_optimizer()
        steps = {k: stage2_step(task, model, batch, STAGE2_MICRO[k], opt) for k in ids}
        times = interleaved_ms(steps, max(2, args.repeats // 2), warmup=1)
        gflop = 3 * pwc_flops(ph, pw, pairs=12) * 4 / 1e9  # the student sees the patches
        for k in ids:
            peak = None
            if "peak_mb" not in args.skip_set:
                peak = run_peak_child(f"stage2-{STAGE2_MICRO[k]}:{s}")
            what = "one pass" if not STAGE2_MICRO[k] else "4 passes of 1 (train.micro_batch_size = 1)"
            rows.append(row(f"{k}_{s}", f"stage-2 step batch 4, {s} crop -> {ph}x{pw} patch, {what}",
                            ms=times[k], gflops=gflop / (times[k] / 1e3), peak_mb=peak,
                            value=4e3 / times[k], unit="samples/s"))
        del model, steps
    return rows


def _data_tag(batch, parallel):
    return f"b{batch}" + ("" if parallel < 1 else f"_p{parallel}")


def data_ids(args):
    s = sid(args.train_size)
    ids = [f"data_consumption_{s}"]
    for par in args.data_parallel:
        for b in args.data_batches:
            ids += [f"data_pipeline_{_data_tag(b, par)}_{s}", f"data_headroom_{_data_tag(b, par)}_{s}"]
    return ids


def data_rows(args, want, train_rate):
    from flow2stereo_tf.data.kitti import find_multiview_samples
    h, w = args.train_size
    s = sid(args.train_size)
    rows = []
    root = tempfile.mkdtemp(prefix="bench_data_")
    try:
        make_multiview_tree(root, args.data_scenes, 375, 1242)
        samples = find_multiview_samples(root, ("training",))
        for par in args.data_parallel:
            for b in args.data_batches:
                tag = _data_tag(b, par)
                if not (want(f"data_pipeline_{tag}_{s}") or want(f"data_headroom_{tag}_{s}")):
                    continue
                cfg = Config().override({"data.crop_height": h, "data.crop_width": w,
                                         "data.parallel_calls": par})
                rate, cpu_ms = pipeline_rate(samples, cfg, b, args.data_seconds)
                calls = "AUTOTUNE" if par < 1 else str(par)
                rows.append(row(f"data_pipeline_{tag}_{s}",
                                f"tf.data pipeline, 4 x 375x1242 PNG -> {s} crops, batch {b}, parallel_calls {calls}",
                                value=rate, unit="samples/s", note=f"{cpu_ms:.0f} CPU ms/sample"))
                if train_rate and want(f"data_headroom_{tag}_{s}"):
                    rows.append(row(f"data_headroom_{tag}_{s}", f"  pipeline {tag} / stage-1 consumption",
                                    value=rate / train_rate, unit="x"))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    if train_rate and want(f"data_consumption_{s}"):
        rows.append(row(f"data_consumption_{s}", "  stage-1 training consumption (batch 1)",
                        value=train_rate, unit="samples/s"))
    return rows


def opencv_rows(args, want):
    import cv2
    h, w = args.size[0]
    s = sid(args.size[0])
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur((rng.random((h, w + 8)) * 255).astype(np.uint8), (5, 5), 1.0)
    a, b = base[:, 4:4 + w].copy(), base[:, 1:1 + w].copy()
    rows = []
    if want(f"opencv_dis_{s}"):
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        rows.append(row(f"opencv_dis_{s}", f"OpenCV DIS-medium flow {s}",
                        ms=median_ms(lambda: dis.calc(a, b, None), args.repeats, warmup=1),
                        note=f"{cv2.getNumThreads()} threads"))
    if want(f"opencv_sgbm_{s}"):
        disp = max(16, min(128, (w - 1) // 16 * 16))  # 128, fewer for tiny smoke-run widths
        sgbm = cv2.StereoSGBM_create(0, disp, 5, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
        rows.append(row(f"opencv_sgbm_{s}", f"OpenCV StereoSGBM-3way {disp} disp {s}",
                        ms=median_ms(lambda: sgbm.compute(a, b), args.repeats, warmup=1)))
    return rows


def _sizes_arg(what, single=False):
    def parse(text):
        try:
            return parse_size(text, what) if single else parse_sizes(text, what)
        except ConfigError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    return parse


def _list_arg(cast=str, choices=None):
    def parse(text):
        items = [cast(x.strip()) for x in text.split(",") if x.strip()]
        bad = [x for x in items if choices is not None and x not in choices]
        if bad:
            raise argparse.ArgumentTypeError(f"{bad} not in {list(choices)}")
        return items
    return parse


def _fmt(x, spec):
    return "" if x is None else format(x, spec)


def table_cells(r):
    value = ("" if r["value"] is None else f"{r['value']:.2f}x" if r["unit"] == "x"
             else f"{r['value']:.4g} {r['unit']}")
    return (r["id"], r["label"], _fmt(r["ms"], ".1f"), _fmt(r["gflops"], ".0f"),
            _fmt(r["ceiling_ratio"], ".0%"), _fmt(r["peak_mb"], ".0f"), value, r["note"])


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--size", "--sizes", type=_sizes_arg("--size"), default=[(384, 1280)],
                   help="forward sizes HxW[,HxW...] (the first also for the OpenCV rows)")
    p.add_argument("--train-size", type=_sizes_arg("--train-size", single=True), default=(320, 896),
                   help="stage-1/2 step size and tf.data crop")
    p.add_argument("--small-train-size", type=_sizes_arg("--small-train-size"),
                   default=[(128, 384), (64, 192)], help="more stage-1 step sizes, comma-separated")
    p.add_argument("--stage2-size", type=_sizes_arg("--stage2-size"), default=[(128, 384), (320, 896)],
                   help="stage-2 step sizes (batch 4, whole and in micro-batches of 1)")
    p.add_argument("--correlations", type=_list_arg(choices=CORRELATIONS), default=["shifted", "extract_patches"],
                   help="cost volumes with forward rows of their own (fp32 and bf16), besides matmul "
                        f"and auto; of {','.join(CORRELATIONS)}")
    p.add_argument("--checkpoint", default="", help="a trained model for the forward and bf16 EPE rows")
    p.add_argument("--world", default="", help="synthetic world root for the bf16 EPE row")
    p.add_argument("--data-scenes", type=int, default=2, help="scenes (x21 frames) of the tf.data tree")
    p.add_argument("--data-batches", type=_list_arg(int), default=[1], help="tf.data batch sizes")
    p.add_argument("--data-parallel", type=_list_arg(int), default=[-1],
                   help="data.parallel_calls values (-1 = AUTOTUNE)")
    p.add_argument("--data-seconds", type=float, default=8.0, help="timing window per tf.data row")
    p.add_argument("--skip", default="", help=f"comma-separated groups to skip, of {','.join(GROUPS)}")
    p.add_argument("--only", default="", help="comma-separated row-id prefixes to run (see the ids above)")
    p.add_argument("--json", default="", metavar="OUT", help="also write the rows as JSON to OUT")
    p.add_argument("--peak-child", default="", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.peak_child:
        return peak_child(args.peak_child)
    want = Selection(args.only, args.skip)
    args.skip_set = want.skip
    unknown = want.skip - set(GROUPS)
    if unknown:
        p.error(f"--skip: unknown groups {sorted(unknown)}; of {','.join(GROUPS)}")

    meta = {"device": device_description(), "cpu_flags": cpu_flags(), "tf_version": tf.__version__,
            "date": time.strftime("%Y-%m-%d %H:%M"), "argv": sys.argv[1:]}
    print(f"device: {meta['device']}; CPU flags: {' '.join(meta['cpu_flags']) or '-'}; "
          f"TF {meta['tf_version']}; {meta['date']}", flush=True)
    rows = []

    def add(new):
        for r in new:  # printed as measured, so an interrupted run still reports
            print("  " + " | ".join(c for c in table_cells(r) if c), flush=True)
        rows.extend(new)

    def write_json():
        if not args.json:
            return
        out = dict(meta)
        out["peak_mb_method"] = PEAK_METHOD.get(meta.get("peak_mb_method"))
        out["rows"] = rows
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(out, f, indent=1, allow_nan=False)

    try:
        lone = [f"lone_{k}_{t}" for k in ("conv", "matmul") for t in ("fp32", "bf16")]
        if want.group("ceilings", lone):
            add(lone_rows(args, want))
        if want.group("forward", forward_ids(args)):
            add(forward_rows(args, want))
        if want.group("bf16_epe", ["bf16_flow_change", "bf16_epe_change"]):
            add(bf16_epe_rows(args, want))
        train_rate = None
        if want.group("stage1", stage1_ids(args)):
            r, train_rate = stage1_rows(args, want, stage1_sizes(args), meta)
            add(r)
        if want.group("stage2", stage2_ids(args)):
            add(stage2_rows(args, want))
        if want.group("data", data_ids(args)):
            add(data_rows(args, want, train_rate))
        if want.group("opencv", [f"opencv_{k}_{sid(args.size[0])}" for k in ("dis", "sgbm")]):
            add(opencv_rows(args, want))
    finally:
        write_json()
    print_table(["id", "what", "ms (median)", "GFLOP/s", "of fp32 conv ceiling", "peak MB", "value", "note"],
                [table_cells(r) for r in rows])
    if meta.get("peak_mb_method"):
        print(f"peak MB: {PEAK_METHOD[meta['peak_mb_method']]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
