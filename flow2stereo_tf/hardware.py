"""What kind of machine this is, and what ``auto`` picks on it.

``auto`` is the default of ``[train] precision`` / ``jit_compile`` and ``[loss] census_kernel``
(training), and of ``flow2stereo predict --precision`` / ``load_model(path, precision="auto")``
(inference).  It takes the row of :data:`AUTO` for the purpose and the kind of machine
(:func:`machine_kind`: a GPU, else :func:`cpu_kind`); each row says why, with its docs/runs
record, and :func:`explain` prints it (``predict --verbose``, the run folder's compute.json).

Where bf16 arithmetic is native (AMX, AVX512_BF16: :func:`has_native_bf16`) a row picks
mixed_bfloat16 where its records show it learns as well and runs >= 1.2x faster: so far inference
(bf16 inference's change of the flows and EPEs, docs/runs/bf16_inference_goldens.json, and the
bench records of predict and the forward); training stays float32 until the A/B of mixed_bfloat16
and float32 teachers from random weights, with the float32 flow path of ``networks.precision``
(docs/runs/bf16_training_ab.json), resolves the rule's 5 %.  Everywhere else it is float32: bf16 is emulated and
slower (docs/runs/bench_amd_epyc_avx2.json), and a GPU has no record yet.  XLA is off on every row.
``flow2stereo export`` bakes float32 unless told otherwise (``--precision auto``: this machine's
inference row); its ``assets/serving.json`` says what it baked and why (``precision_choice``) and
carries the inference rows of every kind.
``census_kernel`` is a training choice only: inference computes no loss.

Dilated convs run natively where this TF build can differentiate them
(:func:`native_dilation_supported`), else as SpaceToBatch + Conv2D.  Nothing here reads global
flags; :func:`cpu_flags` reads ``/proc/cpuinfo`` (empty elsewhere).
"""
from __future__ import annotations

import dataclasses
import functools
import platform
from typing import Dict, FrozenSet, Iterable, Optional, Tuple

__all__ = ["PRECISIONS", "cpu_flags", "cpu_name", "has_native_bf16", "has_gpu",
           "native_dilation_supported", "describe", "cpu_kind", "machine_kind", "AutoChoice",
           "auto_choice", "in_words", "explain", "resolve_census_kernel", "resolve_precision",
           "resolve"]

PRECISIONS = ("float32", "mixed_bfloat16", "mixed_float16")
FLAGS_OF_INTEREST = ("amx_bf16", "amx_tile", "amx_int8", "avx512f", "avx512_bf16",
                     "avx512_vnni", "avx2", "fma")
PURPOSES = ("training", "inference")
KINDS = ("gpu", "amx", "avx512_bf16", "avx512", "avx2", "other")


def _cpuinfo(field: str) -> Optional[str]:
    """The first ``field`` of Linux ``/proc/cpuinfo``; None if there is none or it is unreadable."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith(field):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


@functools.lru_cache(maxsize=1)
def cpu_flags() -> FrozenSet[str]:
    """The CPU feature flags of this machine (empty where ``/proc/cpuinfo`` has none)."""
    return frozenset((_cpuinfo("flags") or "").split())


def cpu_name() -> str:
    return _cpuinfo("model name") or platform.processor() or platform.machine()


def has_native_bf16() -> bool:
    """Whether bf16 arithmetic runs in hardware here (AMX or AVX512_BF16); elsewhere oneDNN
    emulates it, slower than float32."""
    return bool({"amx_bf16", "avx512_bf16"} & cpu_flags())


def has_gpu() -> bool:
    import tensorflow as tf  # only when a setting is "auto"
    return bool(tf.config.list_physical_devices("GPU"))


@functools.lru_cache(maxsize=None)
def native_dilation_supported(dtype: str = "float32") -> bool:
    """Whether a dilated conv and its gradients run natively here in ``dtype`` (one tiny probe
    per dtype, cached).

    TF's oneDNN CPU kernels (x86 Linux, the default) and cuDNN do; TF's plain CPU kernels
    (``TF_ENABLE_ONEDNN_OPTS=0``, most non-x86 builds) refuse the backward pass with
    "Current CPU implementations do not yet support dilation rates larger than 1".  The
    answer differs by dtype: oneDNN runs float16 only on CPUs with AVX512-FP16 and hands it
    to the plain kernels elsewhere (an AMD Zen 5 with AVX-512 included).
    """
    import tensorflow as tf
    # The first call often comes from a layer being traced into a tf.function: init_scope
    # runs the probe eagerly, so it really executes (a graph would defer the error) and
    # its conv does not land in the caller's graph.  init_scope also pauses gradient
    # tapes, so the backward kernels are called directly.
    with tf.init_scope():
        x = tf.zeros([1, 5, 5, 1], dtype)
        kernel = tf.zeros([3, 3, 1, 1], dtype)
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
        except (tf.errors.InvalidArgumentError, tf.errors.UnimplementedError, tf.errors.NotFoundError):
            return False


def describe() -> str:
    """One line naming the CPU and the flags that decide the settings, for logs and benchmarks."""
    flags = [f for f in FLAGS_OF_INTEREST if f in cpu_flags()]
    return f"{cpu_name()} [{' '.join(flags) or 'no AVX-512/AMX flags'}]"


def cpu_kind(flags: Iterable[str]) -> str:
    """The kind of a CPU with these feature flags: "amx", "avx512_bf16" (AVX-512 with native
    bf16 dot products, without AMX: AMD Zen 4 and 5, Intel Cooper Lake), "avx512" (neither),
    "avx2" or "other" (its widest instruction set that a row of :data:`AUTO` is about)."""
    flags = set(flags)
    if "amx_bf16" in flags:
        return "amx"
    if "avx512_bf16" in flags:
        return "avx512_bf16"
    if "avx512f" in flags:
        return "avx512"
    return "avx2" if "avx2" in flags else "other"


def machine_kind(gpu: Optional[bool] = None) -> str:
    """One of KINDS: "gpu" where TensorFlow sees one (or ``gpu`` says so), else :func:`cpu_kind`."""
    return "gpu" if (has_gpu() if gpu is None else gpu) else cpu_kind(cpu_flags())


@dataclasses.dataclass(frozen=True)
class AutoChoice:
    """What ``auto`` resolves to on one kind of machine for one purpose, and why."""
    why: str
    records: Tuple[str, ...] = ()  # the docs/runs records behind it; () where nothing was measured
    census_kernel: Optional[str] = None  # [loss] census_kernel; None: no loss (inference)
    census_why: str = ""
    precision: str = "float32"
    jit_compile: bool = False   # every row at present


# The table behind ``auto`` (module docstring): (kind, purpose) -> row.
# Where bf16 is native (AMX, AVX512_BF16) it is chosen when a record shows it learns as well and
# another that it runs >= 1.2x faster: so far for inference only (training: _BF16_NOT_SETTLED).  Learning: teachers from random weights trained in float32
# and mixed_bfloat16 (bf16_training_ab.json, measured on AVX512_BF16: the same bf16 arithmetic as
# AMX's).  Inference: the forward's or the step's speed-up (the bench records) and what bf16
# changes in the flows of the TF1 goldens' checkpoint (bf16_inference_goldens.json) and in the
# EPEs of trained teachers on the synthetic world (bf16_training_ab.json's bf16_inference).
# Training stays float32 until an A/B resolves the rule's 5 %: the seeds spread far wider.
_BF16_NOT_SETTLED = ("mixed_bfloat16 teachers and students now learn from random weights (3 seeds: means "
                     "3-5 % below float32 in flow EPE-noc, 11 % in stereo D1-all), but their seeds spread "
                     "by 0.6-0.7 px, ten times the 5 % the rule asks to resolve, so float32 until a longer "
                     "A/B settles it")
_BF16_INFERENCE_ERROR = ("bf16 inference changed trained teachers' flow EPE-noc and stereo D1-all "
                         "by under 1 %, and the goldens' flows by 0.01-0.02 px on average")
AUTO: Dict[Tuple[str, str], AutoChoice] = {
    ("amx", "training"): AutoChoice(
        f"{_BF16_NOT_SETTLED}; --precision mixed_bfloat16 trains 1.54-1.87x faster here "
        "(64x192 to 320x896); XLA was slower for the fp32 step",
        ("bf16_training_ab.json", "bench_idle_stage1_bf16.json"),
        "xla", "L_p was 15-17 % of this kind's step (step_breakdown_stage1.json), its census "
        "chain memory-bound passes over [12, H, W, 49] tensors as on AVX2, which XLA fuses; "
        "tools/experiments/step_breakdown.py's census_tf rows measure it"),
    ("amx", "inference"): AutoChoice(
        "the mixed_bfloat16 stage-1 step (forward and backward) was 1.54-1.87x faster than "
        "float32 here (the forward alone is not in a record of this kind; on AVX512_BF16 it was "
        f"1.77x); {_BF16_INFERENCE_ERROR}",
        ("bench_idle_stage1_bf16.json", "bf16_inference_goldens.json", "bf16_training_ab.json"),
        precision="mixed_bfloat16"),
    ("avx512_bf16", "training"): AutoChoice(
        f"{_BF16_NOT_SETTLED}; --precision mixed_bfloat16 trains 1.24x (64x192), 1.47x (128x384) "
        "and 1.88x (320x896) faster here", ("bf16_training_ab.json", "bench_amd_epyc_zen5_avx512bf16.json"),
        "xla", "not measured on this kind: the same memory-bound census passes as on AVX2 and AMX"),
    ("avx512_bf16", "inference"): AutoChoice(
        "a mixed_bfloat16 predict frame (flow + disparity, files included) was 1.41x (375x1242) and "
        f"1.58x (720x1280) faster than float32, the forward at 384x1280 1.77x; {_BF16_INFERENCE_ERROR}",
        ("bench_predict_zen5.json", "bench_amd_epyc_zen5_avx512bf16.json", "bf16_inference_goldens.json",
         "bf16_training_ab.json"), precision="mixed_bfloat16"),
    ("avx512", "training"): AutoChoice(
        "no native bf16 (AMX or AVX512_BF16): oneDNN emulates it, 0.10-0.13x of the fp32 step on "
        "AVX2 (this kind not measured)", ("bench_amd_epyc_avx2.json",),
        "xla", "not measured on this kind: the same memory-bound census passes as on AVX2 and AMX"),
    ("avx512", "inference"): AutoChoice(
        "no native bf16 (AMX or AVX512_BF16): oneDNN emulates it, forward 0.94x on AVX2 (this "
        "kind not measured)", ("bench_amd_epyc_avx2.json",)),
    ("avx2", "training"): AutoChoice(
        "bf16 is emulated (0.10-0.13x of the fp32 step)", ("bench_amd_epyc_avx2.json",),
        "xla", "L_p under the masks was 16-25 % of the step (step_breakdown_amd_epyc_avx2.json), "
        "most of it memory-bound census passes over [12, H, W, 49] tensors, which XLA fuses into "
        "one pass each way; tools/experiments/step_breakdown.py's census_tf rows measure it"),
    ("avx2", "inference"): AutoChoice(
        "bf16 is emulated (forward 0.94x); XLA is 1.07x faster per frame but compiles for longer "
        "than a few hundred frames save", ("bench_amd_epyc_avx2.json",)),
    ("gpu", "training"): AutoChoice("not measured on a GPU; set mixed_float16 by hand",
                                    census_kernel="tf"),
    ("gpu", "inference"): AutoChoice("not measured on a GPU"),
    ("other", "training"): AutoChoice("no AVX2: nothing measured", census_kernel="tf"),
    ("other", "inference"): AutoChoice("no AVX2: nothing measured"),
}


def auto_choice(purpose: str = "training", gpu: Optional[bool] = None) -> AutoChoice:
    """The row of :data:`AUTO` for this machine and ``purpose``."""
    if purpose not in PURPOSES:
        raise ValueError(f"purpose must be one of {PURPOSES}, got {purpose!r}")
    return AUTO[(machine_kind(gpu), purpose)]


def in_words(choice: AutoChoice) -> str:
    """A row as "precision P, XLA off - why (its record)"."""
    source = ", ".join(f"docs/runs/{r}" for r in choice.records) or "no record"
    return (f"precision {choice.precision}, XLA {'on' if choice.jit_compile else 'off'} - "
            f"{choice.why} ({source})")


def explain(purpose: str = "training", gpu: Optional[bool] = None) -> str:
    """One line: what ``auto`` picks here for ``purpose`` and why (with its record)."""
    kind = machine_kind(gpu)
    c = auto_choice(purpose, kind == "gpu")
    census = "" if c.census_kernel is None else (
        f"; census kernel {c.census_kernel}" + (f" - {c.census_why}" if c.census_why else ""))
    return f"auto for {purpose} on this {kind} machine ({describe()}): {in_words(c)}{census}"


def resolve_census_kernel(kernel: str, gpu: Optional[bool] = None) -> str:
    """``[loss] census_kernel``: ``auto`` -> the table's training row for this machine."""
    return auto_choice("training", gpu).census_kernel if kernel == "auto" else kernel


def resolve_precision(precision: str, purpose: str = "training", gpu: Optional[bool] = None) -> str:
    """``auto`` -> the table's row for this machine and ``purpose``; anything else as given."""
    return auto_choice(purpose, gpu).precision if precision == "auto" else precision


def resolve(precision: str, jit_compile, purpose: str = "training",
            gpu: Optional[bool] = None) -> AutoChoice:
    """This machine's row for ``purpose`` with the settings given in place of its ``auto``
    (``jit_compile``: "auto", "true" or "false" as in the config, or a bool)."""
    jit = str(jit_compile).lower()
    if jit not in ("auto", "true", "false"):
        raise ValueError(f"jit_compile must be auto, true or false, got {jit_compile!r}")
    row = auto_choice(purpose, gpu)
    return dataclasses.replace(row, precision=row.precision if precision == "auto" else precision,
                               jit_compile=row.jit_compile if jit == "auto" else jit == "true")
