"""Stage 2's proxy tasks and v4's constraint masks against fixed expectations.

Each test fails under one wrong variant of the code: v4's L_q / L_t taking the teacher's masks
instead of the student's, the DDFlow patch default changed, a view that is never noised, and
Gaussian noise that leaves [0, 1].
"""
import numpy as np
import tensorflow as tf

from flow2stereo_tf.config import Config, SelfSupervisionConfig
from flow2stereo_tf.training.stage2 import proxy_tasks as ct
from flow2stereo_tf.training.stage2.loss import student_loss
from flow2stereo_tf.views import PAIRS, VIEWS


def test_patch_defaults_are_ddflows_224_by_640():
    # DDFlow's config crops a 224x640 patch out of the 320x896 training crop (SelFlow: 256x640).
    cfg = SelfSupervisionConfig()
    assert (cfg.patch_height, cfg.patch_width) == (224, 640)
    assert (Config().data.crop_height, Config().data.crop_width) == (320, 896)


def test_every_view_is_noised_about_a_quarter_of_the_time():
    batch = 96
    images = {v: tf.fill([batch, 8, 8, 3], 0.5) for v in VIEWS}
    seeds = tf.stack([tf.range(batch, dtype=tf.int64), tf.fill([batch], tf.constant(7, tf.int64))], 1)
    _, regions = ct.random_noise({"images": images}, seeds, probability=1.0,
                                 noise_type="gaussian", std=0.1)
    counts = {v: int(np.asarray(regions[v]).reshape(batch, -1).any(axis=1).sum()) for v in VIEWS}
    assert sum(counts.values()) == batch  # one view per example
    # Uniform over 4 views: 24 expected each; P(a count outside [8, 40]) < 1e-5 per view.
    for v, n in counts.items():
        assert 8 <= n <= 40, counts


def test_gaussian_noise_is_clipped_to_the_unit_range():
    images = {v: tf.fill([1, 32, 32, 3], 1.0 if v % 2 else 0.0) for v in VIEWS}
    for s in range(4):  # whichever view is drawn, its pixels sit at 0 or 1: half the noise leaves
        out, regions = ct.random_noise({"images": images}, tf.constant([[s, 3]], tf.int64),
                                       probability=1.0, noise_type="gaussian", std=0.5)
        hit = [v for v in VIEWS if np.asarray(regions[v]).any()]
        noisy = np.asarray(out["target_images"][hit[0]])
        assert noisy.min() >= 0.0 and noisy.max() <= 1.0
        edge = 1.0 if hit[0] % 2 else 0.0
        # the clip puts about half of the pixels exactly on the edge they started from
        assert 0.35 < np.mean(noisy == edge) < 0.65


def _flows(seed):
    rng = np.random.default_rng(seed)
    return {p: tf.constant(rng.normal(0, 2, (1, 8, 12, 2)), tf.float32) for p in PAIRS}


def test_v4_constraints_use_the_students_confidence_not_the_teachers():
    cfg = Config().override({"self_supervision.geometric_constraints": True,
                             "self_supervision.distinguish_occlusion": False,
                             "loss.weight_quadrilateral": 0.1, "loss.weight_triangle": 0.2})
    student, teacher = _flows(0), _flows(1)
    ones = {p: tf.ones([1, 8, 12, 1]) for p in PAIRS}
    zeros = {p: tf.zeros([1, 8, 12, 1]) for p in PAIRS}
    # The student is confident nowhere: its constraint terms have no pixel to act on, whatever
    # the teacher's confidence.  Under the teacher's (all-ones) masks they would be > 0.
    none = student_loss(student, teacher, ones, cfg, student_masks=zeros)
    assert float(none["quadrilateral"]) == 0.0 and float(none["triangle"]) == 0.0
    full = student_loss(student, teacher, zeros, cfg, student_masks=ones)
    assert float(full["quadrilateral"]) > 0.1 and float(full["triangle"]) > 0.1
    # and L_s follows the teacher's masks: zero where the teacher is confident nowhere
    assert float(full["self_supervision"]) == 0.0 < float(none["self_supervision"])


def test_out_of_frame_weight_scales_only_the_targets_that_leave_the_input():
    from flow2stereo_tf.training.stage2.self_supervision import out_of_frame_weighted

    h, w = 4, 6
    flow = np.zeros((1, h, w, 2), np.float32)
    flow[0, :, -1, 0] = 2.0  # the last column's matches land at x = 7 > 5: out of frame
    flow[0, 0, 0, 1] = -0.5  # y = -0.5: out of frame
    mask = np.ones((1, h, w, 1), np.float32)
    mask[0, 1, -1] = 0.0     # not confident: stays 0 whatever the weight
    out = out_of_frame_weighted({(1, 2): tf.constant(mask)}, {(1, 2): tf.constant(flow)}, 4.0)
    expected = mask.copy()
    expected[0, :, -1] *= 4.0
    expected[0, 0, 0] = 4.0
    np.testing.assert_array_equal(np.asarray(out[(1, 2)]), expected)
    same = out_of_frame_weighted({(1, 2): tf.constant(mask)}, {(1, 2): tf.constant(flow)}, 1.0)
    np.testing.assert_array_equal(np.asarray(same[(1, 2)]), mask)
    # and the student's L_s follows it: a student wrong only out of frame loses 4x as much
    cfg = Config()
    heavy = cfg.override({"self_supervision.out_of_frame_weight": 4.0})
    student = {p: tf.constant(flow) for p in PAIRS}
    wrong = flow.copy()
    wrong[0, :, -1, 0] += 3.0
    teacher = {p: tf.constant(wrong) for p in PAIRS}
    ones = {p: tf.ones([1, h, w, 1]) for p in PAIRS}
    weights = np.ones((h, w))
    weights[:, -1] = 4.0  # the teacher's last column (x + 5 > 5) leaves the frame
    weights[0, 0] = 4.0

    def expected(wt):  # Eq. 17 per pair: sum psi(d) M / (2 sum M + 1e-6), psi = (|d| + 0.01)^0.4
        psi = ((np.abs(flow[0] - wrong[0]) + 0.01) ** 0.4).sum(-1)
        return len(PAIRS) * (psi * wt).sum() / (2 * wt.sum() + 1e-6)
    plain = float(student_loss(student, teacher, ones, cfg)["self_supervision"])
    weighted = float(student_loss(student, teacher, ones, heavy)["self_supervision"])
    np.testing.assert_allclose([plain, weighted], [expected(np.ones((h, w))), expected(weights)],
                               rtol=1e-5)
    assert weighted > 1.5 * plain
