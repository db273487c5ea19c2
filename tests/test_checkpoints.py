"""Training checkpoints in the shared store (pipeline/checkpoints.py): copied beside training,
atomic (a pointer written last, checked by size and sha256), and resumed by a retry on another
node. The multi-node lane (tests/test_multinode.py) kills a real node; here "another node" is
another node-local cache directory."""

from __future__ import annotations

import json
from pathlib import Path

from pipeline.checkpoints import (
    CheckpointStore,
    CheckpointUploader,
    local_step,
    restore_latest,
    write_local_step,
)
from pipeline.config import tiny_job
from pipeline.manifest import DONE, FAILED
from pipeline.stages import CACHE_ENV, StageSpec
from pipeline.store import Store

CHECKPOINT_NAME = "checkpoint.pt"  # what the trainer writes (splatlabel.train.trainer)


def write_checkpoint(directory: Path, step: int) -> Path:
    """What the trainer does: the step's bytes under a temporary name, then a rename."""
    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / f"{CHECKPOINT_NAME}.tmp"
    tmp.write_bytes(f"step {step} ".encode() * 1000)
    tmp.replace(directory / CHECKPOINT_NAME)
    return directory / CHECKPOINT_NAME


def test_uploads_the_first_then_one_per_interval_and_keeps_only_the_newest(tmp_path):
    shared = CheckpointStore(Store(str(tmp_path / "store")), "00", "003", "k" * 64)
    local = tmp_path / "node"
    every = CheckpointUploader(shared, every_s=0.0)
    for step in (10, 20, 30):
        every.offer(step, write_checkpoint(local, step))
        every.thread.join()  # the copy runs beside training; one at a time
    copied = every.close()
    latest = shared.latest()
    assert latest.step == 30 and copied["checkpoint_uploads"] == 3
    assert shared.store.read_bytes(latest.file) == (local / CHECKPOINT_NAME).read_bytes()
    assert copied["checkpoint_bytes"] == latest.size == (local / CHECKPOINT_NAME).stat().st_size
    names = sorted(e.path.rsplit("/", 1)[1] for e in shared.store.list_files(shared.prefix))
    assert names == ["latest.json", "step-000000030.pt"]  # the older copies are gone
    assert local_step(local) == 30 and not list(local.glob("upload-*"))  # snapshots removed
    throttled = CheckpointUploader(shared, every_s=3600.0)
    for step in (40, 50):
        throttled.offer(step, write_checkpoint(local, step))
        throttled.thread.join()
    assert throttled.close()["checkpoint_uploads"] == 1 and shared.latest().step == 40
    assert local_step(local) == 50  # the node-local checkpoint is always the newest


def test_a_retry_takes_the_newer_checkpoint_and_never_a_damaged_copy(tmp_path):
    store = Store(str(tmp_path / "store"))
    shared = CheckpointStore(store, "00", "003", "a" * 64)
    uploader = CheckpointUploader(shared, every_s=0.0)
    uploader.offer(20, write_checkpoint(tmp_path / "first-node", 20))
    uploader.close()
    other = tmp_path / "other-node"
    assert restore_latest(shared, other)["resume_source"] == "store"
    assert (other / CHECKPOINT_NAME).read_bytes() == store.read_bytes(shared.latest().file)
    assert local_step(other) == 20
    ahead = tmp_path / "node-ahead"
    write_checkpoint(ahead, 30)
    write_local_step(ahead, 30)
    assert restore_latest(shared, ahead) == {"resume_source": "node"}
    assert (ahead / CHECKPOINT_NAME).read_bytes().startswith(b"step 30")
    # a copy whose bytes differ from its pointer (same size) is never resumed
    damaged = bytearray(store.read_bytes(shared.latest().file))
    damaged[0] ^= 1
    store.write_bytes(shared.latest().file, bytes(damaged))
    assert restore_latest(shared, tmp_path / "fresh-node") == {}
    assert not (tmp_path / "fresh-node" / CHECKPOINT_NAME).exists()
    store.write_bytes(f"{shared.prefix}/latest.json", b"{not json")  # a torn pointer: none
    assert shared.latest() is None
    # checkpoints of other settings are deleted, this key's kept
    stale = CheckpointStore(store, "00", "003", "b" * 64)
    store.write_bytes(f"{stale.prefix}/latest.json", json.dumps({"step": 1}).encode())
    shared.clear_other_keys()
    assert store.list_dirs(shared.root) == [shared.key]


class Crash(Exception):
    """Stands for the node going away mid-training."""


class CrashingProgress:
    """A progress actor stand-in whose `record.remote` raises once training passes a step."""

    def __init__(self, at_step: int):
        self.at_step = at_step
        self.record = self

    def remote(self, kind, stage, unit, values):
        if kind == "train" and values["iteration"] >= self.at_step:
            raise Crash(f"node lost at step {values['iteration']}")


def training_stages(crash_at: int | None) -> dict[str, StageSpec]:
    """The real split, precompute and train stages; labelling units do nothing (not tested
    here). With `crash_at`, training dies once it reports that step."""
    from pipeline.library import STAGES, train_stage

    def train(ctx, inputs):
        if crash_at is not None:
            ctx.progress = CrashingProgress(crash_at)
        return train_stage(ctx, inputs)

    stages = {name: STAGES[name] for name in ("split", "precompute")}
    stages["train"] = StageSpec("train", train, STAGES["train"].requires,
                                after_commit=STAGES["train"].after_commit)
    stages["extract"] = StageSpec("extract", lambda ctx, inputs: {})
    return stages


def train_job(seq: Path, store: Path):
    """One chunk, 30 tiny steps, a checkpoint every 10 steps, each copied into the store."""
    return tiny_job(str(seq), str(store), {
        "train.optim.steps": 30, "train.checkpoint_every": 10, "checkpoints.upload_every_s": 0.0,
        "chunking.length_s": 100.0, "outputs.frames_per_batch": 10, "outputs.kinds": ("points",),
        "extract.view_check.enabled": False, "extract.completion.enabled": False},
        evaluate=False, pictures=False)


def test_a_retry_on_another_node_resumes_from_the_store_to_the_same_model(tmp_path, monkeypatch):
    from pipeline.job import run_job
    from splatlabel.data.synthetic import generate_sequence

    seq = generate_sequence(tmp_path / "input", preset="tiny", seed=0, frames=8)
    store = tmp_path / "store"
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "node-a"))
    lost = run_job(train_job(seq, store), training_stages(crash_at=25), executor="inline")
    assert lost.results["train/000"].status == FAILED and "Crash" in lost.results["train/000"].error
    shared = CheckpointStore(Store(str(store)), "00", "000", "")
    pointers = [e.path for e in shared.store.list_files(shared.root) if e.path.endswith(".json")]
    assert len(pointers) == 1  # one settings key; its latest copy is what a retry resumes
    copied = json.loads(shared.store.read_bytes(pointers[0]))["step"]
    assert copied in (10, 20)  # a copy still running at step 20 skips that one
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "node-b"))  # the retry runs elsewhere
    resumed = run_job(train_job(seq, store), training_stages(crash_at=None), executor="inline")
    train = resumed.results["train/000"]
    assert train.status == DONE
    phases = train.manifest.timing["phases"]
    assert phases["resume_source"] == "store" and phases["resumed_from_step"] == copied
    assert phases["steps_run"] == 30 - copied
    assert not shared.store.exists(shared.root)  # dropped once the unit committed
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "node-c"))
    whole = run_job(train_job(seq, tmp_path / "uninterrupted"), training_stages(None),
                    executor="inline")
    model = "work/00/train/000/gaussians.parquet"
    assert "resume_source" not in whole.results["train/000"].manifest.timing["phases"]
    assert (store / model).read_bytes() == (tmp_path / "uninterrupted" / model).read_bytes()
