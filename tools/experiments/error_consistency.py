#!/usr/bin/env python
"""How much of a teacher's error the geometric constraints can see.

    python -m tools.experiments.error_consistency --checkpoint runs/x/teacher [--checkpoint ...] \
        --world runs/x/world [--samples 8] [--json OUT]

L_q and L_t (Eq. 10-11, 13-16) penalise a signed sum of maps, r = sum_k s_k w_k (the sampled legs
w_b->d(p + w_a->b), w_c->d(p + w_a->c) included).  The world's exact maps satisfy every
constraint on pixels where all maps of a square corner are visible and the sampled legs do not
straddle a depth edge, so there the teacher's residual is r_T - r_E = sum_k s_k e_k with the leg
errors e_k = w_k(teacher) - w_k(exact) (a sampled leg sampled at its own first leg's position).
An error the maps share consistently - the same wrong motion in the left and the right flow -
cancels in r and no weight on L_q or L_t can correct it.  Reported per family (quadrilateral,
triangle via the stereo leg, triangle via the flow leg), pooled over corners, components, samples:

    rho = RMS(sum_k s_k e_k) / sqrt(sum_k RMS(e_k)^2)

1 for independent leg errors, 0 when they cancel exactly, above 1 when they reinforce; with the
RMS of the residual error, of each leg's error, of the exact maps' own residual (a check, near 0)
the flow legs' mean end-point error on the same pixels and on all pixels where they are visible,
and the share of the flow legs' summed error that lies on the term's pixels at all.  Pixels: the loss's confidence mask
(the teacher's forward-backward maps, as training uses them) times the exact visibility of the
corner's three first-order maps times the one-surface mask of its two first legs.
"""
from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from flow2stereo_tf.demo.records import write_record  # noqa: E402
from flow2stereo_tf.errors import Flow2StereoError  # noqa: E402
from tools.lab.constraints.consistency import run  # noqa: E402


def format_report(r) -> str:
    lines = [f"checkpoint {r['checkpoint']} (step {r['checkpoint_step']}), {len(r['samples'])} samples "
             f"at {r['image_size']}",
             f"{'family':22s} {'pixels':>8s} {'rho':>6s} {'RMS r_err':>9s} {'RMS indep':>9s} "
             f"{'RMS r_exact':>11s} {'flow EPE':>8s} {'EPE vis':>8s} {'err share':>9s}"]
    for family, s in r["families"].items():
        if not s.get("pixels"):
            lines.append(f"{family:22s} {0:8d}")
            continue
        lines.append(f"{family:22s} {s['pixels']:8d} {s['rho']:6.3f} {s['rms_residual_error']:9.3f} "
                     f"{s['rms_legs_error_independent']:9.3f} {s['rms_exact_residual']:11.3f} "
                     f"{s['flow_leg_epe']:8.3f} {s['flow_leg_epe_visible']:8.3f} "
                     f"{s['flow_error_share_in_mask']:9.3f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, action="append",
                   help="run folder, model folder or checkpoint prefix (repeat for several)")
    p.add_argument("--world", required=True, help="synthetic world folder (world.json)")
    p.add_argument("--samples", type=int, default=8)
    p.add_argument("--json", default=None, help='write {"reports": [one per checkpoint]} here')
    args = p.parse_args(argv)
    if args.samples < 1:
        print("error: --samples must be >= 1", file=sys.stderr)
        return 2
    reports = []
    for checkpoint in args.checkpoint:
        try:
            reports.append(run(checkpoint, args.world, args.samples))
        except (Flow2StereoError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(format_report(reports[-1]))
    if args.json:
        write_record(args.json, {"reports": reports}, argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
