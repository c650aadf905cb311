"""The port's forward against the authors' original DDFlow TF1 graph, timed in the same process.

    python -m tools.compare_ddflow --ddflow PATH [--size 384x1280] [--rounds 3] [--calls 5]
                                   [--checkpoint PREFIX] [--ddflow-commit HASH] [--json OUT]

PATH is a checkout of the authors' repository (ppliuboy/DDFlow), kept outside this project;
nothing of it is copied here.  Its ``network.pyramid_processing`` is built as its
``DDFlowModel.test`` builds it (``train=False, trainable=False``) in a ``tf.Graph`` (graph
mode, as ``tf.compat.v1.disable_eager_execution`` would give it, without turning eager off
for the port) and run by a ``tf.compat.v1.Session`` fed numpy arrays.  TensorFlow 2 has no
``tf.contrib``, so its modules are imported under shims, all in :func:`import_ddflow`:

* ``import tensorflow as tf`` inside them binds ``tf.compat.v1``;
* ``tensorflow.contrib.slim``: ``arg_scope`` and ``conv2d`` as TF-slim 1.x builds them:
  ``<scope>/weights`` (Glorot uniform) and ``<scope>/biases`` (zeros), non-resource
  variables as TF1's, then ``tf.nn.convolution`` (SpaceToBatch + Conv2D for ``rate > 1``, as
  slim's layer calls it), ``bias_add`` and the activation: the same ops and variables;
* ``matplotlib.pyplot``: an empty module (``utils.py`` imports it for plotting only).

Weights: the graph's own initialisers (``--seed``), saved to a temporary checkpoint that the
port reads with ``networks.tf1_checkpoint.load_tf1_checkpoint``; or ``--checkpoint`` for
both.  Both then compute the same thing: the full-resolution flows of one random pair are
compared with the parity bar of tests/test_tf1_parity.py (3x the original's run-to-run spread
of ``full_res``, floor 1e-5 px).  Then ``--rounds`` rounds, alternating which goes first, each
timing ``--calls`` forwards of each after one warm-up call (median).  The record (--json, written
after every round) says how the original was run.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import types

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402

from flow2stereo_tf.demo.records import write_record  # noqa: E402
from flow2stereo_tf.networks.tf1_checkpoint import load_tf1_checkpoint  # noqa: E402
from tools.lab.bench.timing import median_ms  # noqa: E402
from tools.lab.options import sizes_arg  # noqa: E402

tf1 = tf.compat.v1
# in import order: each imports only the ones before it (and the shimmed tensorflow)
DDFLOW_MODULES = ("warp", "utils", "data_augmentation", "network")
SPREAD = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                      "tests", "data", "tf1_golden", "numerical_spread.json")


def slim_shim() -> types.ModuleType:
    """The part of ``tf.contrib.slim`` DDFlow's network.py uses (module docstring)."""
    slim = types.ModuleType("slim")
    defaults = {}

    @contextlib.contextmanager
    def arg_scope(ops, **kwargs):
        saved = dict(defaults)
        defaults.update(kwargs)
        try:
            yield
        finally:
            defaults.clear()
            defaults.update(saved)

    def conv2d(inputs, num_outputs, kernel_size=None, stride=1, padding="SAME", rate=1,
               activation_fn=tf.nn.relu, scope=None, trainable=True, **kwargs):
        opts = {"kernel_size": kernel_size, "stride": stride, "padding": padding, "rate": rate,
                "activation_fn": activation_fn, "trainable": trainable}
        given = {"stride": stride != 1, "padding": padding != "SAME", "rate": rate != 1,
                 "activation_fn": activation_fn is not tf.nn.relu, "trainable": trainable is not True,
                 "kernel_size": kernel_size is not None}
        opts.update({k: v for k, v in defaults.items() if not given.get(k)})
        k = opts["kernel_size"]
        with tf1.variable_scope(scope):
            weights = tf1.get_variable("weights", [k, k, inputs.shape[-1], num_outputs],
                                       initializer=tf1.glorot_uniform_initializer(),
                                       trainable=opts["trainable"], use_resource=False)
            biases = tf1.get_variable("biases", [num_outputs], initializer=tf1.zeros_initializer(),
                                      trainable=opts["trainable"], use_resource=False)
            y = tf.nn.convolution(inputs, weights, strides=opts["stride"], padding=opts["padding"],
                                  dilations=opts["rate"])
            y = tf.nn.bias_add(y, biases)
            return opts["activation_fn"](y) if opts["activation_fn"] else y

    slim.arg_scope, slim.conv2d = arg_scope, conv2d
    return slim


def import_ddflow(path: str) -> types.ModuleType:
    """DDFlow's ``network`` module, imported from ``path`` under the shims; sys.modules is
    restored afterwards."""
    if not os.path.isfile(os.path.join(path, "network.py")):
        raise SystemExit(f"--ddflow {path}: no network.py there (a checkout of ppliuboy/DDFlow?)")
    contrib = types.ModuleType("tensorflow.contrib")
    contrib.slim = slim_shim()
    shims = {"tensorflow": tf1, "tensorflow.contrib": contrib, "tensorflow.contrib.slim": contrib.slim,
             "matplotlib": types.ModuleType("matplotlib"),
             "matplotlib.pyplot": types.ModuleType("matplotlib.pyplot")}
    saved = {name: sys.modules.get(name) for name in (*shims, *DDFLOW_MODULES)}
    sys.modules.update(shims)
    try:
        # each file loaded by path (nothing added to the import path), registered under its own
        # name so that the next one's ``from warp import tf_warp`` finds it
        for name in DDFLOW_MODULES:
            spec = importlib.util.spec_from_file_location(name, os.path.join(path, f"{name}.py"))
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module
            spec.loader.exec_module(module)
        return sys.modules["network"]
    finally:
        for name, module in saved.items():
            if module is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = module


def original_graph(network, size, seed: int, checkpoint: str, folder: str):
    """(session, run(a, b) -> full_res, checkpoint prefix the port should load)."""
    graph = tf.Graph()
    with graph.as_default():
        tf1.set_random_seed(seed)
        img1 = tf1.placeholder(tf.float32, [1, *size, 3])
        img2 = tf1.placeholder(tf.float32, [1, *size, 3])
        flow = network.pyramid_processing(img1, img2, train=False, trainable=False,
                                          regularizer=None, is_scale=True)["full_res"]
        saver = tf1.train.Saver(tf1.global_variables())
        sess = tf1.Session(graph=graph)
        if checkpoint:
            saver.restore(sess, checkpoint)
        else:
            sess.run(tf1.global_variables_initializer())
            checkpoint = saver.save(sess, os.path.join(folder, "model"))
    return sess, (lambda a, b: sess.run(flow, {img1: a, img2: b})), checkpoint


def parity_bar() -> dict:
    """3x the original's largest run-to-run spread of DDFlow ``full_res``, floor 1e-5 px."""
    with open(SPREAD, encoding="utf-8") as f:
        spread = json.load(f)
    stats = {"max_abs": 0.0, "p999_abs": 0.0, "median_abs": 0.0}
    for variant in spread.values():
        for name, s in variant["files"].items():
            if name.startswith("ddflow_1") and name.endswith("_full_res.npy") and "/flow_" in name:
                stats = {k: max(v, s[k]) for k, v in stats.items()}
    return {k: max(3 * v, 1e-5) for k, v in stats.items()}


def parity(ours, theirs) -> dict:
    diff = np.abs(ours - theirs).ravel()
    got = {"max_abs": float(diff.max()), "p999_abs": float(np.percentile(diff, 99.9)),
           "median_abs": float(np.median(diff))}
    bar = parity_bar()
    return {"diff": got, "bar": bar, "within": all(got[k] <= bar[k] for k in bar),
            "flow_abs_max": float(np.abs(theirs).max())}


def git_commit(path: str) -> str:
    res = subprocess.run(["git", "-C", path, "rev-parse", "HEAD"], capture_output=True, text=True)
    return res.stdout.strip() if res.returncode == 0 else "not recorded"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ddflow", required=True, help="a checkout of ppliuboy/DDFlow (outside this project)")
    p.add_argument("--size", type=sizes_arg("--size", single=True), default=(384, 1280))
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--calls", type=int, default=5, help="timed forwards of each per round (median)")
    p.add_argument("--checkpoint", default="", help="a DDFlow TF1 checkpoint prefix for both (default: "
                   "the original graph's random initialisation)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ddflow-commit", default="", help="the checkout's commit, where it has no .git")
    p.add_argument("--json", default="", metavar="OUT")
    args = p.parse_args(argv)
    if args.rounds < 1 or args.calls < 1:
        p.error("--rounds and --calls must be at least 1")
    path = os.path.abspath(args.ddflow)
    network = import_ddflow(path)
    rng = np.random.default_rng(args.seed)
    a, b = (rng.random((1, *args.size, 3), dtype=np.float32) for _ in range(2))
    with tempfile.TemporaryDirectory() as folder:
        sess, original, prefix = original_graph(network, args.size, args.seed, args.checkpoint, folder)
        model = load_tf1_checkpoint(prefix)
    ta, tb = tf.constant(a), tf.constant(b)
    port = tf.function(lambda: model([ta, tb])["full_res"])
    record = {"what": f"forward {args.size[0]}x{args.size[1]} b1: the port (PWCFlow, float32, "
                      "correlation auto) / the authors' DDFlow TF1 graph, same weights, same process",
              "original": {"repository": "ppliuboy/DDFlow", "path": path,
                           "commit": args.ddflow_commit or git_commit(path),
                           "how": "network.pyramid_processing(train=False, trainable=False) as DDFlowModel.test "
                                  "builds it, in a tf.Graph (graph mode) run by tf.compat.v1.Session with the "
                                  "default ConfigProto (all cores), numpy inputs fed; imported with shims: "
                                  "tensorflow -> tf.compat.v1, tensorflow.contrib.slim -> arg_scope + conv2d "
                                  "(get_variable weights/biases, non-resource, Glorot uniform / zeros; "
                                  "tf.nn.convolution, bias_add, activation), matplotlib.pyplot -> empty",
                           "weights": args.checkpoint or f"random initialisation (graph seed {args.seed}), "
                                      "imported into the port by load_tf1_checkpoint",
                           "onednn": os.environ.get("TF_ENABLE_ONEDNN_OPTS", "default (on)")},
              "parity": parity(port().numpy(), original(a, b)), "rounds": []}
    print(f"parity of full_res: {record['parity']}", flush=True)
    for r in range(args.rounds):
        pair = [("original", lambda: original(a, b)), ("port", port)]
        order = pair if r % 2 == 0 else pair[::-1]  # alternate which goes first
        times = {name: median_ms(fn, args.calls, warmup=1) for name, fn in order}
        times["ratio"] = times["port"] / times["original"]
        record["rounds"].append(times)
        ratios = [x["ratio"] for x in record["rounds"]]
        record["ratio_median"], record["ratio_range"] = statistics.median(ratios), [min(ratios), max(ratios)]
        print(f"round {r + 1}: original {times['original']:.0f} ms, port {times['port']:.0f} ms, "
              f"port/original {times['ratio']:.2f}", flush=True)
        if args.json:
            write_record(args.json, record, argv)
    sess.close()
    print(f"port / original: {record['ratio_median']:.2f}x (rounds {record['ratio_range'][0]:.2f}-"
          f"{record['ratio_range'][1]:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
