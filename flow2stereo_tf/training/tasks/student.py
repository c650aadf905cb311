"""Stage 2: the student, self-supervised by the teacher's confident predictions (paper Sec. 4.2-4.3).

:class:`StudentTask` plugs into the generic loop (:func:`flow2stereo_tf.training.loop.train`),
which gives it checkpoints, resume, TensorBoard, tqdm, the NaN guard and the
deterministic data stream; a separate run folder gives the student its own step
counter (and the loop's learning-rate schedule restarts from step 0, as TF1 did per stage).

Per step:

1. data (tf.data, deterministic): the stage-1 pipeline's 320x896 crop and flips of the
   4 views, with the teacher's 12 flows and confidence maps read from ``proxy_dir``
   (``proxy_mode = offline``, written by ``generate-proxies`` on the full images) given
   the *same* crop and flips (flips negate u / v and swap the stereo views,
   ``data.augment.geometric_augment``), plus a per-example seed for step 3;
   ``proxy_mode = online`` instead runs a frozen in-memory teacher on the crop in step 2;
2. (online) teacher targets w~, M~ = ``training.proxies.teacher_proxies(teacher, crop)``;
3. the challenging conditions (``training.challenging.challenging_transform``): a patch crop,
   down-scaling, noise in one view as a *target* image, targets transformed exactly;
4. the student's 12 maps on the transformed images (:func:`student_forward`): pair (i, j)
   gets the clean reference ``images[i]`` and the target ``target_images[j]`` (noisy for
   the view that drew noise), so the noise sits only in the second image of a pair;
5. loss (per example):
   ``total = w_s L_s [+ w_q L_q + w_t L_t (v4)] [+ w_p L_p (photometric_weight, default 0)]``
   with L_s = ``losses.self_supervision_loss`` (Eq. 17, summed over the 12 pairs) under
   the mask of the variant:

   * v2 / v3 / v4 (paper): M~_i->j, every teacher-confident pixel, occluded or not;
   * v1 (DDFlow / SelFlow, ``distinguish_occlusion``): clip(O_s - O_t, 0, 1) with
     O_t = 1 - M~ and O_s = 1 - M_s, the student's own fb check on its transformed
     input: pixels confident for the teacher but not for the student.

   The variants' inputs: v1 and v2 get DDFlow's patch crop (hallucinated occlusions)
   and SelFlow's superpixel noise; v3 and v4 add the random down-scaling
   (``configs/stage2_v*.ini``, docs/stage2.md).

   v4's L_q / L_t use the student's flows under the student's confidence maps (stage 1's
   definition).  The paper applies only L_s in stage 2; DDFlow added its census loss,
   available here as ``photometric_weight`` (on the clean ``images``: its warp
   compares I_i with I_j, and the noised pixels would be photometric outliers).
"""
from __future__ import annotations

from typing import Dict

import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.errors import CheckpointError, ConfigError
from flow2stereo_tf.training.tasks.base import FourViewTask, per_example_losses
from flow2stereo_tf.views import PAIRS, VIEWS, conf_key, flow_key

SEED_KEY = "task_seed"
# [B, 2]: every row the seed of the whole batch's first example; the batch-level draws of the
# challenging transform use it, so a micro-batch ([train] micro_batch_size) of the batch draws
# the same crop window and scale as the whole batch.
BATCH_SEED_KEY = "task_batch_seed"
_TASK_SEED_PURPOSE = 7919  # fold_in constant: the task seed is independent of the augmentation's


def v1_mask(teacher_mask: tf.Tensor, student_mask: tf.Tensor) -> tf.Tensor:
    """DDFlow's distillation mask clip(O_s - O_t, 0, 1) from confidence maps M = 1 - O.

    teacher_mask, student_mask: [B, H, W, 1] 0/1 confidence.  Returns [B, H, W, 1]:
    1 where the teacher is confident and the student is not.
    """
    occ_s = 1.0 - tf.cast(student_mask, tf.float32)
    occ_t = 1.0 - tf.cast(teacher_mask, tf.float32)
    return tf.clip_by_value(occ_s - occ_t, 0.0, 1.0)


def student_forward(model, example) -> Dict:
    """The student's 12 pair outputs on a challenging example (``challenging_transform``'s).

    Pair (i, j) sees ``example["images"][i]`` as its reference (first) image and
    ``example["target_images"][j]`` as its target (second) image when the example has
    target images (noise on), else ``images[j]``.  Returns ``forward_all_pairs``'s dict.
    """
    from flow2stereo_tf.networks.all_pairs import forward_all_pairs

    targets = example.get("target_images")
    return forward_all_pairs(model, [example["images"][v] for v in VIEWS],
                             target_images=None if targets is None else [targets[v] for v in VIEWS])


def student_loss(student_flows, teacher_flows, teacher_masks, config: Config,
                 student_masks=None, images=None, photometric_weight: float = 0.0
                 ) -> Dict[str, tf.Tensor]:
    """The stage-2 loss of one batch (all tensors [B, ...]; see the module docstring).

    Args:
      student_flows, teacher_flows: {pair: [B,H,W,2]}; teacher_masks: {pair: [B,H,W,1]}.
      config: uses ``[self_supervision] distinguish_occlusion, geometric_constraints`` and
        ``[loss]`` (weights, robust constants, photometric kind).
      student_masks: {pair: [B,H,W,1]} student confidence (needed for v1, v4 and L_p).
      images: {view: [B,H,W,3]} the student's clean inputs (needed for L_p only).
    Returns:
      {"self_supervision", ["quadrilateral", "triangle"], ["photometric"], "total"} scalars.
    """
    from flow2stereo_tf.losses.confidence import geometric_masks
    from flow2stereo_tf.losses.geometric import geometric_losses
    from flow2stereo_tf.losses.photometric import photometric_loss
    from flow2stereo_tf.losses.self_supervision import out_of_frame_weighted, self_supervision_loss

    ss, lc = config.self_supervision, config.loss
    eps, q = lc.robust_epsilon, lc.robust_q
    masks = teacher_masks
    if ss.distinguish_occlusion:
        masks = {p: v1_mask(teacher_masks[p], student_masks[p]) for p in teacher_flows}
    masks = out_of_frame_weighted(masks, teacher_flows, ss.out_of_frame_weight)
    ls = self_supervision_loss(student_flows, teacher_flows, masks, eps, q)
    terms = {"self_supervision": ls}
    total = lc.weight_self_supervision * ls
    if ss.geometric_constraints:
        geo_masks = geometric_masks(student_flows, student_masks, lc.geometric_masks)
        geo = geometric_losses(student_flows, geo_masks, lc.weight_quadrilateral != 0,
                               lc.weight_triangle != 0, eps, q, lc.geometric_reduction)
        terms.update(geo)
        total += lc.weight_quadrilateral * geo["quadrilateral"] + lc.weight_triangle * geo["triangle"]
    if photometric_weight:
        lp = photometric_loss(images, student_flows, student_masks if lc.use_occlusion else None,
                              lc.photometric, lc.census_max_distance, eps, q)
        terms["photometric"] = lp
        total += photometric_weight * lp
    terms["total"] = total
    return terms


class StudentTask(FourViewTask):
    """Stage 2 (``[train] stage = 2``): the student trained with L_s on challenging inputs.

    Args:
      config: the full config (``[self_supervision]`` selects v1..v4, offline/online).
      samples: optional list of FourViewSample; default: discovered under ``[data] root``.
      teacher: optional frozen teacher model for online mode (default: loaded from
        ``teacher_checkpoint`` in :meth:`build_model`).
      num_cells: Voronoi cells of the superpixel noise (default ``[self_supervision] noise_cells``).
      photometric_weight: weight of an extra L_p on the student (paper: 0; DDFlow: 1;
        default ``[self_supervision] weight_photometric``).
    """

    name = "student"

    def __init__(self, config: Config, samples=None, teacher=None,
                 num_cells=None, photometric_weight=None):
        super().__init__(config, samples)
        ss = config.self_supervision
        num_cells = ss.noise_cells if num_cells is None else num_cells
        photometric_weight = ss.weight_photometric if photometric_weight is None else photometric_weight
        if ss.proxy_mode not in ("offline", "online"):
            raise ConfigError(f"[self_supervision] proxy_mode = {ss.proxy_mode!r}: offline or online")
        self.teacher = teacher
        self.num_cells = int(num_cells)
        self.photometric_weight = float(photometric_weight)
        names = ["self_supervision"]
        if ss.geometric_constraints:
            names += ["quadrilateral", "triangle"]
        if photometric_weight:
            names.append("photometric")
        self.loss_names = tuple(names)

    # ------------------------------------------------------------------ model
    def _teacher_path(self) -> str:
        path = self.config.self_supervision.teacher_checkpoint
        if not path:
            raise ConfigError("[self_supervision] teacher_checkpoint is empty: set it to the "
                              "stage-1 run folder (needed by init_from_teacher / online mode)")
        return path

    def build_model(self):
        from flow2stereo_tf.networks.model_io import build_model, load_model

        ss = self.config.self_supervision
        model = build_model(self.config)
        if ss.init_from_teacher:
            from flow2stereo_tf.networks.model_io import init_weights
            init_weights(model, self._teacher_path())
        if ss.proxy_mode == "online" and self.teacher is None:
            self.teacher = load_model(self._teacher_path())
        if self.teacher is not None:
            self.teacher.trainable = False
        return model

    # ------------------------------------------------------------------- data
    def find_unreadable_input(self):
        from flow2stereo_tf.training.proxies import find_unreadable_proxy
        ss = self.config.self_supervision
        return super().find_unreadable_input() or (
            find_unreadable_proxy(self.samples(), ss.proxy_dir) if ss.proxy_mode == "offline" else None)

    def dataset(self, seed: int, global_batch_size: int) -> tf.data.Dataset:
        """The stage-1 stream (``data.pipeline.train_dataset``) plus, offline, the teacher's
        12 flows and confidence maps given the same crop and flips, and a per-example seed."""
        from flow2stereo_tf.data.pipeline import train_dataset
        from flow2stereo_tf.training.proxies import check_proxies, proxy_path, tf_read_proxies

        ss = self.config.self_supervision
        samples = list(self.samples())
        extra, load_targets = None, None
        if ss.proxy_mode == "offline":
            check_proxies(samples, ss.proxy_dir)
            extra = {"proxy": [proxy_path(ss.proxy_dir, s.name) for s in samples]}

            def load_targets(row, image_shape):
                flows, masks = tf_read_proxies(row["proxy"])
                tf.debugging.assert_equal(tf.shape(flows)[1:3], image_shape[:2], message=(
                    "teacher proxies and images differ in size (regenerate the proxies)"))
                return {"flows": {flow_key(p): flows[k] for k, p in enumerate(PAIRS)},
                        "masks": {conf_key(p): masks[k] for k, p in enumerate(PAIRS)}}

        def finish(item, key):
            item[SEED_KEY] = tf.random.experimental.stateless_fold_in(key, _TASK_SEED_PURPOSE)
            return item

        def share_batch_seed(batch):
            return {**batch, BATCH_SEED_KEY: tf.tile(batch[SEED_KEY][:1], [global_batch_size, 1])}

        return train_dataset(samples, self.config, seed, global_batch_size, extra, load_targets,
                             finish).map(share_batch_seed).prefetch(tf.data.AUTOTUNE)

    # ------------------------------------------------------------------- loss
    def targets(self, images: Dict[int, tf.Tensor], batch, batch_size: int):
        """({pair: w~}, {pair: M~}) from the batch (offline) or the frozen teacher (online)."""
        if self.config.self_supervision.proxy_mode == "online":
            from flow2stereo_tf.training.proxies import teacher_proxies
            if self.teacher is None:
                raise CheckpointError("online mode: no teacher (build_model loads it)")
            lc = self.config.loss
            return teacher_proxies(self.teacher, [images[v] for v in VIEWS],
                                   lc.occ_alpha1, lc.occ_alpha2)
        flows = {p: tf.ensure_shape(tf.cast(batch[flow_key(p)], tf.float32), [batch_size, None, None, 2])
                 for p in PAIRS}
        masks = {p: tf.ensure_shape(tf.cast(batch[conf_key(p)], tf.float32), [batch_size, None, None, 1])
                 for p in PAIRS}
        return flows, masks

    def transformed_example(self, batch, batch_size: int):
        """The challenging example (images, targets) of a batch and the noised regions."""
        from flow2stereo_tf.training.challenging import challenging_transform

        images = {v: tf.ensure_shape(batch[f"image_{v}"], [batch_size, None, None, 3]) for v in VIEWS}
        flows, masks = self.targets(images, batch, batch_size)
        seeds = tf.ensure_shape(batch[SEED_KEY], [batch_size, 2])
        batch_seed = batch[BATCH_SEED_KEY][0] if BATCH_SEED_KEY in batch else None
        return challenging_transform({"images": images, "flows": flows, "masks": masks}, seeds,
                                     self.config, self.num_cells, batch_seed)

    def per_example_losses(self, model, batch, phase, replica_batch_size: int) -> Dict[str, tf.Tensor]:
        from flow2stereo_tf.losses.confidence import confidence_masks

        ss, lc = self.config.self_supervision, self.config.loss
        example, _ = self.transformed_example(batch, replica_batch_size)
        images = example["images"]
        outputs = student_forward(model, example)
        flows = {p: tf.cast(o["full_res"], tf.float32) for p, o in outputs.items()}
        student_masks = {}
        if ss.distinguish_occlusion or ss.geometric_constraints or self.photometric_weight:
            masks = confidence_masks({p: tf.stop_gradient(f) for p, f in flows.items()},
                                     lc.occ_alpha1, lc.occ_alpha2)
            student_masks = {p: tf.stop_gradient(m) for p, m in masks.items()}

        def one(flows_b, targets_b, masks_b, student_b, images_b):
            return student_loss(flows_b, targets_b, masks_b, self.config, student_b or None,
                                images_b, self.photometric_weight)

        return per_example_losses(one, replica_batch_size, flows, example["flows"],
                                  example["masks"], student_masks, images)
