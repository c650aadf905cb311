"""``flow2stereo make-synthetic OUT``: render the synthetic stereo-video world.

Example::

    flow2stereo make-synthetic data/synth --scenes 20 --size 128x384 --seed 0 --difficulty medium
    flow2stereo make-synthetic data/easy --difficulty easy --option noise=0 --option objects=2-4
    flow2stereo make-synthetic data/synth --scenes 5 --overwrite     # replace the world in data/synth
    flow2stereo make-synthetic data/folders --layout folders   # training frames as sequences/*/{left,right}/

OUT must be new or empty: a previous world there is replaced only with ``--overwrite``
(which deletes just the world's own folders and world.json), and a non-empty folder
that is not a world is refused.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
from typing import Dict, Tuple

from flow2stereo_tf.config import parse_size
from flow2stereo_tf.data.synthetic.scene import LAYOUTS, PRESETS, WorldOptions
from flow2stereo_tf.errors import ConfigError


def parse_option(text: str) -> Tuple[str, object]:
    """'key=value' for a WorldOptions field; ranges as 'lo-hi' or 'lo,hi'; booleans true/false."""
    if "=" not in text:
        raise ConfigError(f"--option must be KEY=VALUE, got {text!r}")
    key, value = (s.strip() for s in text.split("=", 1))
    fields = {f.name: f for f in dataclasses.fields(WorldOptions)}
    if key not in fields:
        raise ConfigError(f"--option {key!r} is not a world option; known: {', '.join(sorted(fields))}")
    default = getattr(WorldOptions(), key)
    try:
        if isinstance(default, bool):
            if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError
            return key, value.lower() in ("true", "1", "yes")
        if isinstance(default, tuple):
            sep = "," if "," in value else "-"
            lo, hi = value.split(sep) if sep in value else (value, value)
            cast = type(default[0])
            return key, (cast(lo), cast(hi))
        return key, type(default)(value)
    except ValueError:
        raise ConfigError(f"--option {key}: cannot read {value!r} as {type(default).__name__}"
                          + (" range (lo-hi)" if isinstance(default, tuple) else "")) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", metavar="OUT", help="output root (KITTI 2015 layout inside)")
    parser.add_argument("--scenes", type=int, default=20, help="number of scenes (default 20)")
    parser.add_argument("--size", default="128x384", help="HxW image size (default 128x384)")
    parser.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    parser.add_argument("--difficulty", default="medium", choices=sorted(PRESETS),
                        help="preset of the world knobs (default medium, the ablation world)")
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                        help="override one world knob, e.g. noise=0, objects=2-4, sky=false "
                             "(repeatable; see docs/synthetic.md)")
    parser.add_argument("--correspondences", default="first", choices=("all", "first", "none"),
                        help="4-view samples that get the 12 exact maps as .npz: all 15 per scene "
                             "(~40 MB/scene at 128x384), the first (default) or none")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                        help="parallel processes (default min(2, CPUs)); output does not depend on it")
    parser.add_argument("--layout", default="kitti", choices=LAYOUTS,
                        help="how the training frames are stored: kitti (the KITTI 2015 multi-view "
                             "tree, [data] dataset = synthetic; default) or folders (sequences/*/left "
                             "and right, [data] dataset = folders)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the synthetic world already in OUT (deletes its scenes first; "
                             "a non-empty folder without world.json is never touched)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")


def run(args: argparse.Namespace) -> int:
    from flow2stereo_tf.data.synthetic.dataset import render_world
    from flow2stereo_tf.data.synthetic.stats import format_statistics

    size = parse_size(args.size, "--size")
    overrides: Dict[str, object] = dict(parse_option(o) for o in args.option)
    world = render_world(args.out, scenes=args.scenes, size=size, seed=args.seed,
                         difficulty=args.difficulty, correspondences=args.correspondences,
                         workers=args.workers, progress=not args.quiet,
                         overwrite=args.overwrite, layout=args.layout, **overrides)
    if not args.quiet:
        mb = sum(world["disk_bytes"].values()) / 1e6
        print(f"wrote {world['scenes']} scenes ({size[0]}x{size[1]}, {args.difficulty}) to {args.out} "
              f"in {world['render_seconds']:.1f} s, {mb:.1f} MB")
        print(format_statistics(world["statistics"]))
        dataset = "folders" if args.layout == "folders" else "synthetic"
        print(f"train on it with --set data.dataset={dataset} --set data.root={args.out}")
    return 0
