"""Data: file formats, datasets, the tf.data pipeline and the synthetic world.

* :mod:`.io` - image, flow and disparity files (KITTI 16-bit PNGs, .flo);
* :mod:`.kitti` - finding KITTI samples; :mod:`.stereo_folders` - left/ and right/ frame folders;
* :mod:`.datasets` - the registry of datasets, read by training, evaluation and the commands;
* :mod:`.image_files` - PNG / JPEG headers; :mod:`.pipeline` and :mod:`.augment` - tf.data;
* :mod:`.synthetic` - the synthetic stereo-video world (a sub-package).
"""
from flow2stereo_tf.lazy import public_names

__all__, __getattr__, __dir__ = public_names(__name__, {
    "io": ("FLOW_MAX", "FLOW_MIN", "flow_png_bytes", "read_disp_png", "read_flow_png", "read_image", "write_disp_png", "write_flow_png", "write_image"),
    "datasets": ("dataset_names", "eval_samples", "find_training_samples", "test_samples", "training_samples"),
    "kitti": ("FourViewSample", "TRAIN_FIRST_FRAMES", "find_multiview_samples"),
    "stereo_folders": ("find_folder_samples",),
    "image_files": ("image_header",),
    "pipeline": ("decode_image", "train_dataset"),
}, modules=("synthetic",))
