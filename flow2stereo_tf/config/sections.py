"""The sections of the config: one dataclass per INI section, every key typed with its default.

The comments next to the keys are the documentation of the INI files (configs/*.ini).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class ModelConfig:
    # "ddflow": the 2-frame DDFlow PWC-Net (used by Flow2Stereo for all 12 pairs);
    # "selflow": the 3-frame SelFlow network (inference / checkpoint import only).
    architecture: str = "ddflow"
    # SelFlow's per-image per-channel standardisation (only its supervised Sintel model).
    normalize_images: bool = False
    # Cost-volume implementation: "auto", "extract_patches", "shifted" or "matmul".
    correlation: str = "auto"
    # Recompute activations in the backward pass instead of keeping them (less peak memory,
    # slower steps; same weights and numbers; docs/performance.md): "none", "estimators" (the
    # per-level flow estimators and the context network) or "all" (whole levels + pyramid).
    recompute: str = "none"


@dataclass
class DataConfig:
    # A trained-on entry of the registry of datasets (data/datasets.py): "synthetic" (make-synthetic
    # output), "kitti" (multi-view extension trees) or "folders" (left/ and right/ frames of your own
    # rectified stereo video; docs/data.md).  Checked when the samples are found, before training.
    dataset: str = "synthetic"
    # Dataset root(s); several roots separated by commas (e.g. KITTI 2012 and 2015).
    root: str = ""
    # Which multi-view folders to use: "training", "testing" or "training,testing".
    splits: str = "training,testing"
    crop_height: int = 320
    crop_width: int = 896
    flip_horizontal: float = 0.5
    flip_vertical: float = 0.5
    channel_permutation: bool = True
    # FlowNet-style photometric augmentation (paper Sec. 4: "similar data augmentation strategy
    # as FlowNet"; TF1 DDFlow had none, hence off by default).  One brightness / contrast /
    # colour / gamma draw is shared by the 4 views of a sample (a global camera change the
    # census loss must see in every view); the Gaussian noise is drawn per view.  No geometric
    # part: per-view rotation / scaling / translation would break the rectified stereo geometry
    # (d = -u, v = 0) and the quadrilateral / triangle constraints (data/augment.py).
    photometric_augment: bool = False
    brightness_std: float = 0.2  # additive, N(0, std) (FlowNet: sigma 0.2)
    contrast_min: float = 0.2  # multiplicative about 0.5, U[min, max] (FlowNet: 1 + [-0.8, 0.4])
    contrast_max: float = 1.4
    colour_min: float = 0.5  # per-channel multiplicative, U[min, max] each (FlowNet: [0.5, 2])
    colour_max: float = 2.0
    gamma_min: float = 0.7  # x ** gamma, U[min, max] (FlowNet: [0.7, 1.5])
    gamma_max: float = 1.5
    noise_std_max: float = 0.04  # additive Gaussian, std U[0, max] per sample (FlowNet: 0.04)
    # TF1 used shuffle(5000) of decoded images; we shuffle the whole file list each
    # epoch (deterministic, no image buffer), so only <= 1 (off) vs > 1 (on) matters.
    shuffle_buffer: int = 5000
    parallel_calls: int = -1  # -1 = tf.data.AUTOTUNE


@dataclass
class LossConfig:
    # "census" (ternary census, the DDFlow/Flow2Stereo choice) or "abs_robust" (RGB).
    photometric: str = "census"
    # Mask the photometric loss with the forward-backward confidence map.
    use_occlusion: bool = True
    weight_photometric: float = 1.0
    weight_quadrilateral: float = 0.1  # lambda_1 of the paper
    weight_triangle: float = 0.2  # lambda_2 of the paper
    # How the 4 L_q corners and 8 L_t terms combine before the weights: "sum" (Eq. 13, 15) or
    # "mean" (divided by 4 and 8).
    geometric_reduction: str = "sum"
    # Which pixels L_q and L_t see: "confident" (the forward-backward confidence maps, as the
    # paper applies them "only to those confident pixels") or "in_frame" (every pixel whose
    # correspondence stays inside the image; a try, docs/reproduction.md).
    geometric_masks: str = "confident"
    occ_alpha1: float = 0.01
    occ_alpha2: float = 0.5
    robust_epsilon: float = 0.01
    robust_q: float = 0.4
    census_max_distance: int = 3
    # How L_p computes the census distance: "tf" (TensorFlow ops, a hand-written backward),
    # "xla" (one XLA-fused pass each way from the grey images: the same numbers up to the
    # order of a 49-term sum, compiled once per crop size) or "auto" (per machine kind,
    # hardware.AUTO's training row).
    census_kernel: str = "auto"
    # What the loss recomputes in the backward pass instead of keeping (like [model]
    # recompute): "none", or "photometric" (the warps and census maps of L_p, one group of
    # 3 pairs per reference view): the same loss and gradients, less memory, more time
    # (docs/performance.md).  Both stages honour it.  The old boolean values still read:
    # true = "photometric", false = "none".
    recompute: str = "none"
    # Stage 2 only: weight of the self-supervision loss L_s.
    weight_self_supervision: float = 1.0


@dataclass
class TrainConfig:
    stage: int = 1
    batch_size: int = 1
    # Examples per forward/backward pass; gradients of the passes are summed before the one
    # optimizer update, so any value gives the same step up to rounding (the losses are
    # per-example).  0 = the whole per-replica batch at once.  Smaller = less memory, and
    # at large crops about the same speed (docs/performance.md).
    micro_batch_size: int = 0
    steps: int = 400000
    learning_rate: float = 1e-4
    beta1: float = 0.9
    beta2: float = 0.999
    epsilon: float = 1e-8
    decay_steps: int = 50000  # paper: halve every 50k (TF1 code: 80k)
    decay_rate: float = 0.5
    # TF1 recipe: the first N steps without occlusion masks (0 = off).
    no_occlusion_steps: int = 0
    # Stage 1: L_q and L_t are off (weight 0) before this step, an L_p warm-up (0 = from the
    # first step). From scratch they hold a random net at the trivially consistent zero flow.
    geometric_start_step: int = 0
    checkpoint_every: int = 5000
    keep_checkpoints: int = 5
    log_every: int = 50
    image_summary_every: int = 1000
    seed: int = 0
    deterministic: bool = False
    # Weights to start from: our checkpoint dir / SavedModel-free checkpoint, or a TF1 prefix.
    init_checkpoint: str = ""
    # "default", "mirrored" or "multi_worker".
    strategy: str = "default"
    # multi_worker: seconds after which a collective (gradient all-reduce) that has not
    # completed fails and stops the run with one line, so a hung worker stops the others
    # (a killed or frozen one is also found by TensorFlow's heartbeats); >= 0, 0 = no limit.  Leave
    # room for the slowest worker's first step (tracing).
    collective_timeout_s: float = 0.0
    # "auto" (the row of this kind of machine in flow2stereo_tf/hardware.py's table), "float32",
    # "mixed_bfloat16" or "mixed_float16".
    precision: str = "auto"
    # XLA for the replica's forward/backward: "auto" (where measured faster), "true" or "false".
    jit_compile: str = "auto"


@dataclass
class SelfSupervisionConfig:
    """Stage 2 (the student), paper Sec. "Proxy Learning Scheme" and Table 3 v1-v4.

    The variants (configs/stage2_v*.ini, docs/stage2.md): v1 = crop + superpixel noise,
    distinguish_occlusion = true; v2 = v1 with distinguish_occlusion = false; v3 = v2 +
    scale_probability > 0 (the defaults below are v3); v4 = v3 + geometric_constraints.
    """

    teacher_checkpoint: str = ""
    # "offline": read teacher targets written by generate-targets; "online": frozen teacher in memory.
    targets_mode: str = "offline"
    targets_dir: str = ""
    init_from_teacher: bool = True
    # true = v1 (DDFlow/SelFlow): L_s only where the teacher is confident and the student's
    # own fb check on its input is not, mask clip(O_s - O_t, 0, 1); false = v2-v4: every
    # teacher-confident pixel (M~).
    distinguish_occlusion: bool = False
    # true = v4: add [loss] weight_quadrilateral L_q + weight_triangle L_t on the student.
    geometric_constraints: bool = False
    # DDFlow's patch crop (hallucinated occlusions; all variants): probability and size.
    crop_probability: float = 1.0
    patch_height: int = 224
    patch_width: int = 640
    # Noise in ONE view per example, seen only as the second (target) image of its pairs
    # (SelFlow's superpixel noise in v1/v2, the paper's "noise into the second image" in v3/v4).
    noise_probability: float = 0.5
    noise_type: str = "superpixel"  # "superpixel", "gaussian" or "none"
    # superpixel: this many cells filled with U(0, 1) ...
    noise_regions: int = 3
    # ... out of this many random Voronoi cells per image (a stand-in for SLIC superpixels).
    noise_cells: int = 100
    # gaussian: the standard deviation of N(0, std^2), added to every pixel.
    noise_std: float = 0.1
    # Random down-scaling (v3/v4; 0 in v1/v2): probability, factor s ~ U(scale_min, scale_max).
    scale_probability: float = 0.5
    scale_min: float = 0.5
    scale_max: float = 1.0
    # DDFlow also kept its census loss in stage 2; the paper optimises L_s only (0 = off).
    weight_photometric: float = 0.0
    # Weight in L_s of the targets whose match leaves the student's (cropped, scaled) input:
    # the hallucinated out-of-frame occlusions.  1 = the paper (every confident target alike);
    # a try for the synthetic world, not the paper (docs/stage2.md).
    out_of_frame_weight: float = 1.0


@dataclass
class EvalConfig:
    # Inference resolution (paper: 384x1280); 0 = native size padded to a multiple of 64.
    height: int = 384
    width: int = 1280
    # "bilinear" (ours, default) or "nearest" (SelFlow's test code).
    resize_method: str = "bilinear"
    # "pooled" (KITTI 2015 devkit) or "per_image".
    aggregation: str = "pooled"
    # "paper" (>3 px and >5 %) or "absolute" (KITTI 2012's >3 px).
    outlier_rule: str = "paper"
