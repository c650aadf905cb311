"""Bytes per sample of stage 2's teacher targets on disk, at several frame sizes, and the KITTI total.

    python -m tools.experiments.targets_size --teacher RUN [--sizes 64x192,375x1242] [--samples 3]
        [--out runs/targets_size] [--json docs/runs/targets_size.json]

For each size, one scene of the synthetic world is rendered (``flow2stereo make-synthetic OUT
--scenes 1 --size HxW``), the teacher writes the targets of its first ``--samples`` training samples
(``generate-targets``' writer), and per sample the record holds: the file as written (12 KITTI flow
PNGs in a zip), the same maps as PNGs at zlib levels 1, 6 and 9, in the older .npz format (int16 and
uint8 arrays, zip deflate), and decoded (12 x H x W x (2 int16 + 1 mask byte), "raw").
The KITTI total is the 375x1242 file size times the 4-view samples of KITTI 2012 + 2015
(docs/stage2.md states the count and its assumptions).
"""
from __future__ import annotations

import argparse
import io
import os
import sys

import numpy as np

from flow2stereo_tf.data.io import flow_png_bytes
from flow2stereo_tf.data.kitti import TRAIN_FIRST_FRAMES, find_multiview_samples
from flow2stereo_tf.views import PAIRS

# TensorFlow only where the targets are made (tools/dev/fill_experiment_tables.py imports size_table).

# Scenes of the multi-view extensions (training + testing), docs/data.md.
KITTI_SCENES = {"kitti2012": 194 + 195, "kitti2015": 200 + 200}
KITTI_SIZE = (375, 1242)
LEVELS = (1, 6, 9)


def older_npz_bytes(flows: np.ndarray, masks: np.ndarray) -> int:
    """Bytes of the same maps in the older format: int16 round(64 w) and uint8 masks, zip deflate."""
    arrays = {f"flow_{i}_{j}": np.rint(flows[k] * 64).astype(np.int16) for k, (i, j) in enumerate(PAIRS)}
    arrays.update({f"conf_{i}_{j}": masks[k, ..., 0].astype(np.uint8) for k, (i, j) in enumerate(PAIRS)})
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return len(buffer.getvalue())


def measure(path: str) -> dict:
    """The sizes of one sample's targets (bytes)."""
    from flow2stereo_tf.training.stage2 import read_target_arrays
    flows, masks = read_target_arrays(path)
    h, w = flows.shape[1:3]
    sizes = {"file": os.path.getsize(path), "raw": len(PAIRS) * h * w * 5,
             "older_npz": older_npz_bytes(flows, masks)}
    for level in LEVELS:
        sizes[f"png_level_{level}"] = sum(len(flow_png_bytes(f, m[..., 0] > 0, level))
                                          for f, m in zip(flows, masks))
    sizes["confident_share"] = round(float(masks.mean()), 4)
    return sizes


def size_table(records) -> str:
    """docs/stage2.md's marked table of a targets_size.json record (MB = 10^6 bytes)."""
    (record,) = records
    mb = lambda b: f"{b / 1e6:.3f} MB"  # noqa: E731
    lines = ["| frames | samples | on disk (level 6) | level 1 | level 9 | older .npz | raw | on disk / raw |",
             "|---|---|---|---|---|---|---|---|"]
    for row in record["rows"]:
        b = row["bytes_per_sample"]
        lines.append(f"| {row['size'][0]}x{row['size'][1]} | {row['samples']} | {mb(b['file'])} | "
                     f"{mb(b['png_level_1'])} | {mb(b['png_level_9'])} | {mb(b['older_npz'])} | "
                     f"{mb(b['raw'])} | {row['file_over_raw']:.0%} |")
    k = record["kitti"]
    if "total_gb_file" in k:
        lines += ["", f"KITTI 2012 + 2015, {k['samples']:,} samples at {k['size'][0]}x{k['size'][1]}: "
                      f"**{k['total_gb_file']:.0f} GB** on disk (older .npz: {k['total_gb_older_npz']:.0f} GB, "
                      f"raw: {k['total_gb_raw']:.0f} GB)."]
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--teacher", required=True, help="a run or model folder (the stage-1 teacher)")
    p.add_argument("--sizes", default="64x192,375x1242")
    p.add_argument("--samples", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/targets_size")
    p.add_argument("--json", default="docs/runs/targets_size.json")
    args = p.parse_args(argv)
    from flow2stereo_tf.data.synthetic import render_world
    from flow2stereo_tf.demo.records import write_record
    from flow2stereo_tf.networks.model_io import load_model
    from flow2stereo_tf.storage.identity import model_identity
    from flow2stereo_tf.training.stage2 import FORMAT, PNG_COMPRESSION, generate_targets, targets_path

    model, identity = load_model(args.teacher), model_identity(args.teacher)
    rows = []
    for size in args.sizes.split(","):
        h, w = (int(v) for v in size.lower().split("x"))
        world = os.path.join(args.out, f"world_{h}x{w}")
        if not os.path.isfile(os.path.join(world, "world.json")):
            render_world(world, scenes=1, size=(h, w), seed=args.seed, correspondences="none")
        samples = list(find_multiview_samples(world, "training"))[:args.samples]
        folder = os.path.join(args.out, f"targets_{h}x{w}")
        result = generate_targets(model, samples, folder, teacher_identity=identity, progress=False)
        per_sample = [measure(targets_path(folder, s.name)) for s in samples]
        mean = {k: round(float(np.mean([m[k] for m in per_sample])), 4 if k == "confident_share" else 0)
                for k in per_sample[0]}
        rows.append({"size": [h, w], "samples": len(samples), "clipped_pixels": result["clipped"],
                     "bytes_per_sample": mean, "file_over_raw": round(mean["file"] / mean["raw"], 4),
                     "per_sample": per_sample})
        print(f"{h}x{w}: {mean['file'] / 1e6:.3f} MB per sample on disk, {mean['raw'] / 1e6:.3f} MB raw, "
              f"older .npz {mean['older_npz'] / 1e6:.3f} MB", file=sys.stdout)

    kitti_samples = sum(KITTI_SCENES.values()) * len(TRAIN_FIRST_FRAMES)
    record = {"what": "bytes per 4-view sample of the stage-2 teacher targets (12 flows + confidence maps)",
              "format": FORMAT, "png_compression": PNG_COMPRESSION,
              "teacher": identity, "world": "synthetic, 1 scene per size, medium", "rows": rows,
              "kitti": {"scenes": KITTI_SCENES, "samples_per_scene": len(TRAIN_FIRST_FRAMES),
                        "samples": kitti_samples, "size": list(KITTI_SIZE)}}
    kitti_row = next((r for r in rows if tuple(r["size"]) == KITTI_SIZE), None)
    if kitti_row:
        per = kitti_row["bytes_per_sample"]
        record["kitti"].update({f"total_gb_{k}": round(per[k] * kitti_samples / 1e9, 1)
                                for k in ("file", "older_npz", "raw")})
        print(f"KITTI 2012 + 2015: {kitti_samples} samples, {record['kitti']['total_gb_file']} GB", file=sys.stdout)
    write_record(args.json, record, argv)


if __name__ == "__main__":
    main()
