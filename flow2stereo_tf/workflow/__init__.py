"""The experiment harness: what the demo and every experiment tool in ``tools/`` share.

* :mod:`~flow2stereo_tf.experiments.runs`: ``train_run`` (resumes a run folder),
  ``evaluate``, ``train_and_evaluate``, ``teacher_targets`` (stage 2's teacher files), ``metrics``;
* :mod:`~flow2stereo_tf.experiments.cache`: ``cached(done_path, compute)`` - one JSON done file
  per finished piece of work, so a re-run skips it - and ``gather`` (the rows of a record);
* :mod:`~flow2stereo_tf.experiments.world`: ``ensure_world`` (render the synthetic world once);
* :mod:`~flow2stereo_tf.experiments.baselines`: ``cached_baselines`` (zero flow, OpenCV);
* :mod:`~flow2stereo_tf.experiments.records`: ``write_json`` (atomic), ``read_json``,
  ``write_record`` (a record stamped with its provenance);
* :mod:`~flow2stereo_tf.experiments.provenance`: CPU, UTC date, git commit, command, versions;
* :mod:`~flow2stereo_tf.experiments.logger`: ``logger(tag)``, the one ``[tag] message`` log;
* :mod:`~flow2stereo_tf.experiments.doc_tables`: the marked tables of README and docs, written
  from the records; :mod:`~flow2stereo_tf.experiments.demo_figure`: the demo's labelled figure;
* :mod:`~flow2stereo_tf.experiments.seeds`, :mod:`~flow2stereo_tf.experiments.claims`:
  multi-seed means and spreads, and the paper's ablation claims on them;
* :mod:`~flow2stereo_tf.experiments.checkpoints`, :mod:`~flow2stereo_tf.experiments.curves`:
  a run's checkpoints and their learning curve;
* ``bench/`` (``tools/bench.py``, ``tools/step_breakdown.py``) and ``constraints/``
  (``tools/diagnose_constraints.py``, ``tools/error_consistency.py``).

Nothing is imported here: ``import flow2stereo_tf.experiments`` stays cheap.
"""
