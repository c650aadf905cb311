"""Stage 2: the student, self-supervised by the teacher's confident predictions (paper Sec. 4.2-4.3).

:class:`StudentTask` plugs into the generic loop (:func:`flow2stereo_tf.training.loop.train`),
which gives it checkpoints, resume, TensorBoard, tqdm, the NaN guard and the
deterministic data stream; a separate run folder gives the student its own step
counter (and the loop's learning-rate schedule restarts from step 0, as TF1 did per stage).

Per step:

1. data (tf.data, deterministic): the stage-1 pipeline's 320x896 crop and flips of the
   4 views, with the teacher's 12 flows and confidence maps read from ``targets_dir``
   (``targets_mode = offline``, written by ``generate-targets`` on the full images) given
   the *same* crop and flips (flips negate u / v and swap the stereo views,
   ``data.augment.geometric_augment``), plus a per-example seed for step 3;
   ``targets_mode = online`` instead runs a frozen in-memory teacher on the crop in step 2;
2. (online) teacher targets w~, M~ = ``training.stage2.targets.compute_targets(teacher, crop)``;
3. the proxy tasks (``training.stage2.proxy_tasks.apply_proxy_tasks``): a patch crop,
   down-scaling, noise in one view as a *target* image, targets transformed exactly;
4. the student's 12 maps on the transformed images (:func:`student_forward`): pair (i, j)
   gets the clean reference ``images[i]`` and the target ``target_images[j]`` (noisy for
   the view that drew noise), so the noise sits only in the second image of a pair;
5. loss (per example): ``training.stage2.loss.student_loss``, L_s (Eq. 17) under the mask of
   the variant (v1: ``v1_mask``), plus v4's L_q / L_t and DDFlow's optional census term.

The variants' inputs: v1 and v2 get DDFlow's patch crop (hallucinated occlusions) and
SelFlow's superpixel noise; v3 and v4 add the random down-scaling
(``configs/stage2_v*.ini``, docs/stage2.md).
"""
from __future__ import annotations

from typing import Dict

import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.data.pipeline import train_dataset
from flow2stereo_tf.errors import CheckpointError, ConfigError
from flow2stereo_tf.losses.confidence import stopped_confidence_masks
from flow2stereo_tf.networks.all_pairs import forward_all_pairs
from flow2stereo_tf.networks.model_io import build_model, init_weights, load_model
from flow2stereo_tf.storage.identity import model_identity
from flow2stereo_tf.training.stage2.loss import student_loss
from flow2stereo_tf.training.stage2.proxy_tasks import apply_proxy_tasks
from flow2stereo_tf.training.stage2.targets import (
    check_targets,
    compute_targets,
    find_unreadable_targets,
    targets_path,
    tf_read_targets,
)
from flow2stereo_tf.training.tasks.base import FourViewTask, per_example_losses
from flow2stereo_tf.views import PAIRS, VIEWS, conf_key, flow_key

SEED_KEY = "task_seed"
# [B, 2]: every row the seed of the whole batch's first example; the batch-level draws of the
# proxy tasks use it, so a micro-batch ([train] micro_batch_size) of the batch draws
# the same crop window and scale as the whole batch.
BATCH_SEED_KEY = "task_batch_seed"
_TASK_SEED_PURPOSE = 7919  # fold_in constant: the task seed is independent of the augmentation's


def student_forward(model, example) -> Dict:
    """The student's 12 pair outputs on a proxy-task example (``apply_proxy_tasks``'s).

    Pair (i, j) sees ``example["images"][i]`` as its reference (first) image and
    ``example["target_images"][j]`` as its target (second) image when the example has
    target images (noise on), else ``images[j]``.  Returns ``forward_all_pairs``'s dict.
    """
    targets = example.get("target_images")
    return forward_all_pairs(model, [example["images"][v] for v in VIEWS],
                             target_images=None if targets is None else [targets[v] for v in VIEWS])


class StudentTask(FourViewTask):
    """Stage 2 (``[train] stage = 2``): the student trained with L_s on proxy-task inputs.

    Args:
      config: the full config (``[self_supervision]`` selects v1..v4, offline/online).
      samples: optional list of FourViewSample; default: discovered under ``[data] root``.
      teacher_model: optional frozen teacher model for online mode (default: loaded from
        ``teacher_checkpoint`` in :meth:`build_model`).
      num_cells: Voronoi cells of the superpixel noise (default ``[self_supervision] noise_cells``).
      photometric_weight: weight of an extra L_p on the student (paper: 0; DDFlow: 1;
        default ``[self_supervision] weight_photometric``).
    """

    name = "student"

    def __init__(self, config: Config, samples=None, teacher_model=None,
                 num_cells=None, photometric_weight=None):
        super().__init__(config, samples)
        ss = config.self_supervision
        num_cells = ss.noise_cells if num_cells is None else num_cells
        photometric_weight = ss.weight_photometric if photometric_weight is None else photometric_weight
        if ss.targets_mode not in ("offline", "online"):
            raise ConfigError(f"[self_supervision] targets_mode = {ss.targets_mode!r}: offline or online")
        self.teacher_model = teacher_model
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
        ss = self.config.self_supervision
        model = build_model(self.config)
        if ss.init_from_teacher:
            init_weights(model, self._teacher_path())
        if ss.targets_mode == "online" and self.teacher_model is None:
            self.teacher_model = load_model(self._teacher_path())
        if self.teacher_model is not None:
            self.teacher_model.trainable = False
        return model

    # ------------------------------------------------------------------- data
    def check_inputs(self) -> None:
        """Also, offline: the teacher's targets exist, fit the images, and were made by
        ``teacher_checkpoint`` (the identity every generate-targets file records)."""
        super().check_inputs()
        ss = self.config.self_supervision
        if ss.targets_mode == "offline":
            teacher = model_identity(ss.teacher_checkpoint) if ss.teacher_checkpoint else None
            check_targets(self.samples(), ss.targets_dir, teacher)

    def find_unreadable_input(self):
        ss = self.config.self_supervision
        return super().find_unreadable_input() or (
            find_unreadable_targets(self.samples(), ss.targets_dir) if ss.targets_mode == "offline" else None)

    def dataset(self, seed: int, global_batch_size: int) -> tf.data.Dataset:
        """The stage-1 stream (``data.pipeline.train_dataset``) plus, offline, the teacher's
        12 flows and confidence maps given the same crop and flips, and a per-example seed."""
        ss = self.config.self_supervision
        samples = list(self.samples())
        extra, load_targets = None, None
        if ss.targets_mode == "offline":
            check_targets(samples, ss.targets_dir)
            extra = {"targets_path": [targets_path(ss.targets_dir, s.name) for s in samples]}

            def load_targets(row, image_shape):
                flows, masks = tf_read_targets(row["targets_path"])
                tf.debugging.assert_equal(tf.shape(flows)[1:3], image_shape[:2], message=(
                    "teacher targets and images differ in size (regenerate the targets)"))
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
        if self.config.self_supervision.targets_mode == "online":
            if self.teacher_model is None:
                raise CheckpointError("online mode: no teacher (build_model loads it)")
            lc = self.config.loss
            return compute_targets(self.teacher_model, [images[v] for v in VIEWS],
                                   lc.occ_alpha1, lc.occ_alpha2)
        flows = {p: tf.ensure_shape(tf.cast(batch[flow_key(p)], tf.float32), [batch_size, None, None, 2])
                 for p in PAIRS}
        masks = {p: tf.ensure_shape(tf.cast(batch[conf_key(p)], tf.float32), [batch_size, None, None, 1])
                 for p in PAIRS}
        return flows, masks

    def transformed_example(self, batch, batch_size: int):
        """The proxy-task example (images, targets) of a batch and the noised regions."""
        images = {v: tf.ensure_shape(batch[f"image_{v}"], [batch_size, None, None, 3]) for v in VIEWS}
        flows, masks = self.targets(images, batch, batch_size)
        seeds = tf.ensure_shape(batch[SEED_KEY], [batch_size, 2])
        batch_seed = batch[BATCH_SEED_KEY][0] if BATCH_SEED_KEY in batch else None
        return apply_proxy_tasks({"images": images, "flows": flows, "masks": masks}, seeds,
                                     self.config, self.num_cells, batch_seed)

    def per_example_losses(self, model, batch, phase, replica_batch_size: int) -> Dict[str, tf.Tensor]:
        ss, lc = self.config.self_supervision, self.config.loss
        example, _ = self.transformed_example(batch, replica_batch_size)
        images = example["images"]
        outputs = student_forward(model, example)
        flows = {p: tf.cast(o["full_res"], tf.float32) for p, o in outputs.items()}
        student_masks = {}
        if ss.distinguish_occlusion or ss.geometric_constraints or self.photometric_weight:
            student_masks = stopped_confidence_masks(flows, lc.occ_alpha1, lc.occ_alpha2)

        def one(flows_b, targets_b, masks_b, student_b, images_b):
            return student_loss(flows_b, targets_b, masks_b, self.config, student_b or None,
                                images_b, self.photometric_weight)

        return per_example_losses(one, replica_batch_size, flows, example["flows"],
                                  example["masks"], student_masks, images)
