"""What differs per stage of training ("tasks",), plugged into :func:`flow2stereo_tf.training.loop.train`.

* :mod:`.base` - the :class:`TrainTask` interface the loop calls, and helpers every task shares;
* :mod:`.teacher` - stage 1, :class:`TeacherTask`.

Stage 2's task, :class:`~flow2stereo_tf.training.stage2.task.StudentTask`, lives with the rest
of stage 2 in :mod:`flow2stereo_tf.training.stage2`; ``training.loop.make_task`` picks the task
of ``[train] stage``.
"""
from flow2stereo_tf.lazy import public_names

__all__, __getattr__, __dir__ = public_names(__name__, {
    "base": ("FourViewTask", "TrainTask", "per_example_losses"),
    "teacher": ("TeacherTask",),
})
