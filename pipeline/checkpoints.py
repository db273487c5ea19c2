"""Training checkpoints in the shared store, so that a chunk retried on another node resumes.

The trainer writes `checkpoint.pt` into a node-local directory every N steps
(splatlabel.train.trainer; `train.checkpoint_every`) and resumes from it when present. A
reclaimed spot worker takes that directory with it, so each checkpoint is also offered to a
`CheckpointUploader`, which copies it into the store beside the train unit in a background
thread (training goes on), one copy at a time, the first one and then at most one per
`CheckpointConfig.upload_every_s`:

    work/<seq>/train/<unit>/_checkpoint/<key>/step-000000200.pt   the checkpoint after step 200
    work/<seq>/train/<unit>/_checkpoint/<key>/latest.json         its step, file, size, sha256

<key> hashes the train settings and inputs (as the node-local directory's name does), so a
checkpoint of other settings or soft labels is never resumed. `latest.json` is written only once
its file is complete (a PUT on S3 is atomic, a local store renames a temporary file) and a retry
checks the downloaded file's size and sha256 against it, so a half-written checkpoint is never
resumed; the older file is deleted after the pointer has moved on. A retry resumes from the
store's checkpoint when it is newer than its own node's (`restore_latest`); the unit's
checkpoints are deleted once it is committed (`clear_unit_checkpoints`). The train stage trains
through `checkpointed_training`, which ties these together.
"""

from __future__ import annotations

import json
import os
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from splatlabel.errors import DataError

from .config import stable_hash, stage_config_hash
from .stages import StageContext, cache_dir, hash_local
from .store import Store
from .units import unit_file

if TYPE_CHECKING:
    from splatlabel.model import GaussianModel
    from splatlabel.train import ChunkData, TrainConfig
    from splatlabel.train.callbacks import StepCallback
    from splatlabel.train.trainer import PhaseClock

CHECKPOINT_DIR = "_checkpoint"  # under the train unit's store directory
POINTER_NAME = "latest.json"  # names the newest complete checkpoint of a key
LOCAL_STEP_NAME = "checkpoint.step"  # beside the node-local checkpoint.pt: the step it holds
SNAPSHOT_PREFIX = "upload-"  # a hard link of the checkpoint being copied: the trainer replaces
# checkpoint.pt while the copy runs, the link keeps the bytes of the step being copied
KEY_CHARS = 16  # hex characters of the settings key in store paths
LOCAL_CACHE = "ckpt"  # folder of this node's cache holding the node-local checkpoint directories
TRAIN_STAGE = "train"  # the stage whose units write checkpoints
STORE_SOURCE, NODE_SOURCE = "store", "node"  # where a resumed training's checkpoint came from


@dataclass(frozen=True)
class StoredCheckpoint:
    """A complete checkpoint in the store, as its pointer names it."""

    step: int  # optimisation steps it holds
    file: str  # its store path
    size: int  # bytes
    sha256: str  # content hash


class CheckpointStore:
    """The store copies of one train unit's checkpoints under one settings key."""

    def __init__(self, store: Store, seq: str, unit: str, key: str):
        self.store = store
        self.root = unit_checkpoints(seq, unit)
        self.key = key[:KEY_CHARS]
        self.prefix = f"{self.root}/{self.key}"

    def latest(self) -> StoredCheckpoint | None:
        """The newest complete checkpoint, None when there is none (or its pointer is
        unreadable: then it is as if there were none)."""
        rel = f"{self.prefix}/{POINTER_NAME}"
        if not self.store.exists(rel):
            return None
        try:
            return StoredCheckpoint(**json.loads(self.store.read_bytes(rel)))
        except (DataError, ValueError, TypeError):
            return None

    def upload(self, local: Path, step: int) -> StoredCheckpoint:
        """Copy a complete local checkpoint in, then move the pointer to it, then delete the
        file it pointed to before."""
        previous = self.latest()
        stored = StoredCheckpoint(step, f"{self.prefix}/step-{step:09d}.pt", local.stat().st_size,
                                  hash_local(local))
        self.store.put_file(local, stored.file)
        self.store.write_bytes(f"{self.prefix}/{POINTER_NAME}", json.dumps(asdict(stored)).encode())
        if previous is not None and previous.file != stored.file:
            self.store.delete(previous.file)
        return stored

    def download(self, stored: StoredCheckpoint, target: Path) -> bool:
        """Copy `stored` onto `target` when the copy matches its size and sha256 (True);
        otherwise leave `target` as it was (False)."""
        part = target.with_name(f"{target.name}.part")
        try:
            self.store.get_file(stored.file, part)
        except OSError:  # deleted since the pointer was read (a newer one replaced it)
            part.unlink(missing_ok=True)
            return False
        if part.stat().st_size != stored.size or hash_local(part) != stored.sha256:
            part.unlink()
            return False
        part.replace(target)
        return True

    def clear_other_keys(self) -> None:
        """Delete the checkpoints of other settings: they can never be resumed."""
        for name in self.store.list_dirs(self.root):
            if name != self.key:
                self.store.delete(f"{self.root}/{name}")


def unit_checkpoints(seq: str, unit: str) -> str:
    """The store directory of a train unit's checkpoints."""
    return unit_file(seq, TRAIN_STAGE, unit, CHECKPOINT_DIR)


def clear_unit_checkpoints(store: Store, seq: str, unit: str) -> None:
    """Delete every store checkpoint of a train unit (once it is committed, or before a
    retraining from step 0)."""
    store.delete(unit_checkpoints(seq, unit))


def write_local_step(directory: Path, step: int) -> None:
    (directory / LOCAL_STEP_NAME).write_text(str(step))


def local_step(directory: Path) -> int:
    """The step of the node-local checkpoint: -1 when there is none, 0 when it is unknown (the
    trainer wrote the checkpoint but died before its step was recorded)."""
    from splatlabel.train.trainer import CHECKPOINT_NAME

    if not (directory / CHECKPOINT_NAME).is_file():
        return -1
    try:
        return int((directory / LOCAL_STEP_NAME).read_text())
    except (OSError, ValueError):
        return 0


def restore_latest(shared: CheckpointStore, local_dir: Path) -> dict[str, Any]:
    """Put the newest checkpoint where the trainer resumes from: the store's when it holds
    more steps than this node's own. Returns where it came from (`resume_source`, absent when
    training starts from step 0) and the download's seconds."""
    from splatlabel.train.trainer import CHECKPOINT_NAME

    mine = local_step(local_dir)
    stored = shared.latest()
    if stored is not None and stored.step > mine:
        started = time.perf_counter()
        local_dir.mkdir(parents=True, exist_ok=True)
        if shared.download(stored, local_dir / CHECKPOINT_NAME):
            write_local_step(local_dir, stored.step)
            return {"resume_source": STORE_SOURCE,
                    "checkpoint_download_s": round(time.perf_counter() - started, 3)}
    return {"resume_source": NODE_SOURCE} if mine >= 0 else {}


@dataclass
class CheckpointUploader:
    """Copies the trainer's checkpoints into the store beside training (`offer` is the
    trainer's on_checkpoint hook): the first one, then one whenever `every_s` has passed since
    the last copy began and none is running. A failed copy is recorded, never fatal: the
    training goes on and the next checkpoint is offered again."""

    target: CheckpointStore | None  # None: record the local step only, copy nothing
    every_s: float  # CheckpointConfig.upload_every_s
    seconds: list[float] = field(default_factory=list)  # wall seconds of each finished copy
    size: int = 0  # bytes of the last copy
    errors: list[str] = field(default_factory=list)  # failed copies
    thread: threading.Thread | None = None  # the running copy
    last_start: float | None = None  # monotonic time the last copy began

    def offer(self, step: int, path: Path) -> None:
        write_local_step(path.parent, step)
        if self.target is None or (self.thread is not None and self.thread.is_alive()):
            return
        now = time.monotonic()
        if self.last_start is not None and now - self.last_start < self.every_s:
            return
        snapshot = path.with_name(f"{SNAPSHOT_PREFIX}{step}.pt")
        snapshot.unlink(missing_ok=True)
        os.link(path, snapshot)
        self.last_start = now
        self.thread = threading.Thread(target=self.copy, args=(snapshot, step), daemon=True,
                                       name="checkpoint-upload")
        self.thread.start()

    def copy(self, snapshot: Path, step: int) -> None:
        started = time.perf_counter()
        try:
            self.size = self.target.upload(snapshot, step).size
            self.seconds.append(round(time.perf_counter() - started, 3))
        except Exception as exc:  # a store hiccup costs this copy, not the training
            self.errors.append(f"step {step}: {type(exc).__name__}: {exc}")
        finally:
            snapshot.unlink(missing_ok=True)

    def close(self) -> dict[str, Any]:
        """Wait for a running copy (nothing may write into the unit after it commits); what
        was copied, for the train manifest's timing."""
        if self.thread is not None:
            self.thread.join()
        copied = {"checkpoint_uploads": len(self.seconds), "checkpoint_bytes": self.size,
                  "checkpoint_upload_s": self.seconds}
        return copied | ({"checkpoint_upload_errors": self.errors} if self.errors else {})


def checkpoint_key(ctx: StageContext, inputs_digest: str) -> str:
    """What a chunk's training checkpoints belong to, its settings and inputs: a checkpoint of
    other soft labels or settings is never resumed."""
    return stable_hash([ctx.store.uri, ctx.seq, ctx.unit,
                        stage_config_hash(ctx.config, TRAIN_STAGE), inputs_digest])


def checkpoint_dir(key: str) -> Path:
    """A node-local directory that outlives the task, so a retry on the same node resumes its
    training without a download."""
    return cache_dir(LOCAL_CACHE, key)


TrainProgress = Callable[[int, int, dict[str, float]], None]  # (step, total, losses) per log


def checkpointed_training(ctx: StageContext, data: ChunkData, config: TrainConfig,
                          inputs_digest: str, progress: TrainProgress, clock: PhaseClock,
                          on_step: StepCallback | None = None
                          ) -> tuple[GaussianModel, dict[str, Any]]:
    """train_chunk with checkpoints every `train.checkpoint_every` steps, copied into the store
    so that a retry on any node resumes from the newest: (the model, where it resumed from and
    what was copied, for the manifest's timing). on_step: train_chunk's step callback."""
    from splatlabel.train import train_chunk

    settings = ctx.config.checkpoints
    key = checkpoint_key(ctx, inputs_digest)
    local, shared = checkpoint_dir(key), CheckpointStore(ctx.store, ctx.seq, ctx.unit, key)
    resumed: dict[str, Any] = {}
    if settings.resume:
        shared.clear_other_keys()
        resumed = restore_latest(shared, local)
    else:
        shutil.rmtree(local, ignore_errors=True)
        clear_unit_checkpoints(ctx.store, ctx.seq, ctx.unit)
    uploader = CheckpointUploader(shared if settings.upload else None, settings.upload_every_s)
    try:
        model = train_chunk(data, None, config, progress=progress, checkpoint_dir=local,
                            clock=clock, on_checkpoint=uploader.offer, on_step=on_step)
    finally:
        copied = uploader.close()
    shutil.rmtree(local, ignore_errors=True)
    if resumed:
        resumed["resumed_from_step"] = config.optim.steps - clock.steps
    return model, resumed | copied


def drop_training_checkpoints(ctx: StageContext) -> None:
    """A committed train unit's store checkpoints are of no more use (its after_commit)."""
    clear_unit_checkpoints(ctx.store, ctx.seq, ctx.unit)
