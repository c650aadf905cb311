"""Stage 2 (paper Sec. 4.2-4.3): the student, trained on the teacher's confident predictions
under the proxy tasks.  Everything that changes when the stage-2 recipe changes lives here.

* :mod:`.targets` - the teacher's targets: computed by the teacher (online, or once for every
  sample by ``generate_targets``), their file format (one zip of 12 KITTI flow PNGs per sample),
  reading and the checks of a targets folder;
* :mod:`.proxy_tasks` - the proxy tasks: patch crop, down-scaling, noise, with the targets moved
  exactly (``apply_proxy_tasks``);
* :mod:`.self_supervision` - the stage-2 loss L_s (Eq. 17);
* :mod:`.loss` - the stage-2 objective: L_s under the variant's mask (``v1_mask``), v4's L_q / L_t;
* :mod:`.task` - :class:`StudentTask`, what the training loop runs for ``[train] stage = 2``.
"""
from flow2stereo_tf.lazy import public_names

__all__, __getattr__, __dir__ = public_names(__name__, {
    "targets": ("FORMAT", "PNG_COMPRESSION", "SUFFIX", "check_targets", "clipped_note",
                "compute_targets", "find_unreadable_targets", "generate_targets",
                "generate_targets_from_checkpoint", "is_complete",
                "read_meta", "read_target_arrays", "read_targets", "sample_size", "targets_path",
                "tf_read_targets", "write_targets_file"),
    "proxy_tasks": ("NOISE_TYPES", "apply_proxy_tasks", "random_noise", "random_patch_crop",
                    "random_scale"),
    "self_supervision": ("out_of_frame_weighted", "self_supervision_loss"),
    "loss": ("student_loss", "v1_mask"),
    "task": ("BATCH_SEED_KEY", "SEED_KEY", "StudentTask", "student_forward"),
})
