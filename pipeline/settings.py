"""The pipeline's own settings in the job's configuration tree (`pipeline.job_tree.JobConfig`):
what the library has no notion of. Each checks its values (`validate(where)`, errors naming the
dotted path). No library import beyond the config-tree helpers, so that `status`, the lock and the
cluster connection read them without loading torch."""

from __future__ import annotations

from dataclasses import dataclass

from splatlabel.utils.configtree import require

OUTPUT_KINDS = ("points", "occupancy")  # what the extract stage can write
VERIFY_MODES = ("auto", "size", "sha256")  # how a re-run checks committed files (VerifyConfig)


@dataclass(frozen=True)
class JobOutputConfig:
    """Which outputs the extract stage writes, and how its work is batched."""

    kinds: tuple[str, ...] = OUTPUT_KINDS
    """Which outputs to write, a subset of points, occupancy."""
    frames_per_batch: int = 8
    """Frames per extract task (the tasks of one chunk run in parallel)."""

    def validate(self, where: str) -> None:
        """Raise ConfigError on an empty or unknown output kind or an empty batch."""
        require(bool(self.kinds) and set(self.kinds) <= set(OUTPUT_KINDS), where, "kinds",
                f"must be a non-empty subset of {OUTPUT_KINDS}", self.kinds)
        require(self.frames_per_batch >= 1, where, "frames_per_batch", "must be >= 1",
                self.frames_per_batch)


@dataclass(frozen=True)
class CheckpointConfig:
    """Training checkpoints (pipeline/checkpoints.py): written on the training node every
    `train.checkpoint_every` steps and copied into the store, so that a chunk retried on another
    node (a reclaimed spot worker) resumes from the latest copy. A resume is bit-identical, so
    none of it changes results or enters a stage hash."""

    resume: bool = True
    """A retried chunk resumes from its latest checkpoint, on its node or in the store (off:
    retrain from step 0)."""
    upload_every_s: float = 300.0
    """A checkpoint is copied into the store when this long has passed since the last copy
    began (the first always; 0 = every one); copies run beside training, one at a time, so a
    preemption loses at most this plus the checkpoint cadence."""
    upload: bool = True
    """Copy checkpoints into the store (off: node-local only)."""

    def validate(self, where: str) -> None:
        """Raise ConfigError on a negative upload interval."""
        require(self.upload_every_s >= 0, where, "upload_every_s", "must be >= 0 s",
                self.upload_every_s)


@dataclass(frozen=True)
class ClusterConfig:
    """How tasks are placed; none of it changes results, so none of it enters stage hashes."""

    address: str | None = None
    """Ray address; none = "auto" under `ray job submit`, else an embedded Ray."""
    connect_timeout_s: float = 10.0
    """Seconds a Ray address (flag, RAY_ADDRESS, Ray's address file) has to answer before the
    job exits naming it; a stale address would hang for minutes."""
    num_cpus: int | None = None
    """CPUs of an embedded Ray (none = all)."""
    train_gpus: float | None = None
    """GPUs per train task; none = 1 if the cluster has GPUs at start, else 0 (set 1 on
    autoscaling clusters)."""
    train_cpus: int | None = None
    """CPUs (torch threads) per train task; none = the largest node's CPUs shared among the
    chunks to train, so a lone chunk uses the whole machine."""
    max_retries: int = 3
    """Retries of a task after a system failure (killed worker, lost node)."""
    share_cores: bool = True
    """Trainings on one machine (this job's or any other's) that together ask for more threads
    than it has cores each take their share of the cores (splatlabel.train.core_share); a
    training alone keeps its threads."""

    def validate(self, where: str) -> None:
        """Raise ConfigError on a train task without CPUs or a connection without time."""
        require(self.train_cpus is None or self.train_cpus >= 1, where, "train_cpus",
                "must be >= 1", self.train_cpus)
        require(self.connect_timeout_s > 0, where, "connect_timeout_s", "must be > 0 s",
                self.connect_timeout_s)


@dataclass(frozen=True)
class VerifyConfig:
    """How a re-run checks a committed unit's files against its manifest before skipping it
    (a mismatch recomputes the unit); none of it changes results."""

    mode: str = "auto"
    """One of auto, size, sha256: size (sizes only), sha256 (sizes and content), auto (sha256 on
    a local store holding at most hash_limit_bytes, else sizes)."""
    hash_limit_bytes: int = 2 << 30
    """Auto: the largest local store hashed on every re-run."""

    def validate(self, where: str) -> None:
        """Raise ConfigError on an unknown mode."""
        require(self.mode in VERIFY_MODES, where, "mode", f"must be one of {VERIFY_MODES}",
                self.mode)


@dataclass(frozen=True)
class LockConfig:
    """The lock that lets one driver at a time run a sequence of a store (pipeline/lock.py)."""

    wait: bool = False
    """Wait for a running driver to end (then resume) instead of refusing."""
    lease_s: float = 60.0
    """A driver whose heartbeat is older than this is judged dead."""
    poll_s: float = 2.0
    """How often a waiting driver looks at the lock again."""

    def validate(self, where: str) -> None:
        """Raise ConfigError on a lease or poll time that is not positive."""
        require(self.lease_s > 0, where, "lease_s", "must be > 0 s", self.lease_s)
        require(self.poll_s > 0, where, "poll_s", "must be > 0 s", self.poll_s)
