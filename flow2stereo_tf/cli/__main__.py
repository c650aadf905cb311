"""``python -m flow2stereo_tf.cli``: the same as the ``flow2stereo`` command."""
import sys

from flow2stereo_tf.cli import main

sys.exit(main())
