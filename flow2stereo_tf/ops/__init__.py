"""Pure-TF maths shared by the model and the losses.

``warp`` and ``flow_resize`` mirror the original TF1 functions (see each
module's docstring); ``cost_volume`` is the correlation of the PWC-Net.
"""
from flow2stereo_tf.ops.census import (
    border_mask,
    census_distance_to,
    census_transform,
    census_transform_grey,
    soft_hamming,
)
from flow2stereo_tf.ops.correlation import cost_volume, l2_normalize
from flow2stereo_tf.ops.occlusion import occlusion
from flow2stereo_tf.ops.resize import flow_resize, resize_align_corners
from flow2stereo_tf.ops.warp import warp

__all__ = ["warp", "flow_resize", "resize_align_corners", "cost_volume", "l2_normalize", "occlusion",
           "border_mask", "census_transform", "census_transform_grey", "census_distance_to",
           "soft_hamming"]
