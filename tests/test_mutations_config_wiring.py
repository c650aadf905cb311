"""Config values reach the code that uses them: fb-check tolerances in the teacher task,
every [train] Adam key in make_optimizer, the teacher's masks (not the student's) in L_s.

Every reference here is independent numpy (or a hand-computed value), never the code's output.
"""
import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.training.optimizer import learning_rate_tensor, make_optimizer
from flow2stereo_tf.training.stage2.loss import student_loss
from flow2stereo_tf.training.stage2.task import SEED_KEY, StudentTask
from flow2stereo_tf.training.tasks.teacher import TeacherTask
from flow2stereo_tf.views import PAIRS, VIEWS, conf_key, flow_key

H, W = 6, 9


# ------------------------------------------------------------------ helpers
class _TableModel:
    """Stub with the forward_all_pairs interface: image_k is the constant k, so the
    pyramid's one "feature" is the view id and estimate looks the flow of (i, j) up."""

    def __init__(self, flows):
        table = np.zeros((5, 5, H, W, 2), np.float32)
        for (i, j), f in flows.items():
            table[i, j] = f
        self.table = tf.constant(table)

    def pyramid(self, stacked):
        return {"id": stacked[:, :1, :1, :1]}

    def estimate(self, f1, f2, size):
        i = tf.cast(tf.round(f1["id"][:, 0, 0, 0]), tf.int32)
        j = tf.cast(tf.round(f2["id"][:, 0, 0, 0]), tf.int32)
        return {"full_res": tf.gather_nd(self.table, tf.stack([i, j], 1))}


def _images(batch=1):
    return {f"image_{v}": tf.fill([batch, H, W, 3], float(v)) for v in VIEWS}


def _integer_flow_pair(rng):
    """Integer flows w_f (grid i) and w_b (grid j) whose every target p + w(p) lies in
    [0, W-2] x [0, H-2]: there bilinear warping is an exact gather (no edge quirks).
    w_b is -w_f at the targets plus a small integer perturbation, so the fb check has
    both outcomes."""
    ys, xs = np.mgrid[0:H, 0:W]

    def in_bounds(u, v, x, y):
        return np.clip(x + u, 0, W - 2) - x, np.clip(y + v, 0, H - 2) - y

    u, v = in_bounds(rng.integers(-3, 4, (H, W)), rng.integers(-3, 4, (H, W)), xs, ys)
    w_f = np.stack([u, v], -1).astype(np.float64)
    ub, vb = in_bounds(rng.integers(-3, 4, (H, W)), rng.integers(-3, 4, (H, W)), xs, ys)
    w_b = np.stack([ub, vb], -1).astype(np.float64)
    for y in range(H):
        for x in range(W):
            if rng.random() < 0.7:
                tx, ty = x + int(w_f[y, x, 0]), y + int(w_f[y, x, 1])
                d = rng.integers(-1, 2, 2) if rng.random() < 0.5 else (0, 0)
                bu, bv = in_bounds(-w_f[y, x, 0] + d[0], -w_f[y, x, 1] + d[1], tx, ty)
                w_b[ty, tx] = (bu, bv)
    return w_f, w_b


def _fb_margin_np(w_f, w_b, alpha1, alpha2):
    """|w_f + w_b(p + w_f)|^2 - (alpha1 (|w_f|^2 + |w_b(p + w_f)|^2) + alpha2), brute force."""
    out = np.zeros((H, W))
    for y in range(H):
        for x in range(W):
            f = w_f[y, x]
            b = w_b[y + int(f[1]), x + int(f[0])]
            out[y, x] = ((f + b) ** 2).sum() - (alpha1 * ((f ** 2).sum() + (b ** 2).sum()) + alpha2)
    return out


def _psi(x, eps=0.01, q=0.4):
    return (np.abs(x) + eps) ** q


def _ls_np(student, teacher, masks, eps=0.01, q=0.4):
    """Eq. 17: sum over pairs of sum(psi(w - w~) M) / (2 sum(M) + 1e-6)."""
    return sum((_psi(np.float64(student[p]) - teacher[p], eps, q) * masks[p]).sum()
               / (2.0 * masks[p].sum() + 1e-6) for p in teacher)


# ------------------------------------------------------------------ fb-check tolerances
def test_fb_check_config_defaults_are_the_tf1_unflow_constants():
    loss = Config().loss
    assert loss.occ_alpha1 == 0.01
    assert loss.occ_alpha2 == 0.5


@pytest.mark.parametrize("alphas", [None, (0.3, 2.55), (0.07, 4.05)])
def test_teacher_task_masks_use_the_config_fb_tolerances(alphas):
    rng = np.random.default_rng(11)
    flows = {}
    for (i, j) in PAIRS:
        if i < j:
            flows[(i, j)], flows[(j, i)] = _integer_flow_pair(rng)
    values = {} if alphas is None else {"loss.occ_alpha1": alphas[0], "loss.occ_alpha2": alphas[1]}
    # None: the default config must give the paper / TF1 constants 0.01 and 0.5.
    a1, a2 = (0.01, 0.5) if alphas is None else alphas
    task = TeacherTask(Config().override(values))
    loss_config = task.loss_config(task.phase(0))
    _, masks = task.flows_and_masks(_TableModel(flows), _images(), loss_config)
    assert set(masks) == set(PAIRS)
    sensitive = {other: False for other in [(0.01, 0.5), (0.1, 0.5), (0.3, 2.55), (0.07, 4.05)]
                 if other != (a1, a2)}
    for (i, j) in PAIRS:
        margin = _fb_margin_np(flows[(i, j)], flows[(j, i)], a1, a2)
        assert np.abs(margin).min() > 1e-3  # no ties: float32 rounding cannot flip a pixel
        expected = (margin <= 0).astype(np.float32)  # confident iff not strictly greater
        got = masks[(i, j)].numpy()
        assert got.shape == (1, H, W, 1)
        np.testing.assert_array_equal(got[0, ..., 0], expected, err_msg=str((i, j)))
        for other in sensitive:
            sensitive[other] |= bool(((_fb_margin_np(flows[(i, j)], flows[(j, i)], *other) <= 0)
                                      != (margin <= 0)).any())
    assert all(sensitive.values()), sensitive  # the flows tell these tolerances apart
    assert 0.1 < np.mean([masks[p].numpy().mean() for p in PAIRS]) < 0.9


# ------------------------------------------------------------------ Adam
def _adam_np(x0, grads, lr, b1, b2, eps):
    """TF1 AdamOptimizer / Keras Adam: lr_t = lr sqrt(1-b2^t)/(1-b1^t), x -= lr_t m/(sqrt(v)+eps)."""
    x, m, v = np.float64(x0), 0.0, 0.0
    for t, g in enumerate(grads, 1):
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        x = x - lr * np.sqrt(1 - b2 ** t) / (1 - b1 ** t) * m / (np.sqrt(v) + eps)
    return x


def test_make_optimizer_passes_every_train_adam_key():
    values = {"train.learning_rate": 0.05, "train.beta1": 0.5, "train.beta2": 0.7,
              "train.epsilon": 0.3}
    opt = make_optimizer(Config().override(values).train, precision="float32")
    assert float(opt.learning_rate.numpy()) == pytest.approx(0.05)
    assert float(opt.beta_1) == pytest.approx(0.5)
    assert float(opt.beta_2) == pytest.approx(0.7)
    assert float(opt.epsilon) == pytest.approx(0.3)
    # Three updates with changing gradients (beta_1 cancels out of the first one alone).
    x0 = np.array([1.0, -2.0, 0.5])
    grads = [np.array([0.4, -1.0, 2.0]), np.array([-0.8, 0.3, 0.1]), np.array([1.5, 0.2, -0.6])]
    var = tf.Variable(x0, dtype=tf.float32)
    for g in grads:
        opt.apply_gradients([(tf.constant(g, tf.float32), var)])
    want = _adam_np(x0, grads, 0.05, 0.5, 0.7, 0.3)
    np.testing.assert_allclose(var.numpy(), want, rtol=1e-5, atol=1e-6)
    # The defaults (0.9, 0.999, 1e-8) land somewhere else: the check can tell them apart.
    assert np.abs(_adam_np(x0, grads, 0.05, 0.9, 0.999, 1e-8) - want).max() > 1e-2
    assert np.abs(_adam_np(x0, grads, 0.05, 0.9, 0.7, 0.3) - want).max() > 1e-3


def test_make_optimizer_mixed_float16_wraps_the_configured_adam():
    values = {"train.learning_rate": 0.02, "train.beta1": 0.6, "train.beta2": 0.8,
              "train.epsilon": 0.25, "train.precision": "mixed_float16"}
    opt = make_optimizer(Config().override(values).train)
    inner = opt.inner_optimizer
    assert float(inner.beta_1) == pytest.approx(0.6)
    assert float(inner.beta_2) == pytest.approx(0.8)
    assert float(inner.epsilon) == pytest.approx(0.25)
    assert float(inner.learning_rate.numpy()) == pytest.approx(0.02)


def test_learning_rate_schedule_uses_the_configured_rate_steps_and_decay():
    tc = Config().override({"train.learning_rate": 3e-3, "train.decay_steps": 7,
                            "train.decay_rate": 0.25}).train
    for step, want in [(0, 3e-3), (6, 3e-3), (7, 7.5e-4), (13, 7.5e-4), (14, 1.875e-4),
                       (22, 4.6875e-5)]:
        got = float(learning_rate_tensor(tf.constant(step, tf.int64), tc))
        assert got == pytest.approx(want, rel=1e-6), step


# ------------------------------------------------------------------ L_s uses the teacher's masks
def _stage2_inputs(seed=3):
    rng = np.random.default_rng(seed)
    teacher = {p: rng.normal(0, 2, (1, H, W, 2)).astype(np.float32) for p in PAIRS}
    student = {p: (teacher[p] + rng.normal(0, 3, teacher[p].shape)).astype(np.float32) for p in PAIRS}
    m_t, m_s = {}, {}
    for p in PAIRS:
        t = np.zeros((1, H, W, 1), np.float32)
        t[:, 1:4, 2:6] = 1.0  # the teacher is confident in one block only
        t[:, 5, 0] = 1.0
        m_t[p] = t
        m_s[p] = (rng.random((1, H, W, 1)) < 0.5).astype(np.float32)  # unrelated to the teacher's
    return student, teacher, m_t, m_s


def _tf(d):
    return {p: tf.constant(v) for p, v in d.items()}


@pytest.mark.parametrize("variant", ["v2", "v1"])
def test_student_loss_masks_ls_with_the_teacher_masks(variant):
    student, teacher, m_t, m_s = _stage2_inputs()
    v1 = variant == "v1"
    cfg = Config().override({"train.stage": 2, "self_supervision.distinguish_occlusion": v1,
                             "loss.robust_epsilon": 0.05, "loss.robust_q": 0.6})
    # v1 (DDFlow): clip(O_s - O_t, 0, 1) = 1 where the teacher is confident, the student not.
    mask = {p: np.clip((1 - m_s[p]) - (1 - m_t[p]), 0, 1) for p in PAIRS} if v1 else m_t
    want = _ls_np(student, teacher, mask, 0.05, 0.6)
    terms = student_loss(_tf(student), _tf(teacher), _tf(m_t), cfg, student_masks=_tf(m_s))
    assert float(terms["self_supervision"]) == pytest.approx(want, rel=1e-5)
    assert float(terms["total"]) == pytest.approx(want, rel=1e-5)
    # The other candidate masks give other values: the check tells them apart.
    for wrong in (m_s, {p: np.clip(m_s[p] - m_t[p], 0, 1) for p in PAIRS},
                  m_t if v1 else {p: np.clip(m_t[p] - m_s[p], 0, 1) for p in PAIRS}):
        assert abs(_ls_np(student, teacher, wrong, 0.05, 0.6) - want) > 1e-3 * want


def test_student_loss_v4_ls_uses_teacher_masks_while_geometric_terms_get_the_students():
    student, teacher, m_t, m_s = _stage2_inputs(5)
    cfg = Config().override({"train.stage": 2, "self_supervision.geometric_constraints": True})
    terms = student_loss(_tf(student), _tf(teacher), _tf(m_t), cfg, student_masks=_tf(m_s))
    assert float(terms["self_supervision"]) == pytest.approx(_ls_np(student, teacher, m_t), rel=1e-5)


@pytest.mark.parametrize("variant", ["v3", "v1", "v4"])
def test_student_task_loss_uses_the_batch_teacher_masks(variant):
    """StudentTask.per_example_losses on an offline batch, proxy tasks off:
    L_s is Eq. 17 under the batch's teacher masks, whatever the student's own masks are."""
    student, teacher, m_t, _ = _stage2_inputs(7)
    values = {"train.stage": 2, "self_supervision.crop_probability": 0.0,
              "self_supervision.scale_probability": 0.0, "self_supervision.noise_probability": 0.0,
              "self_supervision.distinguish_occlusion": variant == "v1",
              "self_supervision.geometric_constraints": variant == "v4"}
    task = StudentTask(Config().override(values), photometric_weight=0.0)
    batch = dict(_images())
    batch.update({flow_key(p): tf.constant(teacher[p]) for p in PAIRS})
    batch.update({conf_key(p): tf.constant(m_t[p]) for p in PAIRS})
    batch[SEED_KEY] = tf.constant([[1, 2]], tf.int64)
    out = task.per_example_losses(_TableModel({p: student[p][0] for p in PAIRS}), batch, {}, 1)
    if variant == "v1":
        # The student's masks: the fb check of its flows with the default tolerances,
        # brute force on the (random, non-integer) flows via the tests' numpy warp.
        from numpy_reference import warp_np
        mask = {}
        for (i, j) in PAIRS:
            f, b = np.float64(student[(i, j)]), np.float64(student[(j, i)])
            bw = warp_np(b, f)
            occ = ((f + bw) ** 2).sum(-1, keepdims=True) > (
                0.01 * ((f ** 2).sum(-1, keepdims=True) + (bw ** 2).sum(-1, keepdims=True)) + 0.5)
            mask[(i, j)] = np.clip(occ.astype(np.float64) - (1 - m_t[(i, j)]), 0, 1)
    else:
        mask = m_t
    want = _ls_np(student, teacher, mask)
    assert float(out["self_supervision"][0]) == pytest.approx(want, rel=1e-4)


@pytest.mark.parametrize("kernel,fused_calls", [("tf", 0), ("xla", 1)])
def test_census_kernel_reaches_the_photometric_loss(kernel, fused_calls, monkeypatch):
    import flow2stereo_tf.losses.photometric as photometric
    from flow2stereo_tf.losses.stage_terms import configured_photometric_loss
    calls = []
    fused = photometric.census_distance_fused
    monkeypatch.setattr(photometric, "census_distance_fused",
                        lambda *a, **k: calls.append(1) or fused(*a, **k))
    rng = np.random.default_rng(0)
    images = {v: tf.constant(rng.random((1, H + 4, W + 4, 3), dtype=np.float32)) for v in VIEWS}
    flows = {p: tf.zeros((1, H + 4, W + 4, 2)) for p in PAIRS}
    cfg = Config().override({"loss.census_kernel": kernel}).loss
    value = float(configured_photometric_loss(images, flows, None, cfg))
    assert len(calls) == fused_calls
    assert np.isfinite(value) and value > 0
