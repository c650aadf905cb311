"""The benchmark suite: one table, every figure measured in this one run.

    python -m tools.bench [--quick] [--repeats 5] [--size 384x1280[,HxW...]] [--train-size 320x896]
                          [--train-rounds 1] [--small-train-size 128x384,64x192]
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
                at the first --size, as a reference point;
* ``users``     ``predict_frame_{fp32,auto}_S``: one frame of ``flow2stereo predict`` on a
                stereo sequence at each --user-size, files included; ``targets_sample_S``:
                one sample of ``flow2stereo generate-targets`` (``tools/lab/bench/users.py``).

Where bf16 is emulated (no AMX or AVX512_BF16 and no GPU) the bf16 rows are skipped, and the
record says so; ``--with-emulated`` runs them.  Each row is printed as soon as it is measured.

Rounds: the forward rows ``--repeats`` (default 3) interleaved rounds after 2 warm-up rounds;
the stage-1 steps at --train-size ``--train-rounds`` (default 1: each variant timed once after
its warm-up call; a 320x896 step takes 23 s on a 2-core AVX2 CPU), at the other sizes half of
--repeats, at least 2.  Peak memory (a subprocess per step on a CPU, run beside the untimed
warm-up calls, paused while rounds are timed) at --train-size only unless ``--peak-sizes``.
The run starts by printing its estimated duration on the 2-core AVX2 EPYC
(``experiments.bench.estimate``, from that machine's record); the JSON keeps the plan, the
estimate and ``duration_s``.  Traces and first calls, not repeats, are most of a run there
(about 32 s per 12-pair step variant and size, 15 of them): the default run with ``--skip
bf16_epe,stage2,data,opencv`` is estimated at 15.7 min (the 2026-12-23 run of that command with
5 repeats, 2 rounds everywhere and every peak took 25.3 min); ``--quick`` (2.2 min there) runs
the fp32, XLA and auto forwards at 384x1280 with 2 rounds and the plain stage-1 step and its
ceiling at 128x384 and 64x192 (2 rounds, no peak memory).

``--json OUT`` writes every printed row ({id, label, ms, gflops, ceiling_ratio, peak_mb,
value, unit, note}; null where a row has no such number) with the device, CPU flags and TF
version.  It runs unchanged on a GPU and reports the device.  Speed is never asserted in
tests; record results in docs/performance.md.
"""
from __future__ import annotations

import argparse
import os
import time

START = time.perf_counter()  # the record's duration_s counts from here, imports included
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import tensorflow as tf  # noqa: E402

from flow2stereo_tf import hardware  # noqa: E402
from flow2stereo_tf.atomic import write_json  # noqa: E402
from tools.lab.bench.data import data_ids, data_rows  # noqa: E402
from tools.lab.bench.estimate import describe, estimate_s  # noqa: E402
from tools.lab.bench.forward import (  # noqa: E402
    bf16_epe_rows,
    forward_ids,
    forward_rows,
    lone_rows,
)
from tools.lab.bench.memory import PEAK_METHOD, peak_child  # noqa: E402
from tools.lab.bench.opencv import opencv_rows  # noqa: E402
from tools.lab.bench.rows import (  # noqa: E402
    GROUPS,
    Selection,
    print_meta,
    print_table,
    run_meta,
    sid,
    table_cells,
)
from tools.lab.bench.stage1 import (  # noqa: E402
    stage1_ids,
    stage1_rounds,
    stage1_rows,
    stage1_sizes,
)
from tools.lab.bench.stage2 import stage2_ids, stage2_rows  # noqa: E402
from tools.lab.bench.users import users_ids, users_rows  # noqa: E402
from tools.lab.options import list_arg, sizes_arg  # noqa: E402

CORRELATIONS = ("auto", "matmul", "shifted", "extract_patches")
# --quick: these values replace the options' (the headline rows, in about 3 min on AVX2).
QUICK = {"repeats": 2, "correlations": [], "train_size": (128, 384), "train_rounds": 2,
         "small_train_size": [(64, 192)], "only": "conv_ceiling,forward_fp32,forward_xla,forward_auto,"
         "speedup,stage1_step_fp32,stage1_ceiling", "skip": "peak_mb,bf16_epe,stage2,data,opencv,users"}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="the headline rows only, fewer rounds "
                   f"(about 3 min on a 2-core AVX2 CPU): {QUICK}")
    p.add_argument("--repeats", type=int, default=3,
                   help="interleaved rounds of the forward rows (and the medians of the lone rows "
                   "and of the users group's predict rows)")
    p.add_argument("--size", "--sizes", type=sizes_arg("--size"), default=[(384, 1280)],
                   help="forward sizes HxW[,HxW...] (the first also for the OpenCV rows)")
    p.add_argument("--train-size", type=sizes_arg("--train-size", single=True), default=(320, 896),
                   help="stage-1/2 step size and tf.data crop")
    p.add_argument("--peak-sizes", type=lambda t: "all" if t == "all" else sizes_arg("--peak-sizes")(t),
                   default=None, help="stage-1 sizes whose step rows carry peak MB (default "
                   "--train-size; all: every size); one subprocess per step each")
    p.add_argument("--train-rounds", type=int, default=1,
                   help="timed rounds of the stage-1 steps at --train-size (after a warm-up call)")
    p.add_argument("--small-train-size", type=sizes_arg("--small-train-size"),
                   default=[(128, 384), (64, 192)], help="more stage-1 step sizes, comma-separated")
    p.add_argument("--stage2-size", type=sizes_arg("--stage2-size"), default=[(128, 384), (320, 896)],
                   help="stage-2 step sizes (batch 4, whole and in micro-batches of 1)")
    p.add_argument("--correlations", type=list_arg(choices=CORRELATIONS), default=["shifted", "extract_patches"],
                   help="cost volumes with forward rows of their own (fp32 and bf16), besides matmul "
                        f"and auto; of {','.join(CORRELATIONS)}")
    p.add_argument("--user-size", type=sizes_arg("--user-size"), default=[(375, 1242), (720, 1280)],
                   help="frame sizes of the users rows (predict per frame, generate-targets per sample)")
    p.add_argument("--checkpoint", default="", help="a trained model for the forward and bf16 EPE rows")
    p.add_argument("--world", default="", help="synthetic world root for the bf16 EPE row")
    p.add_argument("--data-scenes", type=int, default=2, help="scenes (x21 frames) of the tf.data tree")
    p.add_argument("--data-batches", type=list_arg(int), default=[1], help="tf.data batch sizes")
    p.add_argument("--data-parallel", type=list_arg(int), default=[-1],
                   help="data.parallel_calls values (-1 = AUTOTUNE)")
    p.add_argument("--data-seconds", type=float, default=8.0, help="timing window per tf.data row")
    p.add_argument("--skip", default="", help=f"comma-separated groups to skip, of {','.join(GROUPS)}")
    p.add_argument("--only", default="", help="comma-separated row-id prefixes to run (see the ids above)")
    p.add_argument("--json", default="", metavar="OUT", help="also write the rows as JSON to OUT")
    p.add_argument("--with-emulated", action="store_true",
                   help="also run the bf16 rows where bf16 is emulated (no AMX / AVX512_BF16, "
                        "no GPU): skipped by default, each takes minutes there")
    p.add_argument("--peak-child", default="", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.peak_child:
        return peak_child(args.peak_child)
    if args.quick:
        vars(args).update(QUICK)
    if args.repeats < 1 or args.train_rounds < 1:
        p.error("--repeats and --train-rounds must be at least 1")
    native = hardware.has_native_bf16() or bool(tf.config.list_physical_devices("GPU"))
    want = Selection(args.only, args.skip, with_emulated=args.with_emulated or native)
    args.skip_set = want.skip
    unknown = want.skip - set(GROUPS)
    if unknown:
        p.error(f"--skip: unknown groups {sorted(unknown)}; of {','.join(GROUPS)}")

    meta = run_meta()
    if not want.with_emulated:
        meta["skipped"] = ("the bf16 rows: bf16 is emulated on this CPU (no amx_bf16 or "
                           "avx512_bf16); --with-emulated runs them")
        print(f"skipped: {meta['skipped']}", flush=True)
    print_meta(meta)
    gpu = bool(tf.config.list_physical_devices("GPU"))
    estimate = estimate_s(args, want, on_cpu=not gpu)
    meta["plan"] = {"forward_rounds": args.repeats, "stage1_rounds": {
        sid(s): stage1_rounds(args, s) for s in stage1_sizes(args)}, "estimate_s": round(estimate["total"]),
        "estimate_basis": describe(estimate)}
    print(f"plan: forward {args.repeats} rounds; stage-1 rounds "
          + ", ".join(f"{k} {v}" for k, v in meta["plan"]["stage1_rounds"].items())
          + f"; {describe(estimate)}", flush=True)
    rows = []

    def add(new):
        for r in new:  # printed as measured, so an interrupted run still reports
            print("  " + " | ".join(c for c in table_cells(r) if c), flush=True)
        rows.extend(new)

    def write_rows():
        if not args.json:
            return
        out = dict(meta)
        out["peak_mb_method"] = PEAK_METHOD.get(meta.get("peak_mb_method"))
        out["duration_s"] = round(time.perf_counter() - START)
        out["rows"] = rows
        write_json(args.json, out)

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
        if want.group("users", users_ids(args)):
            add(users_rows(args, want))
    finally:
        write_rows()
    print_table(["id", "what", "ms (median)", "GFLOP/s", "of fp32 conv ceiling", "peak MB", "value", "note"],
                [table_cells(r) for r in rows])
    if meta.get("peak_mb_method"):
        print(f"peak MB: {PEAK_METHOD[meta['peak_mb_method']]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
