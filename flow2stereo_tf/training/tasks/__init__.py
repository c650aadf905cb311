"""Stage-specific pieces of training ("tasks"), plugged into :func:`flow2stereo_tf.training.loop.train`.

* :mod:`.base` - the :class:`TrainTask` interface the loop calls, and helpers every task shares;
* :mod:`.teacher` - stage 1, :class:`TeacherTask`;
* :mod:`.student` - stage 2, :class:`StudentTask`.
"""
from __future__ import annotations

from flow2stereo_tf.config import Config
from flow2stereo_tf.errors import ConfigError
from flow2stereo_tf.training.tasks.base import TrainTask
from flow2stereo_tf.training.tasks.student import StudentTask
from flow2stereo_tf.training.tasks.teacher import TeacherTask

__all__ = ["TrainTask", "TeacherTask", "StudentTask", "make_task"]


def make_task(config: Config, **kwargs) -> TrainTask:
    """The task of ``[train] stage``: 1 = :class:`TeacherTask`, 2 = :class:`StudentTask`.

    ``kwargs`` go to the task's constructor (e.g. ``samples=``, or ``teacher_model=`` for stage 2).
    """
    if config.train.stage == 1:
        return TeacherTask(config, **kwargs)
    if config.train.stage == 2:
        return StudentTask(config, **kwargs)
    raise ConfigError(f"[train] stage must be 1 or 2, got {config.train.stage}")
