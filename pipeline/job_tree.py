"""The job's configuration tree: the library's configs composed with the pipeline's own.

`JobConfig` holds the library's dataclasses (`ChunkConfig`, `SemanticsConfig`, `TrainConfig`,
`ExtractConfig`) as they are, so each default is declared once, in the library; the pipeline adds
only what the library has no notion of (which outputs, batching, checkpoints, cluster, resume).
Every field is documented by its docstring, which the command line shows as its help. Each config
checks its own values (`validate(where)`, errors naming the dotted path); `JobConfig.validate`
calls them all.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from splatlabel.data.chunks import ChunkConfig
from splatlabel.errors import ConfigError
from splatlabel.extract.config import DEFAULT as EXTRACT_DEFAULT
from splatlabel.extract.config import ExtractConfig, with_voxel_size
from splatlabel.semantics.config import SemanticsConfig
from splatlabel.train.config import TrainConfig, get_preset
from splatlabel.utils.configtree import OWN_OPTION, config_path, require

from .settings import CheckpointConfig, ClusterConfig, JobOutputConfig, LockConfig, VerifyConfig

DEFAULT_PRESET = "small"  # the job preset (and its training preset) a job starts from: the one
# the CPU benchmarks measured on the synthetic and the real sequences (benchmarks/README.md)
# The groups that check themselves, in the order their errors are reported.
CHECKED_GROUPS = ("chunking", "semantics", "train", "outputs", "cluster", "verify", "checkpoints",
                  "lock", "extract")


def default_training() -> TrainConfig:
    """The training of the default job: a fresh copy of the default preset's."""
    return get_preset(DEFAULT_PRESET)


@dataclass(frozen=True)
class JobConfig:
    """Everything one `label_sequence` run needs."""

    sequence: str | None = None
    """Input sequence directory or URI (.../sequences/<seq>)."""
    store: str | None = None
    """Output store URI: a local path or s3://bucket/prefix."""
    preset: str = field(default=DEFAULT_PRESET, metadata={OWN_OPTION: "--preset"})
    """The job preset this tree started from (pipeline/presets.py): a config file's or the
    command line's preset picks the whole tree, and every other value given replaces its own."""
    chunking: ChunkConfig = field(default_factory=ChunkConfig)
    """Chunk cutting."""
    semantics: SemanticsConfig = field(default_factory=SemanticsConfig)
    """2D soft labels."""
    train: TrainConfig = field(default_factory=default_training)
    """Chunk training."""
    extract: ExtractConfig = EXTRACT_DEFAULT
    """Label extraction."""
    voxel_size: float | None = None
    """Occupancy voxel edge in metres, set on extract.occupancy.grid keeping its extent (the SSC
    grid: 0.2); none = the grid as it is given."""
    outputs: JobOutputConfig = field(default_factory=JobOutputConfig)
    """What is written."""
    checkpoints: CheckpointConfig = field(default_factory=CheckpointConfig)
    """Training resume."""
    cluster: ClusterConfig = field(default_factory=ClusterConfig)
    """Task placement."""
    verify: VerifyConfig = field(default_factory=VerifyConfig)
    """Checks before a skip."""
    lock: LockConfig = field(default_factory=LockConfig)
    """One driver per store and sequence."""
    evaluate: bool = True
    """Evaluate against the ground truth when the sequence has labels."""
    pictures: bool = True
    """Draw PNGs of the labels in sequences/<seq>/pictures/ (about 4 s a run)."""
    force: bool = False
    """Recompute every stage even when its manifest matches."""
    only_chunks: tuple[int, ...] | None = None
    """Restrict the run to these chunk indices."""
    skip_bad_frames: bool = False
    """Leave unreadable frames out (listed in the summary, status and evaluation) instead of
    failing the chunks that hold them."""

    def __post_init__(self) -> None:
        # The one place voxel_size acts: every way a tree is built (dotted values, the command
        # line, a config file read back) passes here, after all its other values are set.
        if self.voxel_size is not None:
            require(self.voxel_size > 0, "", "voxel_size", "must be > 0 m", self.voxel_size)
            object.__setattr__(self, "extract", with_voxel_size(self.extract, self.voxel_size))

    def validate(self, where: str = "") -> None:
        """Raise ConfigError on values no stage could use, naming the dotted path."""
        if not self.sequence or not self.store:
            raise ConfigError(f"{config_path(where, 'sequence')} and "
                              f"{config_path(where, 'store')} must be set: a job needs its input "
                              "and its store (--sequence DIR_OR_URI --out STORE)")
        for name in CHECKED_GROUPS:
            getattr(self, name).validate(config_path(where, name))
        # the checkpoint cadence is the job's check, not the training's: the trainer reads it only
        # when given a checkpoint directory, which a job always gives
        require(self.train.checkpoint_every >= 1, config_path(where, "train"), "checkpoint_every",
                "must be >= 1 step", self.train.checkpoint_every)
