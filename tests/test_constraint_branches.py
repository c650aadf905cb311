"""tools/experiments/constraint_branches.py: the branch configs and the per-setting summary, by hand."""
import pytest

from flow2stereo_tf.config import Config


@pytest.fixture(scope="module")
def tool():
    from tools.experiments import constraint_branches
    return constraint_branches


def test_branch_config_continues_the_warm_teacher_with_the_branch_setting(tool):
    warm = Config().override({"train.no_occlusion_steps": 1500, "train.geometric_start_step": 99,
                              "loss.weight_quadrilateral": 0.0, "loss.weight_triangle": 0.0})
    cfg = tool.branch_config(warm, "/runs/warm/teacher", "L_p+L_t", "sum", 2, 1000, scale=2.0,
                             masks="in_frame", precision="mixed_bfloat16")
    assert (cfg.loss.weight_quadrilateral, cfg.loss.weight_triangle) == (0.0, 0.4)
    assert cfg.loss.geometric_masks == "in_frame" and cfg.train.precision == "mixed_bfloat16"
    assert cfg.train.init_checkpoint == "/runs/warm/teacher" and cfg.train.seed == 2
    assert cfg.train.no_occlusion_steps == 0 and cfg.train.geometric_start_step == 0  # masks on
    assert (cfg.train.steps, cfg.train.decay_steps, cfg.train.checkpoint_every) == (1000, 500, 250)
    paper = tool.branch_config(warm, "/w", "L_p+L_q+L_t", "mean", 0, 8)
    assert (paper.loss.weight_quadrilateral, paper.loss.weight_triangle) == (0.1, 0.2)
    assert paper.loss.geometric_reduction == "mean" and paper.loss.geometric_masks == "confident"
    assert paper.train.precision == "float32"
    lp = tool.branch_config(warm, "/w", "L_p", "sum", 0, 8)
    assert (lp.loss.weight_quadrilateral, lp.loss.weight_triangle) == (0.0, 0.0)


def test_summary_keeps_each_setting_apart(tool):
    def b(loss, seed, epe, **extra):
        return {"loss": loss, "geometric_reduction": "sum", "seed": seed, "steps": 10,
                "flow": {"EPE-noc": epe, "EPE-occ": 5.0, "Fl-noc": 8.0},
                "stereo": {"EPE-noc": 0.6, "D1-all": 4.0}, **extra}

    rows = [b("L_p", 0, 1.4), b("L_p", 1, 1.5), b("L_p", 0, 1.0, precision="mixed_bfloat16"),
            b("L_p+L_q+L_t", 0, 1.3), b("L_p+L_q+L_t", 0, 1.2, geometric_masks="in_frame")]
    summary = tool.summarise(rows)
    assert len(summary) == 4
    text = repr(summary)
    assert "1.45" in text  # the float32 L_p mean of 1.4 and 1.5, not mixed with bf16's 1.0
