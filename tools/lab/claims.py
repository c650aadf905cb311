"""The paper's ablation claims, checked on the experiments' records.

* :func:`table3_claims`: one ablation run's rows (``tools/reproduce_ablation.py``);
* :func:`stage1_claims`: L_p vs the constraint branches of one warm teacher
  (``tools/experiments/constraint_branches.py``'s record);
* :func:`stage2_claims`: the v1-v4 students of the teachers (``tools/stage2_variants.py``'s).

A claim is ``{"claim", "holds", "numbers"}``, ``holds`` True, False or None (not measured).  A
gain "beyond the seeds" is larger than the sum of the two groups' seed spreads (max - min).
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence

from tools.lab.seeds import common_steps, group_mean


def _claim(out: List[dict], text: str, holds: Optional[bool], numbers: str) -> None:
    out.append({"claim": text, "holds": holds, "numbers": numbers})


# What tells one stage-1 branch setting from another, and the values older records leave out.
SETTING_FIELDS = ("loss", "geometric_reduction", "lambda_scale", "geometric_masks", "precision")
SETTING_DEFAULTS = {"lambda_scale": 1.0, "geometric_masks": "confident", "precision": "float32"}


def branch_setting(b: dict) -> tuple:
    """(loss, reduction, lambda scale, geometric masks, precision) of a stage-1 branch."""
    return tuple(b[f] if f in b else SETTING_DEFAULTS[f] for f in SETTING_FIELDS)


# The float32 L_p branch at the paper's settings: what every other setting is compared with.
BASELINE_SETTING = branch_setting({"loss": "L_p", "geometric_reduction": "sum"})


def setting_label(loss: str, reduction: str, scale: float = 1.0, masks: str = "confident",
                  precision: str = "float32") -> str:
    """"L_p+L_t (sum)", "L_p+L_q+L_t (sum, lambda x2)", "... (sum, in_frame masks)", "L_p (bf16)"."""
    bf16 = "" if precision == "float32" else ", bf16"
    if loss == "L_p":
        return loss + (f" ({bf16[2:]})" if bf16 else "")
    extra = ("" if scale == 1.0 else f", lambda x{scale:g}") + (
        "" if masks == "confident" else f", {masks} masks") + bf16
    return f"{loss} ({reduction}{extra})"


def stage1_claims(record: dict, steps: Optional[int] = None) -> List[dict]:
    """L_q / L_t vs L_p from the same warm teacher (paper: EPE-noc -21 %, better disparity).
    ``steps``: the branches' length to compare (default: the most common one)."""
    steps = common_steps(record.get("branches", [])) if steps is None else steps
    branches = [b for b in record.get("branches", []) if b["steps"] == steps]

    def rows(loss, reduction="sum", scale=1.0, masks="confident", precision="float32"):
        return [b for b in branches
                if branch_setting(b) == (loss, reduction, scale, masks, precision)]

    out: List[dict] = []
    base = group_mean(rows("L_p"), "flow", "EPE-noc")
    base_d1 = group_mean(rows("L_p"), "stereo", "D1-all")
    # Every setting but the float32 L_p baseline itself (a bf16 L_p is a try like any other).
    settings = sorted({branch_setting(b) for b in branches} - {BASELINE_SETTING})
    if base is None or not settings:
        _claim(out, "a constraint branch lowers flow EPE-noc by >= 10 % vs L_p, beyond the seeds",
               None, "not measured")
        return out
    best = None
    for setting in settings:
        g = group_mean(rows(*setting), "flow", "EPE-noc")
        d1 = group_mean(rows(*setting), "stereo", "D1-all")
        gain = 1 - g["mean"] / base["mean"]
        label = setting_label(*setting)
        if setting[0] != "L_p" and (best is None or gain > best[0]):
            best = (gain, label, g, d1)
        # A lower mean alone is not a gain: it must exceed both seed ranges, which a single
        # seed does not have (then the claim is not measured).
        lower = (None if min(g["n"], base["n"]) < 2 else
                 base["mean"] - g["mean"] > base["spread"] + g["spread"])
        _claim(out, f"{label} lowers flow EPE-noc vs L_p, beyond the seed spread", lower,
               f"{g['mean']:.3f} (spread {g['spread']:.3f}, {g['n']} seeds) vs {base['mean']:.3f} "
               f"(spread {base['spread']:.3f}, {base['n']} seeds): {gain:+.1%}")
    if best is None:
        _claim(out, "the best constraint branch lowers flow EPE-noc by >= 10 % vs L_p, beyond the "
                    "seed spread, without worsening D1-all", None, "no constraint branch")
        return out
    gain, label, g, d1 = best
    beyond = base["mean"] - g["mean"] > base["spread"] + g["spread"]
    not_worse = d1 is not None and base_d1 is not None and d1["mean"] <= base_d1["mean"]
    _claim(out, "the best constraint branch lowers flow EPE-noc by >= 10 % vs L_p, beyond the seed "
                "spread, without worsening D1-all",
           gain >= 0.10 and beyond and not_worse and min(g["n"], base["n"]) >= 3,
           f"{label}: {gain:+.1%}, gain {base['mean'] - g['mean']:.3f} vs spreads "
           f"{base['spread']:.3f} + {g['spread']:.3f}; D1-all {d1['mean']:.2f} vs "
           f"{base_d1['mean']:.2f} %; seeds {g['n']} / {base['n']}")
    return out


def stage2_claims(record: dict, steps: Optional[int] = None) -> List[dict]:
    """The stage-2 claims of the ablation (rows 5-9) on the students' seed means, for students of
    ``steps`` steps (default: the most common length)."""
    steps = common_steps(record.get("students", [])) if steps is None else steps
    # A lever (``--lever``: config overrides tried on a variant) is not the variant itself.
    students = [s for s in record.get("students", []) if s["steps"] == steps and not s.get("lever")]
    teachers: Dict[str, dict] = {t["loss"]: t for t in record.get("teachers", [])}

    def g(teacher, variant, kind, key):
        return group_mean([s for s in students if s["teacher"] == teacher
                           and s["variant"] == variant], kind, key)

    out: List[dict] = oracle_claims(teachers, students, g)
    for name, t in teachers.items():
        v3_all, v3_occ = g(name, "v3", "flow", "EPE-all"), g(name, "v3", "flow", "EPE-occ")
        v3_d1 = g(name, "v3", "stereo", "D1-all")
        if v3_all is None:
            _claim(out, f"v3 from the {name} teacher: EPE-occ -30 %, EPE-all -15 %, lower D1-all",
                   None, "not measured")
            continue
        drop_all = 1 - v3_all["mean"] / t["flow"]["EPE-all"]
        drop_occ = 1 - v3_occ["mean"] / t["flow"]["EPE-occ"]
        _claim(out, f"v3 from the {name} teacher lowers flow EPE-occ >= 30 %, EPE-all >= 15 % and "
                    "stereo D1-all vs the teacher",
               drop_occ >= 0.30 and drop_all >= 0.15 and v3_d1["mean"] < t["stereo"]["D1-all"],
               f"EPE-all {t['flow']['EPE-all']:.3f} -> {v3_all['mean']:.3f} ({drop_all:+.1%} drop), "
               f"EPE-occ {t['flow']['EPE-occ']:.3f} -> {v3_occ['mean']:.3f} ({drop_occ:+.1%}), "
               f"D1-all {t['stereo']['D1-all']:.2f} -> {v3_d1['mean']:.2f} % ({v3_all['n']} seeds)")
        v1, v2, v4 = (g(name, v, "flow", "EPE-all") for v in ("v1", "v2", "v4"))
        if v1 and v2:
            close = abs(v1["mean"] - v2["mean"]) <= max(v1["spread"] + v2["spread"],
                                                         0.05 * v2["mean"])
            _claim(out, f"{name} teacher: v1 and v2 are close (flow EPE-all)", close,
                   f"v1 {v1['mean']:.3f} (spread {v1['spread']:.3f}), v2 {v2['mean']:.3f} "
                   f"(spread {v2['spread']:.3f})")
        if v2:
            # "Beyond the seeds" needs seeds: with one each there is no spread to beat.
            _claim(out, f"{name} teacher: v3 is clearly better than v2 (EPE-all, beyond the seeds)",
                   None if min(v2["n"], v3_all["n"]) < 2 else
                   v2["mean"] - v3_all["mean"] > v2["spread"] + v3_all["spread"],
                   f"v2 {v2['mean']:.3f} (spread {v2['spread']:.3f}), v3 {v3_all['mean']:.3f} "
                   f"(spread {v3_all['spread']:.3f})")
        if v4:
            _claim(out, f"{name} teacher: v4 is not better than v3 (EPE-all)",
                   v4["mean"] >= v3_all["mean"] - (v4["spread"] + v3_all["spread"]),
                   f"v4 {v4['mean']:.3f}, v3 {v3_all['mean']:.3f}")
    # Rows 8 vs 7, for every L_p+L_q+L_t teacher (the paper's masks, and variants such as
    # in-frame masks, whose loss names extend it).
    plain = g("L_p", "v3", "flow", "EPE-all")
    for name in [n for n in teachers if n.startswith("L_p+L_q+L_t")] or ["L_p+L_q+L_t"]:
        full = g(name, "v3", "flow", "EPE-all")
        _claim(out, f"the v3 student of the {name} teacher beats the v3 student of the L_p teacher "
                    "(Table 3 row 8, the final model, vs row 7; EPE-all)",
               None if not (full and plain) else full["mean"] < plain["mean"],
               "not measured" if not (full and plain) else
               f"{full['mean']:.3f} vs {plain['mean']:.3f}")
    return out


def oracle_claims(teachers: Dict[str, dict], students: Sequence[dict], g) -> List[dict]:
    """The bound of the procedure: the oracle v3 student (the world's exact non-occluded maps as
    targets, initialised from a teacher) against that teacher, and how much of the way from the
    teacher to the oracle the teacher's own v3 student goes (EPE-occ)."""
    out: List[dict] = []
    oracle = [s for s in students if s["teacher"] == "oracle" and s["variant"] == "v3"]
    by_checkpoint = {t.get("checkpoint"): name for name, t in teachers.items()}
    for init in sorted({s.get("init") for s in oracle}):
        name = by_checkpoint.get(init)
        if name is None:
            continue
        t = teachers[name]
        o_occ, o_all = g("oracle", "v3", "flow", "EPE-occ"), g("oracle", "v3", "flow", "EPE-all")
        drop_occ = 1 - o_occ["mean"] / t["flow"]["EPE-occ"]
        drop_all = 1 - o_all["mean"] / t["flow"]["EPE-all"]
        _claim(out, f"the oracle v3 student (perfect targets, from the {name} teacher) lowers flow "
                    "EPE-occ >= 30 % and EPE-all >= 15 % (the procedure can reach the goal)",
               drop_occ >= 0.30 and drop_all >= 0.15,
               f"EPE-occ {t['flow']['EPE-occ']:.3f} -> {o_occ['mean']:.3f} ({drop_occ:+.1%} drop), "
               f"EPE-all {t['flow']['EPE-all']:.3f} -> {o_all['mean']:.3f} ({drop_all:+.1%}); "
               f"{o_occ['n']} seeds")
        v3 = g(name, "v3", "flow", "EPE-occ")
        if v3 is not None and t["flow"]["EPE-occ"] > o_occ["mean"]:
            share = (t["flow"]["EPE-occ"] - v3["mean"]) / (t["flow"]["EPE-occ"] - o_occ["mean"])
            _claim(out, f"the v3 student of the {name} teacher goes at least half of the way from "
                        "its teacher to the oracle (EPE-occ)", share >= 0.5,
                   f"teacher {t['flow']['EPE-occ']:.3f}, student {v3['mean']:.3f}, oracle "
                   f"{o_occ['mean']:.3f}: {share:.0%} of the way")
    return out


def format_claims(claims: Sequence[dict]) -> str:
    tag = {True: "HOLDS", False: "DOES NOT HOLD", None: "NOT MEASURED"}
    return "\n".join(f"  [{tag[c['holds']]}] {c['claim']}: {c['numbers']}" for c in claims)


def table3_claims(results: dict) -> List[dict]:
    """The paper's claims about Table 3 (flow) / Table 2 (stereo), checked on the rows of one
    ablation run (``tools/reproduce_ablation.py``: results by row name, its PLAN's names).
    Each compares the rows the paper compares: students of one teacher with each other."""
    f = lambda row, k: results[row]["flow"][k]
    s = lambda row, k: results[row]["stereo"][k]
    out = []

    def claim(text, holds, numbers):
        out.append({"claim": text, "holds": bool(holds), "numbers": numbers})

    base = f("L_p", "EPE-noc")
    for row in ("L_p+L_q", "L_p+L_t", "L_p+L_q+L_t"):
        claim(f"geometric constraints ({row}) lower flow EPE-noc vs L_p alone",
              f(row, "EPE-noc") < base, f"{f(row, 'EPE-noc'):.3f} vs {base:.3f}")
    final, teacher = "v3 from L_p+L_q+L_t", "L_p+L_q+L_t"
    drop_all = 1 - f(final, "EPE-all") / f(teacher, "EPE-all")
    drop_occ = 1 - f(final, "EPE-occ") / f(teacher, "EPE-occ")
    claim("self-supervision v3 (row 8) lowers EPE-all and EPE-occ strongly (>= 10 %) vs its "
          "teacher (row 4)", drop_all >= 0.10 and drop_occ >= 0.10,
          f"EPE-all {f(teacher, 'EPE-all'):.3f} -> {f(final, 'EPE-all'):.3f} ({drop_all:+.1%} drop), "
          f"EPE-occ {f(teacher, 'EPE-occ'):.3f} -> {f(final, 'EPE-occ'):.3f} ({drop_occ:+.1%} drop)")
    v1, v2, v3 = (f(f"{v} from L_p", "EPE-all") for v in ("v1", "v2", "v3"))
    claim("v3 beats v1 and v2, all from the L_p teacher (rows 7 vs 5, 6; flow EPE-all)",
          v3 < min(v1, v2), f"v1 {v1:.3f}, v2 {v2:.3f}, v3 {v3:.3f}")
    v4 = f("v4 from L_p+L_q+L_t", "EPE-all")
    claim("v4 (geometric constraints in stage 2) is not better than v3, both from the "
          "L_p+L_q+L_t teacher (rows 9 vs 8; flow EPE-all)", v4 >= f(final, "EPE-all"),
          f"v4 {v4:.3f} vs v3 {f(final, 'EPE-all'):.3f}")
    claim("the final model (row 8) beats v3 from the L_p teacher (row 7; flow EPE-all)",
          f(final, "EPE-all") < v3, f"{f(final, 'EPE-all'):.3f} vs {v3:.3f}")
    claim("the L_p+L_q+L_t model gives better disparity than its L_p-only version (D1-all)",
          s("L_p+L_q+L_t", "D1-all") < s("L_p", "D1-all"),
          f"{s('L_p+L_q+L_t', 'D1-all'):.2f}% vs {s('L_p', 'D1-all'):.2f}%")
    claim("the final model (row 8) gives better disparity than the L_p-only teacher (D1-all)",
          s(final, "D1-all") < s("L_p", "D1-all"),
          f"{s(final, 'D1-all'):.2f}% vs {s('L_p', 'D1-all'):.2f}%")
    return out
