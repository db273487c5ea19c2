"""Which 2D soft-semantics source feeds training, and its options (`splatlabel.semantics`)."""

from __future__ import annotations

from dataclasses import dataclass

from splatlabel.errors import ConfigError
from splatlabel.semantics.oracle import DEFAULT_NOISE, DEFAULT_SEED

# names splatlabel.semantics.get_source knows; none is a default: a job names its 2D source
SEMANTIC_SOURCES = ("segmenter", "sam3", "oracle", "parquet")


@dataclass(frozen=True)
class SemanticsConfig:
    """The 2D source and its files."""

    source: str | None = None  # one of SEMANTIC_SOURCES; required (the oracle reads the GT)
    segmenter_model: str | None = None  # .tflite segmentation model (source "segmenter")
    segmenter_classes: str | None = None  # its class map file; None = the shipped Cityscapes map
    sam3_checkpoint: str | None = None  # local directory with SAM 3 weights (source "sam3")
    oracle_noise: str = DEFAULT_NOISE  # noise preset of the oracle source (NOISE_PRESETS key)
    parquet_store: str | None = None  # precomputed logits store URI (source "parquet")
    seed: int = DEFAULT_SEED  # seed of the source's noise model


def validate(sem: SemanticsConfig) -> None:
    """Raise ConfigError when the source is missing, unknown, or lacks the file it reads."""
    if sem.source is None:
        raise ConfigError(f"name the 2D semantic source: --semantics {'|'.join(SEMANTIC_SOURCES)}"
                          " (oracle reads the ground truth: benchmarks only)")
    if sem.source not in SEMANTIC_SOURCES:
        raise ConfigError(f"semantics source {sem.source!r} not in {SEMANTIC_SOURCES}")
    needs = {"segmenter": ("segmenter_model", "--segmenter-model FILE.tflite"),
             "sam3": ("sam3_checkpoint", "--sam3-checkpoint DIR (local SAM 3 weights)"),
             "parquet": ("parquet_store", "--parquet-store URI (precomputed logits)")}
    if sem.source in needs:
        name, flag = needs[sem.source]
        if not getattr(sem, name):
            raise ConfigError(f"--semantics {sem.source} needs {flag}")
