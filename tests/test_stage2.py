"""Stage 2: L_s and the variants' masks, the student dataset's flips, online = offline, a real 2-step run."""
import os

import numpy as np
import pytest
import tensorflow as tf
from scipy.ndimage import map_coordinates

from flow2stereo_tf import views
from flow2stereo_tf.config import Config
from flow2stereo_tf.training.loop import make_task
from flow2stereo_tf.training.stage2 import targets as teacher_targets
from flow2stereo_tf.training.stage2.loss import student_loss, v1_mask
from flow2stereo_tf.training.stage2.task import StudentTask
from flow2stereo_tf.views import PAIRS

PSI0 = 0.01 ** 0.4


def psi_np(x):
    return (np.abs(x) + 0.01) ** 0.4


def ls_np(student, teacher, masks):
    """Eq. 17 with the TF1 normalisation 2 sum(M) + 1e-6, written out in numpy."""
    return sum((psi_np(student[p] - teacher[p]) * masks[p]).sum() / (2 * masks[p].sum() + 1e-6)
               for p in teacher)


def cfg(**values):
    return Config().override({"train.stage": 2, **values})


# ----------------------------------------------------------------------------- losses
def test_ls_is_at_its_floor_for_student_equal_teacher_and_grows_with_a_perturbation():
    rng = np.random.default_rng(0)
    teacher = {p: rng.normal(0, 3, (2, 8, 10, 2)).astype(np.float32) for p in PAIRS}
    masks = {p: (rng.random((2, 8, 10, 1)) < 0.7).astype(np.float32) for p in PAIRS}
    t = lambda d: {p: tf.constant(v) for p, v in d.items()}  # noqa: E731
    same = float(student_loss(t(teacher), t(teacher), t(masks), cfg())["total"])
    # psi(0) = 0.01^0.4 is the floor of the robust function, not 0.
    assert same == pytest.approx(12 * PSI0, rel=1e-5)
    previous = same
    for scale in (0.1, 1.0, 5.0):
        student = {p: v + scale * rng.normal(size=v.shape).astype(np.float32) for p, v in teacher.items()}
        value = float(student_loss(t(student), t(teacher), t(masks), cfg())["total"])
        assert value == pytest.approx(ls_np(student, teacher, masks), rel=1e-4)
        assert value > previous
        previous = value


HERE = os.path.join(os.path.dirname(__file__), "..", "configs")


def variant(v, **values):
    return Config.from_ini(os.path.join(HERE, f"stage2_{v}.ini")).override(values)


def test_v1_mask_is_clip_of_student_minus_teacher_occlusion():
    m_t = tf.constant([1, 1, 0, 0], tf.float32)[None, None, :, None]
    m_s = tf.constant([1, 0, 1, 0], tf.float32)[None, None, :, None]
    np.testing.assert_array_equal(v1_mask(m_t, m_s).numpy()[0, 0, :, 0], [0, 1, 0, 0])
    # In the loss: only pixel 1 (confident teacher, non-confident student) is supervised.
    diff = np.array([0.5, 2.0, 7.0, 9.0], np.float32)
    teacher = {(1, 2): tf.zeros((1, 1, 4, 2))}
    student = {(1, 2): tf.constant(np.stack([diff, -diff], -1)[None, None])}
    terms = student_loss(student, teacher, {(1, 2): m_t},
                         cfg(**{"self_supervision.distinguish_occlusion": True}),
                         student_masks={(1, 2): m_s})
    hand = 2 * (2.0 + 0.01) ** 0.4 / (2 * 1 + 1e-6)
    assert float(terms["self_supervision"]) == pytest.approx(hand, rel=1e-5)
    v2 = student_loss(student, teacher, {(1, 2): m_t}, cfg())  # pixels 0 and 1
    assert float(v2["self_supervision"]) == pytest.approx(
        2 * ((0.5 + 0.01) ** 0.4 + (2.0 + 0.01) ** 0.4) / (2 * 2 + 1e-6), rel=1e-5)


def test_variant_masks_v1_ddflow_rule_v2_v3_all_teacher_confident_pixels():
    rng = np.random.default_rng(5)
    # Hand-made masks over 12 pairs: each pair a different mix of the 4 (teacher, student) cases.
    m_t = {p: (rng.random((1, 6, 7, 1)) < 0.6).astype(np.float32) for p in PAIRS}
    m_s = {p: (rng.random((1, 6, 7, 1)) < 0.5).astype(np.float32) for p in PAIRS}
    teacher = {p: rng.normal(0, 2, (1, 6, 7, 2)).astype(np.float32) for p in PAIRS}
    student = {p: v + rng.normal(size=v.shape).astype(np.float32) for p, v in teacher.items()}
    t = lambda d: {p: tf.constant(v) for p, v in d.items()}  # noqa: E731
    ddflow = {p: np.clip((1 - m_s[p]) - (1 - m_t[p]), 0, 1) for p in PAIRS}  # clip(O_s - O_t, 0, 1)
    for p in PAIRS:
        np.testing.assert_array_equal(v1_mask(m_t[p], m_s[p]).numpy(), ddflow[p])
        assert ddflow[p].sum() < m_t[p].sum()  # strictly fewer targets than the teacher's
    expected = {"v1": ls_np(student, teacher, ddflow), "v2": ls_np(student, teacher, m_t),
                "v3": ls_np(student, teacher, m_t)}
    for v, value in expected.items():
        terms = student_loss(t(student), t(teacher), t(m_t), variant(v), student_masks=t(m_s))
        assert float(terms["self_supervision"]) == pytest.approx(value, rel=1e-5), v
    assert expected["v1"] != pytest.approx(expected["v2"], rel=1e-3)


def test_v4_adds_the_geometric_terms_and_v3_does_not(draw, gap):
    rng = np.random.default_rng(1 + draw)
    flows = {p: tf.constant(rng.normal(size=(1, 8, 8, 2)), tf.float32) for p in PAIRS}
    ones = {p: tf.ones((1, 8, 8, 1)) for p in PAIRS}
    c = variant("v4")
    terms = student_loss(flows, flows, ones, c, student_masks=ones)
    total = (float(terms["self_supervision"]) + 0.1 * float(terms["quadrilateral"])
             + 0.2 * float(terms["triangle"]))
    gap.allclose("total vs its weighted terms", float(terms["total"]), total, 1e-6, 0.0,
                 "none (the masks are given)")
    assert float(terms["quadrilateral"]) > 4 * PSI0  # random flows violate the constraints
    assert StudentTask(c).loss_names == ("self_supervision", "quadrilateral", "triangle")
    v3 = student_loss(flows, flows, ones, variant("v3"), student_masks=ones)
    assert set(v3) == {"self_supervision", "total"}
    gap.allclose("v3 total vs v4's L_s", float(v3["total"]), float(terms["self_supervision"]), 1e-6, 0.0,
                 "none (the masks are given)")
    for v in ("v2", "v3"):
        assert StudentTask(variant(v)).loss_names == ("self_supervision",), v
    # v1 is DDFlow's student: L_s plus its census loss
    assert StudentTask(variant("v1")).loss_names == ("self_supervision", "photometric")


def test_configs_encode_the_ablation_table():
    import dataclasses

    configs = {v: Config.from_ini(os.path.join(HERE, f"stage2_{v}.ini")) for v in ("v1", "v2", "v3", "v4")}

    def differing(a, b):
        da, db = configs[a].as_dict(), configs[b].as_dict()
        return {f"{s}.{k}" for s in da for k in da[s] if da[s][k] != db[s][k]}

    # Each variant is its predecessor plus exactly the keys of its definition.  v1 is DDFlow's
    # recipe (its census term kept); v1 and v2 come from the L_p teacher (Table 3 rows 5, 6), the
    # shipped v3 and v4 from the L_p + L_q + L_t teacher (rows 8, 9).
    teacher = {"self_supervision.teacher_checkpoint", "self_supervision.targets_dir"}
    assert differing("v1", "v2") == {"self_supervision.distinguish_occlusion",
                                     "self_supervision.weight_photometric"}
    assert differing("v2", "v3") == {"self_supervision.scale_probability"} | teacher
    for v in ("v1", "v2"):
        assert configs[v].self_supervision.teacher_checkpoint == "runs/stage1_lp"
    for v in ("v3", "v4"):
        assert configs[v].self_supervision.teacher_checkpoint == "runs/stage1_lp_lq_lt"
    assert differing("v3", "v4") == {"self_supervision.geometric_constraints",
                                     "loss.weight_quadrilateral", "loss.weight_triangle"}
    ss = {v: c.self_supervision for v, c in configs.items()}
    assert ss["v1"].distinguish_occlusion and not ss["v2"].distinguish_occlusion
    # v1/v2: DDFlow's crop + SelFlow's superpixel noise, no scaling; v3 adds the down-scaling.
    for v in ("v1", "v2", "v3", "v4"):
        assert ss[v].crop_probability == 1 and (ss[v].patch_height, ss[v].patch_width) == (224, 640)
        assert ss[v].noise_type == "superpixel" and ss[v].noise_probability > 0
        assert ss[v].weight_photometric == (1.0 if v == "v1" else 0.0)
    assert ss["v2"].scale_probability == 0 and ss["v3"].scale_probability > 0
    assert ss["v3"].scale_min < ss["v3"].scale_max <= 1
    assert not ss["v3"].geometric_constraints and ss["v4"].geometric_constraints
    assert configs["v3"].loss.weight_quadrilateral == 0 == configs["v3"].loss.weight_triangle
    assert (configs["v4"].loss.weight_quadrilateral, configs["v4"].loss.weight_triangle) == (0.1, 0.2)
    # The v3 defaults of [self_supervision] are the v3 config's proxy tasks.
    defaults = dataclasses.asdict(type(ss["v3"])())
    for key in ("crop_probability", "noise_probability", "noise_type", "noise_regions", "noise_cells",
                "scale_probability", "scale_min", "scale_max", "distinguish_occlusion"):
        assert defaults[key] == getattr(ss["v3"], key), key
    assert configs["v3"].train.batch_size == 4 and configs["v3"].train.stage == 2


def test_variant_inputs_v1_crop_and_superpixel_noise_v3_adds_scale():
    from flow2stereo_tf.training.stage2.proxy_tasks import apply_proxy_tasks

    rng = np.random.default_rng(3)
    b, h, w, ph, pw = 4, 32, 64, 24, 40
    images = {v: tf.constant(rng.random((b, h, w, 3)), tf.float32) for v in (1, 2, 3, 4)}
    # Every match lies 50 px to the right: outside the 40-px patch (a hallucinated occlusion).
    flows = {(1, 2): tf.fill([b, h, w, 2], 50.0)}
    masks = {(1, 2): tf.ones([b, h, w, 1])}
    small = {"self_supervision.patch_height": ph, "self_supervision.patch_width": pw}
    sizes = {"v1": set(), "v3": set()}
    noised = 0
    for s in range(6):
        seeds = tf.constant([[s, n] for n in range(b)], tf.int64)
        ex = {"images": images, "flows": flows, "masks": masks}
        out = {v: apply_proxy_tasks(ex, seeds, variant(v, **small)) for v in ("v1", "v2", "v3")}
        v1, regions = out["v1"]
        # v2 gets exactly v1's inputs.
        for v in (1, 2, 3, 4):
            np.testing.assert_array_equal(out["v2"][0]["target_images"][v].numpy(),
                                          v1["target_images"][v].numpy())
        sizes["v1"].add(tuple(v1["images"][1].shape[1:3]))
        sizes["v3"].add(tuple(out["v3"][0]["images"][1].shape[1:3]))
        # The crop hallucinates occlusions: the matches left the patch, the targets stay.
        np.testing.assert_array_equal(v1["masks"][(1, 2)].numpy(), 1.0)
        np.testing.assert_array_equal(v1["flows"][(1, 2)].numpy(), 50.0)
        # Superpixel noise: a few cells of one target view, the reference views clean.
        for n in range(b):
            hit = [v for v in (1, 2, 3, 4) if regions[v][n].numpy().any()]
            assert len(hit) <= 1
            if hit:
                noised += 1
                frac = regions[hit[0]][n].numpy().mean()
                assert 0 < frac < 0.5
                assert not np.array_equal(v1["target_images"][hit[0]][n], v1["images"][hit[0]][n])
    assert sizes["v1"] == {(ph, pw)}  # always the patch: crop, no scaling
    assert len(sizes["v3"]) > 1 and min(sizes["v3"]) < (ph, pw)  # v3 also down-scales
    assert 0 < noised < 6 * b  # noise_probability 0.5


def test_make_task_picks_the_stage():
    from flow2stereo_tf.training.tasks.teacher import TeacherTask
    assert isinstance(make_task(Config()), TeacherTask)
    assert isinstance(make_task(cfg()), StudentTask)


# ----------------------------------------------------------------------------- data
@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A 64x128 world whose first sample gets the EXACT maps as its 'teacher targets'."""
    from flow2stereo_tf.data.kitti import find_multiview_samples
    from flow2stereo_tf.data.synthetic import render_world

    root = tmp_path_factory.mktemp("world")
    render_world(str(root), scenes=1, size=(64, 128), seed=2, correspondences="first")
    sample = [s for s in find_multiview_samples(str(root), "training") if s.frame == 0][0]
    z = np.load(root / "correspondences" / "000000_00.npz")
    exact = tmp_path_factory.mktemp("exact_targets")
    teacher_targets.write_targets_file(teacher_targets.targets_path(str(exact), sample.name),
                             {p: z[f"flow_{p[0]}_{p[1]}"] for p in PAIRS},
                             {p: z[f"valid_{p[0]}_{p[1]}"] for p in PAIRS})
    return {"root": str(root), "sample": sample, "exact": str(exact)}


def data_config(world, **values):
    base = {"data.dataset": "synthetic", "data.root": world["root"], "data.splits": "training",
            "data.crop_height": 64, "data.crop_width": 128, "self_supervision.targets_dir": world["exact"],
            "self_supervision.init_from_teacher": False}
    base.update(values)
    return cfg(**base)


def warp_error(batch, pair, flow_pair=None):
    i, j = pair
    flow_pair = flow_pair or pair
    im1, im2 = batch[f"image_{i}"][0], batch[f"image_{j}"][0]
    flow = batch[views.flow_key(flow_pair)][0]
    mask = batch[views.conf_key(flow_pair)][0, ..., 0] > 0.5
    h, w = mask.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    sx, sy = xs + flow[..., 0], ys + flow[..., 1]
    inside = mask & (sx >= 0) & (sx <= w - 1) & (sy >= 0) & (sy <= h - 1)
    warped = np.stack([map_coordinates(im2[..., c], [sy, sx], order=1) for c in range(3)], -1)
    return float(np.abs(im1 - warped)[inside].mean())


def first_batch(config, world):
    task = StudentTask(config, samples=[world["sample"]])
    batch = next(iter(task.dataset(seed=0, global_batch_size=1)))
    return {k: v.numpy() for k, v in batch.items()}


def test_student_dataset_applies_crop_and_flips_consistently(world):
    plain = first_batch(data_config(world, **{"data.flip_horizontal": 0.0, "data.flip_vertical": 0.0}), world)
    flipped = first_batch(data_config(world, **{"data.flip_horizontal": 1.0, "data.flip_vertical": 1.0}), world)
    assert plain["flow_1_2"].shape == (1, 64, 128, 2) and plain["conf_1_2"].shape == (1, 64, 128, 1)
    assert plain["task_seed"].shape == (1, 2)
    # Horizontal flip + view swap: new I1 is the mirrored old I2 (and vertically flipped).
    np.testing.assert_array_equal(flipped["image_1"][0], plain["image_2"][0, ::-1, ::-1])
    np.testing.assert_array_equal(flipped["conf_1_3"][0], plain["conf_2_4"][0, ::-1, ::-1])
    np.testing.assert_allclose(flipped["flow_1_2"][0], -plain["flow_2_1"][0, ::-1, ::-1])
    for p in [(1, 3), (3, 1), (2, 4), (4, 2), (1, 2), (2, 1), (1, 4), (3, 2)]:
        base = warp_error(plain, p)
        assert warp_error(flipped, p) <= 1.2 * base + 0.005, p
    # Power: the un-swapped relabelling (the old name's map) does not map the flipped images.
    wrong = {**flipped, "flow_1_3": -flipped["flow_1_3"]}
    assert warp_error(wrong, (1, 3)) > 2 * warp_error(flipped, (1, 3))


def test_online_targets_equal_offline_targets(world, tmp_path, draw, gap):
    """The online teacher on the crop gives the flows and masks written offline for the same
    crop (here the whole image): flows to the targets' 1/128 px quantisation plus rounding, masks
    on all but a few pixels (a threshold: the teacher's batch and graph differ, so a pixel at a
    threshold may flip; compared as the share of pixels that differ)."""
    from flow2stereo_tf.networks.model_io import build_model

    tf.keras.utils.set_random_seed(3 + draw)
    teacher = build_model()
    teacher_targets.generate_targets(teacher, [world["sample"]], str(tmp_path), progress=False)
    no_aug = {"data.flip_horizontal": 0.0, "data.flip_vertical": 0.0, "data.channel_permutation": False,
              "self_supervision.targets_dir": str(tmp_path)}
    offline = first_batch(data_config(world, **no_aug), world)
    online_task = StudentTask(data_config(world, **no_aug, **{"self_supervision.targets_mode": "online"}),
                              samples=[world["sample"]], teacher_model=teacher)
    batch = next(iter(online_task.dataset(0, 1)))
    assert "flow_1_2" not in batch
    images = {v: batch[f"image_{v}"] for v in (1, 2, 3, 4)}
    flows, masks = online_task.targets(images, batch, 1)
    flips = "fb-check masks may flip: bounded as a share of pixels"
    for p in PAIRS:
        gap.quantised("flows, max |online - offline|", offline[views.flow_key(p)], flows[p].numpy(),
                      1 / 64, 1e-4, flips)
        gap.check("masks, share of pixels that differ",
                  (masks[p].numpy() != offline[views.conf_key(p)]).mean(), 0.01, flips)


# ----------------------------------------------------------------------------- the loop
def test_student_starts_from_the_teacher_and_trains_two_steps(world, tmp_path):
    from flow2stereo_tf.networks.model_io import build_model, save_model
    from flow2stereo_tf.training.loop import train

    tf.keras.utils.set_random_seed(4)
    teacher = build_model()
    save_model(teacher, None, str(tmp_path / "teacher"))
    config = data_config(world, **{
        "self_supervision.teacher_checkpoint": str(tmp_path / "teacher"),
        "self_supervision.init_from_teacher": True,
        "self_supervision.patch_height": 48, "self_supervision.patch_width": 96,
        "self_supervision.noise_probability": 1.0, "self_supervision.scale_probability": 1.0,
        "self_supervision.scale_min": 0.7, "self_supervision.scale_max": 0.9,
        "train.batch_size": 1, "train.steps": 2, "train.log_every": 1, "train.checkpoint_every": 0,
        "train.image_summary_every": 0, "train.deterministic": True})
    task = StudentTask(config, samples=[world["sample"]])
    student = task.build_model()
    for a, b in zip(student.get_weights(), teacher.get_weights()):
        np.testing.assert_array_equal(a, b)
    result = train(config, str(tmp_path / "student"), task=StudentTask(config, samples=[world["sample"]]),
                   progress=False)
    assert result.final_step == 2 and result.last_checkpoint
    assert [m["step"] for m in result.metrics] == [1, 2]
    assert all(np.isfinite(m["self_supervision"]) and m["self_supervision"] > 0 for m in result.metrics)
    assert os.path.isfile(tmp_path / "student" / "metrics.jsonl")
