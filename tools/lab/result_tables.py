"""Markdown tables of the recorded multi-seed experiments (docs/reproduction.md and README).

``stage1_table``: a stage-1 record (``tools/experiments/constraint_branches.py``): the warm teacher, the
baselines, one row per branch setting with the seed mean and half the spread (max - min) of
each column, and the change of the mean against the L_p branch.  ``stage2_table``: a stage-2
record (``tools/stage2_variants.py``): each teacher, its fills, its students and the oracle
students started from it, with the change against the teacher.  ``occlusion_split_table``:
the same rows' flow EPE on non-occluded, in-frame occluded and out-of-frame occluded pixels.
"""
from __future__ import annotations

import statistics

from tools.lab.claims import BASELINE_SETTING, branch_setting, setting_label

FLOW = ("EPE-noc", "EPE-occ", "EPE-all", "Fl-noc")
STEREO = ("EPE-noc", "D1-all")
PERCENT = {"Fl-noc", "Fl-all", "D1-all"}


def _cell(values, key):
    mean = statistics.fmean(values)
    unit = " %" if key in PERCENT else ""
    if len(values) == 1:
        return f"{mean:.3f}{unit}" if not unit else f"{mean:.2f}{unit}"
    spread = max(values) - min(values)
    return f"{mean:.3f} ± {spread / 2:.3f}" if not unit else f"{mean:.2f} ± {spread / 2:.2f}{unit}"


def _columns():
    return [("flow", k) for k in FLOW] + [("stereo", k) for k in STEREO]


def _header(first):
    cols = _columns()
    head = f"| {first} | seeds | " + " | ".join(f"{kind} {key}" for kind, key in cols) + " |"
    return head + "\n|" + "---|" * (len(cols) + 2)


def _row(label, rows, reference=None, seeds=None):
    """``reference``: the row the change in brackets is against (None: no change)."""
    cells = []
    for kind, key in _columns():
        values = [r[kind][key] for r in rows]
        cell = _cell(values, key)
        if reference is not None:
            change = statistics.fmean(values) / reference[kind][key] - 1
            cell += f" ({change:+.1%})"
        cells.append(cell)
    return f"| {label} | {len(rows) if seeds is None else seeds} | " + " | ".join(cells) + " |"


def _single(label, result):
    cells = [_cell([result[kind][key]], key) for kind, key in _columns()]
    return f"| {label} | - | " + " | ".join(cells) + " |"


def stage1_table(record) -> str:
    lines = [_header("stage 1 (from the warm teacher)")]
    base = record.get("baselines") or {}
    for name, label in (("zero_flow", "zero flow"), ("opencv", "OpenCV DIS / SGBM")):
        if name in base:
            lines.append(_single(label, base[name]))
    if record.get("warm_teacher"):
        lines.append(_single(f"warm L_p teacher (step {record['warm_teacher']['steps']})",
                             record["warm_teacher"]))
    groups = {}
    for b in record["branches"]:
        key = branch_setting(b) + (b["steps"],)
        groups.setdefault(key, []).append(b)
    lp = {}
    for key, rows in groups.items():
        if key[:-1] == BASELINE_SETTING:
            lp[key[-1]] = {kind: {k: statistics.fmean(r[kind][k] for r in rows) for k in keys}
                         for kind, keys in (("flow", FLOW), ("stereo", STEREO))}
    for key, rows in sorted(groups.items(), key=lambda kv: (kv[0][-1], kv[0][0] != "L_p", kv[0])):
        label = f"+{key[-1]}: {setting_label(*key[:-1])}"
        lines.append(_row(label, rows, None if key[:-1] == BASELINE_SETTING else lp.get(key[-1])))
    return "\n".join(lines)


def _student_label(variant, steps, batch, lever, teacher=""):
    who = "oracle " if teacher == "oracle" else ""
    return f"  {who}{variant}{' + ' + lever if lever else ''} ({steps} steps, batch {batch})"


def stage2_table(record) -> str:
    """Each teacher, its fill references (no learning), its students, and the oracle students
    initialised from it (ground-truth targets); changes against the teacher."""
    lines = [_header("stage 2")]
    fills = record.get("fills", [])
    for teacher in record["teachers"]:
        lines.append(_single(f"teacher {teacher['loss']}", teacher))
        for f in fills:
            if f.get("checkpoint") == teacher["checkpoint"]:
                lines.append(_row(f"  teacher + {f['method']} fill (no learning)", [f], teacher,
                                  seeds="-"))
        groups = {}
        for s in record["students"]:
            mine = s["teacher"] == teacher["loss"] or (
                s["teacher"] == "oracle" and s.get("init") == teacher["checkpoint"])
            if mine:
                key = (s["teacher"] == "oracle", s["variant"], s["steps"], s.get("batch"),
                       s.get("lever", ""))
                groups.setdefault(key, []).append(s)
        for (oracle, variant, steps, batch, lever), rows in sorted(groups.items()):
            lines.append(_row(_student_label(variant, steps, batch, lever,
                                             "oracle" if oracle else ""), rows, teacher))
    for f in fills:
        if f.get("checkpoint") is None:
            lines.append(_row(f"ground truth's non-occluded flow + {f['method']} fill", [f],
                              seeds="-"))
    return "\n".join(lines)


SPLIT = ("noc", "occ-in-frame", "occ-out-of-frame")


def occlusion_split_table(record) -> str:
    """Flow EPE on non-occluded, in-frame occluded and out-of-frame occluded pixels (seed means)
    of every row of the stage-2 record that has the split, with each region's share."""
    def cells(rows):
        out = []
        for r in SPLIT:
            values = [row["occlusion_split"][r]["EPE"] for row in rows]
            out.append(_cell(values, r))
        return out
    head = ("| stage 2, flow EPE by region | seeds | " + " | ".join(SPLIT) + " |\n|"
            + "---|" * (len(SPLIT) + 2))
    lines = [head]
    shares = None
    for t in record["teachers"]:
        if "occlusion_split" not in t:
            continue
        shares = shares or t["occlusion_split"]
        lines.append(f"| teacher {t['loss']} | - | " + " | ".join(cells([t])) + " |")
        for f in record.get("fills", []):
            if f.get("checkpoint") == t["checkpoint"]:
                lines.append(f"|   teacher + {f['method']} fill | - | " + " | ".join(cells([f])) + " |")
        groups = {}
        for s in record["students"]:
            if "occlusion_split" in s and (s["teacher"] == t["loss"] or (
                    s["teacher"] == "oracle" and s.get("init") == t["checkpoint"])):
                key = (s["teacher"] == "oracle", s["variant"], s["steps"], s.get("batch"),
                       s.get("lever", ""))
                groups.setdefault(key, []).append(s)
        for (oracle, variant, steps, batch, lever), rows in sorted(groups.items()):
            label = _student_label(variant, steps, batch, lever, "oracle" if oracle else "")
            lines.append(f"| {label} | {len(rows)} | " + " | ".join(cells(rows)) + " |")
    for f in record.get("fills", []):
        if f.get("checkpoint") is None:
            lines.append(f"| ground truth + {f['method']} fill | - | " + " | ".join(cells([f])) + " |")
    if shares:
        lines.append("| share of the valid pixels | | " + " | ".join(
            f"{100 * shares[r]['share']:.1f} %" for r in SPLIT) + " |")
    return "\n".join(lines)


def _groups(record, teacher):
    """{(oracle, variant, steps, batch, lever): [rows]} of the students, controls and oracle
    students of ``teacher`` (oracle students: those initialised from its checkpoint)."""
    groups = {}
    for s in record["students"]:
        if s["teacher"] == teacher["loss"] or (
                s["teacher"] == "oracle" and s.get("init") == teacher["checkpoint"]):
            key = (s["teacher"] == "oracle", s["variant"], s["steps"], s.get("batch"),
                   s.get("lever", ""))
            groups.setdefault(key, []).append(s)
    return groups


def _mean_row(rows):
    return {kind: {k: statistics.fmean(r[kind][k] for r in rows) for k in keys}
            for kind, keys in (("flow", FLOW), ("stereo", STEREO))}


def stage2_control_table(record) -> str:
    """Each teacher, its fills, and every student and oracle student with the change of its seed
    mean against the control of the same length (the teacher continued with its own stage-1
    loss for the students' steps: the issue's yardstick), not against the teacher."""
    lines = [_header("stage 2 (change against the control)")]
    fills = record.get("fills", [])
    for teacher in record["teachers"]:
        groups = _groups(record, teacher)
        controls = {steps: _mean_row(rows) for (oracle, variant, steps, _, lever), rows
                    in groups.items() if variant == "control" and not lever}
        lines.append(_single(f"teacher {teacher['loss']}", teacher))
        for f in fills:
            if f.get("checkpoint") == teacher["checkpoint"]:
                lines.append(_row(f"  teacher + {f['method']} fill (no learning)", [f],
                                  seeds="-"))
        for (oracle, variant, steps, batch, lever), rows in sorted(
                groups.items(), key=lambda kv: (kv[0][1] != "control", kv[0])):
            label = (f"  control: stage 1 continued ({steps} steps, batch {batch})"
                     if variant == "control" else
                     _student_label(variant, steps, batch, lever, "oracle" if oracle else ""))
            reference = None if variant == "control" else controls.get(steps)
            lines.append(_row(label, rows, reference))
    return "\n".join(lines)


def out_of_frame_bins_table(record) -> str:
    """Flow EPE of the out-of-frame pixels by how far their match lands outside the frame (seed
    means), each bin's share of them, and the share of each bin among the pixels a training patch
    hallucinates (``patch_bins``): what the evaluation asks against what the proxy task poses."""
    first = next(t for t in record["teachers"] if "occlusion_split" in t)
    bins = list(first["occlusion_split"]["out-of-frame bins"])
    head = ("| out-of-frame pixels, flow EPE by distance outside | seeds | "
            + " | ".join(f"{b} px" for b in bins) + " |\n|" + "---|" * (len(bins) + 2))
    lines = [head]

    def row(label, rows, seeds):
        cells = [_cell([r["occlusion_split"]["out-of-frame bins"][b]["EPE"] for r in rows], b)
                 for b in bins]
        return f"| {label} | {seeds} | " + " | ".join(cells) + " |"
    for t in record["teachers"]:
        lines.append(row(f"teacher {t['loss']}", [t], "-"))
        for (oracle, variant, steps, batch, lever), rows in sorted(
                _groups(record, t).items(), key=lambda kv: (kv[0][1] != "control", kv[0])):
            label = (f"  control ({steps} steps)" if variant == "control" else
                     _student_label(variant, steps, batch, lever, "oracle" if oracle else ""))
            lines.append(row(label, rows, len(rows)))
    shares = first["occlusion_split"]["out-of-frame bins"]
    lines.append("| share of the out-of-frame pixels (evaluation) | | " + " | ".join(
        f"{100 * shares[b]['share']:.1f} %" for b in bins) + " |")
    for p in record.get("patch_bins", []):
        lines.append(f"| share of the patch's hallucinated pixels ({p['targets']} targets, "
                     f"patch {p['patch'][0]}x{p['patch'][1]} of crop {p['crop'][0]}x{p['crop'][1]}) | | "
                     + " | ".join(f"{100 * p['bins'][b]['share']:.1f} %" for b in bins) + " |")
    return "\n".join(lines)
