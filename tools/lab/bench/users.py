"""The benchmark's users group: what a user waits for, files included.

* ``predict_frame_{fp32,auto}_S``: one frame of ``flow2stereo predict`` on a stereo sequence
  (its flow t -> t+1 and its disparity: two pairs), read, inferred at the frames' own size
  rounded up to 64, written (.flo, KITTI PNGs, colour images): ``serving.predict_to_files``
  on a sequence of 22 frames minus one of 6, over 16 frames, so the model's load and its trace
  (paid once per command) cancel; the median of ``--repeats`` such differences, the runs
  interleaved; a long sequence costs frames x this (each run's first call, the 8 pairs of its
  first 4 frames, runs eagerly in both runs: ``serving.predict.EAGER_PAIRS`` is 4, so it
  cancels too);
* ``predict_trace_{fp32,auto}_S``: what tracing ``infer_flow`` costs (the first call of a fresh
  ``traced_infer_flow`` minus a later one, one pair), ``predict_eager_pair_{fp32,auto}_S``:
  what an eager pair costs more than a traced one (median of ``--repeats`` calls each), and
  ``predict_trace_pays_{fp32,auto}_S``: their ratio, the pairs from which a trace pays off
  (``serving.predict.EAGER_PAIRS`` is chosen from it), and ``predict_eager_gap_{fp32,auto}_S``:
  the largest |eager flow - traced flow| of that pair in px (the graph's fused kernels round
  differently; random weights unless ``--checkpoint``), and ``predict_fp32_gap_auto_S`` the
  largest |traced auto flow - traced float32 flow|, the scale of auto's own rounding;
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
import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.data.kitti import FourViewSample
from flow2stereo_tf.hardware import resolve_precision
from flow2stereo_tf.networks.model_io import load_model, load_two_frame_model, save_model
from flow2stereo_tf.serving import PredictOptions, infer_flow, predict_to_files, traced_infer_flow
from flow2stereo_tf.training.stage2.targets import generate_targets
from tools.lab.bench.rows import row, sid
from tools.lab.bench.steps import bench_model

PREDICT_FRAMES = (22, 6)  # 16 frames apart: a run's load and trace noise (a second or two) spread over 16
TARGET_SAMPLES = (5, 2)  # samples of a long and a short run: 3 apart
PREDICT_PRECISIONS = {"fp32": "float32", "auto": "auto"}
TRACE_ROWS = ("trace", "eager_pair", "trace_pays", "eager_gap")


def users_ids(args):
    return ([f"predict_frame_{k}_{sid(s)}" for s in args.user_size for k in PREDICT_PRECISIONS]
            + [f"predict_{r}_{k}_{sid(s)}" for s in args.user_size for k in PREDICT_PRECISIONS
               for r in TRACE_ROWS]
            + [f"predict_fp32_gap_auto_{sid(s)}" for s in args.user_size]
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


def _timed(fn) -> Tuple[float, np.ndarray]:
    """(ms, flow) of one call of ``fn``, its flow fetched."""
    start = time.perf_counter()
    flow = fn().numpy()
    return (time.perf_counter() - start) * 1e3, flow


def _trace_costs(model_dir: str, size, precision: str, repeats: int):
    """(ms of a trace of infer_flow, ms an eager pair costs more than a traced one, the largest
    |eager - traced| flow in px, the traced flow) for one uint8 pair of ``size``: eager and
    traced calls interleaved, medians of ``repeats``."""
    model = load_model(model_dir, precision=precision)
    rng = np.random.default_rng(0)
    a, b = (tf.constant(_texture(rng, size)[np.newaxis]) for _ in range(2))
    _, eager_flow = _timed(lambda: infer_flow(model, a, b))  # the layers' build, not a trace
    traced = traced_infer_flow(model, tf.uint8)
    first, traced_flow = _timed(lambda: traced(a, b))
    eager, graph = [], []
    for _ in range(max(2, repeats)):
        eager.append(_timed(lambda: infer_flow(model, a, b))[0])
        graph.append(_timed(lambda: traced(a, b))[0])
    gap = float(np.abs(eager_flow - traced_flow).max())
    return first - float(np.median(graph)), float(np.median(eager) - np.median(graph)), gap, traced_flow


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
            traced_flows = {}
            for key, precision in PREDICT_PRECISIONS.items():
                if not any(want(f"predict_{r}_{key}_{s}") for r in TRACE_ROWS):
                    continue
                trace_ms, extra_ms, gap, traced_flows[key] = _trace_costs(model_dir, size, precision,
                                                                         args.repeats)
                resolved = resolve_precision(precision, purpose="inference")
                rows.append(row(f"predict_trace_{key}_{s}", f"predict, the trace of infer_flow at {s} "
                                f"(first traced call minus a later one), {resolved}", ms=trace_ms))
                rows.append(row(f"predict_eager_pair_{key}_{s}", f"predict, an eager {s} pair minus a "
                                f"traced one, {resolved}", ms=extra_ms))
                pays = trace_ms / extra_ms if extra_ms > 0 else None
                rows.append(row(f"predict_trace_pays_{key}_{s}", f"predict at {s}, pairs from which the "
                                f"trace pays off (trace / eager extra), {resolved}", value=pays, unit="pairs"))
                rows.append(row(f"predict_eager_gap_{key}_{s}", f"predict at {s}, largest |eager - traced| "
                                f"flow, {resolved}", value=gap, unit="px", note=f"{gap:.2e} px"))
            if {"fp32", "auto"} <= set(traced_flows):
                gap = float(np.abs(traced_flows["auto"] - traced_flows["fp32"]).max())
                rows.append(row(f"predict_fp32_gap_auto_{s}", f"predict at {s}, largest |traced auto - "
                                f"traced float32| flow, {resolve_precision('auto', purpose='inference')}",
                                value=gap, unit="px", note=f"{gap:.2e} px"))
            if want(f"targets_sample_{s}"):
                seq = _write_sequence(os.path.join(tmp, f"targets_seq_{s}"), size, max(TARGET_SAMPLES) + 1)
                ms = _targets_ms(model_dir, seq, os.path.join(tmp, f"targets_{s}"))
                rows.append(row(f"targets_sample_{s}",
                                f"generate-targets, one {s} sample (12 flows + confidence, compiled, "
                                "one zip written), float32", ms=ms, value=1e3 / ms, unit="samples/s"))
    return rows
