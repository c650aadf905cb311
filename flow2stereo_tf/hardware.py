"""What this machine is, and the compute settings that are fastest on it (``auto`` in the config).

``[train] precision = auto`` and ``[train] jit_compile = auto`` (the defaults) resolve here, once
per run, from the kind of machine (:func:`machine_kind`: GPU, AMX, AVX-512 without AMX, AVX2)
and the purpose (training or inference).  The rule is the table :data:`AUTO`, one row per kind
and purpose, each with the reason and the docs/runs record behind it; :func:`explain` prints
the row (``flow2stereo predict --verbose``, the training log).  In short: training is float32
with XLA off everywhere; inference is mixed_bfloat16 on AMX CPUs only (bf16 is emulated, and
slower than float32, elsewhere), float32 with XLA off elsewhere (on AVX2 the forward is 1.07x
faster with XLA, which its compile time does not pay back for a few hundred frames).

``[loss] census_kernel = auto`` resolves here too (:func:`resolve_census_kernel`, the table's
training row): the XLA-fused census distance on the CPU kinds, where L_p's census chain is
memory-bound TensorFlow passes over [12, H, W, 49] tensors; TensorFlow ops on a GPU (not
measured there) and on CPUs without AVX2.

Dilated convs (the context network) run natively where this TF build can differentiate them
(oneDNN, cuDNN: :func:`native_dilation_supported`), else as SpaceToBatch + Conv2D.

Where ``auto`` applies: training (``[train] precision`` / ``jit_compile``), ``flow2stereo predict``
(``--precision auto``, the default) and ``load_model(path, precision="auto")``.  ``flow2stereo
export`` bakes float32 into a SavedModel unless told otherwise (``--precision``), since the
server may be another machine; its ``assets/serving.json`` lists the recommended precision per
kind of server.

XLA compiles for longer than short runs and tests ever win back.

Training stays float32 under ``auto`` on every machine: trained from random weights with the same
recipe, a mixed_bfloat16 teacher stayed at the zero-flow solution where a float32 one learned
(docs/runs/bf16_training_ab.json).  Continued from a float32 warm teacher, a mixed_bfloat16 L_p
branch did learn (docs/runs/stage1_constraints.json), so bf16 training is available by setting
``precision = mixed_bfloat16``, best from a warm checkpoint.

Nothing here reads global flags; :func:`cpu_flags` reads ``/proc/cpuinfo`` (empty elsewhere).
"""
from __future__ import annotations

import dataclasses
import functools
import platform
from typing import Dict, FrozenSet, Tuple

PRECISIONS = ("float32", "mixed_bfloat16", "mixed_float16")
FLAGS_OF_INTEREST = ("amx_bf16", "amx_tile", "amx_int8", "avx512f", "avx512_bf16",
                     "avx512_vnni", "avx2", "fma")


@functools.lru_cache(maxsize=1)
def cpu_flags() -> FrozenSet[str]:
    """The CPU feature flags of this machine (Linux ``/proc/cpuinfo``; empty if unreadable)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def has_amx() -> bool:
    return "amx_bf16" in cpu_flags()


def has_native_bf16() -> bool:
    """Whether bf16 arithmetic runs in hardware here (AMX or AVX512_BF16); elsewhere oneDNN
    emulates it, slower than float32."""
    return bool({"amx_bf16", "avx512_bf16"} & cpu_flags())


def has_gpu() -> bool:
    import tensorflow as tf  # only when a setting is "auto"
    return bool(tf.config.list_physical_devices("GPU"))


@functools.lru_cache(maxsize=1)
def native_dilation_supported() -> bool:
    """Whether a dilated conv and its gradients run natively here (one tiny probe, cached).

    TF's oneDNN CPU kernels (x86 Linux, the default) and cuDNN do; TF's plain CPU kernels
    (``TF_ENABLE_ONEDNN_OPTS=0``, most non-x86 builds) refuse the backward pass with
    "Current CPU implementations do not yet support dilation rates larger than 1".
    """
    import tensorflow as tf
    # The first call often comes from a layer being traced into a tf.function: init_scope
    # runs the probe eagerly, so it really executes (a graph would defer the error) and
    # its conv does not land in the caller's graph.  init_scope also pauses gradient
    # tapes, so the backward kernels are called directly.
    with tf.init_scope():
        x = tf.zeros([1, 5, 5, 1])
        kernel = tf.zeros([3, 3, 1, 1])
        dilations = [1, 2, 2, 1]
        try:
            y = tf.nn.conv2d(x, kernel, strides=1, padding="SAME", dilations=2)
            tf.raw_ops.Conv2DBackpropInput(input_sizes=tf.shape(x), filter=kernel,
                                           out_backprop=y, strides=[1, 1, 1, 1],
                                           padding="SAME", dilations=dilations)
            tf.raw_ops.Conv2DBackpropFilter(input=x, filter_sizes=tf.shape(kernel),
                                            out_backprop=y, strides=[1, 1, 1, 1],
                                            padding="SAME", dilations=dilations)
            return True
        except (tf.errors.InvalidArgumentError, tf.errors.UnimplementedError):
            return False


def describe() -> str:
    """One line naming the CPU and the flags that decide the settings, for logs and benchmarks."""
    flags = [f for f in FLAGS_OF_INTEREST if f in cpu_flags()]
    return f"{cpu_name()} [{' '.join(flags) or 'no AVX-512/AMX flags'}]"


PURPOSES = ("training", "inference")
KINDS = ("gpu", "amx", "avx512", "avx2", "other")


@dataclasses.dataclass(frozen=True)
class AutoChoice:
    """What ``auto`` resolves to on one kind of machine for one purpose, and the measurement."""
    precision: str
    jit_compile: bool
    why: str
    record: str  # docs/runs/... that backs it, or "" where nothing was measured
    # [loss] census_kernel for training (ops.census_fused); the inference rows keep "tf".
    census_kernel: str = "tf"
    census_why: str = ""


# The measured table behind ``auto`` (module docstring; each row names its record).
AUTO: Dict[Tuple[str, str], AutoChoice] = {
    ("amx", "training"): AutoChoice(
        "float32", False, "a mixed_bfloat16 teacher trained from random weights stayed at zero "
        "flow where float32 learned; XLA was slower for the fp32 step", "bf16_training_ab.json",
        "xla", "L_p was 15-17 % of this kind's step (step_breakdown_stage1.json), its census "
        "chain memory-bound passes over [12, H, W, 49] tensors as on AVX2, which XLA fuses; "
        "tools/step_breakdown.py's census_tf rows measure it"),
    ("amx", "inference"): AutoChoice(
        "mixed_bfloat16", False, "AMX runs bf16 natively (the stage-1 step is 1.5-1.9x faster in "
        "bf16); the forward's speed-up and EPE change were measured before records were kept",
        "bench_idle_stage1_bf16.json"),
    ("avx512", "training"): AutoChoice(
        "float32", False, "no AMX: bf16 does not pay for training; not measured on this kind", "",
        "xla", "not measured on this kind: the same memory-bound census passes as on AVX2 and AMX"),
    ("avx512", "inference"): AutoChoice(
        "float32", False, "no AMX: bf16 was slower than float32; not re-measured on this kind", ""),
    ("avx2", "training"): AutoChoice(
        "float32", False, "bf16 is emulated (0.10-0.13x of the fp32 step)",
        "bench_amd_epyc_avx2.json",
        "xla", "L_p under the masks was 16-25 % of the step (the AVX2 step breakdown), most of it "
        "memory-bound census passes over [12, H, W, 49] tensors, which XLA fuses into one pass "
        "each way; tools/step_breakdown.py's census_tf rows measure it"),
    ("avx2", "inference"): AutoChoice(
        "float32", False, "bf16 is emulated (forward 0.94x); XLA is 1.07x faster per frame but "
        "compiles for longer than a few hundred frames save", "bench_amd_epyc_avx2.json"),
    ("gpu", "training"): AutoChoice("float32", False, "not measured on a GPU; set "
                                    "mixed_float16 by hand", ""),
    ("gpu", "inference"): AutoChoice("float32", False, "not measured on a GPU", ""),
    ("other", "training"): AutoChoice("float32", False, "no AVX2: nothing measured", ""),
    ("other", "inference"): AutoChoice("float32", False, "no AVX2: nothing measured", ""),
}


def machine_kind(gpu: bool = None) -> str:
    """One of KINDS: a GPU, else the CPU's widest measured instruction set."""
    gpu = has_gpu() if gpu is None else gpu
    flags = cpu_flags()
    if gpu:
        return "gpu"
    if "amx_bf16" in flags:
        return "amx"
    if "avx512f" in flags:
        return "avx512"
    return "avx2" if "avx2" in flags else "other"


def auto_choice(purpose: str = "training", gpu: bool = None) -> AutoChoice:
    """The row of :data:`AUTO` for this machine."""
    if purpose not in PURPOSES:
        raise ValueError(f"purpose must be one of {PURPOSES}, got {purpose!r}")
    return AUTO[(machine_kind(gpu), purpose)]


def explain(purpose: str = "training", gpu: bool = None) -> str:
    """One line: what ``auto`` picks here for ``purpose`` and why (with its record)."""
    kind = machine_kind(gpu)
    c = AUTO[(kind, purpose)]
    source = f"docs/runs/{c.record}" if c.record else "no record"
    census = (f"; census kernel {c.census_kernel}" + (f" - {c.census_why}" if c.census_why else "")
              if purpose == "training" else "")
    return (f"auto for {purpose} on this {kind} machine ({describe()}): precision {c.precision}, "
            f"XLA {'on' if c.jit_compile else 'off'} - {c.why} ({source}){census}")


def resolve_census_kernel(kernel: str, gpu: bool = None) -> str:
    """``[loss] census_kernel``: ``auto`` -> the table's training row for this machine."""
    return auto_choice("training", gpu).census_kernel if kernel == "auto" else kernel


def resolve_precision(precision: str, gpu: bool = None, purpose: str = "training") -> str:
    """``auto`` -> the fastest policy measured to give the same results here (module table)."""
    if purpose not in PURPOSES:
        raise ValueError(f"purpose must be one of {PURPOSES}, got {purpose!r}")
    if precision != "auto":
        return precision
    return auto_choice(purpose, gpu).precision


XLA_MIN_STEPS = 1000  # below this, XLA's extra compile time is not won back


def resolve_jit(jit_compile, precision: str, gpu: bool = None, steps: int = XLA_MIN_STEPS) -> bool:
    """``auto`` -> XLA only where it measured faster for training: nowhere at present (table
    above); ``steps`` is kept for the rule's compile-time threshold (XLA_MIN_STEPS)."""
    if isinstance(jit_compile, bool):
        return jit_compile
    text = str(jit_compile).strip().lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    # The table's training row (off everywhere at present: measured slower on AMX, not
    # measured elsewhere); a short run never wins back XLA's compile time.
    return auto_choice("training", gpu).jit_compile and steps >= XLA_MIN_STEPS


def resolve(precision: str, jit_compile, steps: int = XLA_MIN_STEPS,
            purpose: str = "training") -> Tuple[str, bool]:
    """(precision, jit_compile) with every ``auto`` replaced by this machine's choice."""
    p = resolve_precision(precision, purpose=purpose)
    return p, resolve_jit(jit_compile, p, steps=steps)
