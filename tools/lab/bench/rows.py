"""The benchmark's rows: one schema, the run's facts, the selection by id, the printed table."""
from __future__ import annotations

import math
import os
import sys
import time
from typing import List, Sequence

import tensorflow as tf

from flow2stereo_tf import hardware
from flow2stereo_tf.demo.records import with_provenance

GROUPS = ("ceilings", "forward", "bf16_epe", "stage1", "peak_mb", "stage2", "data", "opencv", "users")
ROW_KEYS = ("id", "label", "ms", "gflops", "ceiling_ratio", "peak_mb", "value", "unit", "note")


def _num(x, digits):
    """A finite float rounded to ``digits`` decimals, else None (JSON null, never NaN)."""
    if x is None:
        return None
    x = float(x)
    return round(x, digits) if math.isfinite(x) else None


def row(id, label, ms=None, gflops=None, ceiling_ratio=None, peak_mb=None, value=None,
        unit=None, note=""):
    return {"id": id, "label": label, "ms": _num(ms, 3), "gflops": _num(gflops, 2),
            "ceiling_ratio": _num(ceiling_ratio, 4), "peak_mb": _num(peak_mb, 1),
            "value": _num(value, 4), "unit": unit, "note": note}


def sid(size) -> str:
    return f"{size[0]}x{size[1]}"


EMULATED_MARK = "bf16"  # the rows whose kernels are emulated where bf16 is not native


def emulated_row(row_id: str) -> bool:
    """Whether a row times bf16 kernels (emulated in software where the CPU has no bf16)."""
    return EMULATED_MARK in row_id


class Selection:
    """Which row ids to run: all, or those starting with one of ``--only``'s prefixes; without
    ``with_emulated``, no bf16 row on a machine without native bf16 (such a row takes minutes
    and measures an emulation nobody would train or serve with)."""

    def __init__(self, only: str, skip: str, with_emulated: bool = True):
        self.prefixes = [p for p in only.split(",") if p]
        self.skip = set(filter(None, skip.split(",")))
        self.with_emulated = with_emulated

    def __call__(self, row_id: str) -> bool:
        if not self.with_emulated and emulated_row(row_id):
            return False
        return not self.prefixes or any(row_id.startswith(p) for p in self.prefixes)

    def group(self, name: str, ids) -> bool:
        return name not in self.skip and any(self(i) for i in ids)


def fmt(x, spec):
    return "" if x is None else format(x, spec)


def table_cells(r):
    value = ("" if r["value"] is None else f"{r['value']:.2f}x" if r["unit"] == "x"
             else f"{r['value']:.4g} {r['unit']}")
    return (r["id"], r["label"], fmt(r["ms"], ".1f"), fmt(r["gflops"], ".0f"),
            fmt(r["ceiling_ratio"], ".0%"), fmt(r["peak_mb"], ".0f"), value, r["note"])


def device_description() -> str:
    gpus = tf.config.list_physical_devices("GPU")
    if gpus:
        try:
            details = tf.config.experimental.get_device_details(gpus[0])
            return f"GPU: {details.get('device_name', gpus[0].name)} x{len(gpus)}"
        except Exception:
            return f"GPU x{len(gpus)}"
    return f"CPU: {hardware.cpu_name()}, {os.cpu_count()} cores"


def print_table(headers: Sequence[str], rows: List[Sequence[object]], title: str = "") -> None:
    cells = [[str(c) for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h)
              for i, h in enumerate(headers)]
    if title:
        print(title)
    print("| " + " | ".join(h.ljust(w) for h, w in zip(headers, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in cells:
        print("| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |")


def run_meta(argv=None) -> dict:
    """The facts a benchmark record starts with: device, CPU flags, TF version, local date and
    the arguments (the schema of older records), plus the run's provenance."""
    flags = [f for f in hardware.FLAGS_OF_INTEREST if f in hardware.cpu_flags()]
    return with_provenance({"device": device_description(), "cpu_flags": flags,
                            "tf_version": tf.__version__, "date": time.strftime("%Y-%m-%d %H:%M"),
                            "argv": sys.argv[1:] if argv is None else list(argv)}, argv)


def print_meta(meta: dict) -> None:
    print(f"device: {meta['device']}; CPU flags: {' '.join(meta['cpu_flags']) or '-'}; "
          f"TF {meta['tf_version']}; {meta['date']}", flush=True)
