"""Job configuration of the pipeline: nested dataclasses, presets, stable hashes for manifests."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from splatlabel.errors import ConfigError
from splatlabel.semantics.oracle import DEFAULT_NOISE, DEFAULT_SEED

# names splatlabel.semantics.get_source knows; none is a default: a job names its 2D source
SEMANTIC_SOURCES = ("segmenter", "sam3", "oracle", "parquet")
OUTPUT_KINDS = ("points", "occupancy")  # what the extract stage can write
OCCUPANCY_GEOMETRIES = ("lidar", "gaussians")  # splatlabel.extract OccupancyConfig.geometry
TRAIN_PRESETS = ("tiny", "small", "default")  # names of splatlabel.train.PRESETS the CLI offers
# The paper's training ablations: field names of splatlabel.train.config.AblationConfig.
TRAIN_ABLATIONS = ("hard_labels", "no_virtual_depth", "no_gated_mask", "no_coupled_lifespan")
VERIFY_MODES = ("auto", "size", "sha256")  # how a re-run checks committed files (VerifyConfig)


@dataclass(frozen=True)
class ChunkingConfig:
    """How a sequence is cut into chunks (splatlabel.data.chunks.split_chunks)."""

    length_s: float = 20.0  # chunk length in seconds of sequence time
    overlap_frames: int = 10  # frames shared by consecutive chunks (stitched afterwards)


@dataclass(frozen=True)
class SemanticsConfig:
    """Which 2D soft-semantics source feeds training, and its options."""

    source: str | None = None  # one of SEMANTIC_SOURCES; required (the oracle reads the GT)
    segmenter_model: str | None = None  # .tflite segmentation model (source "segmenter")
    segmenter_classes: str | None = None  # its class map file; None = the shipped Cityscapes map
    sam3_checkpoint: str | None = None  # local directory with SAM 3 weights (source "sam3")
    oracle_noise: str = DEFAULT_NOISE  # noise preset of the oracle source: clean | realistic | hard
    parquet_store: str | None = None  # precomputed logits store URI (source "parquet")
    seed: int = DEFAULT_SEED  # seed of the source's noise model


@dataclass(frozen=True)
class TrainingConfig:
    """Chunk training (splatlabel.train.train_chunk)."""

    preset: str = "default"  # name in splatlabel.train.PRESETS
    seed: int = 0  # training seed; training is deterministic for a seed
    iterations: int | None = None  # overrides the preset's iteration count when set
    resume: bool = True  # a retried chunk resumes from its latest checkpoint, on its node or in
    # the store (off: retrain from step 0)
    ablations: tuple[str, ...] = ()  # switched-on training ablations, names in TRAIN_ABLATIONS


@dataclass(frozen=True)
class CheckpointConfig:
    """Training checkpoints (pipeline/checkpoints.py): written on the training node every
    `every_steps` and copied into the store, so that a chunk retried on another node (a reclaimed
    spot worker) resumes from the latest copy. A resume is bit-identical, so none of it changes
    results or enters a stage hash."""

    every_steps: int | None = None  # steps between checkpoints; None = the training preset's
    # checkpoint_every (default 1000, tiny and small 200)
    upload_every_s: float = 300.0  # a checkpoint is copied into the store when this long has
    # passed since the last copy began (the first always; 0 = every one); copies run beside
    # training, one at a time, so a preemption loses at most this plus `every_steps` of work
    upload: bool = True  # copy checkpoints into the store (off: node-local only)


@dataclass(frozen=True)
class ExtractConfig:
    """Label extraction per frame batch (splatlabel.extract)."""

    outputs: tuple[str, ...] = OUTPUT_KINDS  # which outputs to write, subset of OUTPUT_KINDS
    voxel_size: float = 0.2  # occupancy voxel edge in metres (0.2 = the SSC grid)
    frames_per_batch: int = 8  # frames per extract task (tasks of one chunk run in parallel)
    keep_probabilities: bool = False  # also write per-point probabilities as Parquet
    geometry_filter: bool = True  # False = the paper's "- geometry filter" ablation
    view_check: bool = True  # confidence cross-checked with the chunk's 2D soft labels
    completion: bool = True  # points no camera saw labelled from LiDAR geometry (else the
    # Gaussians' nearest-informed fallback)
    occupancy_geometry: str = "lidar"  # "lidar" (chunk LiDAR kept by the model) or "gaussians"

    def __post_init__(self) -> None:
        if self.occupancy_geometry not in OCCUPANCY_GEOMETRIES:
            raise ConfigError(f"occupancy_geometry must be one of {OCCUPANCY_GEOMETRIES}, "
                              f"got {self.occupancy_geometry!r}")


@dataclass(frozen=True)
class ClusterConfig:
    """How tasks are placed; none of it changes results, so none of it enters stage hashes."""

    address: str | None = None  # Ray address; None = "auto" under `ray job submit`, else embedded
    connect_timeout_s: float = 10.0  # seconds a Ray address (flag, RAY_ADDRESS, Ray's address
    # file) has to answer before the job exits naming it; a stale address would hang for minutes
    num_cpus: int | None = None  # CPUs of an embedded Ray (None = all)
    train_gpus: float | None = None  # GPUs per train task; None = 1 if the cluster has GPUs, else 0
    train_cpus: int | None = None  # CPUs (torch threads) per train task; None = the largest
    # node's CPUs shared among the chunks to train, so a lone chunk uses the whole machine
    max_retries: int = 3  # retries of a task after a system failure (killed worker, lost node)


@dataclass(frozen=True)
class VerifyConfig:
    """How a re-run checks a committed unit's files against its manifest before skipping it
    (a mismatch recomputes the unit); none of it changes results."""

    mode: str = "auto"  # one of VERIFY_MODES: size (sizes only), sha256 (sizes and content),
    # auto (sha256 on a local store holding at most hash_limit_bytes, else sizes)
    hash_limit_bytes: int = 2 << 30  # auto: the largest local store hashed on every re-run
    # (sha256 of the 192 MB demo store: 0.24-0.88 s on the loaded 2-core dev machine)


@dataclass(frozen=True)
class LockConfig:
    """The lock that lets one driver at a time run a sequence of a store (pipeline/lock.py)."""

    wait: bool = False  # wait for a running driver to end (then resume) instead of refusing
    lease_s: float = 60.0  # a driver whose heartbeat is older than this is judged dead
    poll_s: float = 2.0  # how often a waiting driver looks at the lock again


@dataclass(frozen=True)
class JobConfig:
    """Everything one `label_sequence` run needs."""

    sequence: str  # input sequence directory or URI (.../sequences/<seq>)
    store: str  # output store URI: local path or s3://bucket/prefix
    chunking: ChunkingConfig = field(default_factory=ChunkingConfig)  # chunk cutting
    semantics: SemanticsConfig = field(default_factory=SemanticsConfig)  # 2D soft labels
    training: TrainingConfig = field(default_factory=TrainingConfig)  # chunk training
    checkpoints: CheckpointConfig = field(default_factory=CheckpointConfig)  # training resume
    extract: ExtractConfig = field(default_factory=ExtractConfig)  # label extraction
    cluster: ClusterConfig = field(default_factory=ClusterConfig)  # task placement
    evaluate: bool = True  # evaluate against ground truth when the sequence has labels
    pictures: bool = True  # draw PNGs of the labels in sequences/<seq>/pictures/ (~4 s a run)
    force: bool = False  # recompute every stage even when its manifest matches
    only_chunks: tuple[int, ...] | None = None  # restrict the run to these chunk indices
    skip_bad_frames: bool = False  # leave unreadable frames out (listed in the summary, status
    # and evaluation) instead of failing the chunks that hold them
    verify: VerifyConfig = field(default_factory=VerifyConfig)  # checks before a skip
    lock: LockConfig = field(default_factory=LockConfig)  # one driver per store and sequence

    def __post_init__(self) -> None:
        validate(self)


def validate(cfg: JobConfig) -> None:
    """Raise ConfigError on values no stage could use."""
    if cfg.chunking.length_s <= 0:
        raise ConfigError(f"chunk length must be > 0 s, got {cfg.chunking.length_s}")
    if cfg.chunking.overlap_frames < 0:
        raise ConfigError(f"chunk overlap must be >= 0 frames, got {cfg.chunking.overlap_frames}")
    if cfg.semantics.source is None:
        raise ConfigError(f"name the 2D semantic source: --semantics {'|'.join(SEMANTIC_SOURCES)}"
                          " (oracle reads the ground truth: benchmarks only)")
    if cfg.semantics.source not in SEMANTIC_SOURCES:
        raise ConfigError(f"semantics source {cfg.semantics.source!r} not in {SEMANTIC_SOURCES}")
    if cfg.semantics.source == "segmenter" and not cfg.semantics.segmenter_model:
        raise ConfigError("--semantics segmenter needs --segmenter-model FILE.tflite")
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
    if cfg.cluster.train_cpus is not None and cfg.cluster.train_cpus < 1:
        raise ConfigError(f"--train-cpus must be >= 1, got {cfg.cluster.train_cpus}")
    if cfg.extract.frames_per_batch < 1:
        raise ConfigError(f"frames per batch must be >= 1, got {cfg.extract.frames_per_batch}")
    validate_running(cfg)


def validate_running(cfg: JobConfig) -> None:
    """Raise ConfigError on connection, verification, checkpoint and lock settings that cannot
    work."""
    if cfg.cluster.connect_timeout_s <= 0:
        raise ConfigError(f"--connect-timeout must be > 0 s, got {cfg.cluster.connect_timeout_s}")
    if cfg.verify.mode not in VERIFY_MODES:
        raise ConfigError(f"--verify must be one of {VERIFY_MODES}, got {cfg.verify.mode!r}")
    if cfg.checkpoints.every_steps is not None and cfg.checkpoints.every_steps < 1:
        raise ConfigError(f"--checkpoint-every must be >= 1 step, got "
                          f"{cfg.checkpoints.every_steps}")
    if cfg.checkpoints.upload_every_s < 0:
        raise ConfigError(f"--checkpoint-upload-s must be >= 0 s, got "
                          f"{cfg.checkpoints.upload_every_s}")
    if cfg.lock.lease_s <= 0 or cfg.lock.poll_s <= 0:
        raise ConfigError(f"lock lease and poll times must be > 0 s, got {cfg.lock.lease_s}, "
                          f"{cfg.lock.poll_s}")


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
    the job's voxel size, probability output, occupancy geometry, geometry filter, view check and
    completion switch."""
    from splatlabel.extract import DEFAULT, with_voxel_size

    config = with_voxel_size(DEFAULT, settings.voxel_size)
    points = dataclasses.replace(config.points, keep_probs=settings.keep_probabilities)
    occupancy = dataclasses.replace(config.occupancy, geometry=settings.occupancy_geometry)
    view_check = dataclasses.replace(config.view_check, enabled=settings.view_check)
    completion = dataclasses.replace(config.completion,
                                     enabled=config.completion.enabled and settings.completion)
    return dataclasses.replace(config, points=points, occupancy=occupancy, view_check=view_check,
                               completion=completion, geometry_filter=settings.geometry_filter)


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
    """Whether the job runs the per-chunk `views` stage: the view check and the geometric
    completion of unseen points only concern point labels, so it is needed when point labels
    are written and the resolved library config has either on."""
    config = library_extract_config(cfg.extract)
    return ("points" in cfg.extract.outputs
            and (config.view_check.enabled or config.completion.enabled))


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
        # the frame check only when on, so stores made before it keep their split hash
        "split": lambda: {"chunking": cfg.chunking} | (
            {"skip_bad_frames": True} if cfg.skip_bad_frames else {}),
        # the preset fixes the training cameras and resolution the soft labels are stored at;
        # the model and class map files enter by content, so replacing either recomputes
        "precompute": lambda: {"semantics": cfg.semantics, "preset": cfg.training.preset,
                               **semantics_files(cfg.semantics)},
        "train": lambda: {"training": dataclasses.replace(cfg.training, resume=True),
                          "library": library_train_config(cfg.training)},
        # the views vote with the library's voting settings through the training cameras, and
        # fit the completion of the points they never saw
        "views": lambda: {"voting": library_extract_config(cfg.extract).view_check.voting,
                          "cams": library_train_config(cfg.training).data.cams,
                          **completion_settings(cfg)},
        "transients": transients,
        "extract": labelling,
        "stitch": labelling,  # the same settings label the overlap frames
        "evaluate": dict,
        "pictures": lambda: picture_settings(cfg),
    }
    if stage not in parts:
        raise ConfigError(f"unknown stage {stage!r}")
    return to_jsonable(parts[stage]())


def completion_settings(cfg: JobConfig) -> dict[str, Any]:
    """The completion settings when it is on (nothing otherwise, so stores made before it
    existed keep their views hashes when it is off)."""
    completion = library_extract_config(cfg.extract).completion
    return {"completion": completion} if completion.enabled else {}


def semantics_files(sem: SemanticsConfig) -> dict[str, str]:
    """sha256 of the files the 2D source reads its behaviour from (segmenter: model and class
    map); empty for the other sources."""
    if sem.source != "segmenter":
        return {}
    from splatlabel.semantics.segmenter import default_classmap_path

    classes = sem.segmenter_classes or str(default_classmap_path())
    return {"files": {"model": content_hash(str(sem.segmenter_model)),
                      "classes": content_hash(classes)}}


def content_hash(path: str) -> str:
    """sha256 of a file (path or store URI), cached by (path, size, mtime); "missing" when it
    is not a file (the source itself reports that, naming the flag)."""
    if "://" in path:
        from .store import split_file_uri

        store, name = split_file_uri(path)
        return store.sha256(name) if store.exists(name) else "missing"
    try:
        stat = os.stat(path)
    except OSError:
        return "missing"
    return _cached_file_hash(path, stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=32)
def _cached_file_hash(path: str, size: int, mtime_ns: int) -> str:
    from splatlabel.semantics.litert import file_sha256

    return file_sha256(path)


def stage_config_hash(cfg: JobConfig, stage: str) -> str:
    """Hash of stage_settings(cfg, stage)."""
    return stable_hash(stage_settings(cfg, stage))


def tiny_job(sequence: str, store: str, **overrides: Any) -> JobConfig:
    """Preset: the `tiny` training preset, oracle semantics, 1 s chunks (tests, benchmark, --demo:
    3 chunks for 30 frames at 10 Hz)."""
    base = JobConfig(
        sequence=sequence, store=store,
        chunking=ChunkingConfig(length_s=1.0, overlap_frames=2),
        semantics=SemanticsConfig(source="oracle"),
        training=TrainingConfig(preset="tiny"),
        extract=ExtractConfig(frames_per_batch=4))
    return dataclasses.replace(base, **overrides)


def picture_settings(cfg: JobConfig) -> dict[str, Any]:
    """What the pictures depend on besides their inputs: the library's picture settings and the
    input sequence, which their index records for the viewer."""
    from splatlabel.view.pictures import DEFAULT_PICTURES

    return {"library": DEFAULT_PICTURES, "input": cfg.sequence}
