"""The research harness of the scripts in ``tools/`` (not installed; the library never imports it).

* ``bench/`` (``tools.bench``, ``tools.experiments.step_breakdown``) and ``constraints/``
  (``tools.experiments.diagnose_constraints``, ``tools.experiments.error_consistency``, ``tools.experiments.bf16_gradients``);
* :mod:`.seeds`, :mod:`.claims`: multi-seed means and spreads, and the paper's ablation claims;
* :mod:`.checkpoints`, :mod:`.curves`: a run's checkpoints and their learning curve;
* :mod:`.doc_tables` (the marked tables of README and docs, from docs/runs records) and
  :mod:`.result_tables` (the experiment tables);
* :mod:`.multi_worker`: two training workers on loopback (``tools.experiments.multi_worker``);
* :mod:`.stage2_references` (stage 2's fill references), :mod:`.occlusion_breakdown` (where a flow's
  error lies), :mod:`.runs` (train then evaluate, a result's metrics, a record's rows),
  :mod:`.oracle_targets` (stage 2 with ground-truth targets), :mod:`.motorcycle` (the Middlebury
  Motorcycle pair as an evaluation sample).

What the demo needs (train, evaluate, cache, records with provenance) is the library's
:mod:`flow2stereo_tf.demo`.
"""
