"""Build the demo figure (docs/images/demo.png) from a ``flow2stereo demo`` output folder.

    python -m tools.dev.demo_figure DEMO_OUT docs/images/demo.png [--min-width 384] [--save-inputs]

Layout and colour scales: ``flow2stereo_tf.demo.figure``.  ``--save-inputs`` also
writes the arrays it used to DEMO_OUT/images/figure_inputs.npz (read first on the next call).
"""
from __future__ import annotations

import argparse
import os
import sys

from flow2stereo_tf.errors import Flow2StereoError  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("demo_out", help="the demo's output folder (flow2stereo demo --out)")
    parser.add_argument("png", help="where to write the figure")
    parser.add_argument("--min-width", type=int, default=384, help="smallest panel width in px")
    parser.add_argument("--save-inputs", action="store_true",
                        help="write the arrays used to DEMO_OUT/images/figure_inputs.npz")
    args = parser.parse_args(argv)
    from flow2stereo_tf.atomic import make_folder
    from flow2stereo_tf.data import write_image
    from flow2stereo_tf.demo import figure as df
    try:
        inputs = df.inputs_from_demo(args.demo_out)
        if args.save_inputs:
            df.save_inputs(os.path.join(args.demo_out, df.INPUTS_FILE), inputs)
        figure, _ = df.build_figure(inputs, min_width=args.min_width)
        make_folder(os.path.dirname(os.path.abspath(args.png)))
        write_image(args.png, figure)
    except Flow2StereoError as e:
        print(f"demo_figure: {e}", file=sys.stderr)
        return 2
    print(args.png)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
