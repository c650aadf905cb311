"""Which out-of-frame distances stage 2's patch poses, for several crop and patch geometries.

    python -m tools.experiments.patch_geometry --world W --targets NAME=DIR [--targets ...]
        [--geometry 64x192:45x136 --geometry 75x266:45x136 ...] [--draws 5] [--json docs/runs/...]

The student sees a random ``patch`` of a random ``crop`` of each training frame; its confident
targets whose match leaves the patch are the occlusions it hallucinates.  For each target folder
(a teacher's, or ``tools.lab.oracle_targets``' exact maps) and each CROPxPATCH geometry, the
record holds the share of those pixels among the patch's confident ones and their split by how far
the match lands outside (``tools.lab.occlusion_breakdown.patch_bins``, the bins of the evaluated
out-of-frame pixels): whether another geometry would pose the large outward motions the
evaluation asks for.  No training; numpy only.
"""
from __future__ import annotations

import argparse

from flow2stereo_tf.data.kitti import find_multiview_samples
from flow2stereo_tf.demo.records import write_record
from flow2stereo_tf.training.stage2.targets import read_targets, sample_size, targets_path
from tools.lab.occlusion_breakdown import patch_bins
from tools.lab.options import named_path

DEFAULT_GEOMETRIES = ("64x192:45x136", "64x192:32x96", "64x192:45x68", "75x266:45x136",
                      "75x266:53x188")


def _size(text: str):
    h, sep, w = text.partition("x")
    if not sep or not h.isdigit() or not w.isdigit():
        raise argparse.ArgumentTypeError(f"a size is HxW, got {text!r}")
    return int(h), int(w)


def geometry(text: str):
    """'CROPxCROP:PATCHxPATCH' -> ((ch, cw), (ph, pw)); the patch must fit the crop."""
    crop, sep, patch = text.partition(":")
    if not sep:
        raise argparse.ArgumentTypeError(f"--geometry is CROP:PATCH (e.g. 64x192:45x136), got {text!r}")
    (ch, cw), (ph, pw) = _size(crop), _size(patch)
    if ph > ch or pw > cw:
        raise argparse.ArgumentTypeError(f"--geometry {text}: the patch is larger than the crop")
    return (ch, cw), (ph, pw)


def left_flow_targets(samples, targets_dir):
    """(flow [H, W, 2], confident [H, W] bool) of pair (1, 3), left t -> left t+1, per sample."""
    for sample in samples:
        flows, masks = read_targets(targets_path(targets_dir, sample.name))
        yield flows[(1, 3)], masks[(1, 3)][..., 0] > 0.5


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--world", required=True, help="the synthetic world (or KITTI root) trained on")
    p.add_argument("--targets", type=named_path, action="append", required=True, metavar="NAME=DIR",
                   help="a target folder (generate-targets' or the oracle's); repeatable")
    p.add_argument("--geometry", action="append", type=geometry, default=[],
                   help=f"CROP:PATCH, repeatable (default: {' '.join(DEFAULT_GEOMETRIES)})")
    p.add_argument("--draws", type=int, default=5, help="random crops and patches per sample")
    p.add_argument("--json", default="", help="write the record here")
    args = p.parse_args(argv)
    geometries = args.geometry or [geometry(g) for g in DEFAULT_GEOMETRIES]
    samples = find_multiview_samples(args.world, ("training",))
    if not samples:
        p.error(f"--world {args.world}: no training samples")
    frame = sample_size(samples[0])
    rows = []
    for name, folder in args.targets:
        for crop, patch in geometries:
            if crop[0] > frame[0] or crop[1] > frame[1]:
                p.error(f"crop {crop[0]}x{crop[1]} is larger than the frame {frame[0]}x{frame[1]}")
            bins = patch_bins(left_flow_targets(samples, folder), frame, crop, patch, args.draws)
            rows.append({"targets": name, "frame": list(frame), "crop": list(crop),
                         "patch": list(patch), "draws_per_sample": args.draws, **bins})
            print(f"{name} crop {crop[0]}x{crop[1]} patch {patch[0]}x{patch[1]}: "
                  f"{100 * bins['share']:.1f} % hallucinated; "
                  + ", ".join(f"{b} {100 * v['share']:.1f} %" for b, v in bins["bins"].items()))
    if args.json:
        write_record(args.json, {"world": args.world, "samples": len(samples), "rows": rows}, argv)
    return rows


if __name__ == "__main__":
    main()
