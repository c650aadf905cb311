"""KITTI-style evaluation: metrics, the evaluation loop, paper-style tables, baselines, submissions.

* :mod:`.metrics` - EPE, Fl, D1 (all/noc/occ, fg/bg) and their accumulator;
* :mod:`.loop` - :func:`evaluate_model` / :func:`evaluate_predictor` over samples;
* :mod:`.samples` - evaluation samples from arrays, and the Middlebury Motorcycle pair;
* :mod:`.tables` - tables in the paper's layout, and JSON/CSV/Markdown/LaTeX writers;
* :mod:`.baselines` - zero flow, OpenCV DIS / SGBM as predictors;
* :mod:`.submission` - KITTI benchmark submission folders.
"""
