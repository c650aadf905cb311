"""KITTI-style evaluation: metrics, the evaluation loop, paper-style tables, baselines, submissions.

* :mod:`.metrics` - EPE, Fl, D1 (all/noc/occ, fg/bg) and their accumulator;
* :mod:`.loop` - :func:`evaluate_model` / :func:`evaluate_predictor` over samples;
* :mod:`.samples` - evaluation samples from arrays, and the Middlebury Motorcycle pair;
* :mod:`.tables` - tables in the paper's layout, and JSON/CSV/Markdown/LaTeX writers;
* :mod:`.baselines` - zero flow, OpenCV DIS / SGBM as predictors;
* :mod:`.submission` - KITTI benchmark submission folders.
"""

from flow2stereo_tf.lazy import public_names

__all__, __getattr__, __dir__ = public_names(__name__, {
    "metrics": ("MetricAccumulator", "disparity_metrics", "flow_metrics"),
    "loop": ("evaluate_model", "evaluate_samples", "model_flow_fn", "pair_predictor"),
    "size_policy": ("evaluation_config",),
    "tables": ("format_table", "write_all"),
    "baselines": ("baseline_results",),
    "submission": ("submit_model", "write_submission"),
})
