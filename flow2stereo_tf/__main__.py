"""``python -m flow2stereo_tf``: the same as the ``flow2stereo`` command (e.g. where the
environment's scripts folder is not on PATH)."""
import sys

from flow2stereo_tf.cli import main

sys.exit(main())
