"""Print how hard a synthetic world (or any KITTI 2015 training tree) is.

    python -m tools.experiments.synthetic_stats ROOT [ROOT ...] [--json docs/runs/synthetic_worlds.json]

Re-computes from the PNG files under ROOT/data_scene_flow/training: the displacement
histograms (flow 10->11 and disparity of frame 10), occluded / out-of-image fractions,
moving-object and textureless fractions; then the render time and disk use from
ROOT/world.json when it is there.  ``--json`` writes one record (with provenance) of every
ROOT's statistics and world parameters, without the render time (a timing of its host).
"""
import argparse
import glob
import json
import os
import sys

import numpy as np

from flow2stereo_tf.data.io import read_disp_png, read_flow_png, read_image
from flow2stereo_tf.data.synthetic.stats import format_statistics, frame_statistics, merge_statistics
from flow2stereo_tf.errors import Flow2StereoError
from flow2stereo_tf.storage.names import WORLD_FILENAME


def root_statistics(root: str) -> dict:
    """merge_statistics over every SSSSSS_10.png of ROOT's KITTI 2015 training tree."""
    tr = os.path.join(root, "data_scene_flow", "training")
    names = sorted(os.path.basename(p) for p in glob.glob(os.path.join(tr, "flow_occ", "*_10.png")))
    if not names:
        raise Flow2StereoError(f"no flow_occ/*_10.png under {tr}")
    frames = []
    for n in names:
        flow, occ = read_flow_png(os.path.join(tr, "flow_occ", n))
        _, noc = read_flow_png(os.path.join(tr, "flow_noc", n))
        disp, docc = read_disp_png(os.path.join(tr, "disp_occ_0", n))
        _, dnoc = read_disp_png(os.path.join(tr, "disp_noc_0", n))
        obj_path = os.path.join(tr, "obj_map", n)
        obj = read_image(obj_path)[..., 0] if os.path.exists(obj_path) else np.zeros(occ.shape, np.uint8)
        image = read_image(os.path.join(tr, "image_2", n))
        frames.append(frame_statistics(flow, occ, noc, disp, docc, dnoc, obj, image))
    return merge_statistics(frames)


# The parameters of world.json that a record keeps (not the render time: a timing of its host).
WORLD_KEYS = ("layout", "seed", "scenes", "size", "focal", "baseline", "difficulty", "options",
              "correspondences", "disk_bytes")


def _world_meta(root: str):
    meta_path = os.path.join(root, WORLD_FILENAME)
    if not os.path.exists(meta_path):
        return None
    with open(meta_path, encoding="utf-8") as f:
        return json.load(f)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("roots", nargs="+", metavar="root", help="world root (the make-synthetic OUT folder)")
    parser.add_argument("--json", default=None, help="write the statistics of every root as one record")
    args = parser.parse_args(argv)
    worlds = []
    for root in args.roots:
        try:
            summary = root_statistics(root)
        except Flow2StereoError as e:
            print(f"synthetic_stats: error: {e}", file=sys.stderr)
            return 2
        meta = _world_meta(root)
        _report(summary, meta)
        world = {k: meta[k] for k in WORLD_KEYS if k in meta} if meta else {}
        if meta and "textureless_fraction_surface" in meta.get("statistics", {}):
            summary = {**summary, "textureless_fraction_surface": meta["statistics"]["textureless_fraction_surface"]}
        worlds.append({"root": os.path.basename(os.path.normpath(root)), "world": world, "statistics": summary})
    if args.json:
        from flow2stereo_tf.demo.records import write_record
        write_record(args.json, {"worlds": worlds}, args=argv)
        print(f"wrote {args.json}")
    return 0


def _report(summary: dict, meta) -> None:
    print(format_statistics(summary))
    if meta:
        disk = meta.get("disk_bytes", {})
        print(f"world: {meta['scenes']} scenes {meta['size'][0]}x{meta['size'][1]}, "
              f"difficulty {meta['difficulty']}, seed {meta['seed']}, "
              f"focal {meta['focal']:.2f} px, baseline {meta['baseline']} m")
        print(f"render time: {meta['render_seconds']} s with {meta['workers']} worker(s) "
              f"({meta['scene_seconds_mean']} s per scene per worker)")
        print("disk: " + ", ".join(f"{k} {v / 1e6:.1f} MB" for k, v in disk.items())
              + f", total {sum(disk.values()) / 1e6:.1f} MB")
        surf = meta["statistics"].get("textureless_fraction_surface")
        if surf is not None:
            print(f"textureless_fraction_surface (renderer's flag): {surf}")


if __name__ == "__main__":
    sys.exit(main())
