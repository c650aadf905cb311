"""The differences between two code paths that the tests bound, summarised over draws.

A test that compares floats from two code paths (or two devices) checks each difference with the
``gap`` fixture of tests/conftest.py, which records one entry per check::

    {"test": "tests/test_x.py::test_y", "params": {...}, "quantity": "flow, max |a - b| px",
     "draw": 0, "measured": 1.2e-6, "bound": 1e-5, "flips": "none", "planted": false}

``tools/dev/tolerance_sweep.py`` runs those tests over several draws (seeds or scenes) and again with
the bug each test exists for planted; :func:`summarise` makes one row per test and quantity: the
worst draw (the smallest margin, bound / measured) and the smallest difference the planted bug
made.  A bound is sound when it sits well above the worst draw and well below the bug.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence


def margin(bound: float, measured: float) -> Optional[float]:
    """bound / measured; None when the two paths agreed exactly (measured 0)."""
    return None if measured <= 0 else bound / measured


def _tighter(a: Optional[float], b: Optional[float]) -> bool:
    """Margin ``a`` is smaller than ``b`` (None, an exact agreement, is the largest)."""
    return a is not None and (b is None or a < b)


def summarise(gaps: Sequence[dict], planted: Sequence[dict] = ()) -> List[dict]:
    """One row per (test, quantity), in the order first seen: ``draws`` (how many checks),
    ``bound``, ``measured`` and ``margin`` of the worst one, ``worst`` (its draw and params),
    ``flips``, and ``bug`` / ``bug_over_bound`` (the planted bug's smallest difference and its
    ratio to the bound; None when the test plants no bug)."""
    rows: Dict[tuple, dict] = {}
    for g in gaps:
        m = margin(g["bound"], g["measured"])
        row = rows.get((g["test"], g["quantity"]))
        if row is None:
            row = rows[(g["test"], g["quantity"])] = {
                "test": g["test"], "quantity": g["quantity"], "flips": g["flips"], "draws": 0,
                "bug": None, "bug_over_bound": None}
        row["draws"] += 1
        if row["draws"] == 1 or _tighter(m, row["margin"]):
            row.update(bound=g["bound"], measured=g["measured"], margin=m,
                       worst={"draw": g["draw"], "params": g["params"]})
    for g in planted:
        row = rows.get((g["test"], g["quantity"]))
        if row is not None and (row["bug"] is None or g["measured"] / g["bound"] < row["bug_over_bound"]):
            row.update(bug=g["measured"], bug_over_bound=g["measured"] / g["bound"])
    return list(rows.values())


def _num(x: Optional[float]) -> str:
    return "-" if x is None else f"{x:.2g}"


def _ratio(x: Optional[float], exact: str = "exact") -> str:
    return exact if x is None else f"{x:,.0f}x" if x >= 10 else f"{x:.1f}x"


def _short(test: str) -> str:
    return test.replace("tests/", "", 1)


def rows_text(rows: Sequence[dict]) -> str:
    """The sweep's rows as fixed-width text (the tool prints it)."""
    head = ("test :: quantity", "draws", "bound", "worst", "margin", "bug", "bug/bound")
    body = [(f"{_short(r['test'])} :: {r['quantity']}", str(r["draws"]), _num(r["bound"]),
             _num(r["measured"]), _ratio(r["margin"]), _num(r["bug"]),
             "-" if r["bug"] is None else _ratio(r["bug_over_bound"])) for r in rows]
    widths = [max(len(c[i]) for c in (head, *body)) for i in range(len(head))]
    fmt = lambda cells: "  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                                  for i, (c, w) in enumerate(zip(cells, widths)))
    return "\n".join([fmt(head), "-" * (sum(widths) + 2 * len(widths) - 2)] + [fmt(c) for c in body])


def tolerance_table(records: Sequence[dict]) -> str:
    """The docs' table of a ``tools/dev/tolerance_sweep.py`` record: per test and quantity the bound,
    the worst of the draws, the margin, the planted bug and the discrete decisions, then the CPU."""
    (record,) = records
    lines = ["| test | compared | bound | worst of the draws | margin | bug planted | bug / bound "
             "| discrete decisions |", "|---|---|---|---|---|---|---|---|"]
    for r in record["rows"]:
        bug = "- | -" if r["bug"] is None else f"{_num(r['bug'])} | {_ratio(r['bug_over_bound'])}"
        lines.append(f"| `{_short(r['test'])}` | {r['quantity']} | {_num(r['bound'])} | "
                     f"{_num(r['measured'])} ({r['draws']}) | {_ratio(r['margin'])} | "
                     f"{bug} | {r['flips']} |")
    cpu = record["provenance"]["cpu"]
    lines += ["", f"Measured on {cpu['model']} [{' '.join(cpu['flags'])}], {cpu['cores']} cores, "
              f"{record['provenance']['date'][:10]}, commit {record['provenance']['commit'][:10]}: "
              f"`{record['provenance']['command']}` ({record['draws']} draws each; the cores were shared, "
              "which changes no number here)."]
    return "\n".join(lines)
