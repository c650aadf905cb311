"""Experiment scripts and the documentation built from their records (docs/runs)."""
