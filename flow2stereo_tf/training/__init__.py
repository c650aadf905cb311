"""Training of both stages under tf.distribute.

* :mod:`.loop` - :func:`train`: the tf.GradientTape step, checkpoints, resume, NaN guard;
* :mod:`.tasks` - what differs per stage: :class:`TeacherTask` (stage 1), :class:`StudentTask` (stage 2);
* :mod:`.proxies` - the teacher's 12 flows and confidence maps, written once for stage 2;
* :mod:`.challenging` - the challenging proxy tasks of stage 2 (crop, noise, down-scaling);
* :mod:`.recipes` - the CPU-scale recipe on the synthetic world (demo, ablation tool, tests);
* :mod:`.optimizer`, :mod:`.precision`, :mod:`.distribute`, :mod:`.logs` - the loop's pieces.
"""
