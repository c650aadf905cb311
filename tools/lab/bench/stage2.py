"""The benchmark's stage-2 group: the student step at batch 4, whole and in micro-batches."""
from __future__ import annotations

from tools.lab.bench.flops import pwc_flops
from tools.lab.bench.memory import run_peak_child
from tools.lab.bench.rows import row, sid
from tools.lab.bench.steps import stage2_setup, stage2_step, training_optimizer
from tools.lab.bench.timing import interleaved_ms

STAGE2_MICRO = {"stage2_step_fp32": 0, "stage2_step_micro1_fp32": 1}


def stage2_ids(args):
    return [f"{k}_{sid(s)}" for s in args.stage2_size for k in STAGE2_MICRO]


def stage2_rows(args, want):
    rows = []
    for size in args.stage2_size:
        s = sid(size)
        ids = [k for k in STAGE2_MICRO if want(f"{k}_{s}")]
        if not ids:
            continue
        task, model, batch, (ph, pw) = stage2_setup(args.checkpoint, size)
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
