"""Training of both stages under tf.distribute.

* :mod:`.loop` - :func:`train`: the tf.GradientTape step, checkpoints, resume, NaN guard;
  ``make_task`` (the task of ``[train] stage``);
* :mod:`.tasks` - the task interface and stage 1's :class:`TeacherTask`;
* :mod:`.stage2` - all of stage 2: the teacher's targets, the proxy tasks, L_s, the student task;
* :mod:`.recipes` - the CPU-scale recipe on the synthetic world (demo, ablation tool, tests);
* :mod:`.optimizer`, :mod:`.precision`, :mod:`.distribute`, :mod:`.logs` - the loop's pieces.
"""

from flow2stereo_tf.lazy import public_names

__all__, __getattr__, __dir__ = public_names(__name__, {
    "loop": ("make_task", "train"),
    "result": ("TrainResult",),
    "distribute": ("make_strategy", "tf_config"),
    "micro_batch": ("accumulate_micro_batches", "micro_batch_size"),
    "optimizer": ("StaircaseSchedule", "make_optimizer"),
}, modules=("recipes",))
