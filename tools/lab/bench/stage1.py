"""The benchmark's stage-1 group: the training step at each size, its variants and peak memory."""
from __future__ import annotations

import tensorflow as tf

from flow2stereo_tf.hardware import cpu_flags, native_dilation_supported, resolve_census_kernel
from tools.lab.bench.flops import ceiling_conv_fns, pwc_flops, shared_pyramid_flop_bound
from tools.lab.bench.memory import PeakChildren, memory_device, tf_peak_mb
from tools.lab.bench.rows import row, sid
from tools.lab.bench.steps import (
    LOWMEM,
    autodiff_census_step,
    bench_model,
    stage1_setup,
    stage1_step,
    training_optimizer,
)
from tools.lab.bench.timing import force, interleaved_ms


def stage1_ids(args):
    return [f"{k}_{sid(s)}" for s in stage1_sizes(args)
            for k in ("stage1_step_fp32", "stage1_separate_fp32", "stage1_speedup",
                      "stage1_lowmem_fp32", "stage1_lowmem_cost", "stage1_dilation_speedup",
                      "stage1_census_speedup", "stage1_ceiling_fp32", "stage1_step_bf16",
                      "stage1_bf16_speedup")]


def stage1_sizes(args):
    return list(dict.fromkeys([tuple(args.train_size)] + [tuple(s) for s in args.small_train_size]))


def stage1_plan(want, size) -> "dict[str, bool]":
    """Which step variants a size runs: shared, separate, lowmem, s2b, census, bf16."""
    s = sid(size)
    lowmem = want(f"stage1_lowmem_fp32_{s}") or want(f"stage1_lowmem_cost_{s}")
    s2b = want(f"stage1_dilation_speedup_{s}")
    census = want(f"stage1_census_speedup_{s}")
    bf16 = want(f"stage1_step_bf16_{s}") or want(f"stage1_bf16_speedup_{s}")
    return {"shared": want(f"stage1_step_fp32_{s}") or want(f"stage1_speedup_{s}") or lowmem
            or s2b or census or bf16,
            "separate": want(f"stage1_separate_fp32_{s}") or want(f"stage1_speedup_{s}"),
            "lowmem": lowmem, "s2b": s2b, "census": census, "bf16": bf16}


def stage1_rounds(args, size) -> int:
    """Timed rounds of a size's steps (after one warm-up call each): ``--train-rounds`` at
    --train-size (default 1: each variant once), else half of --repeats, at least 2."""
    if tuple(size) == tuple(args.train_size):
        return args.train_rounds
    return max(2, args.repeats // 2)


PEAK_VARIANTS = ("shared", "separate", "lowmem")  # not the SpaceToBatch copy: timing only


def peak_sizes(args):
    """The sizes whose step rows carry peak_mb: ``--peak-sizes`` (default --train-size;
    "all": every stage-1 size), none with ``--skip peak_mb``."""
    if "peak_mb" in args.skip_set:
        return []
    chosen = getattr(args, "peak_sizes", None)
    return stage1_sizes(args) if chosen == "all" else [tuple(s) for s in (chosen or [args.train_size])]


def warm_up(fns):
    """The functions of ``fns`` whose first call (trace, first run: untimed) succeeds."""
    live = {}
    for name, fn in fns.items():
        try:
            force(fn())
            live[name] = fn
        except Exception:  # e.g. XLA unsupported on this device; its row is left out
            pass
    return live


def stage1_rows(args, want, sizes, meta):
    rows, rate = [], None
    children = None
    measured = set(peak_sizes(args))
    if measured:
        meta["peak_mb_method"] = "tf" if memory_device().startswith("GPU") else "rss"
    if meta.get("peak_mb_method") == "rss":
        # TF's CPU allocator keeps no peak: one fresh subprocess per step, run beside this
        # process's untimed warm-up calls and paused while it times.
        children = PeakChildren([f"{k}:{sid(size)}" for size in sizes if size in measured
                                 for k in PEAK_VARIANTS if stage1_plan(want, size)[k]])
    for size in sizes:
        h, w = size
        s = sid(size)
        run = stage1_plan(want, size)
        if not any(run.values()):
            continue
        model, images = stage1_setup(args.checkpoint, size)
        opt = training_optimizer()
        steps = {k: stage1_step(model, images, k == "shared", opt) for k, on in run.items()
                 if on and k in ("shared", "separate")}
        if run["s2b"]:
            # The same step with the context network's dilated convs as SpaceToBatch + Conv2D
            # (the form before native dilation, and the ONNX export's).
            s2b_model = bench_model("")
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
            bf16_model = bench_model("", policy="mixed_bfloat16")
            bf16_model.set_weights(model.get_weights())
            steps["bf16"] = stage1_step(bf16_model, images, True, training_optimizer())
        if run["lowmem"]:
            low_model = bench_model("", recompute=LOWMEM["recompute"])
            low_model.set_weights(model.get_weights())
            steps["lowmem"] = stage1_step(low_model, images, True, training_optimizer(),
                                          loss_recompute=LOWMEM["loss_recompute"])
        # The in-run conv ceiling, interleaved with the steps (the fastest lone conv), so
        # "of the conv ceiling" compares like with like on a shared machine.
        convs = ceiling_conv_fns(tf.float32)
        timed = {**steps, **{("ceiling", k): fn for k, (fn, _) in convs.items()}}
        live = warm_up(timed)
        peaks = {}
        if children is not None:
            if size in measured:
                peaks = {k: children.result(f"{k}:{s}") for k in PEAK_VARIANTS if k in steps}
            children.pause()
        try:
            times = interleaved_ms(live, stage1_rounds(args, size), warmup=0,
                                   rewarm={("ceiling", k) for k in convs})
        finally:
            if children is not None:
                children.resume()
        rates = [flops / (times.pop(("ceiling", k), float("nan")) * 1e-3) / 1e9
                 for k, (_, flops) in convs.items()]
        ceiling = max((r for r in rates if r == r), default=None)
        if meta.get("peak_mb_method") == "tf" and size in measured:
            peaks = {k: tf_peak_mb(steps[k]) for k in PEAK_VARIANTS if k in steps}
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
                            f"  census speed-up {s}: the step's census kernel vs autodiff of TF ops",
                            value=times["census_autodiff"] / shared, unit="x",
                            note=f"census_kernel auto -> {resolve_census_kernel('auto')}"))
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
