"""Paper-style tables of evaluation results, and writers for JSON, CSV, Markdown, LaTeX.

A *row* is ``(name, result)`` where ``result`` is the JSON of
:func:`flow2stereo_tf.evaluation.loop.evaluate_predictor` /
:func:`~flow2stereo_tf.evaluation.loop.evaluate_model`.  Flow uses the columns of the
paper's ablation table (Table 3; Table 1's train columns are a subset):
EPE-all EPE-noc EPE-occ Fl-all Fl-noc, plus Fl-fg Fl-bg when any row has
them (KITTI 2015).  Stereo uses the columns of the paper's stereo table
(Table 2): EPE-all EPE-noc EPE-occ D1-all D1-noc.  The header states the
dataset, the aggregation and the outlier rule.
"""
from __future__ import annotations

import csv
import io
import os
from typing import Dict, List, Optional, Sequence, Tuple

from flow2stereo_tf import atomic
from flow2stereo_tf.atomic import make_folder, write_text
from flow2stereo_tf.errors import DataError
from flow2stereo_tf.evaluation.metrics import FLOW_KEYS, STEREO_KEYS

FLOW_COLUMNS = ("EPE-all", "EPE-noc", "EPE-occ", "Fl-all", "Fl-noc")
FLOW_FG_BG = ("Fl-fg", "Fl-bg")
STEREO_COLUMNS = ("EPE-all", "EPE-noc", "EPE-occ", "D1-all", "D1-noc")

Row = Tuple[str, dict]


def format_value(key: str, value: Optional[float], latex: bool = False) -> str:
    """EPE as px with 2 decimals, Fl / D1 as percent; missing -> '--' (as the paper)."""
    if value is None:
        return "--"
    if key.startswith(("Fl", "D1")):
        return f"{value:.2f}\\%" if latex else f"{value:.2f}%"
    return f"{value:.2f}"


def columns(rows: Sequence[Row]) -> List[Tuple[str, str]]:
    """(section, key) pairs shown for these rows: flow columns, then stereo columns."""
    cols = [("flow", k) for k in FLOW_COLUMNS]
    if any(r.get("flow", {}).get(k) is not None for _, r in rows for k in FLOW_FG_BG):
        cols += [("flow", k) for k in FLOW_FG_BG]
    return cols + [("stereo", k) for k in STEREO_COLUMNS]


def _protocol_text(rows: Sequence[Row]) -> str:
    def one(p):
        return (f"aggregation: {p.get('aggregation', '?')}, "
                f"outlier rule: {_rule_text(p.get('outlier_rule', '?'))}")
    protocols = [r.get("protocol", {}) for _, r in rows]
    datasets = sorted({p.get("dataset", "") for p in protocols if p.get("dataset")})
    texts = sorted({one(p) for p in protocols})
    head = f"dataset: {', '.join(datasets) or '?'}"
    return head + "; " + (texts[0] if len(texts) == 1 else "MIXED - " + " | ".join(texts))


def _rule_text(rule: str) -> str:
    return {"paper": ">3px and >5%", "absolute": ">3px"}.get(rule, rule)


def format_table(rows: Sequence[Row], title: str = "") -> str:
    """A fixed-width text table: one line per row, flow block then stereo block."""
    if not rows:
        raise DataError("no results to put in a table")
    cols = columns(rows)
    name_w = max(6, *(len(n) for n, _ in rows))
    widths = [max(8, len(k)) for _, k in cols]
    n_flow = sum(1 for s, _ in cols if s == "flow")
    flow_w = sum(widths[:n_flow]) + n_flow - 1
    stereo_w = sum(widths[n_flow:]) + len(cols) - n_flow - 1
    lines = []
    if title:
        lines.append(title)
    lines.append(_protocol_text(rows))
    lines.append(" " * name_w + " | " + "Optical flow".center(flow_w) + " | "
                 + "Stereo (d = -u)".center(stereo_w))
    header = [k.rjust(w) for (_, k), w in zip(cols, widths)]
    lines.append("Method".ljust(name_w) + " | " + " ".join(header[:n_flow]) + " | "
                 + " ".join(header[n_flow:]))
    lines.append("-" * len(lines[-1]))
    for name, result in rows:
        cells = [format_value(k, result.get(s, {}).get(k)).rjust(w)
                 for (s, k), w in zip(cols, widths)]
        lines.append(name.ljust(name_w) + " | " + " ".join(cells[:n_flow]) + " | "
                     + " ".join(cells[n_flow:]))
    return "\n".join(lines)


def format_markdown(rows: Sequence[Row], title: str = "") -> str:
    """A GitHub Markdown table with the same columns, protocol stated above it."""
    cols = columns(rows)
    out = []
    if title:
        out.append(f"**{title}**\n")
    out.append(_protocol_text(rows) + "\n")
    out.append("| Method | " + " | ".join(f"{'flow' if s == 'flow' else 'stereo'} {k}"
                                          for s, k in cols) + " |")
    out.append("|---|" + "---:|" * len(cols))
    for name, result in rows:
        out.append(f"| {name} | " + " | ".join(format_value(k, result.get(s, {}).get(k))
                                              for s, k in cols) + " |")
    return "\n".join(out) + "\n"


def format_latex_rows(rows: Sequence[Row]) -> str:
    """LaTeX tabular rows ``Name & v & ... \\\\`` in the column order of :func:`columns`."""
    cols = columns(rows)
    lines = ["% " + _protocol_text(rows),
             "% columns: Method & " + " & ".join(f"{s}:{k}" for s, k in cols)]
    for name, result in rows:
        vals = [format_value(k, result.get(s, {}).get(k), latex=True) for s, k in cols]
        lines.append(_latex_escape(name) + " & " + " & ".join(vals) + " \\\\")
    return "\n".join(lines) + "\n"


def _latex_escape(text: str) -> str:
    for a, b in (("\\", "\\textbackslash{}"), ("&", "\\&"), ("%", "\\%"), ("_", "\\_"),
                 ("#", "\\#"), ("$", "\\$")):
        text = text.replace(a, b)
    return text


def csv_rows(rows: Sequence[Row]) -> List[Dict[str, object]]:
    """One flat dict per row: name, protocol fields, flow/<key>, stereo/<key> (all keys)."""
    out = []
    for name, result in rows:
        p = result.get("protocol", {})
        row: Dict[str, object] = {"name": name}
        for k in ("dataset", "num_images", "aggregation", "outlier_rule", "resize_method"):
            row[k] = p.get(k, "")
        row["inference_size"] = "x".join(map(str, p["inference_size"])) \
            if isinstance(p.get("inference_size"), list) else p.get("inference_size", "")
        for section, keys in (("flow", FLOW_KEYS), ("stereo", STEREO_KEYS)):
            for k in keys:
                v = result.get(section, {}).get(k)
                row[f"{section}/{k}"] = "" if v is None else f"{v:.6g}"
        out.append(row)
    return out


def write_json(path: str, result: dict) -> str:
    """Write one evaluation result (the public schema) as indented JSON; None -> null."""
    return atomic.write_json(path, result, indent=2, allow_nan=True, end="\n")


def read_json(path: str) -> dict:
    """Read a result JSON written by :func:`write_json` (DataError if unusable)."""
    try:
        result = atomic.read_json(path)
    except (OSError, ValueError) as e:
        raise DataError(f"cannot read result JSON {path}: {e}") from None
    if not isinstance(result, dict) or "flow" not in result or "stereo" not in result:
        raise DataError(f"{path} is not an evaluation result (needs 'flow' and 'stereo')")
    return result


def write_csv(path: str, rows: Sequence[Row]) -> str:
    data = csv_rows(rows)
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=list(data[0].keys()))
    writer.writeheader()
    writer.writerows(data)
    return _write_text(path, text.getvalue())


def _write_text(path: str, text: str) -> str:
    make_folder(os.path.dirname(os.path.abspath(path)))
    return write_text(path, text)


def write_markdown(path: str, rows: Sequence[Row], title: str = "") -> str:
    return _write_text(path, format_markdown(rows, title))


def write_latex(path: str, rows: Sequence[Row]) -> str:
    return _write_text(path, format_latex_rows(rows))


def write_all(out_dir: str, stem: str, rows: Sequence[Row], title: str = "") -> Dict[str, str]:
    """Write ``stem.json`` (first row's result, or {name: result} for several),
    ``stem.csv``, ``stem.md``, ``stem.tex`` and ``stem.txt`` into out_dir; returns the paths."""
    base = os.path.join(out_dir, stem)
    payload = rows[0][1] if len(rows) == 1 else {n: r for n, r in rows}
    return {"json": write_json(base + ".json", payload),
            "csv": write_csv(base + ".csv", rows),
            "md": write_markdown(base + ".md", rows, title),
            "tex": write_latex(base + ".tex", rows),
            "txt": _write_text(base + ".txt", format_table(rows, title) + "\n")}
