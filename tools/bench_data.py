"""Training-pipeline throughput on full KITTI-size frames (samples/s), to compare with the step rate.

Writes a temporary multi-view tree (``--scenes`` scenes x 21 frames x 2 cameras of
375x1242 multi-scale random textures, PNG-compressed like camera frames rather than
incompressible noise), then times ``pipeline.train_dataset`` at 320x896 crops with the
default TF1 augmentations, for each batch size and parallel-calls setting.

    python tools/bench_data.py [--scenes 3] [--batches 1,4] [--seconds 10]
"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time

import cv2
import numpy as np


def texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """uint8 [h, w, 3]: sum of upsampled noise at several scales plus a few edges."""
    img = np.zeros((h, w, 3), np.float32)
    for cell, amp in ((64, 90), (16, 50), (4, 30), (1, 12)):
        small = rng.normal(size=(h // cell + 2, w // cell + 2, 3)).astype(np.float32)
        img += amp * cv2.resize(small, (w + 2 * cell, h + 2 * cell), interpolation=cv2.INTER_CUBIC)[:h, :w]
    for _ in range(6):
        x0, y0 = rng.integers(0, w), rng.integers(0, h)
        cv2.rectangle(img, (int(x0), int(y0)), (int(x0 + rng.integers(20, 200)), int(y0 + rng.integers(20, 120))),
                      tuple(float(c) for c in rng.uniform(-120, 120, 3)), -1)
    return np.clip(img + 128, 0, 255).astype(np.uint8)


def make_tree(root: str, scenes: int, h: int, w: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    for cam in ("image_2", "image_3"):
        os.makedirs(os.path.join(root, "data_scene_flow_multiview", "training", cam), exist_ok=True)
    for s in range(scenes):
        for t in range(21):
            for cam in ("image_2", "image_3"):
                path = os.path.join(root, "data_scene_flow_multiview", "training", cam, f"{s:06d}_{t:02d}.png")
                cv2.imwrite(path, texture(rng, h, w))


def measure(samples, config, batch_size: int, seconds: float, warmup: int = 3):
    """-> (samples/s wall clock, CPU ms per sample).  The CPU figure hardly depends on
    other jobs sharing the machine, the wall-clock rate does."""
    from flow2stereo_tf.data import pipeline
    it = iter(pipeline.train_dataset(samples, config, seed=0, batch_size=batch_size))
    for _ in range(warmup):
        next(it)
    n, start, cpu = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - start < seconds:
        next(it)["image_1"].numpy()
        n += 1
    # prefetched work finished after the window is not counted; a small bias for short windows
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return n * batch_size / wall, 1e3 * cpu / (n * batch_size)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--height", type=int, default=375)
    ap.add_argument("--width", type=int, default=1242)
    ap.add_argument("--crop", default="320x896", help="HxW")
    ap.add_argument("--batches", default="1,4")
    ap.add_argument("--parallel", default="-1,1", help="data.parallel_calls values (-1 = AUTOTUNE)")
    ap.add_argument("--seconds", type=float, default=10.0, help="timing window per row")
    args = ap.parse_args()

    from flow2stereo_tf.config import Config
    from flow2stereo_tf.data import kitti

    ch, cw = (int(v) for v in args.crop.lower().split("x"))
    root = tempfile.mkdtemp(prefix="bench_data_")
    try:
        t0 = time.perf_counter()
        make_tree(root, args.scenes, args.height, args.width)
        made = time.perf_counter() - t0
        samples = kitti.find_multiview_samples(root, "training")
        png_mb = np.mean([os.path.getsize(p) for p in samples[0].paths]) / 1e6
        print(f"tree: {args.scenes} scenes, {len(samples)} samples, {args.height}x{args.width} PNGs "
              f"({png_mb:.2f} MB each), written in {made:.1f} s; {os.cpu_count()} CPUs")
        print(f"load average before: {os.getloadavg()[0]:.1f}")
        print("\n| batch | parallel_calls | crop | samples/s | batches/s | CPU ms/sample |")
        print("|---:|---:|---|---:|---:|---:|")
        for par in (int(v) for v in args.parallel.split(",")):
            for b in (int(v) for v in args.batches.split(",")):
                cfg = Config().override({"data.crop_height": ch, "data.crop_width": cw,
                                         "data.parallel_calls": par})
                rate, cpu_ms = measure(samples, cfg, b, args.seconds)
                name = "AUTOTUNE" if par < 1 else str(par)
                print(f"| {b} | {name} | {ch}x{cw} | {rate:.1f} | {rate / b:.2f} | {cpu_ms:.0f} |", flush=True)
        print(f"\nload average after: {os.getloadavg()[0]:.1f} (wall-clock rates are only comparable "
              f"on an otherwise idle machine)")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
