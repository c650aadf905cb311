"""The training loop of both stages: a tf.GradientTape step inside a tf.function, under tf.distribute.

Run folder (``out_dir``)::

    config.ini            the full resolved config, written before the first step
    checkpoints/          tf.train.CheckpointManager: ckpt-<step>.{index,data-*}, "checkpoint"
                          (tf.train.Checkpoint(model=, optimizer=, step=))
    logs/                 TensorBoard event files: every loss term, lr, steps/s; images
    metrics.jsonl         one JSON object per logged step: step, lr, loss, each term, steps_per_sec

What the loop guarantees (tests/test_train_reliability.py checks each):

* **Resume.**  On start, the latest checkpoint in ``checkpoints/`` is restored
  (model, Adam slots, step); the learning rate is a function of that step
  (``learning_rate_at``), and the data stream is a deterministic function of
  (seed, step) - see :func:`data_stream` - so a run killed at any point and
  restarted sees the same batches, learning rates and (in deterministic mode)
  losses as one that never stopped.  ``metrics.jsonl`` lines written after the
  restored checkpoint are dropped on restart so the file matches too.
* **NaN guard.**  A non-finite loss or gradient stops training with
  :class:`TrainingDiverged` before anything is saved, so the last good checkpoint
  stays the latest one.
* **Faults outside the model** (training/recovery.py): resume skips a damaged newest
  checkpoint; a full disk while saving, or an input file that cannot be read, ends the
  run with one-line CheckpointError / DataError (the latter after saving the steps done).
* **Global-batch scaling.**  Tasks return per-example losses; the step sums them
  over the replica's examples and divides by the GLOBAL batch (``[train]
  batch_size``), and the strategy sums gradients over replicas.  Two replicas x
  batch 1 therefore update exactly like one replica x batch 2, and at batch 1
  the loss is the TF1 batch loss itself.

Step numbering: the ``step`` variable counts *completed* updates.  Update ``s``
(0-based) uses learning rate ``learning_rate_at(s)`` and the ``s``-th batch of the
stream; after it the step is ``s + 1``, which is the number in ``ckpt-<n>`` and in
``metrics.jsonl``.
"""
from __future__ import annotations

import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Dict, Iterator, List, Optional

import keras
import numpy as np
import tensorflow as tf

from flow2stereo_tf import hardware
from flow2stereo_tf.config import CONFIG_FILENAME, Config
from flow2stereo_tf.errors import CheckpointError, DataError, TrainingDiverged
from flow2stereo_tf.networks.model_io import init_weights
from flow2stereo_tf.networks.precision import precision_policy
from flow2stereo_tf.training.distribute import (
    LOST_WORKER_ERRORS,
    WorkerLost,
    checkpoint_dirs,
    global_to_replica_batch,
    is_chief,
    lost_worker_message,
    make_strategy,
    weights_digest,
    worker_role,
)
from flow2stereo_tf.training.logs import (
    LOG_DIR,
    METRICS_FILENAME,
    MetricsFile,
    log_record,
    should_log,
    write_image,
    write_scalar,
)
from flow2stereo_tf.training.micro_batch import accumulate_micro_batches, micro_batch_size
from flow2stereo_tf.training.optimizer import learning_rate_at, learning_rate_tensor, make_optimizer
from flow2stereo_tf.training.recovery import INPUT_ERRORS, input_failure, save_checkpoint, set_aside_damaged
from flow2stereo_tf.training.tasks import make_task
from flow2stereo_tf.training.tasks.base import TrainTask

CHECKPOINT_DIR = "checkpoints"
CHECKPOINT_NAME = "ckpt"
# The data stream is rebuilt from a fresh seed every DATA_BLOCK_STEPS steps; a
# resume at step s skips s mod DATA_BLOCK_STEPS batches of the current block.
DATA_BLOCK_STEPS = 1000

BatchHook = Callable[[int, object], object]


@dataclass
class TrainResult:
    """What :func:`train` did: steps, the last checkpoint, the metrics it logged."""

    out_dir: str
    start_step: int
    final_step: int
    last_checkpoint: Optional[str]
    metrics: List[dict] = field(default_factory=list)
    steps_per_sec: float = float("nan")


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


# ------------------------------------------------------------ the step
class _Stepper:
    """Builds (once per task phase) and runs the distributed train step."""

    def __init__(self, task, model, optimizer, step_var, strategy, train_config):
        self.task, self.model, self.optimizer = task, model, optimizer
        self.step_var, self.strategy, self.train_config = step_var, strategy, train_config
        self.global_batch = int(train_config.batch_size)
        self.replica_batch = global_to_replica_batch(self.global_batch, strategy)
        self.micro_batch = micro_batch_size(train_config.micro_batch_size, self.replica_batch)
        self.loss_scaled = isinstance(optimizer, keras.optimizers.LossScaleOptimizer)
        self._fns: Dict[tuple, Callable] = {}

    def __call__(self, batch, phase: dict):
        key = tuple(sorted(phase.items()))
        if key not in self._fns:
            self._fns[key] = self._build(dict(phase))
        return self._fns[key](batch)

    def _build(self, phase: dict) -> Callable:
        task, model, optimizer = self.task, self.model, self.optimizer
        variables = model.trainable_variables

        def loss_and_grads(batch):
            with tf.GradientTape() as tape:
                per_example = task.per_example_losses(model, batch, phase, self.micro_batch)
                # Sum over this replica's examples / GLOBAL batch: replicas then add up.
                terms = {k: tf.reduce_sum(v) / self.global_batch for k, v in per_example.items()}
                loss = terms["total"]
                if self.loss_scaled:
                    loss = optimizer.scale_loss(loss)
            return terms, tape.gradient(loss, variables)

        if self.train_config.jit_compile == "true":
            # XLA on the replica's forward/backward; the optimizer update stays outside.
            loss_and_grads = tf.function(loss_and_grads, jit_compile=True, autograph=False)

        def replica_step(batch):
            terms, grads = accumulate_micro_batches(loss_and_grads, batch, self.replica_batch,
                                                    self.micro_batch)
            pairs = [(g, v) for g, v in zip(grads, variables) if g is not None]
            # With dynamic loss scaling an overflow is expected and skipped by the
            # optimizer; otherwise a non-finite gradient means divergence.
            grads_ok = tf.constant(True) if self.loss_scaled else tf.math.is_finite(
                tf.linalg.global_norm([g for g, _ in pairs]))
            ok = tf.logical_and(grads_ok, tf.math.is_finite(terms["total"]))
            optimizer.apply_gradients(pairs)
            return terms, tf.cast(tf.logical_not(ok), tf.int32)

        # autograph=False: the model and losses use Python control flow only on
        # static values, and converting every call costs seconds of tracing.
        @tf.function(autograph=False)
        def train_step(batch):
            lr = learning_rate_tensor(self.step_var, self.train_config)
            optimizer.learning_rate.assign(lr)
            terms, bad = self.strategy.run(replica_step, args=(batch,))
            reduce = lambda v: self.strategy.reduce(tf.distribute.ReduceOp.SUM, v, axis=None)
            terms = {k: reduce(v) for k, v in terms.items()}
            self.step_var.assign_add(1)
            return terms, lr, reduce(bad)

        return train_step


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


def _check_resumed_config(path: str, config: Config, log) -> None:
    """Warn when a resumed run's config differs (other than the step count)."""
    if not os.path.isfile(path):
        return
    try:
        old = Config.from_ini(path).as_dict()
    except Exception:  # an unreadable old file is simply replaced
        return
    new = config.as_dict()
    diffs = [f"{s}.{k}: {old[s][k]!r} -> {v!r}" for s in new for k, v in new[s].items()
             if s in old and old[s].get(k) != v and (s, k) != ("train", "steps")]
    if diffs:
        log("warning: the config differs from the one saved in this run folder: " + "; ".join(diffs))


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
          log: Optional[Callable[[str], None]] = None) -> TrainResult:
    """Train ``task`` (default: the one of ``[train] stage``) for ``[train] steps`` steps.

    Args:
      config: the full config; ``[train]`` drives the loop.
      out_dir: the run folder (created; resumed from when it holds checkpoints).
      task: a :class:`~flow2stereo_tf.training.tasks.base.TrainTask`; default ``make_task(config)``.
      progress: show a tqdm bar (chief only).
      batch_hook: test hook ``f(step, batch) -> batch`` called before each step
        (e.g. to poison a batch or to pause a run that a test then kills).
      log: where status lines go (default: stderr).

    Returns:
      a :class:`TrainResult`.

    Raises:
      TrainingDiverged: the loss or a gradient became NaN/Inf (the last good
        checkpoint stays the latest).
      ConfigError, DataError, CheckpointError: bad settings, data or checkpoints.
    """
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    config = _resolve_auto(config.validate(), log)  # before anything is written
    tc = config.train
    _prepare_determinism(tc)
    strategy = make_strategy(tc.strategy, tc.collective_timeout_s)
    chief = is_chief(strategy)
    task = task or make_task(config)
    out_dir = os.path.abspath(out_dir)
    # Multi-worker saving is collective: every worker saves, only the chief's copy is kept.
    run_ckpt_dir, ckpt_dir = checkpoint_dirs(os.path.join(out_dir, CHECKPOINT_DIR), strategy)

    task.check_inputs()  # a missing dataset is reported before anything is written
    with precision_policy(tc.precision):
        with strategy.scope():
            model = task.build_model()
            optimizer = make_optimizer(tc)
            # Slots exist before restore, so restoring is immediate, not deferred.
            optimizer.build(model.trainable_variables)
            step_var = tf.Variable(0, dtype=tf.int64, trainable=False, name="step")
        ckpt = tf.train.Checkpoint(model=model, optimizer=optimizer, step=step_var)
        if chief:
            set_aside_damaged(ckpt_dir, log)  # resume from the newest intact checkpoint
        manager = tf.train.CheckpointManager(ckpt, ckpt_dir, max_to_keep=tc.keep_checkpoints,
                                             checkpoint_name=CHECKPOINT_NAME)
        start = _restore_or_init(ckpt, tf.train.latest_checkpoint(run_ckpt_dir), model, config, log)
        config_path = os.path.join(out_dir, CONFIG_FILENAME)
        if chief:
            os.makedirs(out_dir, exist_ok=True)
            if start > 0:
                _check_resumed_config(config_path, config, log)
            config.to_ini(config_path)
        stepper = _Stepper(task, model, optimizer, step_var, strategy, tc)
        try:
            result = _loop(config, task, model, strategy, stepper, step_var, manager, start,
                           out_dir if chief else None, progress and chief, batch_hook, log)
        except LOST_WORKER_ERRORS as e:
            raise WorkerLost(lost_worker_message(e, tc.collective_timeout_s,
                                                 tf.train.latest_checkpoint(run_ckpt_dir))) from None
        finally:
            if not chief:
                shutil.rmtree(os.path.dirname(ckpt_dir), ignore_errors=True)
        log(f"final weights sha256 {weights_digest(model.weights + optimizer.variables)} at step "
            f"{result.final_step} ({'%s %d' % worker_role(strategy)})")
        return result


def _resolve_auto(config: Config, log) -> Config:
    """Replace ``auto`` precision / XLA by this machine's measured choice (hardware.py), so the
    run folder's config.ini records what actually ran."""
    precision, jit = hardware.resolve(config.train.precision, config.train.jit_compile,
                                     steps=config.train.steps)
    if config.train.precision == "auto" or config.train.jit_compile == "auto":
        log(f"compute: precision {config.train.precision} -> {precision}, jit_compile "
            f"{config.train.jit_compile} -> {str(jit).lower()} on {hardware.describe()}")
    return config.override({"train.precision": precision, "train.jit_compile": jit})


def _loop(config, task, model, strategy, stepper, step_var, manager, start, out_dir,
          progress, batch_hook, log) -> TrainResult:
    tc = config.train
    total = int(tc.steps)
    result = TrainResult(out_dir or "", start, start, manager.latest_checkpoint)
    if start >= total:
        log(f"nothing to do: the run is at step {start} >= [train] steps = {total}")
        return result
    metrics = MetricsFile(os.path.join(out_dir, METRICS_FILENAME) if out_dir else None, start)
    writer = (tf.summary.create_file_writer(os.path.join(out_dir, LOG_DIR)) if out_dir
              else tf.summary.create_noop_writer())
    from tqdm import tqdm
    bar = tqdm(total=total, initial=start, disable=not progress, unit="step",
               desc=f"stage {tc.stage} ({task.name})", dynamic_ncols=True)
    stream = data_stream(task, strategy, tc.seed, tc.batch_size, start)
    timer_start, timed_steps = None, 0
    saved_at = start if manager.latest_checkpoint else None
    try:
        with writer.as_default():
            for s in range(start, total):
                try:
                    batch = next(stream)
                except (DataError, *INPUT_ERRORS) as e:  # a damaged file: keep the work, name it
                    raise input_failure(e, task, manager, s, saved_at, CHECKPOINT_NAME) from None
                if batch_hook is not None:
                    batch = batch_hook(s, batch)
                terms_t, _, bad_t = stepper(batch, task.phase(s))
                terms = {k: float(v) for k, v in terms_t.items()}
                # Logged as the exact schedule value; the optimizer applied its float32 rounding.
                lr = learning_rate_at(s, tc)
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
                    local = strategy.experimental_local_results(batch)[0]
                    for name, image in task.summary_images(model, local).items():
                        write_image(f"images/{name}", image, done)
                if tc.checkpoint_every > 0 and done % tc.checkpoint_every == 0:
                    save_checkpoint(manager, done, CHECKPOINT_NAME)
                    saved_at = done
                bar.set_postfix(loss=f"{terms['total']:.4g}", lr=f"{lr:.2g}", refresh=False)
                bar.update(1)
                result.final_step = done
            if saved_at != total:
                save_checkpoint(manager, total, CHECKPOINT_NAME)
    finally:
        bar.close()
        metrics.close()
        writer.flush()
    result.last_checkpoint = manager.latest_checkpoint
    result.steps_per_sec = rate
    assert int(step_var.numpy()) == result.final_step, "step counter out of sync"
    return result
