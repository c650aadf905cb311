"""Where saved files live: the run folder, the model folder and the exported SavedModel.

* :mod:`.names` - the names of every saved file and folder (the layouts below);
* :mod:`.checkpoints` - checkpoint numbers and prefixes, damage checks, the newest intact one;
* :mod:`.models` - the model folder: its metadata, writer and reader, the config beside a run,
  what a path holds (:func:`locate_model`);
* :mod:`.identity` - what names a model's weights (:func:`model_identity`) and its comparison.

Run folder (``flow2stereo train --out DIR``, written by training/loop.py)::

    config.ini            the full resolved config (read on resume; an edit is caught, see compute.json)
    compute.json          what ran: what precision / XLA "auto" became and why, the config trained with
    train.lock            who trains here (folder_lock.py)
    train_result.json     what the last train() did: steps, last checkpoint (training/loop.py)
    checkpoints/          tf.train.CheckpointManager: ckpt-<step>.{index,data-*}, "checkpoint"
                          (tf.train.Checkpoint(model=, optimizer=, step=))
    logs/                 TensorBoard event files
    metrics.jsonl         one JSON object per logged step

Model folder (:func:`~.models.write_model_folder`: ``save_model``, ``flow2stereo convert-tf1`` and the
``assets/`` of every exported SavedModel)::

    config.ini            the full typed config
    model.json            :func:`model_metadata`: format, architecture, package version
    model.weights.h5      Keras weights

Exported SavedModel folder: ``saved_model.pb``, ``variables/`` and ``assets/``, a model
folder (without the weights when exported with ``--no-keras-weights``) plus
``serving.json`` (signatures, preprocessing, precision: serving/saved_model.py).

Every file is written through :mod:`flow2stereo_tf.atomic` (whole or not at all).  What made a
result is recorded as a :func:`~.identity.model_identity` (path, checkpoint, step, sha256 of the weights).

This package knows names and layouts only; building networks from what it finds is
networks/model_io.py's job, and the records a run writes beside its checkpoints are training's.
"""
from flow2stereo_tf.lazy import public_names

__all__, __getattr__, __dir__ = public_names(__name__, {
    "names": ("CHECKPOINT_DIR", "CHECKPOINT_NAME", "COMPUTE_FILENAME", "DAMAGED_SUFFIX",
              "LOCK_FILENAME", "LOG_DIR", "META_FILENAME", "METRICS_FILENAME", "MODEL_FOLDER_FORMAT",
              "OLDER_TARGETS_SUFFIX", "PREDICT_LOCK_FILENAME", "PREDICT_MAKER_FILENAME", "RESULT_FILENAME", "SUBMISSION_RECORD_FILENAME", "SAVED_MODEL_ASSETS",
              "SAVED_MODEL_FILENAME", "SERVING_FILENAME", "TARGETS_SUFFIX", "TEMP_SUFFIX",
              "WEIGHTS_FILENAME", "WORLD_FILENAME", "targets_path", "worker_temp_dir"),
    "checkpoints": ("DamagedCheckpointWarning", "checkpoint_damage", "checkpoint_dir", "checkpoint_number",
                    "checkpoint_prefix", "checkpoint_prefixes", "find_checkpoint_prefix",
                    "newest_intact_checkpoint", "temp_checkpoint_folders"),
    "models": ("StoredModel", "config_file_near", "config_near", "locate_model", "model_folder",
               "model_metadata", "read_model_metadata", "write_model_folder"),
    "identity": ("describe_identity", "model_identity", "same_model"),
})
