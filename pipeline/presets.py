"""The job presets: named, complete job trees a run starts from (`--preset NAME`, a config file's
`preset:`); every value given then replaces the preset's own.

`tiny`, `small` and `default` are the default job with the training preset of that name
(splatlabel/train/config.py), so `--preset NAME` keeps naming the training a job runs; `demo` is
the tiny job `--demo` and the tests run (oracle semantics, 1 s chunks).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

from splatlabel.data.chunks import ChunkConfig
from splatlabel.errors import ConfigError
from splatlabel.semantics.config import SemanticsConfig
from splatlabel.train.config import get_preset

from .job_tree import DEFAULT_PRESET, JobConfig
from .settings import JobOutputConfig

DEMO_PRESET = "demo"  # the job --demo runs: its synthetic sequence's 30 frames make 3 chunks
DEMO_CHUNK_S = 1.0  # s: 10 frames at 10 Hz, so that 30 frames make 3 chunks and 2 overlaps
DEMO_OVERLAP_FRAMES = 2  # frames two demo chunks share (the default 10 would be a whole chunk)
DEMO_FRAMES_PER_BATCH = 4  # frames per extract task: the demo's chunks split into a few tasks


@dataclass(frozen=True)
class JobPreset:
    """A named job tree."""

    name: str
    """What --preset and a config file's `preset:` call it."""
    description: str
    """One line for --help."""
    config: JobConfig
    """The complete tree (its `preset` field is `name`)."""


def with_training(name: str) -> JobConfig:
    """The default job with the training preset `name`."""
    return JobConfig(preset=name, train=get_preset(name))


def demo_job() -> JobConfig:
    """The tiny job of --demo and the tests: tiny training, oracle semantics, 1 s chunks."""
    return JobConfig(preset=DEMO_PRESET, train=get_preset("tiny"),
                     semantics=SemanticsConfig(source="oracle"),
                     chunking=ChunkConfig(length_s=DEMO_CHUNK_S,
                                          overlap_frames=DEMO_OVERLAP_FRAMES),
                     outputs=JobOutputConfig(frames_per_batch=DEMO_FRAMES_PER_BATCH))


JOB_PRESETS: dict[str, JobPreset] = {preset.name: preset for preset in (
    JobPreset(DEFAULT_PRESET, "the default job: small training, sized for the CPU and measured "
              "on the synthetic and the real sequences", JobConfig()),
    JobPreset("tiny", "the default job with tiny training: one camera, 6k-9k Gaussians "
              "(tests, quick checks)", with_training("tiny")),
    JobPreset("default", "the default job with the paper-scale training (30k steps; meant for a "
              "GPU)", with_training("default")),
    JobPreset(DEMO_PRESET, "what --demo runs: tiny training, oracle semantics, 1 s chunks "
              "overlapping by 2 frames, 4 frames per extract task", demo_job()),
)}


def preset_tree(name: str) -> JobConfig:
    """A fresh (deep) copy of the named preset's tree, safe to modify; ConfigError lists the
    presets otherwise."""
    if name not in JOB_PRESETS:
        raise ConfigError(f"unknown job preset {name!r}; expected one of {sorted(JOB_PRESETS)}")
    return copy.deepcopy(JOB_PRESETS[name].config)

