"""Upkeep of the repository: doc tables, test goldens, tolerance sweeps (``python -m tools.dev.<name>``)."""
