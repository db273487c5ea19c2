"""Which 2D soft-semantics source feeds training, and its options (`splatlabel.semantics`)."""

from __future__ import annotations

from dataclasses import dataclass

from splatlabel.errors import ConfigError
from splatlabel.semantics.oracle import DEFAULT_NOISE, DEFAULT_SEED
from splatlabel.utils.configtree import config_path, require

# names splatlabel.semantics.get_source knows; none is a default: a job names its 2D source
SEMANTIC_SOURCES = ("segmenter", "sam3", "oracle", "parquet")
# The file each source reads (field, what it is, the job's short flag for it): a source named
# without its file fails here, before any stage runs.
SOURCE_FILES = {"segmenter": ("segmenter_model", "the .tflite model", "--segmenter-model FILE"),
                "sam3": ("sam3_checkpoint", "a local directory of SAM 3 weights",
                         "--sam3-checkpoint DIR"),
                "parquet": ("parquet_store", "the precomputed logits' store URI",
                            "--parquet-store URI")}


@dataclass(frozen=True)
class SemanticsConfig:
    """The 2D source and its files."""

    source: str | None = None
    """One of segmenter, sam3, oracle, parquet; required (the oracle reads the ground truth:
    benchmarks only)."""
    segmenter_model: str | None = None
    """.tflite segmentation model (source segmenter)."""
    segmenter_classes: str | None = None
    """Its class map file; none = the shipped Cityscapes map."""
    sam3_checkpoint: str | None = None
    """Local directory with SAM 3 weights (source sam3)."""
    oracle_noise: str = DEFAULT_NOISE
    """Noise preset of the oracle source (a key of splatlabel.semantics.noise.NOISE_PRESETS)."""
    parquet_store: str | None = None
    """Precomputed logits store URI (source parquet)."""
    seed: int = DEFAULT_SEED
    """Seed of the source's noise model."""

    def validate(self, where: str) -> None:
        """Raise ConfigError when the source is missing, unknown, or lacks the file it reads."""
        source = config_path(where, "source")
        if self.source is None:
            raise ConfigError(f"{source} is not set: name the 2D semantic source, one of "
                              f"{'|'.join(SEMANTIC_SOURCES)} (--semantics; oracle reads the "
                              "ground truth: benchmarks only)")
        require(self.source in SEMANTIC_SOURCES, where, "source",
                f"must be one of {SEMANTIC_SOURCES}", self.source)
        if self.source in SOURCE_FILES:
            name, what, flag = SOURCE_FILES[self.source]
            if not getattr(self, name):
                raise ConfigError(f"{source} {self.source} needs {config_path(where, name)}: "
                                  f"{what} ({flag})")
