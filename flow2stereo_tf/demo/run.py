"""``flow2stereo demo``: the whole pipeline on the embedded synthetic world, in one folder.

Steps (each with a progress bar; everything under ``--out``, default ``flow2stereo_demo/``):

1. ``world/``      render the synthetic stereo-video world (KITTI 2015 layout, exact GT);
2. ``teacher/``    stage 1: L_p on all 12 maps (a training run folder; see teacher_config);
3. ``targets/``    the teacher's 12 flows and confidence maps per training sample;
4. ``student/``    stage 2: self-supervision under crop / noise / scale proxy tasks;
5. evaluation of teacher, student, zero flow and OpenCV (DIS / SGBM) on the world's
   KITTI-style training tree; ``results.{json,csv,md,tex,txt}`` and ``summary.json``;
6. ``images/``     flow, disparity and error images of teacher and student, their arrays
   (``figure_inputs.npz``) and ``demo.png`` (``demo.figure``: labelled panels on
   shared colour scales, with keys);
7. ``saved_model/`` the student as a SavedModel (``flow`` and ``disparity`` signatures).

A re-run with the same ``--out`` resumes: finished steps are skipped, training
continues from its last checkpoint.  How long a run takes depends on the CPU (docs/performance.md,
"Measured on", from docs/runs/demo_summary*.json); ``--quick`` is a smoke version of the same
steps.
"""
from __future__ import annotations

import os
import time
from typing import Dict

import numpy as np

from flow2stereo_tf.config import Config
from flow2stereo_tf.data.datasets import eval_samples
from flow2stereo_tf.data.io import write_image
from flow2stereo_tf.demo import figure as demo_figure
from flow2stereo_tf.demo.baselines import cached_baselines
from flow2stereo_tf.demo.logger import logger
from flow2stereo_tf.demo.records import write_record
from flow2stereo_tf.demo.runs import evaluate, teacher_targets, train_run
from flow2stereo_tf.demo.world import ensure_world
from flow2stereo_tf.errors import ConfigError
from flow2stereo_tf.evaluation.tables import format_table, write_all
from flow2stereo_tf.networks.model_io import load_model
from flow2stereo_tf.serving.predict import predict_disparity, predict_flow
from flow2stereo_tf.serving.saved_model import export_saved_model
from flow2stereo_tf.training.recipes import get_scale, student_config, teacher_config
from flow2stereo_tf.visualize import (
    disparity_error_image,
    disparity_to_color,
    flow_error_image,
    flow_to_color,
)

__all__ = ["DEFAULT_OUT", "PRESETS", "run_demo"]

DEFAULT_OUT = "flow2stereo_demo"  # also cli.demo.DEFAULT_OUT

# The demo's two sizes, as CPU scales of the one recipe (training/recipes.py).
PRESETS = {"default": "demo", "quick": "quick"}

_log = logger("demo")


def _evaluate(out: str, world: str, models: Dict[str, object], config: Config) -> Dict[str, dict]:
    samples = eval_samples(world, "synthetic")
    results = {}
    for name, model in models.items():
        _log(f"evaluating {name}")
        results[name] = evaluate(model, samples, config.eval, name, progress=True)
    results.update(cached_baselines(os.path.join(out, "baselines.json"), samples, config.eval,
                                    log=_log))
    return results


def _write_tables(out: str, results: Dict[str, dict]) -> str:
    order = ["zero_flow", "opencv", "teacher", "student"]
    names = {"zero_flow": "Zero flow", "opencv": "OpenCV DIS / SGBM",
             "teacher": "Teacher (stage 1, L_p)", "student": "Student (stage 2, v3)"}
    rows = [(names[k], results[k]) for k in order if k in results]
    title = "flow2stereo demo: synthetic world (KITTI 2015 layout)"
    write_all(out, "results", rows, title=title)
    return format_table(rows, title=title)


def _write_images(out: str, world: str, models: Dict[str, object], config: Config) -> None:

    sample = eval_samples(world, "synthetic")[0].load()
    images = os.path.join(out, "images")
    os.makedirs(images, exist_ok=True)
    write_image(os.path.join(images, "input_left_t.png"), sample["image_1"])
    write_image(os.path.join(images, "gt_flow.png"), flow_to_color(sample["flow_gt"], valid=sample["flow_valid_occ"]))
    write_image(os.path.join(images, "gt_disparity.png"),
              disparity_to_color(sample["disp_gt"], valid=sample["disp_valid_occ"]))
    flows, disps = {}, {}
    for name, model in models.items():
        flow = predict_flow(model, sample["image_1"], sample["image_3"])
        disp = predict_disparity(model, sample["image_1"], sample["image_2"])
        flows[name], disps[name] = flow, np.asarray(disp).squeeze()
        write_image(os.path.join(images, f"{name}_flow.png"), flow_to_color(flow))
        write_image(os.path.join(images, f"{name}_disparity.png"), disparity_to_color(disp))
        write_image(os.path.join(images, f"{name}_flow_error.png"),
                  flow_error_image(flow, sample["flow_gt"], sample["flow_valid_occ"], sample["flow_valid_noc"]))
        write_image(os.path.join(images, f"{name}_disparity_error.png"),
                  disparity_error_image(disp, sample["disp_gt"], sample["disp_valid_occ"], sample["disp_valid_noc"]))
    inputs = demo_figure.with_demo_info(demo_figure.FigureInputs(
        sample["image_1"], sample["flow_gt"], sample["flow_valid_occ"], sample["flow_valid_noc"],
        sample["disp_gt"], sample["disp_valid_occ"], sample["disp_valid_noc"], flows, disps,
        right_image=sample["image_2"]), out, summary=False)
    demo_figure.save_inputs(os.path.join(out, demo_figure.INPUTS_FILE), inputs)
    write_image(os.path.join(images, "demo.png"), demo_figure.build_figure(inputs)[0])


def _export(out: str, student, config: Config) -> str:
    path = os.path.join(out, "saved_model")
    export_saved_model(student, path, config=config)
    return path


def run_demo(out: str = DEFAULT_OUT, preset_name: str = "default", seed: int = 0) -> dict:
    """Run the whole pipeline; returns the summary written to ``out/summary.json``."""
    if preset_name not in PRESETS:
        raise ConfigError(f"unknown demo preset {preset_name!r}")
    scale = get_scale(PRESETS[preset_name])
    start = time.perf_counter()
    out = os.path.abspath(out)
    world = os.path.join(out, "world")
    teacher_dir = os.path.join(out, "teacher")
    targets_dir = os.path.join(out, "targets")
    student_dir = os.path.join(out, "student")
    os.makedirs(out, exist_ok=True)

    ensure_world(world, scale, seed, correspondences="first", log=_log)
    t_cfg = teacher_config(scale, world, seed)
    _log(f"stage 1: teacher, {scale.teacher_steps} steps at {scale.crop[0]}x{scale.crop[1]}")
    train_run(t_cfg, teacher_dir, log=_log, progress=True)
    s_cfg = student_config(scale, world, teacher_dir, targets_dir, seed)
    _log("stage 2: teacher targets")
    teacher_targets(teacher_dir, s_cfg.data.root, targets_dir, s_cfg.data.splits, log=_log,
                    progress=True, dataset=s_cfg.data.dataset, alpha1=s_cfg.loss.occ_alpha1,
                    alpha2=s_cfg.loss.occ_alpha2)
    _log(f"stage 2: student, {scale.student_steps} steps")
    train_run(s_cfg, student_dir, log=_log, progress=True)

    models = {"teacher": load_model(teacher_dir), "student": load_model(student_dir)}  # load once
    results = _evaluate(out, world, models, s_cfg)
    table = _write_tables(out, results)
    _write_images(out, world, models, s_cfg)
    saved = _export(out, models["student"], s_cfg)
    summary = {k: results[k] for k in ("teacher", "student", "zero_flow", "opencv")}
    summary["seconds"] = round(time.perf_counter() - start, 1)
    summary["saved_model"] = saved
    summary["preset"] = preset_name
    write_record(os.path.join(out, "summary.json"), summary, allow_nan=True)
    print(table)
    print(f"\nall outputs in {out} ({summary['seconds']:.0f} s); SavedModel: {saved}")
    return summary
