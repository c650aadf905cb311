"""The one CPU recipe: what it sets on top of the loss of a base config, and what it leaves."""
import pytest

from flow2stereo_tf.config import Config, parse_size, parse_sizes
from flow2stereo_tf.errors import ConfigError
from flow2stereo_tf.training import recipes


def test_teacher_keeps_the_base_loss_and_sets_sizes_steps_and_mask_phase():
    base = Config().override({"loss.weight_quadrilateral": 0.1, "loss.weight_triangle": 0.2,
                              "train.geometric_start_step": 200000,
                              "train.no_occlusion_steps": 100000})
    scale = recipes.get_scale("short")
    cfg = recipes.teacher_config(scale, "/world", seed=3, base=base)
    assert (cfg.loss.weight_quadrilateral, cfg.loss.weight_triangle) == (0.1, 0.2)
    assert cfg.train.steps == 300 and cfg.train.stage == 1 and cfg.train.seed == 3
    assert (cfg.data.crop_height, cfg.data.crop_width) == (64, 192)
    assert cfg.data.root == "/world" and cfg.data.dataset == "synthetic"
    # the CPU scales never switch the masks on, and apply L_q / L_t from step 0
    assert cfg.train.no_occlusion_steps == 300 and cfg.train.geometric_start_step == 0
    assert (cfg.eval.height, cfg.eval.width) == (0, 0)


def test_default_teacher_is_lp_alone_and_student_follows_its_teacher():
    scale = recipes.get_scale("demo")
    t = recipes.teacher_config(scale, "/w", seed=0)
    assert t.loss.weight_quadrilateral == 0.0 and t.loss.weight_triangle == 0.0
    s = recipes.student_config(scale, "/w", "/teacher", "/targets", seed=0)
    assert s.train.stage == 2 and s.train.steps == 100 and s.train.batch_size == 4
    assert s.train.init_checkpoint == "/teacher" == s.self_supervision.teacher_checkpoint
    assert s.self_supervision.targets_dir == "/targets" and s.train.seed == 1
    assert (s.self_supervision.patch_height, s.self_supervision.patch_width) == (48, 160)


@pytest.mark.parametrize("steps, decay", [(300, 150), (7, 3), (1, 1)])
def test_the_rate_halves_at_half_of_every_run_length(steps, decay):
    assert recipes.run_length(steps) == {"train.steps": steps, "train.decay_steps": decay}
    scale = recipes.CpuScale(teacher_steps=steps, student_steps=steps)
    t = recipes.teacher_config(scale, "/w")
    s = recipes.student_config(scale, "/w", "/teacher", "/targets")
    assert t.train.decay_steps == s.train.decay_steps == decay and t.train.steps == steps


def test_unknown_scale_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown CPU scale"):
        recipes.get_scale("huge")


@pytest.mark.parametrize("text, size", [("128x384", (128, 384)), (" 64X192 ", (64, 192))])
def test_parse_size(text, size):
    assert parse_size(text) == size


@pytest.mark.parametrize("text", ["128", "128x", "x384", "-64x192", "0x192", "64x192x3", "axb"])
def test_parse_size_rejects_bad_text_naming_the_option(text):
    with pytest.raises(ConfigError, match="--crop"):
        parse_size(text, "--crop")


def test_parse_sizes():
    assert parse_sizes("64x192,128x384,") == [(64, 192), (128, 384)]


def test_kitti_geometry_has_ddflow_proportions_and_exact_pyramid_steps():
    scale = recipes.get_scale("kitti_geometry")
    (fh, fw), (ch, cw), (ph, pw) = scale.world_size, scale.crop, scale.patch
    # DDFlow on KITTI: 320x896 crops of 375x1242 frames
    assert abs(ch / fh - 320 / 375) < 0.005 and abs(cw / fw - 896 / 1242) < 0.005
    assert fh > ch and fw > cw and ch > ph and cw > pw  # random crops of a larger frame
    # DDFlow's stage-2 patch: 224x640 of its 320x896 crops, in rows as well as columns
    assert abs(ph / ch - 224 / 320) < 0.01 and abs(pw / cw - 640 / 896) < 0.01
    for h, w in (scale.crop, scale.eval_size):
        assert h % 64 == 0 and w % 64 == 0  # six exact x2 pyramid levels
    # the frame's nearest multiples of 64: a small change of scale, as KITTI's 375x1242 -> 384x1280
    assert scale.eval_size == tuple(64 * round(s / 64) for s in scale.world_size)
    t = recipes.teacher_config(scale, "/w")
    s = recipes.student_config(scale, "/w", "/teacher", "/targets")
    for cfg in (t, s):
        assert (cfg.eval.height, cfg.eval.width) == (64, 256)
        assert (cfg.data.crop_height, cfg.data.crop_width) == (64, 192)
    assert (s.self_supervision.patch_height, s.self_supervision.patch_width) == (45, 136)
    assert t.train.no_occlusion_steps == 1500 and t.train.steps == 3000
