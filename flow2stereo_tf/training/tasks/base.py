"""The interface between the training loop and a stage ("task"), and helpers every task shares."""
from __future__ import annotations

from typing import Callable, Dict, Mapping

import numpy as np
import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.data.datasets import find_training_samples
from flow2stereo_tf.data.pipeline import check_training_images, find_unreadable_image
from flow2stereo_tf.views import disparity_from_flow
from flow2stereo_tf.visualize import disparity_to_color, flow_to_color

Batch = Dict[str, tf.Tensor]
Phase = Dict[str, bool]


class TrainTask:
    """Interface of a training stage.  Subclasses override every method.

    Attributes:
      name: short name used in logs ("teacher", "student").
      loss_names: the loss terms (besides "total") logged every ``log_every`` steps.
    """

    name = "task"
    loss_names: tuple = ()

    def __init__(self, config: Config):
        self.config = config

    def build_model(self):
        """The model to train; called inside ``strategy.scope()`` and the precision policy."""
        raise NotImplementedError

    def dataset(self, seed: int, global_batch_size: int) -> tf.data.Dataset:
        """An infinite dataset of batches (dicts of [global_batch, ...] tensors).

        It must be a deterministic function of ``seed``: the loop builds the data
        stream from blocks of steps, each block from its own seed (see train.py).
        """
        raise NotImplementedError

    def phase(self, step: int) -> Phase:
        """Python flags that change the loss graph at a given 0-based step.

        The loop traces one train step per distinct phase (stage 1: two, with and
        without occlusion masks).
        """
        return {}

    def per_example_losses(self, model, batch: Batch, phase: Phase,
                           replica_batch_size: int) -> Dict[str, tf.Tensor]:
        """``{"total": [B], term: [B], ...}`` float32 losses of each example in ``batch``."""
        raise NotImplementedError

    def summary_images(self, model, batch: Batch) -> Dict[str, np.ndarray]:
        """Occasional images for TensorBoard: ``{name: uint8 [H, W, 3]}`` (may be empty)."""
        return {}

    def find_unreadable_input(self):
        """After the input pipeline failed: a message naming the unreadable file, or None.

        Called by the loop only then (it may read every input file in full).
        """
        return None

    def check_inputs(self) -> None:
        """Raise ConfigError / DataError for missing inputs; the loop calls it before it
        writes anything into the run folder."""


class FourViewTask(TrainTask):
    """A stage that trains on the 4-view samples under ``[data] root`` (both stages do).

    Args:
      config: the full config.
      samples: optional list of 4-view samples; default: discovered under
        ``[data] root`` and ``splits``.
    """

    def __init__(self, config: Config, samples=None):
        super().__init__(config)
        self._samples = samples

    def samples(self):
        if self._samples is None:
            self._samples = find_training_samples(self.config.data)
        return self._samples

    def check_inputs(self) -> None:
        """The samples exist and every image is complete and at least the crop's size: found
        before the model is built or the run folder is touched."""
        d = self.config.data
        check_training_images(self.samples(), d.crop_height, d.crop_width)

    def find_unreadable_input(self):
        return find_unreadable_image(self.samples())

    def summary_images(self, model, batch: Batch) -> Dict[str, np.ndarray]:
        """Input, flow 1->3 and disparity of pair 1->2 of the first example."""
        im = {k: batch[k][:1] for k in ("image_1", "image_2", "image_3")}
        flow_13 = model([im["image_1"], im["image_3"]], training=False)["full_res"][0].numpy()
        flow_12 = model([im["image_1"], im["image_2"]], training=False)["full_res"][0].numpy()
        to_uint8 = lambda x: np.clip(np.asarray(x) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return {
            "image_1": to_uint8(im["image_1"][0]),
            "flow_1_3": flow_to_color(flow_13),
            "disparity_1_2": disparity_to_color(disparity_from_flow(flow_12).numpy()[..., 0]),
        }


# ----------------------------------------------------------------- helpers
def slice_example(tensors: Mapping, index: int) -> Dict:
    """Example ``index`` of every [B, ...] tensor in a dict, keeping the batch axis (size 1)."""
    return {k: v[index:index + 1] for k, v in tensors.items()}


def per_example_losses(loss_fn: Callable[..., Dict[str, tf.Tensor]], batch_size: int,
                       *dicts: Mapping) -> Dict[str, tf.Tensor]:
    """Run a whole-batch loss once per example and stack the results into [B] tensors.

    Why: the TF1 losses normalise by mask sums over the *whole batch*, so a
    batch loss cannot be split across replicas.  Per-example values, summed and
    divided by the global batch (the loop does this), are the same for any
    split.  For batch 1 - the paper's teacher batch - the one per-example value
    is exactly the TF1 batch loss.

    ``batch_size`` must be static (the per-replica batch); the loop unrolls it,
    which costs nothing at the teacher's batch 1 and little at the student's 4.
    """
    results = [loss_fn(*(slice_example(d, b) for d in dicts)) for b in range(batch_size)]
    return {k: tf.stack([tf.cast(tf.reshape(r[k], []), tf.float32) for r in results])
            for k in results[0]}


def fixed_batch(batch: Batch, keys, batch_size: int) -> Batch:
    # Distributed datasets may leave the per-replica batch axis unknown; the
    # per-example unrolling needs it static.
    return {k: tf.ensure_shape(batch[k], [batch_size, None, None, 3]) for k in keys}
