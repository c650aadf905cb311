"""The benchmark's ceilings, forward and bf16-EPE groups."""
from __future__ import annotations

import shutil
import tempfile

import numpy as np
import tensorflow as tf

from flow2stereo_tf.data.datasets import eval_samples
from flow2stereo_tf.data.synthetic import render_world
from flow2stereo_tf.evaluation.metrics import flow_metrics
from flow2stereo_tf.hardware import resolve_precision
from flow2stereo_tf.networks.layers import resolve_correlation
from flow2stereo_tf.serving.predict import predict_flow
from tools.lab.bench.flops import (
    ceiling_conv_fns,
    conv_ceiling_gflops,
    matmul_ceiling_gflops,
    pwc_flops,
)
from tools.lab.bench.rows import row, sid
from tools.lab.bench.steps import bench_model
from tools.lab.bench.timing import interleaved_ms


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


def forward_plan(args, want) -> "dict[tuple, bool]":
    """{(variant, size): True} for each forward the selected rows need."""
    needed = {}
    for size in args.size:
        for v in forward_variants(args.correlations):
            if want(f"forward_{v}_{sid(size)}"):
                needed[(v, size)] = True
            if v != "fp32" and want(f"speedup_{v}_{sid(size)}"):
                needed[(v, size)] = needed[("fp32", size)] = True
    return needed


def forward_rows(args, want):
    """Forward variants and the fp32 conv ceiling, timed in interleaved rounds.

    Interleaving makes a slow spell of this (possibly shared) machine hit every
    variant and the ceiling alike, so "% of the conv ceiling" compares figures
    from the same seconds.  Sizes are interleaved too.
    """
    variants = forward_variants(args.correlations)
    needed = forward_plan(args, want)
    fns = {}
    models = {}
    for size in args.size:
        h, w = size
        a = tf.random.uniform([1, h, w, 3], seed=1)
        b = tf.random.uniform([1, h, w, 3], seed=2)
        for v, (_, corr, policy, xla) in variants.items():
            if (v, size) in needed:
                if v not in models:
                    models[v] = bench_model(args.checkpoint, corr, policy)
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

    root = args.world
    tmp = None
    if not root:
        tmp = tempfile.mkdtemp(prefix="bench_world_")
        root = tmp
        render_world(root, scenes=2, size=(128, 384), seed=5, correspondences="none")
    try:
        fp32 = bench_model(args.checkpoint, "matmul", "float32")
        bf16 = bench_model(args.checkpoint, "matmul", "mixed_bfloat16")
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
