"""Print how hard a synthetic world (or any KITTI 2015 training tree) is.

    python -m tools.synthetic_stats ROOT

Re-computes from the PNG files under ROOT/data_scene_flow/training: the displacement
histograms (flow 10->11 and disparity of frame 10), occluded / out-of-image fractions,
moving-object and textureless fractions; then the render time and disk use from
ROOT/world.json when it is there.
"""
import argparse
import glob
import json
import os
import sys

import numpy as np

from flow2stereo_tf.data.io import read_disp_png, read_flow_png, read_image
from flow2stereo_tf.data.synthetic_stats import format_statistics, frame_statistics, merge_statistics
from flow2stereo_tf.errors import Flow2StereoError
from flow2stereo_tf.storage import WORLD_FILENAME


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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("root", help="world root (the make-synthetic OUT folder)")
    args = parser.parse_args(argv)
    try:
        summary = root_statistics(args.root)
    except Flow2StereoError as e:
        print(f"synthetic_stats: error: {e}", file=sys.stderr)
        return 2
    print(format_statistics(summary))
    meta_path = os.path.join(args.root, WORLD_FILENAME)
    if os.path.exists(meta_path):
        with open(meta_path, encoding="utf-8") as f:
            meta = json.load(f)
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
