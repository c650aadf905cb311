"""``flow2stereo train``: train the teacher (stage 1) or the student (stage 2) from an INI config.

Examples::

    flow2stereo train --config configs/stage1_lp_lq_lt.ini --out runs/teacher \\
        --set data.root=/data/kitti
    flow2stereo train --out runs/teacher            # resume with runs/teacher/config.ini
    flow2stereo train --config configs/synthetic_tiny.ini --steps 20 --set train.seed=3

Precedence: the config file < ``--set`` values < ``--steps``.  Restarting with
the same ``--out`` resumes from its latest checkpoint.  One process trains in a run
folder at a time; Ctrl-C (or SIGTERM) saves the steps done first, a second Ctrl-C
stops at once.
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import List, Optional

from flow2stereo_tf.atomic import check_out_dir
from flow2stereo_tf.cli.options import add_config, add_no_progress, add_overrides
from flow2stereo_tf.config import CONFIG_FILENAME, Config, parse_overrides
from flow2stereo_tf.errors import ConfigError, TrainingInterrupted
from flow2stereo_tf.storage.names import RESULT_FILENAME


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config(parser, "INI config (default: OUT/config.ini of the run being resumed)")
    parser.add_argument("--out", metavar="DIR",
                        help="run folder: checkpoints/, logs/, config.ini, metrics.jsonl "
                             "(default: runs/<config name>)")
    parser.add_argument("--steps", type=int, metavar="N", help="override [train] steps")
    add_overrides(parser)
    add_no_progress(parser)
    parser.add_argument("--result", metavar="FILE.json",
                        help=f"where this process writes what it did (default: OUT/{RESULT_FILENAME}; "
                             "a worker other than the chief writes one only when given this)")
    parser.add_argument("--weights-digest", action="store_true",
                        help="also put the sha256 of the final weights and optimizer state in the "
                             "result file (to compare workers or runs bit for bit)")


def resolve_config(config_path: Optional[str], out_dir: Optional[str], overrides: List[str],
                   steps: Optional[int]) -> Config:
    """The config a ``train`` invocation runs with (file, then --set, then --steps)."""
    if config_path is None:
        if out_dir is None or not os.path.isfile(os.path.join(out_dir, CONFIG_FILENAME)):
            raise ConfigError("give --config CONFIG.ini (or --out DIR of a run that has a config.ini)")
        config_path = os.path.join(out_dir, CONFIG_FILENAME)
    base = Config.from_ini(config_path)
    config = base.override(parse_overrides(overrides), source="--set")
    if steps is not None:
        if steps < 0:
            raise ConfigError(f"--steps must be >= 0, got {steps}")
        config = config.override({"train.steps": steps}, source="--steps")
    check_phases(config, base, config_path)
    return config


# The steps at which the recipe changes, and what is lost when the run ends before them.
_PHASES = (("no_occlusion_steps", "the occlusion masks would never switch on"),
           ("geometric_start_step", "L_q and L_t would never join"),
           ("decay_steps", "the learning rate would never decay"))


def _phases_in_use(config: Config, base: Config) -> dict:
    """{key: value} of the phases this config's recipe has (0 or an unused term has none)."""
    tc, loss = config.train, config.loss
    stage1 = tc.stage == 1
    used = {
        "no_occlusion_steps": stage1 and loss.use_occlusion and tc.no_occlusion_steps > 0,
        "geometric_start_step": stage1 and tc.geometric_start_step > 0 and (
            loss.weight_quadrilateral > 0 or loss.weight_triangle > 0),
        # The decay is a phase where the recipe the run was given decays within its own length
        # (a tiny config that never decays loses nothing when it is shortened further).
        "decay_steps": tc.decay_rate != 1 and base.train.decay_steps < base.train.steps,
    }
    return {key: getattr(tc, key) for key, on in used.items() if on}


def _beyond_end(key: str, value: int, steps: int) -> bool:
    # no_occlusion_steps = steps is a recipe of its own (the CPU recipes train without masks
    # throughout); L_q / L_t from the last step on would never be trained on.
    return value >= steps if key == "geometric_start_step" else value > steps


def check_phases(config: Config, base: Config, source: str) -> None:
    """ConfigError (one line) when the run ends before a phase of its recipe begins: a short run
    of a long recipe would silently train another method.  The suggested ``--set`` keeps the
    recipe's proportions."""
    steps = config.train.steps
    phases = _phases_in_use(config, base)
    lost = [key for key, value in phases.items() if _beyond_end(key, value, steps)]
    if steps == 0 or not lost:
        return
    # The recipe's length: the one it was written for, or at least twice its last phase, so that
    # each scaled phase lands inside the run.
    length = max(base.train.steps, 2 * max(phases.values()))
    fix = " ".join(f"--set train.{key}={max(1, value * steps // length)}" for key, value in phases.items())
    why = dict(_PHASES)
    ends = ", ".join(f"train.{key} = {phases[key]} ({why[key]})" for key in lost)
    raise ConfigError(f"{source}: train.steps = {steps} ends before {ends}: scale the phases to the "
                      f"run, e.g. {fix}")


def default_out_dir(config_path: Optional[str]) -> str:
    name = os.path.splitext(os.path.basename(config_path or "run"))[0]
    return os.path.join("runs", name)


def run(args: argparse.Namespace) -> int:
    config = resolve_config(args.config, args.out, args.overrides, args.steps)
    out_dir = args.out or default_out_dir(args.config)
    check_out_dir(out_dir)
    from flow2stereo_tf.training.loop import train  # TensorFlow loads here, not for --help

    try:
        result = train(config, out_dir, progress=not args.no_progress, result_file=args.result,
                       weights_digest=args.weights_digest)
    except TrainingInterrupted as e:
        print(f"flow2stereo train: {e}", file=sys.stderr)
        return 128 + int(e.signal_number)  # the shell's status for a signal
    last = result.metrics[-1] if result.metrics else None
    summary = f"loss {last['loss']:.5g} at step {last['step']}; " if last else ""
    print(f"trained steps {result.start_step} -> {result.final_step}; {summary}"
          f"checkpoint {result.last_checkpoint}; run folder {os.path.abspath(out_dir)}")
    return 0
