"""Job configuration of the pipeline: nested dataclasses, presets, stable hashes for manifests."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from splatlabel.errors import ConfigError

SEMANTIC_SOURCES = ("sam3", "oracle", "parquet")  # names splatlabel.semantics.get_source knows
OUTPUT_KINDS = ("points", "occupancy")  # what the extract stage can write
OCCUPANCY_GEOMETRIES = ("lidar", "gaussians")  # splatlabel.extract OccupancyConfig.geometry
TRAIN_PRESETS = ("tiny", "small", "default")  # names of splatlabel.train.PRESETS the CLI offers
# The paper's training ablations: field names of splatlabel.train.config.AblationConfig.
TRAIN_ABLATIONS = ("hard_labels", "no_virtual_depth", "no_gated_mask", "no_coupled_lifespan")


@dataclass(frozen=True)
class ChunkingConfig:
    """How a sequence is cut into chunks (splatlabel.data.chunks.split_chunks)."""

    length_s: float = 20.0  # chunk length in seconds of sequence time
    overlap_frames: int = 10  # frames shared by consecutive chunks (stitched afterwards)


@dataclass(frozen=True)
class SemanticsConfig:
    """Which 2D soft-semantics source feeds training, and its options."""

    source: str = "oracle"  # one of SEMANTIC_SOURCES
    sam3_checkpoint: str | None = None  # local directory with SAM 3 weights (source "sam3")
    oracle_noise: str = "realistic"  # noise preset of the oracle source: clean | realistic | hard
    parquet_store: str | None = None  # precomputed logits store URI (source "parquet")
    seed: int = 0  # seed of the source's noise model


@dataclass(frozen=True)
class TrainingConfig:
    """Chunk training (splatlabel.train.train_chunk)."""

    preset: str = "default"  # name in splatlabel.train.PRESETS
    seed: int = 0  # training seed; training is deterministic for a seed
    iterations: int | None = None  # overrides the preset's iteration count when set
    resume: bool = True  # a retried chunk resumes from its node-local checkpoint (off: retrain)
    ablations: tuple[str, ...] = ()  # switched-on training ablations, names in TRAIN_ABLATIONS


@dataclass(frozen=True)
class ExtractConfig:
    """Label extraction per frame batch (splatlabel.extract)."""

    outputs: tuple[str, ...] = OUTPUT_KINDS  # which outputs to write, subset of OUTPUT_KINDS
    voxel_size: float = 0.2  # occupancy voxel edge in metres (0.2 = the SSC grid)
    frames_per_batch: int = 8  # frames per extract task (tasks of one chunk run in parallel)
    keep_probabilities: bool = False  # also write per-point probabilities as Parquet
    geometry_filter: bool = True  # False = the paper's "- geometry filter" ablation
    view_check: bool = True  # confidence cross-checked with the chunk's 2D soft labels
    occupancy_geometry: str = "lidar"  # "lidar" (chunk LiDAR kept by the model) or "gaussians"

    def __post_init__(self) -> None:
        if self.occupancy_geometry not in OCCUPANCY_GEOMETRIES:
            raise ConfigError(f"occupancy_geometry must be one of {OCCUPANCY_GEOMETRIES}, "
                              f"got {self.occupancy_geometry!r}")


@dataclass(frozen=True)
class ClusterConfig:
    """How tasks are placed; none of it changes results, so none of it enters stage hashes."""

    address: str | None = None  # Ray address; None = "auto" under `ray job submit`, else embedded
    num_cpus: int | None = None  # CPUs of an embedded Ray (None = all)
    train_gpus: float | None = None  # GPUs per train task; None = 1 if the cluster has GPUs, else 0
    max_retries: int = 3  # retries of a task after a system failure (killed worker, lost node)


@dataclass(frozen=True)
class JobConfig:
    """Everything one `label_sequence` run needs."""

    sequence: str  # input sequence directory or URI (.../sequences/<seq>)
    store: str  # output store URI: local path or s3://bucket/prefix
    chunking: ChunkingConfig = field(default_factory=ChunkingConfig)  # chunk cutting
    semantics: SemanticsConfig = field(default_factory=SemanticsConfig)  # 2D soft labels
    training: TrainingConfig = field(default_factory=TrainingConfig)  # chunk training
    extract: ExtractConfig = field(default_factory=ExtractConfig)  # label extraction
    cluster: ClusterConfig = field(default_factory=ClusterConfig)  # task placement
    evaluate: bool = True  # evaluate against ground truth when the sequence has labels
    force: bool = False  # recompute every stage even when its manifest matches
    only_chunks: tuple[int, ...] | None = None  # restrict the run to these chunk indices

    def __post_init__(self) -> None:
        validate(self)


def validate(cfg: JobConfig) -> None:
    """Raise ConfigError on values no stage could use."""
    if cfg.chunking.length_s <= 0:
        raise ConfigError(f"chunk length must be > 0 s, got {cfg.chunking.length_s}")
    if cfg.chunking.overlap_frames < 0:
        raise ConfigError(f"chunk overlap must be >= 0 frames, got {cfg.chunking.overlap_frames}")
    if cfg.semantics.source not in SEMANTIC_SOURCES:
        raise ConfigError(f"semantics source {cfg.semantics.source!r} not in {SEMANTIC_SOURCES}")
    if cfg.semantics.source == "sam3" and not cfg.semantics.sam3_checkpoint:
        raise ConfigError("--semantics sam3 needs --sam3-checkpoint DIR (local SAM 3 weights)")
    if cfg.semantics.source == "parquet" and not cfg.semantics.parquet_store:
        raise ConfigError("--semantics parquet needs --parquet-store URI (precomputed logits)")
    unknown_ablations = set(cfg.training.ablations) - set(TRAIN_ABLATIONS)
    if unknown_ablations:
        raise ConfigError(f"unknown ablation(s) {sorted(unknown_ablations)}; known: "
                          f"{TRAIN_ABLATIONS}")
    unknown = set(cfg.extract.outputs) - set(OUTPUT_KINDS)
    if unknown or not cfg.extract.outputs:
        raise ConfigError(f"outputs must be a non-empty subset of {OUTPUT_KINDS}, got "
                          f"{cfg.extract.outputs}")
    if cfg.extract.voxel_size <= 0:
        raise ConfigError(f"voxel size must be > 0 m, got {cfg.extract.voxel_size}")
    if cfg.extract.frames_per_batch < 1:
        raise ConfigError(f"frames per batch must be >= 1, got {cfg.extract.frames_per_batch}")


def to_jsonable(value: Any) -> Any:
    """Dataclasses and tuples as plain JSON values (dict keys sorted later by the hash)."""
    if dataclasses.is_dataclass(value):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    return value


def stable_hash(value: Any) -> str:
    """sha256 of the canonical JSON form of a (dataclass) value: same settings, same hash."""
    text = json.dumps(to_jsonable(value), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def library_extract_config(settings: ExtractConfig):
    """splatlabel.extract's config for the job's extraction settings: the library's defaults with
    the job's voxel size, probability output, occupancy geometry, geometry filter and view check."""
    from splatlabel.extract import DEFAULT, with_voxel_size

    config = with_voxel_size(DEFAULT, settings.voxel_size)
    points = dataclasses.replace(config.points, keep_probs=settings.keep_probabilities)
    occupancy = dataclasses.replace(config.occupancy, geometry=settings.occupancy_geometry)
    view_check = dataclasses.replace(config.view_check, enabled=settings.view_check)
    return dataclasses.replace(config, points=points, occupancy=occupancy, view_check=view_check,
                               geometry_filter=settings.geometry_filter)


def library_train_config(training: TrainingConfig):
    """splatlabel.train's TrainConfig for the job's training settings: the named preset with the
    job's seed, step override and ablation switches."""
    from splatlabel.train.config import get_preset

    config = dataclasses.replace(get_preset(training.preset), seed=training.seed)
    if training.iterations is not None:
        config = dataclasses.replace(
            config, optim=dataclasses.replace(config.optim, steps=training.iterations))
    if training.ablations:
        switches = {name: True for name in training.ablations}
        config = dataclasses.replace(
            config, ablation=dataclasses.replace(config.ablation, **switches))
    return config


def views_enabled(cfg: JobConfig) -> bool:
    """Whether the job runs the per-chunk `views` stage: the view check only ranks point labels,
    so it is needed when the resolved library config has it on and point labels are written."""
    return ("points" in cfg.extract.outputs
            and library_extract_config(cfg.extract).view_check.enabled)


def transients_enabled(cfg: JobConfig) -> bool:
    """Whether the job runs the per-chunk `transients` stage: the free-space count only sorts the
    carried LiDAR returns of LiDAR-based occupancy, so it is needed when occupancy is written
    from the returns and the resolved library config has free-space carving on."""
    config = library_extract_config(cfg.extract)
    return ("occupancy" in cfg.extract.outputs and config.occupancy.geometry == "lidar"
            and config.carry.free_space.enabled)


def stage_settings(cfg: JobConfig, stage: str) -> dict[str, Any]:
    """The part of the config a stage's output depends on; only that enters its manifest hash.

    Keeping the parts separate means a changed voxel size re-runs extraction, not training. The
    train, views, transients and extract stages also hash the library configs they resolve to, so
    a store made before a change of a preset or of the library's defaults is redone, not resumed
    as done.
    """
    def labelling() -> dict[str, Any]:
        return {"extract": dataclasses.replace(cfg.extract, frames_per_batch=0),
                "library": library_extract_config(cfg.extract)}

    def transients() -> dict[str, Any]:
        # the count reads the kept returns (stride) and the sweeps' free space, nothing else
        carry = library_extract_config(cfg.extract).carry
        return {"stride": carry.stride, "free_space": carry.free_space}

    # built lazily: resolving the library configs (a preset deep copy) only for the stage asked
    parts: dict[str, Callable[[], dict[str, Any]]] = {
        "split": lambda: {"chunking": cfg.chunking},
        # the preset fixes the training cameras and resolution the soft labels are stored at
        "precompute": lambda: {"semantics": cfg.semantics, "preset": cfg.training.preset},
        "train": lambda: {"training": dataclasses.replace(cfg.training, resume=True),
                          "library": library_train_config(cfg.training)},
        # the views vote with the library's voting settings through the training cameras
        "views": lambda: {"voting": library_extract_config(cfg.extract).view_check.voting,
                          "cams": library_train_config(cfg.training).data.cams},
        "transients": transients,
        "extract": labelling,
        "stitch": labelling,  # the same settings label the overlap frames
        "evaluate": dict,
    }
    if stage not in parts:
        raise ConfigError(f"unknown stage {stage!r}")
    return to_jsonable(parts[stage]())


def stage_config_hash(cfg: JobConfig, stage: str) -> str:
    """Hash of stage_settings(cfg, stage)."""
    return stable_hash(stage_settings(cfg, stage))


def tiny_job(sequence: str, store: str, **overrides: Any) -> JobConfig:
    """Preset: the `tiny` training preset, oracle semantics, 1 s chunks (tests, benchmark, --demo:
    3 chunks for 30 frames at 10 Hz)."""
    base = JobConfig(
        sequence=sequence, store=store,
        chunking=ChunkingConfig(length_s=1.0, overlap_frames=2),
        semantics=SemanticsConfig(source="oracle", oracle_noise="realistic"),
        training=TrainingConfig(preset="tiny"),
        extract=ExtractConfig(frames_per_batch=4))
    return dataclasses.replace(base, **overrides)
