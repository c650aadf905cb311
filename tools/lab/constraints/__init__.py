"""Diagnostics of the geometric constraints on a synthetic world's exact maps.

``samples``: the 4-view samples with their 12 exact maps; ``gradients``: the losses' gradients
with respect to the flows; ``residuals``: confident pixels and L_q / L_t residuals;
``diagnosis``: the report of ``tools/experiments/diagnose_constraints.py``; ``consistency``: how much of a
teacher's error the constraints can see (``tools/experiments/error_consistency.py``).
"""
