"""Stage 2's challenging conditions and v4's constraint masks against fixed expectations.

Each test fails under one wrong variant of the code: v4's L_q / L_t taking the teacher's masks
instead of the student's, the DDFlow patch default changed, a view that is never noised, and
Gaussian noise that leaves [0, 1].
"""
import numpy as np
import tensorflow as tf

from flow2stereo_tf.config import Config, SelfSupervisionConfig
from flow2stereo_tf.training import challenging as ct
from flow2stereo_tf.training.tasks.student import student_loss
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
