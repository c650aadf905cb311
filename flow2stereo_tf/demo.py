"""``flow2stereo demo``: the whole pipeline on the embedded synthetic world, in one folder.

Steps (each with a progress bar; everything under ``--out``, default ``flow2stereo_demo/``):

1. ``world/``      render the synthetic stereo-video world (KITTI 2015 layout, exact GT);
2. ``teacher/``    stage 1: L_p on all 12 maps (a training run folder; see teacher_config);
3. ``proxies/``    the teacher's 12 flows and confidence maps per training sample;
4. ``student/``    stage 2: self-supervision under crop / noise / scale proxy tasks;
5. evaluation of teacher, student, zero flow and OpenCV (DIS / SGBM) on the world's
   KITTI-style training tree; ``results.{json,csv,md,tex,txt}`` and ``summary.json``;
6. ``images/``     flow, disparity and error images of the student (and teacher);
7. ``saved_model/`` the student as a SavedModel (``flow`` and ``disparity`` signatures).

A re-run with the same ``--out`` resumes: finished steps are skipped, training
continues from its last checkpoint.  The sizes are chosen so that the default
run takes well under 15 minutes on 2 CPU cores; ``--quick`` is a ~2 minute
smoke version.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Dict

from .config import Config
from .errors import ConfigError

DEFAULT_OUT = "flow2stereo_demo"

# The demo's scale: (world size, scenes, crop, teacher steps, student steps, student patch).
PRESETS = {
    "default": dict(size=(64, 192), scenes=12, crop=(64, 192), teacher_steps=420,
                    student_steps=100, patch=(48, 160), eval_scenes=12),
    "quick": dict(size=(64, 192), scenes=3, crop=(64, 192), teacher_steps=20,
                  student_steps=8, patch=(48, 160), eval_scenes=3),
}


def teacher_config(world: str, preset: Dict, seed: int) -> Config:
    """Stage 1 scaled down for a CPU: L_p alone, without occlusion masks.

    At a few hundred steps from scratch, L_q and L_t (paper weights) hold or pull the net
    back to the zero flow that satisfies them trivially, and switching the masks on while
    the flows are still poor can collapse L_p into the all-occluded solution
    (docs/reproduction.md).  The paper's full loss is configs/stage1_lp_lq_lt.ini.
    """
    ch, cw = preset["crop"]
    return Config().override({
        "data.dataset": "synthetic", "data.root": world, "data.splits": "training",
        "data.crop_height": ch, "data.crop_width": cw,
        "train.stage": 1, "train.batch_size": 1, "train.steps": preset["teacher_steps"],
        # 1e-4 halved every 50k is the paper's; a few hundred CPU steps need a faster start.
        "train.learning_rate": 3e-4, "train.decay_steps": max(preset["teacher_steps"] // 2, 1),
        # TF1's recipe from scratch starts without occlusion masks (>= 100k steps); the
        # demo's few hundred steps stay in that phase.
        "train.no_occlusion_steps": preset["teacher_steps"],
        "loss.weight_quadrilateral": 0.0, "loss.weight_triangle": 0.0,
        "train.checkpoint_every": max(preset["teacher_steps"] // 4, 1),
        "train.log_every": max(preset["teacher_steps"] // 20, 1),
        "train.image_summary_every": max(preset["teacher_steps"] // 2, 1),
        "train.seed": seed,
        "eval.height": 0, "eval.width": 0,
    })


def student_config(world: str, teacher_dir: str, proxy_dir: str, preset: Dict, seed: int) -> Config:
    """Stage 2 (v3: no occlusion distinction + crop / noise / scale), initialised from the teacher."""
    ch, cw = preset["crop"]
    ph, pw = preset["patch"]
    return Config().override({
        "data.dataset": "synthetic", "data.root": world, "data.splits": "training",
        "data.crop_height": ch, "data.crop_width": cw,
        "train.stage": 2, "train.batch_size": 4 if preset is PRESETS["default"] else 2,
        "train.steps": preset["student_steps"], "train.learning_rate": 1e-4,
        "train.decay_steps": max(preset["student_steps"] // 2, 1),
        "train.checkpoint_every": max(preset["student_steps"] // 4, 1),
        "train.log_every": max(preset["student_steps"] // 20, 1),
        "train.image_summary_every": max(preset["student_steps"] // 2, 1),
        "train.seed": seed + 1, "train.init_checkpoint": teacher_dir,
        "self_supervision.teacher_checkpoint": teacher_dir,
        "self_supervision.proxy_mode": "offline", "self_supervision.proxy_dir": proxy_dir,
        "self_supervision.patch_height": ph, "self_supervision.patch_width": pw,
        "eval.height": 0, "eval.width": 0,
    })


def _log(msg: str) -> None:
    print(f"[demo] {msg}", file=sys.stderr, flush=True)


def _render_world(world: str, preset: Dict, seed: int) -> None:
    from .data.synthetic import render_world
    if os.path.isfile(os.path.join(world, "world.json")):
        _log(f"world exists: {world}")
        return
    _log(f"rendering {preset['scenes']} scenes at {preset['size'][0]}x{preset['size'][1]} -> {world}")
    render_world(world, scenes=preset["scenes"], size=preset["size"], seed=seed,
                 difficulty="medium", correspondences="first", progress=True)


def _train(config: Config, out_dir: str) -> None:
    from .train import train
    train(config, out_dir, progress=True, log=_log)


def _generate_proxies(config: Config, teacher_dir: str, proxy_dir: str) -> None:
    from .checkpoint import load_model
    from .data.kitti import find_multiview_samples
    from .proxies import generate_proxies
    samples = find_multiview_samples(config.data.root, config.data.splits)
    generate_proxies(load_model(teacher_dir), samples, proxy_dir, config.loss.occ_alpha1,
                     config.loss.occ_alpha2, progress=True, teacher_name=teacher_dir, log=_log)


def _evaluate(out: str, world: str, models: Dict[str, object], config: Config) -> Dict[str, dict]:
    from .baselines import baseline_results
    from .data.kitti import eval_samples
    from .evaluate import evaluate_model

    samples = eval_samples(world, "synthetic")
    results = {}
    for name, model in models.items():
        _log(f"evaluating {name}")
        results[name] = evaluate_model(model, samples, config.eval, dataset="synthetic",
                                       predictor=name)
    _log("evaluating the zero-flow and OpenCV baselines")
    results.update(baseline_results(samples, config.eval, dataset="synthetic",
                                    num_disparities=64))
    return results


def _write_tables(out: str, results: Dict[str, dict]) -> str:
    from .evaluate_tables import format_table, write_all
    order = ["zero_flow", "opencv", "teacher", "student"]
    names = {"zero_flow": "Zero flow", "opencv": "OpenCV DIS / SGBM",
             "teacher": "Teacher (stage 1, L_p)", "student": "Student (stage 2, v3)"}
    rows = [(names[k], results[k]) for k in order if k in results]
    title = "flow2stereo demo: synthetic world (KITTI 2015 layout)"
    write_all(out, "results", rows, title=title)
    return format_table(rows, title=title)


def _write_images(out: str, world: str, models: Dict[str, object], config: Config) -> None:
    from .data.kitti import eval_samples
    from .predict import predict_disparity, predict_flow
    from .visualize import (disparity_error_image, disparity_to_color, flow_error_image,
                            flow_to_color, write_png)

    sample = eval_samples(world, "synthetic")[0].load()
    images = os.path.join(out, "images")
    os.makedirs(images, exist_ok=True)
    write_png(os.path.join(images, "input_left_t.png"), sample["image_left_t"])
    write_png(os.path.join(images, "gt_flow.png"), flow_to_color(sample["flow_gt"], valid=sample["flow_valid_occ"]))
    write_png(os.path.join(images, "gt_disparity.png"),
              disparity_to_color(sample["disp_gt"], valid=sample["disp_valid_occ"]))
    for name, model in models.items():
        flow = predict_flow(model, sample["image_left_t"], sample["image_left_t1"])
        disp = predict_disparity(model, sample["image_left_t"], sample["image_right_t"])
        write_png(os.path.join(images, f"{name}_flow.png"), flow_to_color(flow))
        write_png(os.path.join(images, f"{name}_disparity.png"), disparity_to_color(disp))
        write_png(os.path.join(images, f"{name}_flow_error.png"),
                  flow_error_image(flow, sample["flow_gt"], sample["flow_valid_occ"], sample["flow_valid_noc"]))
        write_png(os.path.join(images, f"{name}_disparity_error.png"),
                  disparity_error_image(disp, sample["disp_gt"], sample["disp_valid_occ"], sample["disp_valid_noc"]))


def _export(out: str, student, config: Config) -> str:
    from .export import export_saved_model
    path = os.path.join(out, "saved_model")
    export_saved_model(student, path, config=config)
    return path


def run_demo(out: str = DEFAULT_OUT, preset_name: str = "default", seed: int = 0) -> dict:
    """Run the whole pipeline; returns the summary written to ``out/summary.json``."""
    if preset_name not in PRESETS:
        raise ConfigError(f"unknown demo preset {preset_name!r}")
    preset = PRESETS[preset_name]
    start = time.perf_counter()
    out = os.path.abspath(out)
    world = os.path.join(out, "world")
    teacher_dir = os.path.join(out, "teacher")
    proxy_dir = os.path.join(out, "proxies")
    student_dir = os.path.join(out, "student")
    os.makedirs(out, exist_ok=True)

    _render_world(world, preset, seed)
    t_cfg = teacher_config(world, preset, seed)
    _log(f"stage 1: teacher, {preset['teacher_steps']} steps at {preset['crop'][0]}x{preset['crop'][1]}")
    _train(t_cfg, teacher_dir)
    s_cfg = student_config(world, teacher_dir, proxy_dir, preset, seed)
    _log("stage 2: teacher proxies")
    _generate_proxies(s_cfg, teacher_dir, proxy_dir)
    _log(f"stage 2: student, {preset['student_steps']} steps")
    _train(s_cfg, student_dir)

    from .checkpoint import load_model
    models = {"teacher": load_model(teacher_dir), "student": load_model(student_dir)}  # load once
    results = _evaluate(out, world, models, s_cfg)
    table = _write_tables(out, results)
    _write_images(out, world, models, s_cfg)
    saved = _export(out, models["student"], s_cfg)
    summary = {k: results[k] for k in ("teacher", "student", "zero_flow", "opencv")}
    summary["seconds"] = round(time.perf_counter() - start, 1)
    summary["saved_model"] = saved
    summary["preset"] = preset_name
    with open(os.path.join(out, "summary.json"), "w", encoding="utf-8") as f:
        json.dump(summary, f, indent=1)
    print(table)
    print(f"\nall outputs in {out} ({summary['seconds']:.0f} s); SavedModel: {saved}")
    return summary


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default=DEFAULT_OUT,
                        help=f"output folder (default: ./{DEFAULT_OUT}); re-running resumes")
    parser.add_argument("--quick", action="store_true",
                        help="a ~2 minute smoke run (tiny world, a few steps)")
    parser.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> int:
    run_demo(args.out, "quick" if args.quick else "default", args.seed)
    return 0
