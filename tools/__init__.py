"""The research scripts beside the package: run each from the repository root as
``python -m tools.<name>`` (for example ``python -m tools.reproduce_ablation --scale tiny``).
Users' scripts sit here, experiments in :mod:`tools.experiments`, upkeep in :mod:`tools.dev`;
tools/README.md is the index.

They parse arguments and print; what they share is the harness in :mod:`tools.lab`, and what
they use of the library is its public names (``flow2stereo_tf.<module>.<name>``, no private
ones).  Not installed: ``pip install .`` ships ``flow2stereo_tf`` only.
"""
