"""``flow2stereo demo`` and its resumable steps, which the scripts in ``tools/`` reuse.

* :mod:`~flow2stereo_tf.demo.run`: ``run_demo`` (the whole pipeline in one folder: world, teacher,
  targets, student, evaluation, images, SavedModel; ``flow2stereo demo``);
* :mod:`~flow2stereo_tf.demo.runs`: ``train_run`` (resumes a run folder), ``evaluate``,
  ``teacher_targets`` (the teacher's targets of stage 2);
* :mod:`~flow2stereo_tf.demo.cache`: ``cached(done_path, compute)`` - one JSON done file per
  finished piece of work, so a re-run skips it;
* :mod:`~flow2stereo_tf.demo.world`: ``ensure_world`` (render the synthetic world once);
* :mod:`~flow2stereo_tf.demo.baselines`: ``cached_baselines`` (zero flow, OpenCV);
* :mod:`~flow2stereo_tf.demo.records`: ``write_record`` (a JSON record stamped with its
  provenance, written by ``atomic.write_json``), ``with_provenance``;
* :mod:`~flow2stereo_tf.demo.provenance`: CPU, UTC date, git commit, command, versions;
* :mod:`~flow2stereo_tf.demo.logger`: ``logger(tag)``, the one ``[tag] message`` log;
* :mod:`~flow2stereo_tf.demo.figure`: the demo's labelled figure.

What only the tools do with these steps (train then evaluate in one call, the metrics of a
result, gathering a record's rows) is ``tools/lab/runs.py``, beside the package and not
installed.  Nothing is imported here: ``import flow2stereo_tf.demo`` stays cheap.
"""

from flow2stereo_tf.lazy import public_names

__all__, __getattr__, __dir__ = public_names(__name__, {
    "run": ("DEFAULT_OUT", "PRESETS", "run_demo"),
    "runs": ("evaluate", "teacher_targets", "train_run"),
    "cache": ("cached",),
    "world": ("ensure_world",),
    "baselines": ("ROW_NAMES", "cached_baselines"),
    "records": ("with_provenance", "write_record"),
    "provenance": ("provenance",),
    "logger": ("Log", "logger"),
}, modules=("figure",))
