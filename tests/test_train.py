"""The training loop's contracts, on a toy task that traces in a second (tests/test_train_reliability.py
runs the real teacher).  Every test compares with an independent fact: the schedule formula, files on
disk, step counts, a run that never stopped, a second strategy."""
import json
import os
import subprocess
import sys
import textwrap

import keras
import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf import hardware
from flow2stereo_tf.config import Config
from flow2stereo_tf.errors import ConfigError, TrainingDiverged
from flow2stereo_tf.training import loop as train_mod
from flow2stereo_tf.training.loop import block_seed, data_stream, train
from flow2stereo_tf.training.optimizer import learning_rate_at, learning_rate_tensor
from flow2stereo_tf.training.tasks.base import TrainTask, per_example_losses
from flow2stereo_tf.training.tasks.teacher import TeacherTask

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HERE = os.path.dirname(os.path.abspath(__file__))


# ------------------------------------------------------------------ a toy task
class ToyNet(keras.Model):
    # Layers as attributes, so tf.train.Checkpoint(model=...) saves them under "model/".
    def __init__(self):
        super().__init__()
        self.conv1 = keras.layers.Conv2D(4, 3, padding="same", activation="tanh")
        self.conv2 = keras.layers.Conv2D(3, 3, padding="same")
        self.conv1.build((None, None, None, 3))
        self.conv2.build((None, None, None, 4))

    def call(self, x):
        return self.conv2(self.conv1(x))


class ToyTask(TrainTask):
    """A 2-conv net predicting image_2 from image_1 under a per-example mask-normalised loss.

    The loss divides by each example's own mask sum (like the TF1 losses), so a
    wrong global-batch scaling changes the update.
    """

    name = "toy"
    loss_names = ("l1", "l2")

    def __init__(self, config, size=(8, 8)):
        super().__init__(config)
        self.size = size

    def build_model(self):
        return ToyNet()

    def dataset(self, seed, global_batch_size):
        h, w = self.size

        def example(i):
            s = tf.stack([tf.cast(seed, tf.int64), i])
            im1 = tf.random.stateless_uniform([h, w, 3], seed=s)
            im2 = tf.random.stateless_uniform([h, w, 3], seed=s + 7)
            return {"image_1": im1, "image_2": 0.5 * im1 + 0.5 * im2}

        return (tf.data.Dataset.counter().map(example)
                .batch(global_batch_size, drop_remainder=True))

    def per_example_losses(self, model, batch, phase, replica_batch_size):
        def one(b):
            pred = model(b["image_1"])
            mask = tf.cast(b["image_1"][..., :1] > 0.3, tf.float32)
            diff = pred - b["image_2"]
            l1 = tf.reduce_sum(tf.abs(diff) * mask) / (tf.reduce_sum(mask) + 1e-6)
            l2 = tf.reduce_sum(tf.square(diff) * mask) / (tf.reduce_sum(mask) + 1e-6)
            return {"l1": l1, "l2": l2, "total": l1 + l2}
        return per_example_losses(one, replica_batch_size, batch)


def toy_config(**train):
    values = {"train.steps": 6, "train.checkpoint_every": 2, "train.log_every": 1,
              "train.learning_rate": 1e-2, "train.decay_steps": 4, "train.deterministic": True,
              "train.image_summary_every": 0,
              # the toy model is float32-only; "auto" would pick bf16 on an AMX CPU
              "train.precision": "float32"}
    values.update({f"train.{k}": v for k, v in train.items()})
    return Config().override(values)


def run_toy(out, config, **kw):
    return train(config, str(out), task=ToyTask(config), progress=False, log=lambda m: None, **kw)


def read_metrics(out):
    with open(os.path.join(out, "metrics.jsonl"), encoding="utf-8") as f:
        return [json.loads(line) for line in f]


def checkpoint_steps(out):
    state = tf.train.get_checkpoint_state(os.path.join(out, "checkpoints"))
    return [int(p.rsplit("-", 1)[1]) for p in state.all_model_checkpoint_paths]


def checkpoint_value(prefix, name):
    return tf.train.load_checkpoint(prefix).get_tensor(name)


# ------------------------------------------------------------------ schedule
def test_staircase_schedule_halves_every_decay_steps():
    tc = Config().train  # 1e-4, 0.5, 50000: the paper
    assert learning_rate_at(0, tc) == 1e-4
    assert learning_rate_at(49999, tc) == 1e-4
    assert learning_rate_at(50000, tc) == 5e-5
    assert learning_rate_at(149999, tc) == pytest.approx(2.5e-5)
    assert learning_rate_at(150000, tc) == pytest.approx(1.25e-5)
    graph = learning_rate_tensor(tf.constant(150000, tf.int64), tc)
    assert float(graph) == pytest.approx(1.25e-5, rel=1e-6)


# ------------------------------------------------------------------ data stream
def test_data_stream_is_a_function_of_seed_and_step(monkeypatch):
    monkeypatch.setattr(train_mod, "DATA_BLOCK_STEPS", 3)  # cross block boundaries quickly
    task = ToyTask(Config())
    strategy = tf.distribute.get_strategy()
    full = [b["image_1"].numpy() for b, _ in zip(data_stream(task, strategy, 5, 1, 0), range(8))]
    for start in (2, 3, 4):  # mid-block, block start, mid-block of block 1
        stream = data_stream(task, strategy, 5, 1, start)
        resumed = [next(stream)["image_1"].numpy() for _ in range(8 - start)]
        for a, b in zip(full[start:], resumed):
            np.testing.assert_array_equal(a, b)
    # Blocks differ from one another, and so do seeds.
    assert not np.array_equal(full[0], full[3])
    other = next(data_stream(task, strategy, 6, 1, 0))["image_1"].numpy()
    assert not np.array_equal(full[0], other)
    assert block_seed(5, 0) != block_seed(5, 1) != block_seed(6, 1)


# ------------------------------------------------------------------ run folder
def test_run_folder_layout_metrics_config_and_checkpoints(tmp_path):
    cfg = toy_config(steps=5, log_every=2, keep_checkpoints=2)
    result = run_toy(tmp_path, cfg)
    assert (result.start_step, result.final_step) == (0, 5)
    # config.ini is the full resolved config.
    saved = Config.from_ini(str(tmp_path / "config.ini"))
    # the run folder records what ran: "auto" settings resolved for this machine
    assert saved.train.precision == "float32" and saved.train.jit_compile in ("true", "false")
    assert saved.override({"train.jit_compile": cfg.train.jit_compile}) == cfg
    # ... and compute.json what it was asked, what it became and why (the machine's table row)
    compute = json.load(open(tmp_path / "compute.json"))
    assert compute["precision"] == {"asked": cfg.train.precision, "resolved": "float32"}
    assert compute["jit_compile"]["resolved"] == saved.train.jit_compile
    assert compute["why"] == hardware.explain("training")
    assert f"on this {hardware.machine_kind()} machine" in compute["why"]
    # Logged steps: the first, every log_every, the last.
    rows = read_metrics(tmp_path)
    assert [r["step"] for r in rows] == [1, 2, 4, 5]
    for r in rows:
        assert set(r) >= {"step", "lr", "loss", "l1", "l2"}
        assert r["lr"] == learning_rate_at(r["step"] - 1, cfg.train)
        assert r["loss"] == pytest.approx(r["l1"] + r["l2"], rel=1e-5)
    assert rows[-1]["lr"] == 5e-3  # update 4 (0-based) is past decay_steps = 4
    # Checkpoints every 2 steps and at the end, 2 kept; the step variable is saved.
    assert checkpoint_steps(tmp_path) == [4, 5]
    assert checkpoint_value(result.last_checkpoint, "step/.ATTRIBUTES/VARIABLE_VALUE") == 5
    # TensorBoard scalars for every term and lr.
    events = [f for f in os.listdir(tmp_path / "logs") if f.startswith("events")]
    tags = set()
    for f in events:
        for e in tf.compat.v1.train.summary_iterator(str(tmp_path / "logs" / f)):
            tags.update(v.tag for v in e.summary.value)
    assert {"loss/loss", "loss/l1", "loss/l2", "lr"} <= tags


def test_resume_continues_like_an_uninterrupted_run(tmp_path):
    cfg = toy_config(steps=6)
    whole = run_toy(tmp_path / "whole", cfg)
    first = run_toy(tmp_path / "split", cfg.override({"train.steps": 3}))
    assert first.final_step == 3 and checkpoint_steps(tmp_path / "split")[-1] == 3
    second = run_toy(tmp_path / "split", cfg)
    assert (second.start_step, second.final_step) == (3, 6)
    a, b = read_metrics(tmp_path / "whole"), read_metrics(tmp_path / "split")
    assert [r["step"] for r in b] == list(range(1, 7))
    assert [(r["loss"], r["lr"]) for r in a] == [(r["loss"], r["lr"]) for r in b]
    wa = tf.train.load_checkpoint(whole.last_checkpoint)
    wb = tf.train.load_checkpoint(second.last_checkpoint)
    for name in wa.get_variable_to_shape_map():
        if name.startswith("model/"):
            np.testing.assert_array_equal(wa.get_tensor(name), wb.get_tensor(name))
    # Nothing left to do: a third start trains no step.
    assert run_toy(tmp_path / "split", cfg).final_step == 6


def test_nan_guard_stops_and_keeps_the_last_good_checkpoint(tmp_path):
    cfg = toy_config(steps=8)

    def poison(step, batch):
        if step == 4:  # the 5th update
            return {k: v * np.nan for k, v in batch.items()}
        return batch

    with pytest.raises(TrainingDiverged, match=r"step 5\b.*ckpt-4"):
        run_toy(tmp_path, cfg, batch_hook=poison)
    assert checkpoint_steps(tmp_path) == [2, 4]
    latest = tf.train.latest_checkpoint(str(tmp_path / "checkpoints"))
    assert latest.endswith("ckpt-4")
    reader = tf.train.load_checkpoint(latest)
    assert reader.get_tensor("step/.ATTRIBUTES/VARIABLE_VALUE") == 4
    for name in reader.get_variable_to_shape_map():
        if name.startswith("model/"):
            assert np.all(np.isfinite(reader.get_tensor(name))), name
    assert [r["step"] for r in read_metrics(tmp_path)] == [1, 2, 3, 4]
    # A restart resumes from the good checkpoint and finishes.
    assert run_toy(tmp_path, cfg).start_step == 4


def test_two_replicas_update_like_one_replica_with_the_global_batch(tmp_path, draw, gap):
    """One step on 2 logical CPUs x batch 1 == one step on 1 device x batch 2 (global-batch scaling).

    The toy's masks threshold its input images, the same in both paths; Adam's first step is
    ~lr * sign(g), so only a gradient element within rounding of 0 could differ by 2 lr."""
    script = textwrap.dedent(f"""
        import sys, numpy as np, tensorflow as tf
        cpu = tf.config.list_physical_devices("CPU")[0]
        tf.config.set_logical_device_configuration(cpu, [tf.config.LogicalDeviceConfiguration()] * 2)
        sys.path.insert(0, {HERE!r})
        from test_train import ToyTask, toy_config
        from flow2stereo_tf.training.loop import train
        out = {{}}
        for strategy in ("default", "mirrored"):
            cfg = toy_config(steps=1, batch_size=2, strategy=strategy, learning_rate=0.1, seed={draw})
            r = train(cfg, {str(tmp_path)!r} + "/" + strategy, task=ToyTask(cfg), progress=False)
            reader = tf.train.load_checkpoint(r.last_checkpoint)
            out[strategy] = (r.metrics[0]["loss"], {{n: reader.get_tensor(n) for n in
                             reader.get_variable_to_shape_map() if n.startswith("model/")}})
        (la, wa), (lb, wb) = out["default"], out["mirrored"]
        assert wa.keys() == wb.keys() and wa
        worst = max(float(np.max(np.abs(wa[n] - wb[n]))) for n in wa)
        print("GAPS", abs(la - lb) / abs(la), worst)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300, cwd=REPO)
    assert proc.returncode == 0 and "GAPS" in proc.stdout, proc.stdout + proc.stderr[-3000:]
    loss, weights = map(float, proc.stdout.split("GAPS")[-1].split())
    flips = "toy masks threshold the input (same in both); Adam's sign(g) at g ~ 0"
    gap.check("logged loss, relative", loss, 1e-6, flips)
    gap.check("weights after 1 step, max |a - b|", weights, 1e-6, flips)


# ------------------------------------------------------------------ teacher task
def test_teacher_phase_turns_masks_off_in_lp_only_during_no_occlusion_steps():
    task = TeacherTask(Config().override({"train.no_occlusion_steps": 100}))
    assert task.phase(99) == {"use_occlusion": False, "geometric": True}
    assert task.phase(100) == {"use_occlusion": True, "geometric": True}
    assert task.loss_config(task.phase(0)).use_occlusion is False
    assert task.loss_config(task.phase(100)).use_occlusion is True
    never = TeacherTask(Config().override({"loss.use_occlusion": False}))
    assert never.phase(10 ** 6)["use_occlusion"] is False


def test_teacher_geometric_warm_up_zeroes_lq_lt_before_the_start_step(draw, gap):
    cfg = Config().override({"train.geometric_start_step": 50, "loss.weight_quadrilateral": 0.1,
                             "loss.weight_triangle": 0.2})
    task = TeacherTask(cfg)
    early, late = task.loss_config(task.phase(49)), task.loss_config(task.phase(50))
    assert (early.weight_quadrilateral, early.weight_triangle) == (0.0, 0.0)
    assert early.weight_photometric == 1.0 and early.use_occlusion is True
    assert (late.weight_quadrilateral, late.weight_triangle) == (0.1, 0.2)
    # the loss of the warm-up phase is L_p alone: same value as a config without L_q, L_t
    images = {f"image_{v}": tf.random.stateless_uniform([1, 32, 64, 3], seed=[v, 7 + draw]) for v in range(1, 5)}
    keras.utils.set_random_seed(3 + draw)
    model = task.build_model()
    lp_only = TeacherTask(cfg.override({"loss.weight_quadrilateral": 0.0, "loss.weight_triangle": 0.0}))
    warm = task.per_example_losses(model, images, task.phase(0), 1)
    ref = lp_only.per_example_losses(model, images, lp_only.phase(0), 1)
    full = task.per_example_losses(model, images, task.phase(50), 1)
    gap.allclose("loss, warm-up phase vs a config without L_q, L_t", warm["total"].numpy(),
                 ref["total"].numpy(), 1e-6, 0.0, "none (the same model, images and masks)")
    assert float(full["total"][0]) > float(warm["total"][0])


def test_per_example_losses_sum_to_the_batch_loss_for_batch_one():
    x = tf.random.stateless_uniform([3, 4, 4, 1], seed=[1, 2])
    fn = lambda d: {"total": tf.reduce_sum(d["x"]) / (tf.reduce_sum(tf.sign(d["x"])) + 1.0)}
    per = per_example_losses(fn, 3, {"x": x})["total"].numpy()
    for b in range(3):
        assert per[b] == pytest.approx(float(fn({"x": x[b:b + 1]})["total"]))
    assert per_example_losses(fn, 1, {"x": x[:1]})["total"].numpy()[0] == pytest.approx(
        float(fn({"x": x[:1]})["total"]))


def test_init_checkpoint_copies_weights_from_a_run_folder(tmp_path):
    from flow2stereo_tf.networks.model_io import build_model, init_weights

    keras.utils.set_random_seed(1)
    source = build_model(Config())
    Config().to_ini(str(tmp_path / "config.ini"))
    tf.train.CheckpointManager(tf.train.Checkpoint(model=source), str(tmp_path / "checkpoints"),
                               max_to_keep=1, checkpoint_name="ckpt").save(checkpoint_number=7)
    keras.utils.set_random_seed(2)
    target = build_model(Config())
    assert not np.array_equal(source.get_weights()[0], target.get_weights()[0])
    init_weights(target, str(tmp_path))
    for a, b in zip(source.get_weights(), target.get_weights()):
        np.testing.assert_array_equal(a, b)


# ------------------------------------------------------------------ configs and CLI
def test_ablation_configs_are_the_paper_recipe_with_their_loss_terms():
    rows = {"stage1_lp": (0.0, 0.0), "stage1_lp_lq": (0.1, 0.0),
            "stage1_lp_lt": (0.0, 0.2), "stage1_lp_lq_lt": (0.1, 0.2)}
    for name, (wq, wt) in rows.items():
        c = Config.from_ini(os.path.join(REPO, "configs", name + ".ini"))
        assert (c.loss.weight_photometric, c.loss.weight_quadrilateral, c.loss.weight_triangle) == (1.0, wq, wt)
        assert (c.train.stage, c.train.batch_size, c.train.learning_rate, c.train.beta1) == (1, 1, 1e-4, 0.9)
        assert (c.train.decay_steps, c.train.decay_rate) == (50000, 0.5)
        assert (c.data.crop_height, c.data.crop_width, c.data.dataset) == (320, 896, "kitti")
        assert c.loss.photometric == "census" and c.loss.use_occlusion
    tiny = Config.from_ini(os.path.join(REPO, "configs", "synthetic_tiny.ini"))
    assert (tiny.data.crop_height, tiny.data.crop_width) == (64, 128) and tiny.train.deterministic


def test_cli_overrides_and_bad_keys(tmp_path, capsys):
    from flow2stereo_tf.cli import main
    from flow2stereo_tf.cli.train import resolve_config

    ini = os.path.join(REPO, "configs", "synthetic_tiny.ini")
    cfg = resolve_config(ini, None, ["train.seed=3", "train.steps=9", "data.root=/x"], steps=4)
    assert (cfg.train.seed, cfg.train.steps, cfg.data.root) == (3, 4, "/x")
    assert main(["train", "--config", ini, "--out", str(tmp_path), "--set", "train.nope=1"]) == 2
    assert "unknown key 'nope' in [train]" in capsys.readouterr().err
    assert main(["train", "--config", ini, "--out", str(tmp_path), "--set", "train.steps"]) == 2
    assert "SECTION.KEY=VALUE" in capsys.readouterr().err
    assert main(["train", "--config", ini, "--set", "train.steps=abc"]) == 2
    assert "not a valid int" in capsys.readouterr().err
    assert main(["train", "--out", str(tmp_path / "nothing")]) == 2
    assert "--config" in capsys.readouterr().err
    with pytest.raises(ConfigError):
        resolve_config(ini, None, [], steps=-1)
    assert not os.listdir(tmp_path)  # no run folder for a rejected command line


def _shorter_recipe_argv():
    """The ``flow2stereo train`` command of docs/training.md's "Shorter recipes" section."""
    with open(os.path.join(REPO, "docs", "training.md"), encoding="utf-8") as f:
        section = f.read().split("## Shorter recipes", 1)[1].split("\n## ", 1)[0]
    block = section.split("```bash\n", 1)[1].split("```", 1)[0]
    import shlex
    argv = shlex.split(block.replace("\\\n", " "))
    assert argv[:2] == ["flow2stereo", "train"], argv
    return argv[1:]


def test_the_shorter_recipe_of_the_docs_passes_the_config_check_with_its_phases_inside_the_run():
    from flow2stereo_tf.cli import build_parser
    from flow2stereo_tf.cli.train import resolve_config

    args = build_parser().parse_args(_shorter_recipe_argv())
    args.config = os.path.join(REPO, args.config)
    tc = resolve_config(args.config, args.out, args.overrides, args.steps).train
    # The paper's teacher in its proportions: masks, then L_q / L_t, both inside the run, and
    # the rate halved within it.
    assert 0 < tc.no_occlusion_steps < tc.geometric_start_step < tc.steps, tc
    assert tc.decay_steps < tc.steps

    # Without the phase overrides the same run is refused, naming the three keys ...
    plain = [o for o in args.overrides if o.startswith("data.")]
    with pytest.raises(ConfigError) as e:
        resolve_config(args.config, args.out, plain, args.steps)
    line = str(e.value)
    assert "\n" not in line
    for key in ("no_occlusion_steps = 100000", "geometric_start_step = 200000", "decay_steps = 50000"):
        assert f"train.{key}" in line, line
    # ... and the --set it suggests makes it run.
    fix = [w for w in line.split() if w.startswith("train.") and "=" in w]
    assert len(fix) == 3, line
    fixed = resolve_config(args.config, args.out, plain + fix, args.steps).train
    assert 0 < fixed.no_occlusion_steps < fixed.geometric_start_step < fixed.steps


@pytest.mark.parametrize("config, steps, lost", [
    ("stage1_lp_lq_lt.ini", 150000, ["geometric_start_step"]),  # masks on at 100k, L_q / L_t never
    ("stage1_lp.ini", 150000, []),                # no L_q / L_t: their start is no phase
    ("stage1_lp.ini", 50000, ["no_occlusion_steps"]),  # 50000 = a decay at the last step: kept
    ("stage2_v3.ini", 20000, ["decay_steps"]),
    ("synthetic_tiny.ini", 20, []),               # its own rate never decays within its 200 steps
])
def test_a_run_ending_before_a_phase_of_its_recipe_is_refused(config, steps, lost):
    from flow2stereo_tf.cli.train import resolve_config
    path = os.path.join(REPO, "configs", config)
    if not lost:
        resolve_config(path, None, [], steps)
        return
    with pytest.raises(ConfigError) as e:
        resolve_config(path, None, [], steps)
    named = [k for k in ("no_occlusion_steps", "geometric_start_step", "decay_steps")
             if f"train.{k} = " in str(e.value)]
    assert named == lost, str(e.value)


def test_the_cpu_recipes_pass_the_phase_check():
    from flow2stereo_tf.cli.train import check_phases
    from flow2stereo_tf.training import recipes
    for name, scale in recipes.SCALES.items():
        for cfg in (recipes.teacher_config(scale, "/world"),
                    recipes.student_config(scale, "/world", "/teacher", "/targets")):
            check_phases(cfg, cfg, name)
