"""The training loop of both stages: a tf.GradientTape step inside a tf.function, under tf.distribute.

Run folder (``out_dir``; its layout is :mod:`flow2stereo_tf.storage`'s)::

    config.ini            the full resolved config, written before the first step this process trains
    compute.json          what precision / XLA "auto" became here, and why (hardware.explain), and
                          the config the checkpoints are trained with (compared on resume)
    train.lock            held while a process trains here (folder_lock.py)
    checkpoints/          tf.train.CheckpointManager: ckpt-<step>.{index,data-*}, "checkpoint"
                          (tf.train.Checkpoint(model=, optimizer=, step=))
    logs/                 TensorBoard event files: every loss term, lr, steps/s; images
    metrics.jsonl         one JSON object per logged step: step, lr, loss, each term, steps_per_sec
    train_result.json     what the last train() did (training/result.py), written at its end

What the loop guarantees (tests/test_train_reliability.py checks each):

* **Resume.**  On start, the latest checkpoint in ``checkpoints/`` is restored
  (model, Adam slots, step); the learning rate is a function of that step
  (``optimizer.StaircaseSchedule``), and the data stream is a deterministic function of
  (seed, step) - see :func:`data_stream` - so a run killed at any point and
  restarted sees the same batches, learning rates and (in deterministic mode)
  losses as one that never stopped.  ``metrics.jsonl`` lines written after the
  restored checkpoint are dropped on restart so the file matches too.
* **NaN guard.**  A non-finite loss or gradient stops training with
  :class:`TrainingDiverged` before anything is saved, so the last good checkpoint
  stays the latest one.
* **One writer.**  A second process training into the same folder is refused with
  RunFolderInUse; the lock of a process that died is taken over (folder_lock.py).
* **Faults outside the model** (training/recovery.py): resume removes the unfinished
  saves of dead writers and skips a damaged newest checkpoint; a full disk while saving,
  or an input file that cannot be read, ends the run with one-line CheckpointError /
  DataError (the latter after saving the steps done).
* **What cannot continue a run is refused** before the model is built (training/resume.py):
  a config of the other stage, one that differs from the config its checkpoints were trained
  with (other than the run's length and logging; also when its config.ini was edited), or
  ``[train] steps`` below the run's step; so are inputs smaller than the crop (the task's
  ``check_inputs``), before the run folder is touched.  A run with nothing left to train
  changes nothing: config.ini, compute.json and train_result.json stay as they were.
* **Ctrl-C / SIGTERM** (training/interrupt.py): the step under way finishes, the steps
  done are saved, and :class:`TrainingInterrupted` says where; a second signal stops at once.
* **Global-batch scaling.**  Tasks return per-example losses; the step sums them
  over the replica's examples and divides by the GLOBAL batch (``[train]
  batch_size``), and the strategy sums gradients over replicas.  Two replicas x
  batch 1 therefore update exactly like one replica x batch 2, and at batch 1
  the loss is the TF1 batch loss itself.

Step numbering: the ``step`` variable counts *completed* updates.  Update ``s``
(0-based) uses learning rate ``schedule.at(s)`` and the ``s``-th batch of the
stream; after it the step is ``s + 1``, which is the number in ``ckpt-<n>`` and in
``metrics.jsonl``.
"""
from __future__ import annotations

import contextlib
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass
from typing import Callable, Iterator, Optional

import keras
import numpy as np
import tensorflow as tf
from tqdm import tqdm

from flow2stereo_tf import hardware
from flow2stereo_tf.atomic import write_json
from flow2stereo_tf.config import CONFIG_FILENAME, Config
from flow2stereo_tf.errors import (
    CheckpointError,
    ConfigError,
    DataError,
    RunFolderInUse,
    TrainingDiverged,
    TrainingInterrupted,
)
from flow2stereo_tf.folder_lock import lock_folder
from flow2stereo_tf.networks.model_io import init_weights
from flow2stereo_tf.networks.precision import precision_policy
from flow2stereo_tf.storage.names import (
    CHECKPOINT_DIR,
    CHECKPOINT_NAME,
    LOCK_FILENAME,
    LOG_DIR,
    METRICS_FILENAME,
    RESULT_FILENAME,
)
from flow2stereo_tf.training.distribute import (
    LOST_WORKER_ERRORS,
    WorkerLost,
    checkpoint_dirs,
    is_chief,
    log_batch_split,
    lost_worker_message,
    make_strategy,
    weights_digest,
    worker_role,
)
from flow2stereo_tf.training.interrupt import StopRequests
from flow2stereo_tf.training.logs import MetricsFile, log_record, should_log, write_image, write_scalar
from flow2stereo_tf.training.optimizer import StaircaseSchedule, make_optimizer
from flow2stereo_tf.training.recovery import (
    INPUT_ERRORS,
    input_failure,
    remove_unfinished_saves,
    save_checkpoint,
    set_aside_damaged,
)
from flow2stereo_tf.training.result import TrainResult, result_record, write_compute_choice
from flow2stereo_tf.training.resume import check_run_folder
from flow2stereo_tf.training.stage2.task import StudentTask
from flow2stereo_tf.training.step import TrainStep
from flow2stereo_tf.training.tasks.base import TrainTask
from flow2stereo_tf.training.tasks.teacher import TeacherTask


def make_task(config: Config, **kwargs) -> TrainTask:
    """The task of ``[train] stage``: 1 = :class:`TeacherTask`, 2 = :class:`StudentTask`.

    ``kwargs`` go to the task's constructor (e.g. ``samples=``, or ``teacher_model=`` for stage 2).
    """
    if config.train.stage == 1:
        return TeacherTask(config, **kwargs)
    if config.train.stage == 2:
        return StudentTask(config, **kwargs)
    raise ConfigError(f"[train] stage must be 1 or 2, got {config.train.stage}")


# The data stream is rebuilt from a fresh seed every DATA_BLOCK_STEPS steps; a
# resume at step s skips s mod DATA_BLOCK_STEPS batches of the current block.
DATA_BLOCK_STEPS = 1000

BatchHook = Callable[[int, object], object]


# ------------------------------------------------------------ data stream
def block_seed(seed: int, block: int) -> int:
    """The dataset seed of block ``block``: independent streams, reproducible from (seed, block)."""
    return int(np.random.SeedSequence([int(seed), int(block)]).generate_state(1)[0] & 0x7FFFFFFF)


def data_stream(task: TrainTask, strategy: tf.distribute.Strategy, seed: int,
                global_batch: int, start_step: int) -> Iterator:
    """Distributed batches for steps ``start_step, start_step + 1, ...``.

    Why blocks: a tf.data iterator over a shuffled, augmented pipeline cannot be
    checkpointed cheaply (its shuffle buffer would go into every checkpoint), and
    skipping ``start_step`` batches from the beginning costs a full replay.  So
    batch ``s`` is defined as batch ``s mod B`` of the dataset seeded with
    ``block_seed(seed, s // B)`` (B = DATA_BLOCK_STEPS): a resume rebuilds the
    current block and skips at most B - 1 batches (none when checkpoints fall on
    multiples of B, as the default 5000 do).
    """
    block, offset = divmod(int(start_step), DATA_BLOCK_STEPS)
    options = tf.data.Options()
    # Every worker builds the same stream and keeps its share of each batch.
    options.experimental_distribute.auto_shard_policy = tf.data.experimental.AutoShardPolicy.DATA
    while True:
        ds = task.dataset(block_seed(seed, block), global_batch).repeat()
        ds = ds.take(DATA_BLOCK_STEPS).skip(offset).with_options(options)
        yield from strategy.experimental_distribute_dataset(ds)
        block, offset = block + 1, 0


# ------------------------------------------------------------ checkpoints
def _restore_or_init(ckpt, latest, model, config: Config, log) -> int:
    """Resume from the ``latest`` checkpoint, else load ``init_checkpoint``; return the start step."""
    if latest:
        status = ckpt.restore(latest)
        try:
            status.assert_existing_objects_matched()
        except AssertionError as e:
            raise CheckpointError(f"cannot resume from {latest}: it does not fit this "
                                  f"model/optimizer ({e})") from None
        step = int(ckpt.step.numpy())
        log(f"resuming from {latest} at step {step}")
        return step
    if config.train.init_checkpoint:
        init_weights(model, config.train.init_checkpoint)
        log(f"initialised the model from {config.train.init_checkpoint}")
    return 0


# ------------------------------------------------------------ the loop
def _prepare_determinism(train_config) -> None:
    if train_config.deterministic:
        tf.config.experimental.enable_op_determinism()
        # Grappler's graph rewrites run under a deadline: on a loaded machine a pass
        # can be cut short, giving a different graph and different float rounding
        # between two runs of the same code (seen as 1-ulp loss differences).
        # Without it the graph is a pure function of the code.
        tf.config.optimizer.set_experimental_options({"disable_meta_optimizer": True})
    # Seeds weight init, dropout-free augmentation fallbacks and numpy/python RNGs.
    keras.utils.set_random_seed(int(train_config.seed))


def _divergence_message(step: int, terms: dict, lr: float, last_ckpt: Optional[str]) -> str:
    bad = [k for k, v in terms.items() if not math.isfinite(v)] or ["gradient"]
    kept = (f"The last good checkpoint {last_ckpt} is intact and is where a restart resumes."
            if last_ckpt else "No checkpoint had been written yet.")
    return (f"training diverged at step {step}: non-finite {', '.join(bad)} "
            f"(loss {terms.get('total')}, lr {lr:.3g}). Nothing from this step was saved. {kept} "
            f"Check the inputs or lower [train] learning_rate.")


def train(config: Config, out_dir: str, task: Optional[TrainTask] = None, *,
          progress: bool = True, batch_hook: Optional[BatchHook] = None,
          log: Optional[Callable[[str], None]] = None, result_file: Optional[str] = None,
          weights_digest: bool = False) -> TrainResult:
    """Train ``task`` (default: the one of ``[train] stage``) for ``[train] steps`` steps.

    Args:
      config: the full config; ``[train]`` drives the loop.
      out_dir: the run folder (created; resumed from when it holds checkpoints).
      task: a :class:`~flow2stereo_tf.training.tasks.base.TrainTask`; default ``make_task(config)``.
      progress: show a tqdm bar (chief only).
      batch_hook: test hook ``f(step, batch) -> batch`` called before each step
        (e.g. to poison a batch or to pause a run that a test then kills).
      log: where status lines go (default: stderr).
      result_file: where this process writes :func:`result_record` when it ends (default:
        the chief's ``out_dir/train_result.json``; a non-chief worker writes none unless given
        one).  A stale file is removed first, so an unfinished run leaves none.
      weights_digest: hash the final weights and optimizer state into the result (a sha256
        over every variable, for comparing workers or runs bit for bit).

    Returns:
      a :class:`TrainResult`.

    Raises:
      TrainingDiverged: the loss or a gradient became NaN/Inf (the last good
        checkpoint stays the latest).
      ConfigError, DataError, CheckpointError: bad settings, data or checkpoints.
    """
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    asked = config.validate()
    config = _resolve_auto(asked, log)  # before anything is written
    tc = config.train
    _prepare_determinism(tc)
    strategy = make_strategy(tc.strategy, tc.collective_timeout_s)
    log_batch_split(tc.batch_size, strategy, log)  # before anything is written
    chief = is_chief(strategy)
    task = task or make_task(config)
    out_dir = os.path.abspath(out_dir)
    # Multi-worker saving is collective: every worker saves, only the chief's copy is kept.
    run_ckpt_dir, ckpt_dir = checkpoint_dirs(os.path.join(out_dir, CHECKPOINT_DIR), strategy)

    if result_file is None and chief:
        result_file = os.path.join(out_dir, RESULT_FILENAME)
    task.check_inputs()  # missing or too small inputs are reported before anything is written
    fresh = chief and not os.path.exists(out_dir)
    lock = (lock_folder(out_dir, LOCK_FILENAME, log, RunFolderInUse, "run folder", "train into another --out")
            if chief else None)  # before reading or changing it
    try:
        if chief:
            remove_unfinished_saves(ckpt_dir, log)
            set_aside_damaged(ckpt_dir, log)  # resume from the newest intact checkpoint
        step = check_run_folder(out_dir, run_ckpt_dir, config)  # its stage, config, step: before any change
        own_result = os.path.join(out_dir, RESULT_FILENAME)
        if step is not None and step >= tc.steps:  # nothing to train: the run folder stays as it is
            log(f"nothing to do: the run is at step {step} >= [train] steps = {tc.steps}")
            result = TrainResult(out_dir if chief else "", step, step, tf.train.latest_checkpoint(run_ckpt_dir),
                                 resumed_from=tf.train.latest_checkpoint(run_ckpt_dir),
                                 worker=worker_role(strategy))
            if result_file is not None and os.path.abspath(result_file) != own_result:
                write_json(result_file, result_record(result))  # this process's report
            return result
        if result_file is not None and os.path.isfile(result_file):
            os.remove(result_file)  # it told what an earlier train() did
        result = _train_locked(config, asked, task, strategy, chief, out_dir, run_ckpt_dir, ckpt_dir,
                               progress, batch_hook, log, weights_digest)
        if result_file is not None:
            write_json(result_file, result_record(result))
        return result
    except BaseException:
        if lock is not None:
            lock.release()
            lock = None
            if fresh:
                _remove_if_untouched(out_dir)
        raise
    finally:
        if lock is not None:
            lock.release()
        if not chief and os.path.isdir(ckpt_dir):
            shutil.rmtree(os.path.dirname(ckpt_dir), ignore_errors=True)


def _remove_if_untouched(out_dir: str) -> None:
    """Remove the run folder this call created when a failure before training left nothing in it
    but its lock (e.g. an init_checkpoint of another architecture): a rerun then is a fresh
    start, not a folder without a config.ini."""
    try:
        left = set(os.listdir(out_dir))
        empty_ckpts = CHECKPOINT_DIR not in left or not os.listdir(os.path.join(out_dir, CHECKPOINT_DIR))
        if left <= {LOCK_FILENAME, CHECKPOINT_DIR} and empty_ckpts:
            shutil.rmtree(out_dir)
    except OSError:
        pass  # left as it is: the error being raised says what went wrong


def _train_locked(config, asked, task, strategy, chief, out_dir, run_ckpt_dir, ckpt_dir, progress,
                  batch_hook, log, digest: bool) -> TrainResult:
    tc = config.train
    schedule = StaircaseSchedule.from_config(tc)
    with precision_policy(tc.precision):
        with strategy.scope():
            model = task.build_model()
            optimizer = make_optimizer(tc)
            # Slots exist before restore, so restoring is immediate, not deferred.
            optimizer.build(model.trainable_variables)
            step_var = tf.Variable(0, dtype=tf.int64, trainable=False, name="step")
        ckpt = tf.train.Checkpoint(model=model, optimizer=optimizer, step=step_var)
        manager = tf.train.CheckpointManager(ckpt, ckpt_dir, max_to_keep=tc.keep_checkpoints,
                                             checkpoint_name=CHECKPOINT_NAME)
        latest = tf.train.latest_checkpoint(run_ckpt_dir)
        start = _restore_or_init(ckpt, latest, model, config, log)
        config_path = os.path.join(out_dir, CONFIG_FILENAME)
        if chief:  # what the checkpoints from here on are trained with (training/resume.py checked it)
            os.makedirs(out_dir, exist_ok=True)
            write_compute_choice(out_dir, asked.train, config.train, trained=config)
            config.to_ini(config_path)
        run = _Run(config=config, task=task, model=model, strategy=strategy,
                   stepper=TrainStep(task, model, optimizer, step_var, strategy, tc, schedule),
                   step_var=step_var, manager=manager, schedule=schedule, start=start,
                   out_dir=out_dir if chief else None, progress=progress and chief,
                   batch_hook=batch_hook, log=log)
        try:
            result = _loop(run)
        except LOST_WORKER_ERRORS as e:
            raise WorkerLost(lost_worker_message(e, tc.collective_timeout_s,
                                                 tf.train.latest_checkpoint(run_ckpt_dir))) from None
        result.resumed_from, result.worker = latest, worker_role(strategy)
        if digest:
            result.weights_sha256 = weights_digest(model.weights + optimizer.variables)
        return result


def _resolve_auto(config: Config, log) -> Config:
    """Replace ``auto`` precision / XLA by this machine's measured choice (hardware.py), so the
    run folder's config.ini records what actually ran."""
    resolved = hardware.resolve(config.train.precision, config.train.jit_compile)
    precision, jit = resolved.precision, resolved.jit_compile
    if config.train.precision == "auto" or config.train.jit_compile == "auto":
        log(f"compute: precision {config.train.precision} -> {precision}, jit_compile "
            f"{config.train.jit_compile} -> {str(jit).lower()} on {hardware.describe()}")
        log(f"compute: {hardware.explain('training')}")
    return config.override({"train.precision": precision, "train.jit_compile": jit})


@dataclass
class _Run:
    """What :func:`_loop` runs: built by :func:`train`."""

    config: Config
    task: TrainTask
    model: keras.Model
    strategy: tf.distribute.Strategy
    stepper: TrainStep
    step_var: tf.Variable
    manager: tf.train.CheckpointManager
    schedule: StaircaseSchedule  # the one the step applies; logged from here too
    start: int
    out_dir: Optional[str]  # None on a non-chief worker, which writes no files
    progress: bool
    batch_hook: Optional[BatchHook]
    log: Callable[[str], None]


def _interrupted(run: _Run, stop: StopRequests, done: int, saved_at: Optional[int]) -> TrainingInterrupted:
    """Save the ``done`` steps (unless saved already) and say where they are."""
    run.log(f"{stop.name} received: saving the {done} steps done (press Ctrl-C again to stop at "
            "once without saving)")
    kept = run.manager.latest_checkpoint
    if done > 0 and saved_at != done:
        kept = save_checkpoint(run.manager, done, CHECKPOINT_NAME)
    where = (f"the {done} steps done are saved in {kept}; rerun the same command to resume"
             if done > 0 else "no step was done, nothing to save")
    return TrainingInterrupted(f"interrupted by {stop.name} after step {done}: {where}",
                               stop.signal_number, done, kept if done > 0 else None)


def _loop(run: _Run) -> TrainResult:
    tc, task, manager, out_dir, start = run.config.train, run.task, run.manager, run.out_dir, run.start
    total = int(tc.steps)
    result = TrainResult(out_dir or "", start, start, manager.latest_checkpoint)
    if start >= total:
        run.log(f"nothing to do: the run is at step {start} >= [train] steps = {total}")
        return result
    metrics = MetricsFile(os.path.join(out_dir, METRICS_FILENAME) if out_dir else None, start)
    writer = (tf.summary.create_file_writer(os.path.join(out_dir, LOG_DIR)) if out_dir
              else tf.summary.create_noop_writer())
    bar = tqdm(total=total, initial=start, disable=not run.progress, unit="step",
               desc=f"stage {tc.stage} ({task.name})", dynamic_ncols=True)
    stream = data_stream(task, run.strategy, tc.seed, tc.batch_size, start)
    timer_start, timed_steps, rate = None, 0, float("nan")
    saved_at = start if manager.latest_checkpoint else None
    # Collective saves cannot be started by one worker's signal alone.
    stop = StopRequests() if tc.strategy != "multi_worker" else contextlib.nullcontext()
    try:
        with writer.as_default(), stop:
            for s in range(start, total):
                try:
                    batch = next(stream)
                except (DataError, *INPUT_ERRORS) as e:  # a damaged file: keep the work, name it
                    raise input_failure(e, task, manager, s, saved_at, CHECKPOINT_NAME) from None
                if run.batch_hook is not None:
                    batch = run.batch_hook(s, batch)
                terms_t, _, bad_t = run.stepper(batch, task.phase(s))
                terms = {k: float(v) for k, v in terms_t.items()}
                # Logged as the exact schedule value; the optimizer applied its float32 rounding.
                lr = run.schedule.at(s)
                done = s + 1
                if int(bad_t) or not math.isfinite(terms["total"]):
                    raise TrainingDiverged(_divergence_message(done, terms, lr, manager.latest_checkpoint))
                # Steps/s excludes the first step of the process (tracing).
                if timer_start is None:
                    timer_start = time.perf_counter()
                else:
                    timed_steps += 1
                rate = timed_steps / max(time.perf_counter() - timer_start, 1e-9) if timed_steps else float("nan")
                if should_log(done, total, tc.log_every):
                    record = log_record(done, lr, terms, task, rate)
                    metrics.write(record)
                    result.metrics.append(record)
                    for k, v in record.items():
                        if k != "step" and isinstance(v, float) and math.isfinite(v):
                            write_scalar(k if k in ("lr", "steps_per_sec") else f"loss/{k}", v, done)
                    writer.flush()
                if out_dir and tc.image_summary_every > 0 and done % tc.image_summary_every == 0:
                    local = run.strategy.experimental_local_results(batch)[0]
                    for name, image in task.summary_images(run.model, local).items():
                        write_image(f"images/{name}", image, done)
                if tc.checkpoint_every > 0 and done % tc.checkpoint_every == 0:
                    save_checkpoint(manager, done, CHECKPOINT_NAME)
                    saved_at = done
                bar.set_postfix(loss=f"{terms['total']:.4g}", lr=f"{lr:.2g}", refresh=False)
                bar.update(1)
                result.final_step = done
                if getattr(stop, "signal_number", None) and done < total:
                    raise _interrupted(run, stop, done, saved_at)
            if saved_at != total:
                save_checkpoint(manager, total, CHECKPOINT_NAME)
    finally:
        bar.close()
        metrics.close()
        writer.flush()
    result.last_checkpoint = manager.latest_checkpoint
    result.steps_per_sec = rate
    assert int(run.step_var.numpy()) == result.final_step, "step counter out of sync"
    return result
