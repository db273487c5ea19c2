"""Training configuration: nested dataclasses and the named presets ``tiny``, ``small`` and
``default``.

- ``small`` is the preset a job starts from (``pipeline.config.DEFAULT_PRESET``): sized for the CPU,
  measured on the synthetic scenes and the real sequences (benchmarks/README.md).
- ``tiny`` is ``small`` with one camera and fewer Gaussians: tests and the demo, a 20-frame
  synthetic chunk on 2 CPU cores in well under two minutes.
- ``default`` is the paper-scale preset, meant for a GPU: the paper's and 3DGS-MCMC's values where
  they state one (30k steps, refinement every 100 steps between 500 and 25k, 5 % growth,
  opacity/scale regularisers 0.01, D-SSIM weight 0.2), with the choices the smaller presets
  measured (both cameras, surfel initialisation; motion-aware initialisation and the SGLD noise
  rate 5e3 are the class defaults, so every preset has them). Measured on
  the CPU: seconds per step (benchmarks/results/chunk-time-default/) and a 600-step run on one
  real sequence (benchmarks/results/kitti-00-default-600/); not measured: its label quality over
  the full 30k steps, which needs a GPU.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace

from splatlabel.errors import ConfigError
from splatlabel.model.params import ModelConfig
from splatlabel.model.temporal import SharpnessSchedule
from splatlabel.train.lifting import LiftConfig
from splatlabel.train.motion import MotionInitConfig
from splatlabel.train.ops import SpawnConfig
from splatlabel.train.strategy import MCMCStrategy
from splatlabel.train.strategy_base import Strategy
from splatlabel.utils.configtree import config_path, require

# Where a TrainConfig sits in a job's tree (`pipeline.job_tree.JobConfig.train`): its checks run
# when it is built, and their errors name the fields' paths from there.
TRAIN_PATH = "train"
SEMANTIC_MODES = ("ce", "kl")  # the semantic losses (LossConfig.semantic_mode)


@dataclass
class DataConfig:
    """What ``load_chunk_data`` reads from a sequence."""

    cams: tuple[int, ...] = (2,)
    """Camera numbers supervising colour and semantics."""
    image_scale: float = 0.5
    """Images and soft labels are resized by this factor."""
    max_width: int | None = None
    """...and at most to this many pixels wide (None = no cap): a step's cost grows with the
    rendered pixels, and real cameras are 4x wider than synthetic."""
    lidar_stride: int = 1
    """Keep every n-th LiDAR point of each sweep."""
    holdout_every: int = 0
    """Hold out every n-th frame from image supervision (0 = none)."""

    def scale_for(self, width: int) -> float:
        """The resize factor of a camera `width` px wide: image_scale, capped by max_width."""
        if self.max_width is None:
            return self.image_scale
        return min(self.image_scale, self.max_width / width)


@dataclass
class InitConfig:
    """Initialisation from the chunk's accumulated LiDAR (paper: mask closed, semantics uniform)."""

    voxel_size: float = 0.15
    """m, open3d voxel downsampling of the accumulated sweeps."""
    max_gaussians: int = 300_000
    """Random subset above this many voxels."""
    neighbours: int = 3
    """Initial scale = RMS distance to this many nearest neighbours."""
    min_scale: float = 0.02
    """m, clamp of the initial scale."""
    max_scale: float = 1.0
    """m, clamp of the initial scale."""
    surfel: bool = False
    """Flat discs on the local LiDAR plane (PCA of the nearest raw points) instead of isotropic
    balls; the normal axis gets the plane's thickness, at least min_scale."""
    surfel_neighbours: int = 16
    """Raw points (thinned to voxel_size / 4) in each point's PCA."""
    spawn: SpawnConfig = field(default_factory=SpawnConfig)
    """Opacity, lifespan, mask, colour."""
    motion: MotionInitConfig = field(default_factory=MotionInitConfig)
    """Moving-actor init."""


@dataclass
class OptimConfig:
    """Adam learning rates per parameter group (positions in metres)."""

    steps: int = 30_000
    """Optimisation steps."""
    means_lr: float = 4e-3
    """Base positions, decays exponentially to means_lr * means_lr_final."""
    means_lr_final: float = 0.01
    """Final fraction of means_lr."""
    log_scales_lr: float = 5e-3
    """Log-scales."""
    quats_lr: float = 1e-3
    """Rotations."""
    opacity_lr: float = 5e-2
    """Opacity logits."""
    sh_lr: float = 2.5e-3
    """Colour SH coefficients."""
    sem_lr: float = 5e-2
    """Semantic logits."""
    tau_lr: float = 2e-3
    """Temporal centres."""
    lifespan_lr: float = 1e-2
    """Log base lifespans."""
    mask_lr: float = 5e-2
    """Deformation-mask logits."""
    traj_lr: float = 2e-3
    """Trajectory coefficients (metres per unit basis)."""
    mask_gated_traj_lr: bool = True
    """Scale each Gaussian's trajectory step by its mask M, so a static Gaussian cannot fake motion
    with a tiny M and a huge Δ (the M·Δ scale ambiguity)."""
    background_lr: float = 1e-2
    """Learnt background (sky) colour."""

    def validate(self, where: str) -> None:
        """Raise ConfigError on a training without steps."""
        require(self.steps >= 1, where, "steps", "must be >= 1", self.steps)


@dataclass
class LossConfig:
    """Loss weights (paper Sec. III) and their thresholds."""

    color: float = 1.0
    """Colour L1 (+ D-SSIM share below)."""
    ssim_lambda: float = 0.2
    """D-SSIM share of the colour term (0 = L1 only)."""
    semantic: float = 1.0
    """Soft-semantic distillation."""
    semantic_mode: str = "ce"
    """ce (cross-entropy) or kl against the 2D probabilities."""
    min_label_confidence: float = 0.05
    """Pixels whose label is this close to uniform are skipped."""
    depth: float = 0.2
    """Depth L1 (metres) at LiDAR pixels of the real cameras."""
    depth_virtual: float = 0.2
    """Depth L1 on the virtual 360° cameras."""
    depth_alpha: float = 0.1
    """(1 − alpha) at LiDAR pixels: there must be a surface there."""
    # The paper states no values for the next three: weaker sparsity leaves road Gaussians
    # half-dynamic, weaker trajectory L1 lets a static-looking M ≈ 0.2 hide behind a large Δ.
    mask_l1: float = 0.01
    """L1 sparsity of the deformation mask (static by default)."""
    mask_entropy: float = 0.01
    """Self-entropy of the mask (drives M to 0 or 1)."""
    traj_l1: float = 0.02
    """L1 on trajectory coefficients (smooth paths)."""
    opacity_reg: float = 0.01
    """3DGS-MCMC opacity regulariser (mean opacity)."""
    scale_reg: float = 0.01
    """3DGS-MCMC scale regulariser (mean scale)."""
    regularise_rendered_only: bool = True
    """Per-Gaussian regularisers average over the step's rendered Gaussians only (see
    splatlabel.train.losses.regularisers); False = over all."""
    residual_threshold: float = 1.0
    """m: LiDAR pixels off by more become spawn candidates."""

    def validate(self, where: str) -> None:
        """Raise ConfigError on an unknown semantic loss."""
        require(self.semantic_mode in SEMANTIC_MODES, where, "semantic_mode",
                "must be 'ce' or 'kl'", self.semantic_mode)


@dataclass
class VirtualConfig:
    """Virtual pinhole cameras around the ego that carry 360° LiDAR depth targets."""

    count: int = 6
    """Cameras, evenly spaced in yaw."""
    fov_deg: float = 75.0
    """Horizontal field of view each (count · fov must reach 360)."""
    width: int = 160
    """Pixels."""
    height: int = 64
    """Pixels."""
    pitch_deg: float = -8.0
    """Downward tilt (the LiDAR sees mostly below the horizon)."""
    per_step: int = 1
    """Virtual views rendered per optimisation step."""


@dataclass
class AblationConfig:
    """Switches of the paper's ablation table (all False = full pipeline)."""

    hard_labels: bool = False
    """Argmax one-hot labels instead of soft probabilities."""
    no_virtual_depth: bool = False
    """No virtual 360° depth supervision."""
    no_gated_mask: bool = False
    """Deformation applied to every Gaussian (M = 1)."""
    no_coupled_lifespan: bool = False
    """L_eff = L_base instead of (1 − M) + M·L_base."""


@dataclass
class TrainConfig:
    """Everything ``train_chunk`` needs besides the data."""

    seed: int = 0
    """Seeds view sampling, strategy and noise: same seed, same model."""
    device: str = "auto"
    """auto (CUDA when available), cpu, cuda:0, ..."""
    backend: str = "auto"
    """Renderer backend passed to splatlabel.render.rasterize."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """SH / kernel degrees, classes."""
    data: DataConfig = field(default_factory=DataConfig)
    """Cameras, image scale."""
    init: InitConfig = field(default_factory=InitConfig)
    """LiDAR initialisation."""
    optim: OptimConfig = field(default_factory=OptimConfig)
    """Steps, learning rates."""
    losses: LossConfig = field(default_factory=LossConfig)
    """Loss weights."""
    virtual: VirtualConfig = field(default_factory=VirtualConfig)
    """Virtual depth cameras."""
    sharpness: SharpnessSchedule = field(default_factory=SharpnessSchedule)
    """k(step)."""
    strategy: Strategy = field(default_factory=MCMCStrategy)
    """Density control."""
    ablation: AblationConfig = field(default_factory=AblationConfig)
    """Paper ablations."""
    lift: LiftConfig = field(default_factory=LiftConfig)
    """Post-training semantic lifting."""
    log_every: int = 100
    """Steps between progress callbacks / log lines."""
    checkpoint_every: int = 1000
    """Steps between checkpoints (when a directory is given)."""

    def __post_init__(self) -> None:
        self.validate(TRAIN_PATH)

    def validate(self, where: str) -> None:
        """Raise ConfigError for settings training cannot use, naming the field's path."""
        self.model.validate(config_path(where, "model"))
        self.optim.validate(config_path(where, "optim"))
        self.losses.validate(config_path(where, "losses"))
        virtual = config_path(where, "virtual")
        cover = self.virtual.count * self.virtual.fov_deg
        if cover < 360.0 and not self.ablation.no_virtual_depth:
            raise ConfigError(f"{virtual} cameras cover {cover}° < 360°: raise {virtual}.count "
                              f"or {virtual}.fov_deg")

    def model_config(self) -> ModelConfig:
        """The model config with the ablation switches applied."""
        return replace(self.model, gated_mask=not self.ablation.no_gated_mask,
                       coupled_lifespan=not self.ablation.no_coupled_lifespan,
                       sharpness=self.sharpness.k_end)


# Short initial windows (±2 frames of a 20-frame chunk) so that an opened mask hides a moving
# actor's initial LiDAR trail quickly; geometry spawns use the same settings.
TINY_SPAWN = SpawnConfig(lifespan=0.1)
# Geometry-guided spawns start undecided (M = 0.5), as MCMCStrategy's default.
GEOMETRY_SPAWN = SpawnConfig(lifespan=0.1, mask_logit=0.0)
# Moving LiDAR clusters start as Gaussians moving along their fitted path (the motion-aware
# initialisation, on by default); in `tiny` their trajectories learn slowly enough (traj_lr
# 5e-3) that Adam's noisy first steps keep the fitted velocities.
MOTION_TRAJ_LR = 5e-3

DEFAULT = TrainConfig(
    data=DataConfig(cams=(2, 3)),  # both colour cameras supervise
    init=InitConfig(surfel=True),  # flat discs on the LiDAR plane
)

TINY = TrainConfig(
    model=ModelConfig(poly_degree=2, fourier_degree=1),
    data=DataConfig(image_scale=0.5, lidar_stride=2),
    init=InitConfig(voxel_size=0.35, max_gaussians=6000, spawn=TINY_SPAWN),
    optim=OptimConfig(steps=600, means_lr=4e-3, mask_lr=0.1, opacity_lr=0.05,
                      traj_lr=MOTION_TRAJ_LR),
    losses=LossConfig(ssim_lambda=0.0),
    virtual=VirtualConfig(count=4, fov_deg=90.0, width=64, height=32),
    sharpness=SharpnessSchedule(k_start=2.0, k_end=12.0, ramp_start=0.1, ramp_end=0.8),
    strategy=MCMCStrategy(cap_max=9000, refine_start_iter=100, refine_stop_iter=500,
                          refine_every=50, growth_rate=0.05, geometry_samples=512,
                          explore_every=100, clone_every=200, spawn=GEOMETRY_SPAWN),
    log_every=25,
    checkpoint_every=200,
)

# `tiny` scaled up for the CPU: both cameras supervise at half resolution (a real KITTI camera
# trains at 620 x 188: better inside the cameras than 320 x 97 on every real sequence), and the
# chunk starts from 4x as many Gaussians on a coarser, complete voxel grid (tiny's 6000 are a
# random subset of a finer one), as flat discs on the local LiDAR plane (`surfel`): as balls,
# ground Gaussians beside parked cars rose into the cars' pixels and took their class.
SMALL = replace(
    copy.deepcopy(TINY),
    data=replace(TINY.data, cams=(2, 3)),
    init=replace(TINY.init, voxel_size=0.7, max_gaussians=24_000, surfel=True),
    strategy=replace(TINY.strategy, cap_max=36_000),
)

PRESETS: dict[str, TrainConfig] = {"tiny": TINY, "small": SMALL, "default": DEFAULT}


def get_preset(name: str) -> TrainConfig:
    """A fresh (deep) copy of a named preset, safe to modify."""
    if name not in PRESETS:
        raise ConfigError(f"unknown training preset {name!r}; expected one of {sorted(PRESETS)}")
    return copy.deepcopy(PRESETS[name])
