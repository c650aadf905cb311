"""Seed statistics of multi-seed experiments: the mean and spread (max - min) of each group."""
from __future__ import annotations

import statistics
from typing import Dict, List, Optional, Sequence


def group_mean(rows: Sequence[dict], kind: str, key: str) -> Optional[dict]:
    """{"mean", "spread", "n"} of ``row[kind][key]`` over ``rows`` (None when empty)."""
    values = [r[kind][key] for r in rows]
    if not values:
        return None
    return {"mean": statistics.fmean(values), "spread": max(values) - min(values), "n": len(values)}


def seed_summary(rows: Sequence[dict], group_fields: Sequence[str], reported: Dict[str, Sequence[str]],
                 defaults: Optional[dict] = None) -> List[dict]:
    """Per group of ``rows`` (equal ``group_fields``): the fields, "seeds", and the mean and spread
    (max - min over seeds) of each ``reported`` metric, as "<kind> <key> mean" / "... spread"."""
    defaults = defaults or {}
    groups: Dict[tuple, List[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r.get(f, defaults.get(f)) for f in group_fields), []).append(r)
    out = []
    for values, members in sorted(groups.items()):
        entry = {**dict(zip(group_fields, values)), "seeds": len(members)}
        for kind, keys in reported.items():
            for key in keys:
                g = group_mean(members, kind, key)
                entry[f"{kind} {key} mean"], entry[f"{kind} {key} spread"] = g["mean"], g["spread"]
        out.append(entry)
    return out


def common_steps(rows: List[dict]) -> Optional[int]:
    """The step count most rows share (ties: the larger): runs of other lengths (a longer probe)
    are not averaged with the experiment's seeds."""
    counts: Dict[int, int] = {}
    for r in rows:
        counts[r["steps"]] = counts.get(r["steps"], 0) + 1
    return max(counts, key=lambda k: (counts[k], k)) if counts else None
