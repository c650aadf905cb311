"""Pure-TF maths shared by the model and the losses.

``warp`` and ``flow_resize`` mirror the original TF1 functions (see each
module's docstring); ``cost_volume`` is the correlation of the PWC-Net.
"""
from .correlation import cost_volume, l2_normalize
from .resize import flow_resize, resize_align_corners
from .warp import warp

__all__ = ["warp", "flow_resize", "resize_align_corners", "cost_volume", "l2_normalize"]
