"""The demo's resumable steps, which the scripts in ``tools/`` reuse.

* :mod:`~flow2stereo_tf.workflow.runs`: ``train_run`` (resumes a run folder),
  ``evaluate``, ``train_and_evaluate``, ``teacher_targets`` (stage 2's teacher files), ``metrics``;
* :mod:`~flow2stereo_tf.workflow.cache`: ``cached(done_path, compute)`` - one JSON done file
  per finished piece of work, so a re-run skips it - and ``gather`` (the rows of a record);
* :mod:`~flow2stereo_tf.workflow.world`: ``ensure_world`` (render the synthetic world once);
* :mod:`~flow2stereo_tf.workflow.baselines`: ``cached_baselines`` (zero flow, OpenCV);
* :mod:`~flow2stereo_tf.workflow.records`: ``write_json`` (atomic), ``read_json``,
  ``write_record`` (a record stamped with its provenance);
* :mod:`~flow2stereo_tf.workflow.provenance`: CPU, UTC date, git commit, command, versions;
* :mod:`~flow2stereo_tf.workflow.logger`: ``logger(tag)``, the one ``[tag] message`` log;
* :mod:`~flow2stereo_tf.workflow.demo_figure`: the demo's labelled figure.

The research harness (benchmarks, diagnostics, claims, doc tables, ...) is ``tools/lab``, beside
the package and not installed.  Nothing is imported here: ``import flow2stereo_tf.workflow``
stays cheap.
"""

from flow2stereo_tf.lazy import public_names

__all__, __getattr__, __dir__ = public_names(__name__, {
    "runs": ("evaluate", "metrics", "teacher_targets", "train_and_evaluate", "train_run"),
    "cache": ("cached", "gather"),
    "world": ("ensure_world",),
    "baselines": ("ROW_NAMES", "cached_baselines", "metrics_of"),
    "records": ("read_json", "with_provenance", "write_json", "write_record"),
    "provenance": ("provenance",),
    "logger": ("Log", "logger"),
}, modules=("demo_figure",))
