"""The benchmark's data group: the tf.data training pipeline on a KITTI-size temporary tree."""
from __future__ import annotations

import os
import shutil
import tempfile
import time

import cv2
import numpy as np

from flow2stereo_tf.config import Config
from flow2stereo_tf.data.kitti import find_multiview_samples
from flow2stereo_tf.data.pipeline import train_dataset
from tools.lab.bench.rows import row, sid


def texture(rng, h: int, w: int):
    """uint8 [h, w, 3]: upsampled noise at several scales plus a few flat rectangles.

    PNG-compresses like a camera frame (about 0.96 MB at 375x1242), unlike pure noise.
    """
    img = np.zeros((h, w, 3), np.float32)
    for cell, amp in ((64, 90), (16, 50), (4, 30), (1, 12)):
        small = rng.normal(size=(h // cell + 2, w // cell + 2, 3)).astype(np.float32)
        img += amp * cv2.resize(small, (w + 2 * cell, h + 2 * cell), interpolation=cv2.INTER_CUBIC)[:h, :w]
    for _ in range(6):
        x0, y0 = rng.integers(0, w), rng.integers(0, h)
        cv2.rectangle(img, (int(x0), int(y0)), (int(x0 + rng.integers(20, 200)), int(y0 + rng.integers(20, 120))),
                      tuple(float(c) for c in rng.uniform(-120, 120, 3)), -1)
    return np.clip(img + 128, 0, 255).astype(np.uint8)


def make_multiview_tree(root: str, scenes: int, h: int = 375, w: int = 1242, seed: int = 0) -> None:
    """A KITTI multi-view training tree: ``scenes`` x 21 frames x image_2/image_3 PNGs of :func:`texture`."""
    rng = np.random.default_rng(seed)
    folder = os.path.join(root, "data_scene_flow_multiview", "training")
    for cam in ("image_2", "image_3"):
        os.makedirs(os.path.join(folder, cam), exist_ok=True)
    for s in range(scenes):
        for t in range(21):
            for cam in ("image_2", "image_3"):
                cv2.imwrite(os.path.join(folder, cam, f"{s:06d}_{t:02d}.png"), texture(rng, h, w))


def pipeline_rate(samples, config, batch_size: int, seconds: float, warmup: int = 3):
    """(samples/s wall clock, CPU ms per sample) of ``pipeline.train_dataset`` over ``seconds``.

    The CPU figure hardly depends on other jobs sharing the machine, the wall-clock rate
    does.  Work prefetched after the window is not counted (a small bias for short windows).
    """
    it = iter(train_dataset(samples, config, seed=0, batch_size=batch_size))
    for _ in range(warmup):
        next(it)
    n, start, cpu = 0, time.perf_counter(), time.process_time()
    while n == 0 or time.perf_counter() - start < seconds:
        next(it)["image_1"].numpy()
        n += 1
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    del it  # stop the prefetching threads before the caller deletes their files
    return n * batch_size / wall, 1e3 * cpu / (n * batch_size)


def data_tag(batch, parallel):
    return f"b{batch}" + ("" if parallel < 1 else f"_p{parallel}")


def data_ids(args):
    s = sid(args.train_size)
    ids = [f"data_consumption_{s}"]
    for par in args.data_parallel:
        for b in args.data_batches:
            ids += [f"data_pipeline_{data_tag(b, par)}_{s}", f"data_headroom_{data_tag(b, par)}_{s}"]
    return ids


def data_rows(args, want, train_rate):
    h, w = args.train_size
    s = sid(args.train_size)
    rows = []
    root = tempfile.mkdtemp(prefix="bench_data_")
    try:
        make_multiview_tree(root, args.data_scenes, 375, 1242)
        samples = find_multiview_samples(root, ("training",))
        for par in args.data_parallel:
            for b in args.data_batches:
                tag = data_tag(b, par)
                if not (want(f"data_pipeline_{tag}_{s}") or want(f"data_headroom_{tag}_{s}")):
                    continue
                cfg = Config().override({"data.crop_height": h, "data.crop_width": w,
                                         "data.parallel_calls": par})
                rate, cpu_ms = pipeline_rate(samples, cfg, b, args.data_seconds)
                calls = "AUTOTUNE" if par < 1 else str(par)
                rows.append(row(f"data_pipeline_{tag}_{s}",
                                f"tf.data pipeline, 4 x 375x1242 PNG -> {s} crops, batch {b}, parallel_calls {calls}",
                                value=rate, unit="samples/s", note=f"{cpu_ms:.0f} CPU ms/sample"))
                if train_rate and want(f"data_headroom_{tag}_{s}"):
                    rows.append(row(f"data_headroom_{tag}_{s}", f"  pipeline {tag} / stage-1 consumption",
                                    value=rate / train_rate, unit="x"))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    if train_rate and want(f"data_consumption_{s}"):
        rows.append(row(f"data_consumption_{s}", "  stage-1 training consumption (batch 1)",
                        value=train_rate, unit="samples/s"))
    return rows
