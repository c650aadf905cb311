"""Where the stage-1 training step's time goes: forward, backward, loss, Adam, and per layer.

    python -m tools.experiments.step_breakdown [--sizes 64x192,128x384] [--repeats 5]
                                   [--freeze context_network,estimator_level_2,dilated_conv5]
                                   [--json OUT.json]

A profiler's op times overlap (two inter-op threads, oneDNN's own pool) and once blamed 3 % of
the 128x384 step on one dilated conv's filter gradient whose removal saved 1 %.  This tool
measures by subtraction instead, every variant of a size timed in the same interleaved rounds
(``tools.lab.bench.timing.interleaved_ms``) with the fp32 conv ceiling:

* ``breakdown_step_S``      the real stage-1 step (``tools.lab.bench.steps.stage1_step``: 12 pairs with the
                            shared pyramid, L_p + L_q + L_t with masks, Adam);
* ``breakdown_step_tf1_order_S``  the same step with L_p in the TF1 order (RGB warped) and
                            ``keras.optimizers.Adam``, as before the library's grey-level warp
                            and fused Adam; ``value`` = its time over the step's;
                            ``breakdown_step_census_tf_S`` with ``[loss] census_kernel = tf``;
* ``breakdown_forward_S``   the 12-pair forward alone (no tape);
* ``breakdown_backward_S``  forward + backward of a trivial loss (mean of the flows), minus
                            the forward: the network's backward (GFLOP/s at 2x the forward's);
* ``breakdown_adam_S``      the trivial-loss step minus its gradients: the optimizer update
                            (training's ``FusedAdam``); ``breakdown_adam_keras_S`` the same
                            with ``keras.optimizers.Adam`` (not part of the step);
* ``breakdown_loss_S``      the real step minus the trivial-loss step: the loss's forward and
                            backward (confidence masks, census L_p, L_q, L_t, the warps);
* ``breakdown_loss_{photometric,geometric,masks}_S``  the loss alone on fixed random flows
                            (its own interleaved rounds): L_p with the masks, L_q + L_t with
                            the masks, the forward-backward check; ``..._census_tf_S`` that L_p
                            with ``[loss] census_kernel = tf``; and
                            ``breakdown_loss_photometric_rgb_warp_S``, L_p computed in the TF1
                            order (RGB images warped, then their grey levels), which the
                            library's grey-level warp replaced;
* ``breakdown_frozen_NAME_S``  for each ``--freeze`` name (every layer of the model so named:
                            ``conv1`` is in each estimator): the real step with those weights
                            frozen, so TF computes no filter or bias gradient for them;
                            ``value`` = the time saved as a fraction of the step (the most a
                            faster filter gradient could gain).

``value`` on a part is its share of the step.  Parts by subtraction carry the noise of two
timings; compare them within one run.  Same JSON schema as ``tools/bench.py --json``.
"""
from __future__ import annotations

import argparse
import os

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from flow2stereo_tf.atomic import write_json  # noqa: E402
from tools.lab.bench.breakdown import cells, size_rows  # noqa: E402
from tools.lab.bench.rows import print_meta, print_table, run_meta  # noqa: E402
from tools.lab.options import sizes_arg  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=sizes_arg("--sizes"), default=[(64, 192), (128, 384)])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--freeze", default="", help="comma-separated layer names to freeze, one row each")
    p.add_argument("--json", default="", metavar="OUT")
    args = p.parse_args(argv)
    meta = run_meta(argv)
    print_meta(meta)
    rows = []
    for size in args.sizes:
        rows.extend(size_rows(size, args.repeats, [n for n in args.freeze.split(",") if n]))
    if args.json:
        write_json(args.json, {**meta, "rows": rows})
    print_table(["id", "what", "ms (median)", "GFLOP/s", "of fp32 conv ceiling", "peak MB", "share", "note"],
                [cells(r) for r in rows])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
