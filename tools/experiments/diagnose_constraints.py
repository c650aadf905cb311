#!/usr/bin/env python
"""Where the geometric constraints pull a stage-1 teacher: gradients, masks, residuals, losses.

    python -m tools.experiments.diagnose_constraints --checkpoint runs/x/teacher --world runs/x/world \
        [--samples 4] [--json OUT]

For the first few 4-view samples of a synthetic world (``correspondences/*.npz``: image_1..4,
flow_I_J, valid_I_J; a world rendered with ``correspondences = none`` has its samples re-rendered
in memory from world.json and checked against its PNG frames) the 12 maps are evaluated at three
points - the checkpoint's full-resolution outputs ("teacher"), zero flow ("zero") and the world's
exact maps ("exact") - and under three mask sources - the teacher's confidence maps ("teacher"),
the confidence maps of the evaluated flows themselves, as training computes them ("own"), and the
confidence maps of the exact maps times exact visibility valid_I_J times "one surface" ("exact":
the bilinear footprint where a constraint samples a map at p + w_a->b does not straddle a depth
edge, see :func:`one_surface`; the losses under fb x visibility alone are reported too). Reported:

1. gradient norms w.r.t. the 12 flows (tf.Variables) of w_p L_p, w_q L_q and w_t L_t (weights 1,
   0.1, 0.2), L_q/L_t with reduction "sum" and "mean", overall and per pair kind, and the cosine
   between each term's descent direction (-gradient) and the direction to the exact maps
   (w_exact - w) on valid pixels (undefined, null, at the exact maps);
2. the share of confident pixels of the teacher per pair kind against the exact-visibility share;
3. |residual| percentiles (50/90/99, every u and v component on the masked pixels, pooled over the
   samples) and the mean psi of the L_q and L_t residuals (Eq. 10-11 / 13-16, recomputed here as
   losses/geometric.py defines them) on the teacher's and the exact maps, under the teacher's masks;
4. L_p, L_q, L_t (sum and mean) at the three points.

Aggregates are means over the samples of the per-sample values (ratios: per sample, then averaged);
residual percentiles pool the pixels of all samples. Everything runs in float32 on the CPU.
"""
from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from flow2stereo_tf.demo.records import write_record  # noqa: E402
from flow2stereo_tf.errors import Flow2StereoError  # noqa: E402
from tools.lab.constraints.diagnosis import diagnose  # noqa: E402
from tools.lab.constraints.gradients import MASK_SOURCES, POINTS, TERMS  # noqa: E402
from tools.lab.constraints.residuals import KINDS  # noqa: E402


def _f(x, fmt="{:8.3f}"):
    return " " * (len(fmt.format(0.0))) if x is None else fmt.format(x)


def format_report(r) -> str:
    lp_masks = "on" if r["settings"]["photometric_masks"] else "off"
    lines = [f"checkpoint {r['checkpoint']} (step {r['checkpoint_step']}), {len(r['samples'])} samples "
             f"({r['sample_source']}) at {r['image_size']}, L_p masks {lp_masks}",
             "gradient norms w.r.t. the 12 flows (weights 1, 0.1, 0.2); "
             "cos = cos(-grad, w_exact - w) on valid px",
             f"{'point':8s} {'masks':8s} {'|gLp|':>9s} {'q/p sum':>8s} {'q/p mean':>8s} {'t/p sum':>8s} "
             f"{'t/p mean':>8s} {'cos Lp':>8s} {'cos Lq':>8s} {'cos Lt':>8s}"]
    sources = r["settings"]["mask_sources"]
    for point in POINTS:
        for source in sources:
            g = r["gradients"][point][source]
            t, ra = g["terms"], g["ratio_to_photometric"]
            lines.append(f"{point:8s} {source:8s} {t['photometric']['norm']['overall']:9.3g} "
                         + " ".join(_f(ra[k]["overall"]) for k in TERMS[1:]) + " "
                         + " ".join(_f(t[k]["cos_to_exact"]["overall"])
                                    for k in ("photometric", "quadrilateral_sum", "triangle_sum")))
    main = "own" if "own" in sources else sources[0]
    lines.append(f"per kind at the teacher, {main} masks (ratio q/p sum, t/p sum; cos Lp, Lq, Lt):")
    g = r["gradients"]["teacher"][main]
    for kind in KINDS:
        lines.append(f"  {kind:7s} " + " ".join(_f(g["ratio_to_photometric"][k][kind])
                                              for k in ("quadrilateral_sum", "triangle_sum")) + " "
                     + " ".join(_f(g["terms"][k]["cos_to_exact"][kind])
                                for k in ("photometric", "quadrilateral_sum", "triangle_sum")))
    lines.append("confident share (teacher fb masks) vs exact visibility, per kind:")
    for kind, s in r["confident_share"].items():
        lines.append(f"  {kind:7s} teacher {s['teacher_confident']:.3f}  visible {s['exact_visible']:.3f}  "
                     f"exact-maps fb {s['exact_maps_confident']:.3f}  P(visible|conf) "
                     f"{_f(s['visible_given_teacher_confident'], '{:.3f}')}")
    lines.append("|residual| under the teacher's masks: p50 / p90 / p99 px, mean psi")
    for key in ("teacher_flows", "exact_flows", "exact_flows_exact_masks"):
        for fam in ("quadrilateral", "triangle"):
            s = r["residuals"][key][fam]
            if s.get("components"):
                lines.append(f"  {key:24s} {fam:13s} {s['p50']:7.3f} {s['p90']:7.3f} {s['p99']:7.3f}"
                             f"  psi {s['mean_psi']:.3f}")
    lines.append(f"losses ({main} masks; floors L_q {r['floors']['quadrilateral_sum']:.4f}, "
                 f"L_t {r['floors']['triangle_sum']:.4f} with sum):")
    for point in POINTS:
        v = r["losses"][point][main]
        lines.append(f"  {point:8s} L_p {v['photometric']:.4f}  L_q {v['quadrilateral_sum']:.4f} / "
                     f"{v['quadrilateral_mean']:.4f}  L_t {v['triangle_sum']:.4f} / {v['triangle_mean']:.4f}"
                     f"  total {v['total_sum']:.4f} / {v['total_mean']:.4f}  (sum / mean)")
    v = r["exact_maps_fb_visible_losses"]
    lines.append(f"  exact maps under fb x visibility only (depth-edge sampling kept): L_q "
                 f"{v['quadrilateral_sum']:.4f}  L_t {v['triangle_sum']:.4f}; one-surface share of the "
                 f"first legs {r['one_surface_share_of_first_legs']:.3f}")
    return "\n".join(lines)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="run folder, model folder or checkpoint prefix")
    p.add_argument("--world", required=True, help="synthetic world folder (world.json)")
    p.add_argument("--samples", type=int, default=4)
    p.add_argument("--json", default=None, help="write the full report here")
    p.add_argument("--mask-sources", default=",".join(MASK_SOURCES),
                   help="comma-separated subset of teacher,own,exact (default all)")
    p.add_argument("--photometric-masks", choices=("phase", "on", "off"), default="phase",
                   help="masks in L_p: as training at the checkpoint's step (default), always, never")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.samples < 1:
        print("error: --samples must be >= 1", file=sys.stderr)
        return 2
    try:
        report = diagnose(args.checkpoint, args.world, args.samples, args.photometric_masks,
                          [m.strip() for m in args.mask_sources.split(",") if m.strip()])
    except (Flow2StereoError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_report(report))
    if args.json:
        write_record(args.json, report, argv, allow_nan=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
