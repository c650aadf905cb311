"""The benchmark's users group: what a user waits for, files included.

* ``predict_frame_{fp32,auto}_S``: one frame of ``flow2stereo predict`` on a stereo sequence
  (its flow t -> t+1 and its disparity: two pairs), read, inferred at the frames' own size
  rounded up to 64, written (.flo, KITTI PNGs, colour images): ``serving.predict_to_files``
  on a sequence of 22 frames minus one of 6, over 16 frames, so the model's load and its trace
  (paid once per command) cancel; the median of ``--repeats`` such differences, the runs
  interleaved; a long sequence costs frames x this;
* ``targets_sample_S``: one training sample of ``flow2stereo generate-targets`` (the teacher's
  12 flows and confidence maps, compiled as for a KITTI-size set, written as one zip): 5
  samples minus 2, over 3, so the load and the trace cancel.

S is the frames' size (e.g. 375x1242, KITTI's).  The frames are smooth random textures: the
time does not depend on what they show.
"""
from __future__ import annotations

import os
import tempfile
import time
from typing import Tuple

import cv2
import numpy as np

from flow2stereo_tf.config import Config
from flow2stereo_tf.data.kitti import FourViewSample
from flow2stereo_tf.hardware import resolve_precision
from flow2stereo_tf.networks.model_io import load_two_frame_model, save_model
from flow2stereo_tf.serving import PredictOptions, predict_to_files
from flow2stereo_tf.training.stage2.targets import generate_targets
from tools.lab.bench.rows import row, sid
from tools.lab.bench.steps import bench_model

PREDICT_FRAMES = (22, 6)  # 16 frames apart: a run's load and trace noise (a second or two) spread over 16
TARGET_SAMPLES = (5, 2)  # samples of a long and a short run: 3 apart
PREDICT_PRECISIONS = {"fp32": "float32", "auto": "auto"}


def users_ids(args):
    return ([f"predict_frame_{k}_{sid(s)}" for s in args.user_size for k in PREDICT_PRECISIONS]
            + [f"targets_sample_{sid(s)}" for s in args.user_size])


def _texture(rng, size: Tuple[int, int]) -> np.ndarray:
    h, w = size
    noise = rng.integers(0, 256, (h // 8 + 1, w // 8 + 1, 3)).astype(np.uint8)
    return cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC)


def _write_sequence(folder: str, size, frames: int) -> str:
    rng = np.random.default_rng(0)
    for side in ("left", "right"):
        os.makedirs(os.path.join(folder, side), exist_ok=True)
        for t in range(frames):
            cv2.imwrite(os.path.join(folder, side, f"{t:06d}.png"), _texture(rng, size))
    return folder


def _predict_ms(model_dir: str, tmp: str, size, precision: str, repeats: int) -> float:
    """Per-frame ms of predict_to_files: the median over ``repeats`` of (22-frame run - 6-frame
    run) / 16, each run a fresh command (its own load and trace) into a fresh folder."""
    seqs = {n: _write_sequence(os.path.join(tmp, f"seq{n}_{sid(size)}"), size, n) for n in PREDICT_FRAMES}
    differences = []
    for r in range(repeats):
        seconds = []
        for frames in PREDICT_FRAMES:
            out = os.path.join(tmp, f"pred{frames}_{precision}_{sid(size)}_{r}")
            start = time.perf_counter()
            predict_to_files(model_dir, [seqs[frames]], out, PredictOptions(precision=precision, progress=False))
            seconds.append(time.perf_counter() - start)
        differences.append((seconds[0] - seconds[1]) * 1e3 / (PREDICT_FRAMES[0] - PREDICT_FRAMES[1]))
    return float(np.median(differences))


def _targets_ms(model_dir: str, seq: str, out: str) -> float:
    """Per-sample ms of generate_targets (compiled): (5-sample run - 2-sample run) / 3."""
    left, right = os.path.join(seq, "left"), os.path.join(seq, "right")
    samples = [FourViewSample(f"s{k}", "bench", k, (
        os.path.join(left, f"{k:06d}.png"), os.path.join(right, f"{k:06d}.png"),
        os.path.join(left, f"{k + 1:06d}.png"), os.path.join(right, f"{k + 1:06d}.png")), dataset="bench")
        for k in range(max(TARGET_SAMPLES))]
    model = load_two_frame_model(model_dir, "generate-targets")
    seconds = []
    for n in TARGET_SAMPLES:
        start = time.perf_counter()
        generate_targets(model, samples[:n], f"{out}_{n}", progress=False, compiled=True)
        seconds.append(time.perf_counter() - start)
    return (seconds[0] - seconds[1]) * 1e3 / (TARGET_SAMPLES[0] - TARGET_SAMPLES[1])


def users_rows(args, want):
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_users_") as tmp:
        model_dir = save_model(bench_model(args.checkpoint), Config(), os.path.join(tmp, "model"))
        for size in args.user_size:
            s = sid(size)
            for key, precision in PREDICT_PRECISIONS.items():
                if want(f"predict_frame_{key}_{s}"):
                    ms = _predict_ms(model_dir, tmp, size, precision, max(1, args.repeats))
                    resolved = resolve_precision(precision, purpose="inference")
                    rows.append(row(f"predict_frame_{key}_{s}",
                                    f"predict, one frame of a {s} sequence (flow + disparity, files "
                                    f"read and written), {resolved}", ms=ms, value=1e3 / ms, unit="frames/s"))
            if want(f"targets_sample_{s}"):
                seq = _write_sequence(os.path.join(tmp, f"targets_seq_{s}"), size, max(TARGET_SAMPLES) + 1)
                ms = _targets_ms(model_dir, seq, os.path.join(tmp, f"targets_{s}"))
                rows.append(row(f"targets_sample_{s}",
                                f"generate-targets, one {s} sample (12 flows + confidence, compiled, "
                                "one zip written), float32", ms=ms, value=1e3 / ms, unit="samples/s"))
    return rows
