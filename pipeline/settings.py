"""The pipeline's own settings in the job's configuration tree (pipeline.config.JobConfig):
what the library has no notion of. No library import, so that `status`, the lock and the
cluster connection read them without loading torch."""

from __future__ import annotations

from dataclasses import dataclass

OUTPUT_KINDS = ("points", "occupancy")  # what the extract stage can write
VERIFY_MODES = ("auto", "size", "sha256")  # how a re-run checks committed files (VerifyConfig)


@dataclass(frozen=True)
class JobOutputConfig:
    """Which outputs the extract stage writes, and how its work is batched."""

    kinds: tuple[str, ...] = OUTPUT_KINDS  # which outputs to write, subset of OUTPUT_KINDS
    frames_per_batch: int = 8  # frames per extract task (tasks of one chunk run in parallel)


@dataclass(frozen=True)
class CheckpointConfig:
    """Training checkpoints (pipeline/checkpoints.py): written on the training node every
    `train.checkpoint_every` steps and copied into the store, so that a chunk retried on another
    node (a reclaimed spot worker) resumes from the latest copy. A resume is bit-identical, so
    none of it changes results or enters a stage hash."""

    resume: bool = True  # a retried chunk resumes from its latest checkpoint, on its node or in
    # the store (off: retrain from step 0)
    upload_every_s: float = 300.0  # a checkpoint is copied into the store when this long has
    # passed since the last copy began (the first always; 0 = every one); copies run beside
    # training, one at a time, so a preemption loses at most this plus the checkpoint cadence
    upload: bool = True  # copy checkpoints into the store (off: node-local only)


@dataclass(frozen=True)
class ClusterConfig:
    """How tasks are placed; none of it changes results, so none of it enters stage hashes."""

    address: str | None = None  # Ray address; None = "auto" under `ray job submit`, else embedded
    connect_timeout_s: float = 10.0  # seconds a Ray address (flag, RAY_ADDRESS, Ray's address
    # file) has to answer before the job exits naming it; a stale address would hang for minutes
    num_cpus: int | None = None  # CPUs of an embedded Ray (None = all)
    train_gpus: float | None = None  # GPUs per train task; None = 1 if the cluster has GPUs at
    # start, else 0 (set 1 on autoscaling clusters)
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


@dataclass(frozen=True)
class LockConfig:
    """The lock that lets one driver at a time run a sequence of a store (pipeline/lock.py)."""

    wait: bool = False  # wait for a running driver to end (then resume) instead of refusing
    lease_s: float = 60.0  # a driver whose heartbeat is older than this is judged dead
    poll_s: float = 2.0  # how often a waiting driver looks at the lock again
