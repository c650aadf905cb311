"""JSON files of the demo and the tools: written atomically, records stamped with their provenance.

A file is written by ``atomic.write_json`` (a temporary in its folder, checked, fsynced and
renamed over the target), so a crash or a full disk leaves either the old file or the new one,
never half of one; a reader (or a re-run) never sees a truncated cache or record.
"""
from __future__ import annotations

import sys
from typing import Optional, Sequence

from flow2stereo_tf import atomic
from flow2stereo_tf.demo.provenance import provenance


def with_provenance(record: dict, args: Optional[Sequence[str]] = None) -> dict:
    """``record`` plus ``"provenance"`` (see ``demo.provenance``) of this process.

    ``args``: the command's arguments when they are not ``sys.argv[1:]`` (a tool's
    ``main(argv)`` called with its own list); the program is ``sys.argv[0]`` either way.
    """
    return {**record, "provenance": provenance(None if args is None else [sys.argv[0], *args])}


def write_record(paths, record: dict, args: Optional[Sequence[str]] = None,
                 allow_nan: bool = False) -> dict:
    """Write ``record`` with its provenance to each of ``paths`` (a path or several; empty
    ones are skipped); returns the record as written.  ``args``: see :func:`with_provenance`."""
    stamped = with_provenance(record, args)
    for path in ([paths] if isinstance(paths, str) else paths):
        if path:
            atomic.write_json(path, stamped, allow_nan=allow_nan)
    return stamped
