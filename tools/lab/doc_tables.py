"""Tables and figures of the docs, written from the records in docs/runs.

A marked block in README.md or docs/*.md is the text between ``<!-- name -->`` and
``<!-- end name -->``.  Each block is registered as a :class:`Block`: the document, the
marker, the records it reads and the function that renders them.  :func:`fill` rewrites
every block from its records; :func:`stale_blocks` lists the blocks whose text differs
(what ``tools/dev/fill_experiment_tables.py --check`` and the tests report).

A block whose opening marker ends its line holds lines (a table, a code block); one whose
marker is followed by text on the same line is an inline cell (a number in a sentence).
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Sequence, Tuple

from flow2stereo_tf import hardware
from flow2stereo_tf.atomic import write_text
from flow2stereo_tf.errors import DataError
from flow2stereo_tf.evaluation.tables import format_table

NOT_MEASURED = "not measured"
_MARKER = re.compile(r"<!-- (?!end )([a-z0-9][a-z0-9-]*) -->")


@dataclass(frozen=True)
class Block:
    """A marked block: ``doc`` (relative to the repository root), ``marker``, the records
    it is written from (relative to docs/runs) and ``render(records) -> text``."""
    doc: str
    marker: str
    records: Tuple[str, ...]
    render: Callable[[Sequence[dict]], str]


# ---------------------------------------------------------------------------- markers

def _pattern(marker: str) -> "re.Pattern":
    return re.compile(rf"(<!-- {re.escape(marker)} -->)(.*?)(<!-- end {re.escape(marker)} -->)", re.S)


def markers_in(text: str) -> List[str]:
    """The block names opened in ``text``, in order; a marker without its end is an error."""
    names = _MARKER.findall(text)
    for name in names:
        if f"<!-- end {name} -->" not in text:
            raise DataError(f"<!-- {name} --> has no <!-- end {name} -->")
    return names


def block_text(text: str, marker: str) -> str:
    """The text between the markers (without them)."""
    m = _pattern(marker).search(text)
    if not m:
        raise DataError(f"no <!-- {marker} --> ... <!-- end {marker} --> block")
    return m.group(2)


def _framed(current: str, rendered: str) -> str:
    # Line blocks keep the marker on its own line; inline cells stay inline.
    return "\n" + rendered.rstrip("\n") + "\n" if current.startswith("\n") else rendered


def replace_block(text: str, marker: str, rendered: str) -> str:
    """``text`` with the block ``marker`` holding ``rendered``."""
    current = block_text(text, marker)
    body = _framed(current, rendered)
    return _pattern(marker).sub(lambda m: m.group(1) + body + m.group(3), text, count=1)


# ---------------------------------------------------------------------------- records

def load_records(root: str, names: Sequence[str]) -> List[dict]:
    out = []
    for name in names:
        path = os.path.join(root, "docs", "runs", name)
        if not os.path.isfile(path):
            raise DataError(f"record not found: {path}")
        with open(path, encoding="utf-8") as f:
            out.append(json.load(f))
    return out


def record_flags(record: dict) -> Optional[frozenset]:
    """The CPU flags a record's provenance names (a dict's ``flags``, or the ``[...]`` of a
    string), or None when it names no CPU."""
    cpu = record.get("provenance", {}).get("cpu", "not recorded")
    if isinstance(cpu, dict):  # the demo's provenance: {"model", "flags", ...}
        return frozenset(cpu.get("flags", []))
    if cpu == "not recorded":
        return None
    return frozenset(re.findall(r"[a-z0-9_]+", (re.findall(r"\[([^\]]*)\]", cpu) or [""])[-1]))


def cpu_kind(record: dict) -> str:
    """``hardware.cpu_kind`` of the record's CPU flags ("amx", "avx512_bf16", "avx512", "avx2",
    "other"), else
    "amx" where the CPU its docs state has AMX, else "unknown"."""
    flags = record_flags(record)
    if flags is not None:
        return hardware.cpu_kind(flags)
    return "amx" if "AMX" in str(record.get("provenance", {}).get("cpu_stated_in_docs", "")) else "unknown"


def bench_row(record: dict, row_id: str) -> Optional[dict]:
    for row in record.get("rows", []):
        if row["id"] == row_id:
            return row
    return None


# ---------------------------------------------------------------------------- renderers

def demo_table(records: Sequence[dict]) -> str:
    """The table ``flow2stereo demo`` prints, from its summary.json (a fenced code block)."""
    (summary,) = records
    names = (("zero_flow", "Zero flow"), ("opencv", "OpenCV DIS / SGBM"),
             ("teacher", "Teacher (stage 1, L_p)"), ("student", "Student (stage 2, v3)"))
    rows = [(label, summary[key]) for key, label in names if key in summary]
    title = "flow2stereo demo: synthetic world (KITTI 2015 layout)"
    return "```\n" + format_table(rows, title=title) + "\n```"


def minutes(seconds: float) -> str:
    """668 -> "11.1 min (668 s)"."""
    return f"{seconds / 60:.1f} min ({seconds:.0f} s)"


_KIND_PHRASE = {"amx": "an Intel Xeon with AMX",
                "avx512_bf16": "a CPU with AVX-512 and AVX512_BF16, without AMX",
                "avx512": "an Intel Xeon with AVX-512, without AMX",
                "avx2": "an AVX2-only CPU"}


def _shared(record: dict) -> str:
    """", at most (shared CPU)" for a record whose run shared its cores with other jobs."""
    return ", at most: the CPU was shared" if record.get("shared_cpu") else ""


def demo_time(records: Sequence[dict]) -> str:
    """The demo's wall time and the kind of CPU, from its summary.json (inline)."""
    (summary,) = records
    kind = _KIND_PHRASE.get(cpu_kind(summary), "a CPU its record does not name")
    cpu = summary.get("provenance", {}).get("cpu")
    cores = f" ({cpu['cores']} cores)" if isinstance(cpu, dict) and cpu.get("cores") else ""
    shared = " (at most: its cores were shared with other jobs)" if summary.get("shared_cpu") else ""
    return f"{minutes(summary['seconds'])} on {kind}{cores}{shared}"


def _ms_range(values: Sequence[float]) -> str:
    lo, hi = min(values), max(values)
    if round(lo) == round(hi):
        return f"{lo:.0f} ms"
    return f"{lo:.0f}-{hi:.0f} ms"


def _cell(records: Sequence[Tuple[str, dict]], kind: str, row_id: str, link_prefix: str) -> str:
    """Milliseconds of ``row_id`` over the records of one CPU kind, with the records named."""
    hits = [(name, bench_row(rec, row_id)) for name, rec in records if cpu_kind(rec) == kind]
    hits = [(name, row) for name, row in hits if row and row.get("ms")]
    if not hits:
        return NOT_MEASURED
    links = ", ".join(f"[{n}]({link_prefix}{n})" for n, _ in hits)
    return f"{_ms_range([row['ms'] for _, row in hits])} ({links})"


CPU_KINDS = (("amx", "Intel Xeon with AMX (and AVX-512)"),
             ("avx512_bf16", "AVX-512 with AVX512_BF16, without AMX, e.g. AMD EPYC (Zen 5)"),
             ("avx512", "Intel Xeon with AVX-512, without AMX"),
             ("avx2", "AVX2-only CPU, e.g. AMD EPYC (Zen 3)"))


def measured_on_table(names: Sequence[str], link_prefix: str = "docs/runs/") -> Callable:
    """A renderer of the per-CPU-kind table: the demo's wall time (demo_summary.json), the
    float32 forward of one 384x1280 pair and the float32 stage-1 step at 64x192, each
    from the bench records of that kind of CPU; a kind without a record says so."""
    def render(records: Sequence[dict]) -> str:
        named = list(zip(names, records))
        lines = ["| CPU (2 cores) | `flow2stereo demo` | forward, 384x1280, float32 | "
                 "stage-1 step, 64x192, float32 |", "|---|---|---|---|"]
        for kind, label in CPU_KINDS:
            demos = [(n, r) for n, r in named if "seconds" in r and "preset" in r and cpu_kind(r) == kind]
            demo = ", ".join(f"{minutes(r['seconds'])}{_shared(r)} ([{n}]({link_prefix}{n}))"
                             for n, r in demos) or NOT_MEASURED
            forward = _cell(named, kind, "forward_fp32_384x1280", link_prefix)
            step = _cell(named, kind, "stage1_step_fp32_64x192", link_prefix)
            lines.append(f"| {label} | {demo} | {forward} | {step} |")
        return "\n".join(lines)
    return render


_DEVELOPER_PATH = re.compile(r"(?<![\w.])/(?:work|tmp)/(?:runs/)?")


_TOOLS_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_SCRIPT_PATH = re.compile(r"(?<![\w/])tools/(\w+)\.py\b")


def _script_now(match: "re.Match") -> str:
    """``tools/x.py`` of a record made before the scripts were sorted by audience, at its
    folder of today (``tools/experiments/x.py``, ``tools/dev/x.py``) when it moved."""
    name = match.group(1)
    for folder in ("", "experiments", "dev"):
        if os.path.isfile(os.path.join(_TOOLS_DIR, folder, name + ".py")):
            return "/".join(p for p in ("tools", folder, name + ".py") if p)
    return match.group(0)


def doc_command(command: str) -> str:
    """A recorded command as the docs quote it: an absolute scratch path of the run that made
    the record (``/work/...``, ``/tmp/...``) becomes the same path under ``runs/``, and a script
    that has moved since is named at its current path.

    ``"... --json /work/runs/s3/a.json"`` -> ``"... --json runs/s3/a.json"``; the record keeps
    the command as run."""
    return _SCRIPT_PATH.sub(_script_now, _DEVELOPER_PATH.sub("runs/", command))


def _ratio(row: dict) -> str:
    """"1.08x", "0.24 of step": a unit that is a word gets a space."""
    if row.get("value") is None:
        return ""
    unit = row.get("unit") or ""
    return f"{row['value']:.2f}{'' if unit in ('', 'x', '%') else ' '}{unit}"


def bench_table(records: Sequence[dict]) -> str:
    """Every row of one ``tools/bench.py --json`` / ``tools/experiments/step_breakdown.py --json`` record:
    time, GFLOP/s, share of the conv ceiling, peak memory, or a ratio."""
    (record,) = records
    lines = ["| row | ms | GFLOP/s | of the ceiling | peak MB | ratio | note |",
             "|---|---|---|---|---|---|---|"]

    def num(x, fmt):
        return "" if x is None else format(x, fmt)

    for row in record["rows"]:
        ratio = _ratio(row)
        share = "" if row.get("ceiling_ratio") is None else f"{row['ceiling_ratio']:.0%}"
        lines.append(f"| {row['label'].strip()} | {num(row.get('ms'), '.0f')} | "
                     f"{num(row.get('gflops'), '.0f')} | {share} | {num(row.get('peak_mb'), '.0f')} | "
                     f"{ratio} | {row.get('note', '').replace('|', '/')} |")
    prov = record.get("provenance", {})
    lines.append("")
    cpu, date = prov.get("cpu", record.get("device", "?")), prov.get("date", record.get("date", "?"))
    lines.append(f"{cpu}; {date}; "
                 f"recorded command: `{doc_command(prov.get('command', '?'))}`")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- the whole set

def rendered_blocks(root: str, blocks: Sequence[Block]) -> Dict[Tuple[str, str], str]:
    return {(b.doc, b.marker): b.render(load_records(root, b.records)) for b in blocks}


def _docs_with_markers(root: str) -> List[str]:
    docs = ["README.md"] + sorted(os.path.join("docs", n) for n in os.listdir(os.path.join(root, "docs"))
                                  if n.endswith(".md"))
    return [d for d in docs if os.path.isfile(os.path.join(root, d))]


def unregistered_markers(root: str, blocks: Sequence[Block], generated: Sequence[str] = ()) -> List[str]:
    """Markers in the docs that no block renders (``generated``: names owned by other tools)."""
    known = {(b.doc, b.marker) for b in blocks}
    out = []
    for doc in _docs_with_markers(root):
        with open(os.path.join(root, doc), encoding="utf-8") as f:
            for name in markers_in(f.read()):
                if (doc, name) not in known and name not in generated:
                    out.append(f"{doc}: <!-- {name} --> is written by no record")
    return out


def filled_texts(root: str, blocks: Sequence[Block]) -> Dict[str, Tuple[str, str]]:
    """{doc: (current text, text with every block rewritten from its records)}."""
    rendered = rendered_blocks(root, blocks)
    out = {}
    for doc in sorted({b.doc for b in blocks}):
        with open(os.path.join(root, doc), encoding="utf-8") as f:
            text = f.read()
        new = text
        for (d, marker), body in rendered.items():
            if d == doc:
                new = replace_block(new, marker, body)
        out[doc] = (text, new)
    return out


def stale_blocks(root: str, blocks: Sequence[Block]) -> List[str]:
    """"doc: <!-- marker -->" for every block whose text differs from what its records give."""
    rendered = rendered_blocks(root, blocks)
    out = []
    for (doc, marker), body in rendered.items():
        with open(os.path.join(root, doc), encoding="utf-8") as f:
            text = f.read()
        if f"<!-- {marker} -->" not in text:
            out.append(f"{doc}: <!-- {marker} --> is missing")
            continue
        current = block_text(text, marker)
        if current != _framed(current, body):
            out.append(f"{doc}: <!-- {marker} --> differs from {', '.join(_records_of(blocks, doc, marker))}")
    return out


def _records_of(blocks, doc, marker):
    return next(b.records for b in blocks if (b.doc, b.marker) == (doc, marker))


def fill(root: str, blocks: Sequence[Block]) -> List[str]:
    """Rewrite every block from its records; returns the docs that changed."""
    changed = []
    for doc, (old, new) in filled_texts(root, blocks).items():
        if new != old:
            write_text(os.path.join(root, doc), new)
            changed.append(doc)
    return changed


# ---------------------------------------------------------------------------- stage-1 step rows

_STEP_EXTRAS = (("stage1_bf16_speedup", "bf16 speed-up"),
                ("stage1_census_speedup", "census backward speed-up"),
                ("stage1_dilation_speedup", "native dilated convs speed-up"))


def stage1_step_table(records: Sequence[dict]) -> str:
    """One line per crop size of a ``tools/bench.py --only stage1_...`` record: the fp32 step's
    time, GFLOP/s, the conv ceiling timed with it and the share of it; then the bf16 step and
    whichever speed-up rows the record has."""
    (record,) = records
    prefix = "stage1_step_fp32_"
    sizes = [r["id"][len(prefix):] for r in record["rows"] if r["id"].startswith(prefix)]
    extras = [(key, label) for key, label in _STEP_EXTRAS
              if any(bench_row(record, f"{key}_{s}") for s in sizes)]
    has_bf16 = any(bench_row(record, f"stage1_step_bf16_{s}") for s in sizes)
    head = ["stage-1 step", "fp32 ms", "fp32 GFLOP/s", "conv ceiling GFLOP/s", "fp32 of the ceiling"]
    head += ["bf16 ms"] if has_bf16 else []
    head += [label for _, label in extras]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in sizes:
        step = bench_row(record, f"stage1_step_fp32_{s}")
        ceiling = bench_row(record, f"stage1_ceiling_fp32_{s}")
        cells = [s, f"{step['ms']:.0f}", f"{step['gflops']:.0f}",
                 f"{ceiling['gflops']:.0f}" if ceiling else "",
                 f"{step['ceiling_ratio']:.0%}" if step.get("ceiling_ratio") is not None else ""]
        if has_bf16:
            bf16 = bench_row(record, f"stage1_step_bf16_{s}")
            cells.append(f"{bf16['ms']:.0f}" if bf16 else "")
        for key, _ in extras:
            row = bench_row(record, f"{key}_{s}")
            cells.append(f"{row['value']:.2f}x" if row else "")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- experiment records

def _pct(x: float, digits: int = 1) -> str:
    return f"{x:.{digits}f} %"


def _change(value: float, reference: float, digits: int = 1) -> str:
    """"(-5.2 %)": the relative change of ``value`` against ``reference``."""
    return f"({100.0 * (value / reference - 1.0):+.{digits}f} %)"


def warm_teacher_table(records: Sequence[dict]) -> str:
    """The warm teacher's curve (``tools/warm_teacher.py``'s record): the baselines, then one row
    per evaluation with the masks' state and the cumulative training minutes."""
    (record,) = records
    lines = ["| | masks | minutes | flow EPE-all | EPE-noc | EPE-occ | Fl-noc | stereo EPE-noc | D1-all |",
             "|---|---|---|---|---|---|---|---|---|"]

    def cells(r):
        f, s = r["flow"], r["stereo"]
        return (f"{f['EPE-all']:.2f} | {f['EPE-noc']:.2f} | {f['EPE-occ']:.2f} | {_pct(f['Fl-noc'])} | "
                f"{s['EPE-noc']:.2f} | {_pct(s['D1-all'])}")

    for key, label in (("zero_flow", "zero flow"), ("opencv", "OpenCV DIS / SGBM")):
        lines.append(f"| {label} | | | {cells(record['baselines'][key])} |")
    seconds = 0.0
    for point in record["curve"]:
        seconds += point["train_seconds"]
        lines.append(f"| step {point['steps']} | {'on' if point['masks'] else 'off'} | {seconds / 60:.0f} | "
                     f"{cells(point)} |")
    return "\n".join(lines)


def _run_name(path: str) -> str:
    return path.rstrip("/").split("/")[-1]


def _loss_label(name: str) -> str:
    """"L_p_L_q_L_t" -> "L_p+L_q+L_t"."""
    return name.replace("_L_", "+L_")


def occlusion_breakdown_table(records: Sequence[dict]) -> str:
    """``tools/occlusion_breakdown.py``'s record: flow EPE on the visible pixels and on the
    occluded ones split by where their match lands, each teacher followed by its students
    (the change against that teacher); the header gives each region's share of the pixels."""
    (record,) = records
    teachers, students = [], {}
    for m in record["models"]:
        name = _run_name(m["model"])
        match = re.fullmatch(r"(L_p(?:_L_[qt])*)_(v\d)_seed(\d+)_(\d+)steps", name)
        if match:
            students.setdefault(match.group(1), []).append((int(match.group(4)), match.group(2), m))
        else:
            teacher = re.fullmatch(r"(L_p(?:_L_[qt])*)_sum_seed(\d+)", name)
            if not teacher:
                raise DataError(f"occlusion breakdown: cannot read the run name {name!r}")
            teachers.append((teacher.group(1), teacher.group(2), m))
    regions = ("noc", "occ-in-frame", "occ-out-of-frame")
    share = {k: record["models"][0]["regions"][k]["share"] for k in regions}
    lines = [f"| model | noc ({_pct(100 * share['noc'])}) | occluded in frame ({_pct(100 * share['occ-in-frame'])}) "
             f"| occluded out of frame ({_pct(100 * share['occ-out-of-frame'])}) |", "|---|---|---|---|"]
    common_steps = min(s for runs in students.values() for s, _, _ in runs) if students else 0
    for loss, seed, m in teachers:
        ref = {k: m["regions"][k]["EPE"] for k in regions}
        lines.append(f"| teacher {_loss_label(loss)} (branch seed {seed}) | {ref['noc']:.3f} | "
                     f"{ref['occ-in-frame']:.3f} | {ref['occ-out-of-frame']:.3f} |")
        for steps, variant, s in sorted(students.get(loss, []), key=lambda t: (t[0], t[1])):
            e = {k: s["regions"][k]["EPE"] for k in regions}
            label = variant if steps == common_steps else f"{variant}, {steps} steps"
            lines.append(f"| {label} | {e['noc']:.3f} | {e['occ-in-frame']:.3f} "
                         f"{_change(e['occ-in-frame'], ref['occ-in-frame'], 0)} | "
                         f"{e['occ-out-of-frame']:.3f} {_change(e['occ-out-of-frame'], ref['occ-out-of-frame'])} |")
    return "\n".join(lines)


def bf16_training_table(records: Sequence[dict]) -> str:
    """``tools/experiments/bf16_training_ab.py``'s record (float32 against mixed_bfloat16 from random weights)
    under the zero-flow row of the same evaluation pairs (the warm teacher's record): the one-seed
    run of 2026-12-16, before the float32 flow path (the record's ``earlier`` entry once the A/B
    was re-run)."""
    ab, warm = records
    ab = ab.get("earlier", ab)
    lines = ["| precision | minutes | flow EPE-noc | flow EPE-occ | stereo EPE-noc | D1-all |",
             "|---|---|---|---|---|---|"]

    def cells(r):
        return (f"{r['flow']['EPE-noc']:.2f} | {r['flow']['EPE-occ']:.2f} | {r['stereo']['EPE-noc']:.2f} | "
                f"{_pct(r['stereo']['D1-all'])}")

    lines.append(f"| zero flow | | {cells(warm['baselines']['zero_flow'])} |")
    for precision in ("float32", "mixed_bfloat16"):
        lines.append(f"| {precision} | {ab[precision]['minutes']:.1f} | {cells(ab[precision])} |")
    return "\n".join(lines)


def branch_curves_table(runs: Sequence[str]) -> Callable:
    """A renderer of ``tools/experiments/branch_curves.py``'s record: flow EPE-noc / stereo D1-all of the
    named runs at each checkpoint, the warm teacher (step 0, from the warm teacher's record)
    first; a constrained run also gets its EPE-noc change against the L_p run of its seed."""
    def render(records: Sequence[dict]) -> str:
        curves, warm = records
        by_run = {r["run"]: {p["step"]: p for p in r["points"]} for r in curves["runs"]}
        missing = [r for r in runs if r not in by_run]
        if missing:
            raise DataError(f"branch curves: no run {', '.join(missing)} in the record")
        label = {r: re.sub(r"_sum_seed(\d+)", r" seed \1", _loss_label(r)) for r in runs}
        lines = ["| step | " + " | ".join(label[r] for r in runs) + " |", "|---|" + "---|" * len(runs)]
        w = warm["warm_teacher"]
        lines.append(f"| 0 (warm teacher) | {w['flow']['EPE-noc']:.3f} / {_pct(w['stereo']['D1-all'], 2)} | "
                     + " | ".join("=" for _ in runs[1:]) + " |")
        for step in sorted(by_run[runs[0]]):
            cells = []
            for r in runs:
                p = by_run[r][step]
                cell = f"{p['flow']['EPE-noc']:.3f} / {_pct(p['stereo']['D1-all'], 2)}"
                base = re.sub(r"^L_p(?:_L_[qt])+_sum_", "L_p_sum_", r)
                if base != r:
                    cell += " " + _change(p["flow"]["EPE-noc"], by_run[base][step]["flow"]["EPE-noc"])
                cells.append(cell)
            lines.append(f"| {step} | " + " | ".join(cells) + " |")
        return "\n".join(lines)
    return render


def error_consistency_table(records: Sequence[dict]) -> str:
    """``tools/experiments/error_consistency.py``'s record: rho of each constraint family and where the
    flow error lies, one row per checkpoint."""
    (record,) = records
    lines = ["| checkpoint | rho L_q | rho L_t via stereo | rho L_t via flow | flow EPE on the L_q pixels | "
             "flow EPE, all visible | flow error on the L_q pixels |", "|---|---|---|---|---|---|---|"]
    for report in record["reports"]:
        f = report["families"]
        q = f["quadrilateral"]
        name = _run_name(report["checkpoint"])
        label = (f"warm L_p teacher ({report['checkpoint_step']})" if name == "teacher"
                 else re.sub(r"_sum_seed(\d+)", r" branch seed \1", _loss_label(name)))
        lines.append(f"| {label} | {q['rho']:.3f} | {f['triangle_via_stereo']['rho']:.3f} | "
                     f"{f['triangle_via_flow']['rho']:.3f} | {q['flow_leg_epe']:.3f} | "
                     f"{q['flow_leg_epe_visible']:.3f} | {100 * q['flow_error_share_in_mask']:.0f} % |")
    return "\n".join(lines)


def constraint_pull_table(records: Sequence[dict]) -> str:
    """``tools/experiments/diagnose_constraints.py``'s record at the warm teacher: the gradient norm of each
    weighted term w.r.t. the 12 flows relative to L_p's, and the cosine of its descent direction
    with the direction to the exact maps."""
    (record,) = records
    g = record["gradients"]["teacher"]["teacher"]
    ratio, terms = g["ratio_to_photometric"], g["terms"]
    lines = ["| at the warm teacher | L_p | 0.1 L_q | 0.2 L_t |", "|---|---|---|---|"]
    for reduction in ("sum", "mean"):
        label = ("gradient norm w.r.t. the 12 flows, relative to L_p's (sum reduction)" if reduction == "sum"
                 else "the same, mean reduction")
        lines.append(f"| {label} | 1 | {ratio[f'quadrilateral_{reduction}']['overall']:.3f} | "
                     f"{ratio[f'triangle_{reduction}']['overall']:.3f} |")
    cos = [terms[k]["cos_to_exact"]["overall"] for k in ("photometric", "quadrilateral_sum", "triangle_sum")]
    lines.append("| cos(descent direction, direction to the exact maps) on valid pixels | "
                 + " | ".join(f"{c:.3f}" for c in cos) + " |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- the synthetic worlds

def _world(record: dict, difficulty: str) -> dict:
    for w in record["worlds"]:
        if w["world"].get("difficulty") == difficulty:
            return w
    raise DataError(f"no {difficulty} world in the record")


def _hist_row(label: str, hist: Sequence[int], bins: Sequence) -> List[str]:
    edges = [b for b in bins]
    heads = [f"{edges[i]:g}-{edges[i + 1]:g}" if edges[i + 1] != "inf" else f">={edges[i]:g}"
             for i in range(len(edges) - 1)]
    total = max(sum(hist), 1)
    cells = [f"{100 * n / total:.1f} %" if n else "0" for n in hist]
    return [f"| {label} | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads),
            "| share | " + " | ".join(cells) + " |"]


def synthetic_histograms(records: Sequence[dict]) -> str:
    """The default (medium) world's flow and disparity histograms, ``tools/experiments/synthetic_stats.py --json``.
    The disparity histogram stops at 64 px (no bin beyond is reached by the KITTI-like rig)."""
    (record,) = records
    st = _world(record, "medium")["statistics"]
    bins = st["bins"]
    flow = _hist_row("flow \\|w\\| px", st["flow_hist"], bins)
    disp = _hist_row("disparity px", st["disp_hist"][:-2] + [sum(st["disp_hist"][-2:])], bins[:-2] + ["inf"])
    return "\n".join(flow + [""] + disp)


def synthetic_world_summary(records: Sequence[dict]) -> str:
    """The default world's statistics as bullets (magnitudes, occlusion, moving, textureless, disk)."""
    (record,) = records
    w = _world(record, "medium")
    st, disk = w["statistics"], w["world"].get("disk_bytes", {})

    def dist(d):
        return f"mean {d['mean']:.1f}, median {d['median']:.1f}, p90 {d['p90']:.1f}, p99 {d['p99']:.1f}, max {d['max']:.1f} px"

    lines = [f"* flow magnitude: {dist(st['flow_magnitude'])};",
             f"  disparity: {dist(st['disparity'])}.",
             f"* occluded fraction of the flow (occ but not noc): **{_pct(100 * st['flow_occluded_fraction'])}**, "
             f"and {_pct(100 * st['flow_outside_fraction'])} of the pixels leave the image; stereo occluded fraction: "
             f"{_pct(100 * st['disp_occluded_fraction'])}; flow GT density (occ) {100 * st['flow_gt_density']:.0f} %.",
             f"* moving-object pixels: {_pct(100 * st['moving_object_fraction'])}."]
    if "textureless_fraction_surface" in st:
        lines.append(f"* textureless: {_pct(100 * st['textureless_fraction_surface'])} of the pixels lie on "
                     "textureless surfaces (sky, uniform objects); by an image measure (local grey std < 3/255 in a "
                     f"5x5 window after a 3x3 blur) {_pct(100 * st['textureless_fraction_image'])}, which also counts "
                     "the smooth far ground and grazing facades.")
    if disk:
        parts = ", ".join(f"{k} {v / 1e6:.1f} MB" for k, v in disk.items())
        lines.append(f"* disk: {sum(disk.values()) / 1e6:.1f} MB ({parts}).")
    return "\n".join(lines)


def synthetic_presets_table(records: Sequence[dict]) -> str:
    """One row per world of the record: the presets side by side."""
    (record,) = records
    lines = ["| preset | scenes | flow mean / p90 / p99 / max px | disp mean / max px | flow occluded | "
             "leave the image | stereo occluded | moving pixels | textureless (surface / image) |",
             "|---|---|---|---|---|---|---|---|---|"]
    order = {"easy": 0, "medium": 1, "hard": 2}
    for w in sorted(record["worlds"], key=lambda w: order.get(w["world"].get("difficulty"), 3)):
        st, f, d = w["statistics"], w["statistics"]["flow_magnitude"], w["statistics"]["disparity"]
        surface = st.get("textureless_fraction_surface")
        tex = (_pct(100 * surface) if surface is not None else "-") + " / " + _pct(100 * st["textureless_fraction_image"])
        lines.append(f"| {w['world'].get('difficulty', w['root'])} | {w['world'].get('scenes', '')} | "
                     f"{f['mean']:.1f} / {f['p90']:.1f} / {f['p99']:.1f} / {f['max']:.0f} | "
                     f"{d['mean']:.1f} / {d['max']:.1f} | {_pct(100 * st['flow_occluded_fraction'])} | "
                     f"{_pct(100 * st['flow_outside_fraction'])} | {_pct(100 * st['disp_occluded_fraction'])} | "
                     f"{_pct(100 * st['moving_object_fraction'])} | {tex} |")
    return "\n".join(lines)
