"""tools.lab.claims: the paper's claims on hand-made multi-seed records with known answers."""
import pytest

from tools.lab import claims as claims_module


@pytest.fixture(scope="module")
def claims():
    return claims_module


def result(epe_noc=1.0, epe_all=2.0, epe_occ=6.0, d1=5.0):
    return {"flow": {"EPE-noc": epe_noc, "EPE-all": epe_all, "EPE-occ": epe_occ, "Fl-noc": 8.0},
            "stereo": {"EPE-noc": 0.7, "D1-all": d1}}


def branch(loss, seed, epe_noc, d1=5.0, reduction="sum"):
    return {"loss": loss, "geometric_reduction": reduction, "seed": seed, "steps": 1000,
            **result(epe_noc=epe_noc, d1=d1)}


def by_text(checked, start):
    found = [c for c in checked if c["claim"].startswith(start)]
    assert len(found) == 1, [c["claim"] for c in checked]
    return found[0]["holds"]


def test_stage1_goal_needs_10_percent_beyond_the_seed_spread(claims):
    lp = [branch("L_p", s, v) for s, v in enumerate((1.40, 1.42, 1.44))]
    # -14 % and the spreads (0.04 + 0.02) are smaller than the gain (0.2): holds.
    strong = [branch("L_p+L_q+L_t", s, v, d1=4.5) for s, v in enumerate((1.21, 1.22, 1.23))]
    assert by_text(claims.stage1_claims({"branches": lp + strong}), "the best") is True
    # -6 %: lower beyond the seeds (0.08 against 0.04 + 0.02), but not the goal.
    weak = [branch("L_p+L_q+L_t", s, v) for s, v in enumerate((1.33, 1.34, 1.35))]
    checked = claims.stage1_claims({"branches": lp + weak})
    assert by_text(checked, "L_p+L_q+L_t (sum) lowers") is True
    assert by_text(checked, "the best") is False
    # a lower mean inside the seed ranges is no gain; one seed cannot tell
    within = [branch("L_p+L_q+L_t", s, v) for s, v in enumerate((1.36, 1.41, 1.43))]
    assert by_text(claims.stage1_claims({"branches": lp + within}),
                   "L_p+L_q+L_t (sum) lowers") is False
    assert by_text(claims.stage1_claims({"branches": lp + weak[:1]}),
                   "L_p+L_q+L_t (sum) lowers") is None
    # -14 % on the mean, but one seed overlaps L_p: the spread exceeds the gain.
    noisy = [branch("L_p+L_q+L_t", s, v) for s, v in enumerate((0.90, 1.25, 1.50))]
    assert by_text(claims.stage1_claims({"branches": lp + noisy}), "the best") is False
    # a worse D1-all fails the goal too
    worse_d1 = [branch("L_p+L_q+L_t", s, v, d1=6.0) for s, v in enumerate((1.21, 1.22, 1.23))]
    assert by_text(claims.stage1_claims({"branches": lp + worse_d1}), "the best") is False
    # one seed is not enough for the goal
    assert by_text(claims.stage1_claims({"branches": lp[:1] + strong[:1]}), "the best") is False


def test_stage1_without_branches_is_not_measured(claims):
    assert by_text(claims.stage1_claims({"branches": []}), "a constraint branch") is None


def student(variant, teacher, seed, epe_all, epe_occ=4.0, d1=4.0):
    return {"variant": variant, "teacher": teacher, "seed": seed, "steps": 1000, "batch": 4,
            **result(epe_all=epe_all, epe_occ=epe_occ, d1=d1)}


def test_stage2_claims_follow_the_paper_rows(claims):
    teachers = [{"loss": "L_p", **result(epe_all=2.5, epe_occ=7.0, d1=5.0)},
                {"loss": "L_p+L_q+L_t", **result(epe_all=2.4, epe_occ=6.6, d1=4.5)}]
    students = []
    for seed in range(3):
        students += [student("v1", "L_p", seed, 2.30 + 0.01 * seed),
                     student("v2", "L_p", seed, 2.29 + 0.01 * seed),
                     student("v3", "L_p", seed, 2.00 + 0.01 * seed),   # -20 %, EPE-occ 4.0: -43 %
                     student("v4", "L_p", seed, 2.05 + 0.01 * seed),
                     student("v3", "L_p+L_q+L_t", seed, 1.90 + 0.01 * seed)]
    checked = claims.stage2_claims({"teachers": teachers, "students": students})
    assert by_text(checked, "v3 from the L_p teacher") is True
    assert by_text(checked, "L_p teacher: v1 and v2 are close") is True
    assert by_text(checked, "L_p teacher: v3 is clearly better than v2") is True
    assert by_text(checked, "L_p teacher: v4 is not better than v3") is True
    assert by_text(checked, "the v3 student of the L_p+L_q+L_t teacher") is True
    # a v3 that only gains 7 % EPE-all fails the student goal, and is no longer clearly better
    weak = [s if not (s["variant"] == "v3" and s["teacher"] == "L_p") else
            student("v3", "L_p", s["seed"], 2.32 + 0.01 * s["seed"]) for s in students]
    checked = claims.stage2_claims({"teachers": teachers, "students": weak})
    assert by_text(checked, "v3 from the L_p teacher") is False
    assert by_text(checked, "L_p teacher: v3 is clearly better than v2") is False


def test_rows_8_vs_7_for_every_l_p_l_q_l_t_teacher(claims):
    """Each L_p+L_q+L_t teacher (the paper's masks, the in-frame variant) gets its own rows-8-vs-7
    claim against the L_p teacher's v3; one that is worse does not hide behind one that is better."""
    teachers = [{"loss": name, **result(epe_all=2.5, epe_occ=7.0, d1=5.0)}
                for name in ("L_p", "L_p+L_q+L_t", "L_p+L_q+L_t_in_frame")]
    students = [student("v3", t, seed, base + 0.01 * seed) for seed in range(3)
                for t, base in (("L_p", 2.30), ("L_p+L_q+L_t", 2.40), ("L_p+L_q+L_t_in_frame", 2.10))]
    checked = claims.stage2_claims({"teachers": teachers, "students": students})
    assert by_text(checked, "the v3 student of the L_p+L_q+L_t teacher beats") is False
    assert by_text(checked, "the v3 student of the L_p+L_q+L_t_in_frame teacher beats") is True


def test_stage2_beyond_the_seeds_needs_two_seeds(claims):
    teachers = [{"loss": "L_p", **result(epe_all=2.5, epe_occ=7.0, d1=5.0)}]
    one_seed = [student("v2", "L_p", 0, 2.37), student("v3", "L_p", 0, 2.36)]
    checked = claims.stage2_claims({"teachers": teachers, "students": one_seed})
    assert by_text(checked, "L_p teacher: v3 is clearly better than v2") is None


def test_stage2_missing_rows_are_not_measured(claims):
    teachers = [{"loss": "L_p", **result()}]
    checked = claims.stage2_claims({"teachers": teachers, "students": []})
    assert by_text(checked, "v3 from the L_p teacher") is None
    assert by_text(checked, "the v3 student of the L_p+L_q+L_t teacher") is None


def test_runs_of_another_length_are_not_averaged_in(claims):
    """A single longer probe (here a 3000-step v3 far better than the rest) must not move the
    3-seed means of the experiment's length, nor the other way round."""
    teachers = [{"loss": "L_p", **result(epe_all=2.5, epe_occ=7.0, d1=5.0)}]
    students = [student("v2", "L_p", s, 2.370 + 0.003 * s) for s in range(3)]
    students += [student("v3", "L_p", s, 2.369 + 0.003 * s) for s in range(3)]   # within the seeds
    longer = dict(student("v3", "L_p", 0, 1.50), steps=3000)
    checked = claims.stage2_claims({"teachers": teachers, "students": students + [longer]})
    assert by_text(checked, "L_p teacher: v3 is clearly better than v2") is False
    assert claims.common_steps(students + [longer]) == 1000
    only_long = claims.stage2_claims({"teachers": teachers, "students": students + [longer]},
                                     steps=3000)
    v3_goal = [c for c in only_long if c["claim"].startswith("v3 from the L_p teacher")][0]
    assert "2.500 -> 1.500" in v3_goal["numbers"]  # the long run alone
    assert not any(c["claim"].startswith("L_p teacher: v3 is clearly better") for c in only_long)


def test_stage1_settings_keep_the_geometric_masks_apart(claims):
    """An in_frame-mask branch is its own setting: not averaged with the confident-mask seeds."""
    lp = [branch("L_p", s, v) for s, v in enumerate((1.40, 1.42, 1.44))]
    confident = [branch("L_p+L_q+L_t", s, v) for s, v in enumerate((1.33, 1.34, 1.35))]
    in_frame = [dict(branch("L_p+L_q+L_t", s, v, d1=4.5), geometric_masks="in_frame")
                for s, v in enumerate((1.21, 1.22, 1.23))]
    checked = claims.stage1_claims({"branches": lp + confident + in_frame})
    assert by_text(checked, "L_p+L_q+L_t (sum) lowers") is True
    assert by_text(checked, "L_p+L_q+L_t (sum, in_frame masks) lowers") is True
    assert by_text(checked, "the best") is True  # the in_frame rows alone: -14 %
    goal = [c for c in checked if c["claim"].startswith("the best")][0]
    assert "in_frame masks" in goal["numbers"]


def test_stage1_a_bf16_lp_branch_is_not_the_baseline(claims):
    """A mixed_bfloat16 L_p branch is a setting of its own: not averaged into the float32 L_p
    baseline, and never "the best constraint branch"."""
    lp = [branch("L_p", s, v) for s, v in enumerate((1.40, 1.42, 1.44))]
    bf16 = [dict(branch("L_p", s, 1.0), precision="mixed_bfloat16") for s in range(3)]
    checked = claims.stage1_claims({"branches": lp + bf16})
    assert by_text(checked, "L_p (bf16) lowers") is True
    assert by_text(checked, "the best") is None  # no constraint branch
    constrained = [branch("L_p+L_q+L_t", s, v) for s, v in enumerate((1.32, 1.34, 1.36))]
    checked = claims.stage1_claims({"branches": lp + bf16 + constrained})
    goal = [c for c in checked if c["claim"].startswith("the best")][0]
    assert goal["numbers"].startswith("L_p+L_q+L_t (sum): +5.6%")  # a 5.6 % gain on 1.42, not on 1.0


def test_oracle_bound_and_the_share_of_the_way_to_it(claims):
    teacher = {"loss": "L_p", "checkpoint": "/runs/t", **result(epe_all=2.0, epe_occ=10.0)}

    def student(who, seed, epe_occ, epe_all, lever=""):
        return {"teacher": who, "variant": "v3", "seed": seed, "steps": 300, "init": "/runs/t",
                "lever": lever, **result(epe_all=epe_all, epe_occ=epe_occ)}
    oracle = [student("oracle", s, 6.0, 1.6) for s in range(3)]        # -40 % EPE-occ, -20 % all
    v3 = [student("L_p", s, 8.0, 1.9) for s in range(3)]              # 4 of the 4 px: half way
    record = {"teachers": [teacher], "students": oracle + v3}
    checked = claims.stage2_claims(record)
    assert by_text(checked, "the oracle v3 student") is True
    assert by_text(checked, "the v3 student of the L_p teacher goes at least half") is True
    # a student at 8.5 goes 1.5 of 4 px (38 %); an oracle at -25 % does not reach the goal
    weaker = [student("L_p", s, 8.5, 1.9) for s in range(3)]
    assert by_text(claims.stage2_claims({"teachers": [teacher], "students": oracle + weaker}),
                   "the v3 student of the L_p teacher goes") is False
    shallow = [student("oracle", s, 7.5, 1.6) for s in range(3)]
    assert by_text(claims.stage2_claims({"teachers": [teacher], "students": shallow + v3}),
                   "the oracle v3 student") is False
    # a lever's students are not the variant: a great lever does not make v3 hold
    lever = [student("L_p", s, 6.0, 1.5, lever="oof4") for s in range(3)]
    checked = claims.stage2_claims({"teachers": [teacher], "students": oracle + weaker + lever})
    assert by_text(checked, "v3 from the L_p teacher lowers") is False
