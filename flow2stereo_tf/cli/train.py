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
from flow2stereo_tf.cli.options import add_config, add_no_progress, add_overrides, parse_overrides
from flow2stereo_tf.config import CONFIG_FILENAME, Config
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
    config = Config.from_ini(config_path)
    config = config.override(parse_overrides(overrides), source="--set")
    if steps is not None:
        if steps < 0:
            raise ConfigError(f"--steps must be >= 0, got {steps}")
        config = config.override({"train.steps": steps}, source="--steps")
    return config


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
