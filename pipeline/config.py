"""Resolving, recording and hashing a job's configuration tree (`JobConfig`, pipeline/job_tree.py).

`build_job` resolves a job from dotted-path values (a YAML file, tests, benchmarks) over the job
preset they name (pipeline/presets.py); `dump_job` writes the resolved tree that `build_job` reads
back unchanged. Stage hashes for the manifests: `stage_config_hash`.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import yaml

from splatlabel.errors import ConfigError
from splatlabel.semantics.config import SemanticsConfig
from splatlabel.train.config import TrainConfig
from splatlabel.utils.configtree import coerce, flatten, to_plain, with_values

from .job_tree import DEFAULT_PRESET, JobConfig
from .presets import DEMO_PRESET, preset_tree

PRESET_KEY = "preset"  # the value that picks the job preset every other value applies to
STAGE_HASHES_KEY = "stage_hashes"  # written beside the tree in config.yaml; not read back
# The training fields that change no result (logging, checkpoint cadence: a resume is
# bit-identical), left out of the train stage's hash.
TRAIN_UNHASHED = ("log_every", "checkpoint_every")


def resolve_job(values: Mapping[str, Any], base: Mapping[str, Any] | None = None) -> JobConfig:
    """The tree of dotted-path (or nested) `values` over `base` values over the job preset they
    name (the `preset` of `values`, else of `base`, else DEFAULT_PRESET), unchecked: every value
    replaces the preset's own. ConfigError names an unknown key and the nearest valid one."""
    merged = flatten(base or {}) | flatten(values)
    name = coerce(merged.pop(PRESET_KEY, DEFAULT_PRESET), str, PRESET_KEY)
    return with_values(preset_tree(name), merged)


def build_job(values: Mapping[str, Any], base: Mapping[str, Any] | None = None) -> JobConfig:
    """`resolve_job`, checked (`JobConfig.validate`)."""
    cfg = resolve_job(values, base)
    cfg.validate()
    return cfg


def tiny_job(sequence: str, store: str, values: Mapping[str, Any] | None = None,
             **fields: Any) -> JobConfig:
    """The `demo` preset's job over `sequence` into `store`, with dotted-path `values` and
    top-level `fields` (tests, benchmarks, --demo)."""
    return build_job({"sequence": sequence, "store": store, **(values or {}), **fields},
                     {PRESET_KEY: DEMO_PRESET})


def dump_job(cfg: JobConfig, hashes: Mapping[str, str] | None = None) -> str:
    """The resolved tree as YAML (every settable value; `build_job` reads it back unchanged),
    with the stage hashes it produced when given."""
    tree = to_plain(cfg)
    if hashes:
        tree[STAGE_HASHES_KEY] = dict(hashes)
    return yaml.safe_dump(tree, sort_keys=False, default_flow_style=False, width=100)


def read_config_file(path: str) -> dict[str, Any]:
    """The values of a YAML (or JSON) config file; ConfigError naming the file otherwise."""
    try:
        values = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML: {exc}") from None
    if not isinstance(values, dict):
        raise ConfigError(f"config file {path} must hold a mapping of settings")
    values.pop(STAGE_HASHES_KEY, None)  # what the run produced, not a setting
    return values


def stable_hash(value: Any) -> str:
    """sha256 of the canonical JSON form of a (dataclass) value: same settings, same hash."""
    text = json.dumps(to_plain(value), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def views_enabled(cfg: JobConfig) -> bool:
    """Whether the job runs the per-chunk `views` stage: the view check and the geometric
    completion of unseen points only concern point labels, so it is needed when point labels
    are written and either is on."""
    extract = cfg.extract
    return ("points" in cfg.outputs.kinds and (extract.view_check.enabled
                                               or extract.completion.enabled
                                               or extract.fusion.enabled
                                               or extract.shapes.enabled))


def transients_enabled(cfg: JobConfig) -> bool:
    """Whether the job runs the per-chunk `transients` stage: the free-space count only sorts the
    carried LiDAR returns of LiDAR-based occupancy, so it is needed when occupancy is written
    from the returns with free-space carving on."""
    return ("occupancy" in cfg.outputs.kinds and cfg.extract.occupancy.geometry == "lidar"
            and cfg.extract.carry.carve_free_space)


def hashed_training(cfg: JobConfig) -> dict[str, Any]:
    """The training settings a trained model depends on (TRAIN_UNHASHED left out)."""
    tree = to_plain(cfg.train)
    return {k: v for k, v in tree.items() if k not in TRAIN_UNHASHED}


def stage_settings(cfg: JobConfig, stage: str) -> dict[str, Any]:
    """The part of the config a stage's output depends on; only that enters its manifest hash.

    Keeping the parts separate means a changed voxel size re-runs extraction, not training.
    """
    def labelling() -> dict[str, Any]:
        return {"extract": cfg.extract, "outputs": cfg.outputs.kinds}

    parts: dict[str, Callable[[], dict[str, Any]]] = {
        # the frame check only when on, so stores made without it keep their split hash
        "split": lambda: {"chunking": cfg.chunking} | (
            {"skip_bad_frames": True} if cfg.skip_bad_frames else {}),
        # the soft labels are stored at the training cameras and resolution; the model and
        # class map files enter by content, so replacing either recomputes
        "precompute": lambda: {"semantics": cfg.semantics, "data": cfg.train.data,
                               **semantics_files(cfg.semantics)},
        "train": lambda: {"train": hashed_training(cfg)},
        # the views vote with the voting settings through the training cameras, and fit the
        # completion of the points they never saw
        "views": lambda: {"voting": cfg.extract.view_check.voting, "cams": cfg.train.data.cams,
                          **completion_settings(cfg), **fusion_settings(cfg),
                          **shape_settings(cfg)},
        # the count reads the kept returns (stride) and the sweeps' free space, nothing else
        "transients": lambda: {"stride": cfg.extract.carry.stride,
                               "free_space": cfg.extract.carry.free_space},
        "extract": labelling,
        "stitch": labelling,  # the same settings label the overlap frames
        "evaluate": dict,
        "pictures": lambda: picture_settings(cfg),
    }
    if stage not in parts:
        raise ConfigError(f"unknown stage {stage!r}")
    return to_plain(parts[stage]())


def completion_settings(cfg: JobConfig) -> dict[str, Any]:
    """The completion settings when it is on (nothing otherwise)."""
    completion = cfg.extract.completion
    return {"completion": completion} if completion.enabled else {}


def shape_settings(cfg: JobConfig) -> dict[str, Any]:
    """What the views unit's shape evidence depends on, when the shape checks are on: the
    column's radii and band, the completion's voxels and ground cells the heights use and the
    object categories its stored alternative leaves out (the checks' thresholds only enter
    extraction)."""
    shapes, done = cfg.extract.shapes, cfg.extract.completion
    if not shapes.enabled:
        return {}
    return {"shape_evidence": {
        "column": [shapes.column_inner_m, shapes.column_outer_m, shapes.column_band_m],
        "ground": [done.voxel_size, done.ground_cell, done.ground_percentile],
        "objects": shapes.object_categories}}


def fusion_settings(cfg: JobConfig) -> dict[str, Any]:
    """How many of the views' classes the views unit stores per point, when fusion is on (the
    fusion's weight only enters extraction)."""
    fusion = cfg.extract.fusion
    return {"fusion_top_k": fusion.top_k} if fusion.enabled else {}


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


def stage_hashes(cfg: JobConfig, stages: tuple[str, ...]) -> dict[str, str]:
    """stage -> its config hash, for the stages named."""
    return {stage: stage_config_hash(cfg, stage) for stage in stages}


def training_copy(cfg: JobConfig) -> TrainConfig:
    """A deep copy of the job's training config, safe for a stage to modify."""
    return copy.deepcopy(cfg.train)


def picture_settings(cfg: JobConfig) -> dict[str, Any]:
    """What the pictures depend on besides their inputs: the library's picture settings and the
    input sequence, which their index records for the viewer."""
    from splatlabel.view.pictures import DEFAULT_PICTURES

    return {"library": DEFAULT_PICTURES, "input": cfg.sequence}
