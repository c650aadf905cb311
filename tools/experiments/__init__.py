"""One-off experiments and the measurements behind docs/runs records (``python -m tools.experiments.<name>``)."""
