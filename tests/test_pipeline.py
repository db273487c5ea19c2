"""The Ray pipeline backbone end to end: DAG, store, resume, faults, retries, progress.

The stage functions here are test doubles (small deterministic files derived from their inputs), so
the orchestration is tested independently of the library stages; `test_real_stage_table_*` checks
the real table.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.config import JobConfig, build_job, stage_config_hash
from pipeline.faults import FAULTS_ENV
from pipeline.job import run_job
from pipeline.manifest import BLOCKED, DONE, FAILED, SKIPPED
from pipeline.plan import UnitPlan, frame_holders, plan_chunk_units
from pipeline.stages import StageSpec, missing_requirement, remote_options
from pipeline.status import main as status_main
from pipeline.store import Store
from pipeline.summary import print_summary

ray = pytest.importorskip("ray")
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests/

FRAMES = 24  # 3 chunks of ~1 s at 10 Hz with 2 overlap frames
POINTS = 50  # points per fake frame


# ---- test doubles of the library stages -----------------------------------------------------
def fake_split(ctx, inputs):
    from splatlabel.data.chunks import split_chunks

    times = np.loadtxt(ctx.sequence_dir() / "times.txt", ndmin=1)
    chunks = split_chunks(times, ctx.config.chunking.length_s, ctx.config.chunking.overlap_frames)
    return {"frames": [f"{i:06d}" for i in range(len(times))],
            "holders": frame_holders(chunks, len(times)),
            "chunks": [{"index": c.index, "start": c.start, "stop": c.stop} for c in chunks],
            "has_gt": True}


def digest_of(ctx, inputs) -> str:
    h = hashlib.sha256(ctx.unit.encode())
    for key in sorted(inputs):
        for rel in sorted(inputs[key].files):
            h.update(ctx.fetch(rel).read_bytes())
    return h.hexdigest()


def fake_precompute(ctx, inputs):
    ctx.output(f"work/{ctx.seq}/precompute/{ctx.unit}/soft.txt").write_text(digest_of(ctx, inputs))
    return {}


def fake_views(ctx, inputs):
    ctx.output(f"work/{ctx.seq}/views/{ctx.unit}/views.txt").write_text(digest_of(ctx, inputs))
    return {"frames": ctx.params["stop"] - ctx.params["start"]}


def fake_transients(ctx, inputs):
    rel = f"work/{ctx.seq}/transients/{ctx.unit}/transients.txt"
    ctx.output(rel).write_text(digest_of(ctx, inputs))
    return {"frames": ctx.params["stop"] - ctx.params["start"]}


def fake_train(ctx, inputs):
    for iteration in range(3):
        ctx.report("train", iteration=iteration, loss=1.0 / (iteration + 1))
    ctx.output(f"work/{ctx.seq}/train/{ctx.unit}/gaussians.txt").write_text(digest_of(ctx, inputs))
    return {"gaussians": 7}


def fake_extract(ctx, inputs):
    """Labels every frame of the batch from the model(s) of the chunk(s) holding it."""
    seed = int(digest_of(ctx, inputs)[:8], 16)
    out = ctx.output_dir(f"sequences/{ctx.seq}/predictions")
    for i in ctx.params["frames"]:
        labels = np.random.default_rng(seed + i).integers(0, 3, POINTS).astype(np.uint32)
        (out / f"{i:06d}.label").write_bytes(labels.tobytes())
    ctx.collect(f"sequences/{ctx.seq}")
    ctx.report("frames", count=len(ctx.params["frames"]))
    return {"frames": ctx.params["frames"]}


def fake_evaluate(ctx, inputs):
    files = sorted(rel for m in inputs.values() for rel in m.files)
    ctx.output(f"work/{ctx.seq}/evaluate/{ctx.unit}/points.json").write_text(str(len(files)))
    return {"table": {"frames": len(files)}}


def fake_pictures(ctx, inputs):
    ctx.output(f"work/{ctx.seq}/pictures/{ctx.unit}/pictures.txt").write_text(
        digest_of(ctx, inputs))
    return {}


FAKE_STAGES = {
    "split": StageSpec("split", fake_split),
    "precompute": StageSpec("precompute", fake_precompute),
    "train": StageSpec("train", fake_train, uses_gpu=True, fresh_process=True),
    "views": StageSpec("views", fake_views),
    "transients": StageSpec("transients", fake_transients),
    "stitch": StageSpec("stitch", fake_extract),
    "extract": StageSpec("extract", fake_extract),
    "evaluate": StageSpec("evaluate", fake_evaluate),
    "pictures": StageSpec("pictures", fake_pictures),
}


# ---- fixtures --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ray_local():
    ray.init(num_cpus=2, num_gpus=1, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def fake_sequence(tmp_path_factory) -> Path:
    seq = tmp_path_factory.mktemp("seq") / "sequences" / "00"
    seq.mkdir(parents=True)
    np.savetxt(seq / "times.txt", np.arange(FRAMES) * 0.1, fmt="%.6f")
    return seq


def job(seq: Path, store: Path, values: dict | None = None, **fields) -> JobConfig:
    """The test job: oracle semantics, 0.9 s chunks overlapping by 2 frames, 4 per batch."""
    return build_job({"sequence": str(seq), "store": str(store), "semantics.source": "oracle",
                      "chunking.length_s": 0.9, "chunking.overlap_frames": 2,
                      "outputs.frames_per_batch": 4, **(values or {}), **fields})


def outputs(store: Path) -> dict[str, bytes]:
    root = store / "sequences" / "00"
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*.label"))}


def statuses(report) -> dict[str, str]:
    return {key: r.status for key, r in report.results.items()}


# ---- tests -----------------------------------------------------------------------------------
TWO_CHUNKS = {"chunks": [{"index": 0, "start": 0, "stop": 10},
                         {"index": 1, "start": 8, "stop": 18}],
              "holders": [[0]] * 8 + [[0, 1]] * 2 + [[1]] * 8, "has_gt": True}


def test_plan_has_every_stage_and_frame_once(fake_sequence, tmp_path):
    plan = plan_chunk_units(TWO_CHUNKS, job(fake_sequence, tmp_path))
    keys = [u.key for u in plan]
    assert keys[:8] == ["precompute/000", "train/000", "views/000", "transients/000",
                        "precompute/001", "train/001", "views/001", "transients/001"]
    assert keys[-2] == "evaluate/all" and len(plan[-2].inputs) == 5
    # the pictures: every labelling unit and the evaluation (risk-coverage)
    assert keys[-1] == "pictures/all" and plan[-1].inputs == plan[-2].inputs + ("evaluate/all",)
    frames = sorted(f for u in plan if u.stage in ("extract", "stitch")
                    for f in u.params["frames"])
    assert frames == list(range(18))
    # the view check: once per chunk, from the soft labels the chunk was trained on
    views = next(u for u in plan if u.key == "views/001")
    assert views.inputs == ("precompute/001",) and views.params == {"chunk": 1, "start": 8,
                                                                    "stop": 18}
    # the free-space count: once per chunk, from its scans and poses only (beside training)
    transients = next(u for u in plan if u.key == "transients/001")
    assert transients.inputs == ("split/all",) and transients.params == views.params
    # the model, the chunk's view labels that cross-check its point confidence and its counts
    assert (next(u for u in plan if u.key == "extract/000-b000").inputs
            == ("train/000", "views/000", "transients/000"))
    stitch = next(u for u in plan if u.stage == "stitch")
    assert stitch.key == "stitch/000-001-b000" and stitch.params["frames"] == [8, 9]
    # the first chunk's views; each chunk part's own returns, so the counts of both
    assert stitch.inputs == ("train/000", "train/001", "views/000", "transients/000",
                             "transients/001")


NO_VIEWS = ("views", "transients", ("train/000", "transients/000"),
            ("train/000", "train/001", "transients/000", "transients/001"))
NO_TRANSIENTS = ("transients", "views", ("train/000", "views/000"),
                 ("train/000", "train/001", "views/000"))


@pytest.mark.parametrize("extract, expected", [
    ({"extract.view_check.enabled": False, "extract.completion.enabled": False,
      "extract.fusion.enabled": False, "extract.shapes.enabled": False}, NO_VIEWS),
    ({"outputs.kinds": ("occupancy",)}, NO_VIEWS),
    ({"extract.occupancy.geometry": "gaussians"}, NO_TRANSIENTS),
    ({"outputs.kinds": ("points",)}, NO_TRANSIENTS)])
def test_plan_leaves_out_the_per_chunk_units_nothing_reads(fake_sequence, tmp_path, extract,
                                                           expected):
    # no view check nor completion / no point labels: no views units; no LiDAR occupancy: no
    # transients units
    absent, kept, extract_inputs, stitch_inputs = expected
    cfg = build_job({"sequence": str(fake_sequence), "store": str(tmp_path),
                     "semantics.source": "oracle", **extract})
    plan = plan_chunk_units(TWO_CHUNKS, cfg)
    assert not [u for u in plan if u.stage == absent]
    assert [u.key for u in plan][:6] == [f"{stage}/{chunk}" for chunk in ("000", "001")
                                         for stage in ("precompute", "train", kept)]
    assert next(u for u in plan if u.key == "extract/000-b000").inputs == extract_inputs
    assert next(u for u in plan if u.stage == "stitch").inputs == stitch_inputs


def test_train_task_options_name_gpu_and_fresh_process(fake_sequence, tmp_path):
    cfg = job(fake_sequence, tmp_path)
    opts = remote_options(FAKE_STAGES["train"], "00", "002", cfg, cluster_gpus=2)
    assert opts["name"] == "train/00/002" and opts["num_gpus"] == 1 and opts["max_calls"] == 1
    assert remote_options(FAKE_STAGES["train"], "00", "002", cfg, cluster_gpus=0)["num_gpus"] == 0
    assert "num_gpus" not in remote_options(FAKE_STAGES["extract"], "00", "000-b000", cfg, 2)
    from pipeline.library import STAGES

    assert "num_gpus" not in remote_options(STAGES["precompute"], "00", "000", cfg, 2)
    views = remote_options(STAGES["views"], "00", "000", cfg, 2)
    assert views["name"] == "views/00/000" and views["num_cpus"] == 1
    assert "num_gpus" not in views and "max_calls" not in views
    transients = remote_options(STAGES["transients"], "00", "000", cfg, 2)
    assert transients["name"] == "transients/00/000" and transients["num_cpus"] == 1
    assert "num_gpus" not in transients and "max_calls" not in transients
    sam3 = job(fake_sequence, tmp_path, {"semantics.source": "sam3",
                                         "semantics.sam3_checkpoint": "d"})
    assert remote_options(STAGES["precompute"], "00", "000", sam3, 2)["num_gpus"] == 1


def test_unavailable_library_stage_fails_clearly(fake_sequence, tmp_path, capsys):
    assert missing_requirement(("splatlabel.no_such_module",)) == (
        "module splatlabel.no_such_module missing")
    stages = dict(FAKE_STAGES, train=StageSpec("train", fake_train,
                                               ("splatlabel.no_such_module:train_chunk",)))
    report = run_job(job(fake_sequence, tmp_path / "s"), stages=stages, executor="inline")
    trains = [r for r in report.results.values() if r.stage == "train"]
    assert {r.status for r in trains} == {FAILED}
    assert trains[0].error == "stage train not available: module splatlabel.no_such_module missing"
    assert report.exit_code == 1 and report.frames_labelled() == 0
    assert not (tmp_path / "s" / "sequences").exists()  # nothing fake was written


def test_ray_run_matches_inline_and_rerun_skips_everything(ray_local, fake_sequence, tmp_path):
    inline = run_job(job(fake_sequence, tmp_path / "inline"), FAKE_STAGES, executor="inline")
    first = run_job(job(fake_sequence, tmp_path / "ray"), FAKE_STAGES)
    assert first.exit_code == 0 and set(statuses(first).values()) == {DONE}
    assert len([k for k in statuses(first) if k.startswith("train/")]) == 3
    assert first.frames_labelled() == FRAMES
    assert sorted(outputs(tmp_path / "ray")) == [f"predictions/{i:06d}.label" for i in
                                                 range(FRAMES)]
    assert outputs(tmp_path / "ray") == outputs(tmp_path / "inline")
    assert inline.evaluation() == first.evaluation() == {"frames": FRAMES}
    again = run_job(job(fake_sequence, tmp_path / "ray"), FAKE_STAGES)
    assert set(statuses(again).values()) == {SKIPPED}
    forced = run_job(job(fake_sequence, tmp_path / "ray", force=True), FAKE_STAGES)
    assert set(statuses(forced).values()) == {DONE}


def test_failed_chunk_resumes_to_identical_outputs(ray_local, fake_sequence, tmp_path,
                                                   monkeypatch):
    store = tmp_path / "faulty"
    monkeypatch.setenv(FAULTS_ENV, "train:1")
    broken = run_job(job(fake_sequence, store), FAKE_STAGES)
    st = statuses(broken)
    assert broken.exit_code == 1 and broken.failed_chunks() == ["train/001"]
    assert st["train/000"] == st["train/002"] == DONE and st["precompute/001"] == DONE
    assert st["stitch/000-001-b000"] == st["stitch/001-002-b000"] == BLOCKED
    assert st["extract/001-b000"] == BLOCKED and st["extract/000-b000"] == DONE
    assert broken.frames_labelled() == 8 + 6  # interior frames of chunks 0 and 2
    error = Store(str(store)).read_bytes("work/00/train/001/_error.json").decode()
    assert "InjectedFault" in error and "Traceback" in error
    text = io.StringIO()
    print_summary(broken, text)
    assert "FAILED train/001: InjectedFault" in text.getvalue() and "frames labelled: 14" in \
        text.getvalue()
    text = io.StringIO()
    assert status_main(["--out", str(store)], out=text) == 1
    assert "train/001: failed InjectedFault" in text.getvalue()
    monkeypatch.delenv(FAULTS_ENV)
    resumed = run_job(job(fake_sequence, store), FAKE_STAGES)
    st = statuses(resumed)
    assert resumed.exit_code == 0
    ran = sorted(k for k, s in st.items() if s == DONE)
    assert "train/001" in ran and not [k for k in ran if k.startswith("precompute")]
    assert st["train/000"] == st["train/002"] == SKIPPED
    clean = tmp_path / "clean"
    run_job(job(fake_sequence, clean), FAKE_STAGES, executor="inline")
    assert outputs(store) == outputs(clean) and len(outputs(store)) == FRAMES
    text = io.StringIO()
    assert status_main(["--out", str(store), "-v"], out=text) == 0
    assert "train/001: done" in text.getvalue() and "failed" in text.getvalue()  # the header


def test_ray_tasks_take_as_many_torch_threads_as_they_hold_cpus(ray_local):
    from pipeline.stages import limit_threads_to_task_cpus

    @ray_local.remote(num_cpus=1)
    def one():
        import torch

        torch.set_num_threads(4)  # what an inherited OMP_NUM_THREADS or a default would give
        return limit_threads_to_task_cpus(), torch.get_num_threads()

    @ray_local.remote(num_cpus=2)
    def two():
        import os

        import torch

        return limit_threads_to_task_cpus(), torch.get_num_threads(), os.environ["OMP_NUM_THREADS"]

    assert ray_local.get(one.remote()) == (1, 1)
    assert ray_local.get(two.remote()) == (2, 2, "2")


def test_only_chunks_reruns_one_chunk(ray_local, fake_sequence, tmp_path):
    store = tmp_path / "only"
    run_job(job(fake_sequence, store), FAKE_STAGES, executor="inline")
    report = run_job(job(fake_sequence, store, force=True, only_chunks=(2,)), FAKE_STAGES)
    st = statuses(report)
    assert st["train/002"] == DONE and st["train/000"] == SKIPPED
    assert "evaluate/all" not in st and report.exit_code == 0


def test_killed_worker_is_retried_and_job_succeeds(ray_local, fake_sequence, tmp_path,
                                                   monkeypatch):
    store = tmp_path / "killed"
    monkeypatch.setenv(FAULTS_ENV, "train:1:kill")
    report = run_job(job(fake_sequence, store), FAKE_STAGES)
    assert report.exit_code == 0, report.failed
    assert (store / "work" / "00" / "_faults" / "train-1-kill").exists()  # it did die once
    assert len(outputs(store)) == FRAMES


def test_progress_actor_counts_units_and_training(ray_local, fake_sequence, tmp_path):
    from pipeline.executors import RayExecutor
    from pipeline.scheduler import Scheduler

    executor = RayExecutor("00")
    sched = Scheduler(job(fake_sequence, tmp_path / "p"), "00", Store(str(tmp_path / "p")),
                      FAKE_STAGES, executor)
    sched.run([UnitPlan("split", "all", {})])
    plan = plan_chunk_units(sched.results["split/all"].manifest.meta, sched.cfg)
    sched.run([u for u in plan if u.stage in ("precompute", "train")])
    expected = {"done": 7, "train": 9}  # 1 split + 3 precompute + 3 train; 3 events per chunk
    deadline = time.time() + 30  # actor calls from tasks may still be in flight: poll
    while (summary := ray.get(executor.progress.summary.remote())) != expected:
        assert time.time() < deadline, summary
        time.sleep(0.1)
    assert ray.get(executor.progress.last_training.remote())["001"]["iteration"] == 2


def test_real_stage_table_names_every_stage():
    from pipeline.library import STAGES

    assert set(STAGES) == {"split", "precompute", "train", "views", "transients", "stitch",
                           "extract", "evaluate", "pictures"}
    assert all(spec.requires for spec in STAGES.values())  # each names the library it calls
    assert STAGES["train"].uses_gpu and STAGES["train"].fresh_process


def test_cli_help_and_options_map_onto_the_job_config(capsys):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "jobs"))
    import label_sequence

    with pytest.raises(SystemExit) as done:
        label_sequence.main(["--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    for option in ("--sequence", "--out", "--demo", "--preset", "--chunk-length", "--semantics",
                   "--segmenter-model", "--segmenter-classes", "--sam3-checkpoint",
                   "--oracle-noise", "--voxel-size", "--outputs", "--force", "--only-chunks",
                   "--train-cpus", "--config", "--train.optim.steps",
                   "--extract.points.fallback_k"):
        assert option in text
    args = label_sequence.parse_args(
        ["--demo", "--out", "x", "--only-chunks", "1,2", "--outputs", "points"])
    cfg = label_sequence.job_config(args, "seq/00")
    assert cfg.preset == "demo" and cfg.chunking.length_s == 1.0
    assert cfg.only_chunks == (1, 2) and cfg.outputs.kinds == ("points",)
    args = label_sequence.parse_args(["--sequence", "s", "--out", "x",
                                      "--semantics", "oracle"])
    assert label_sequence.job_config(args, "s").preset == "small"
    from splatlabel.errors import ConfigError

    with pytest.raises(ConfigError, match="sam3-checkpoint"):
        label_sequence.job_config(label_sequence.parse_args(
            ["--sequence", "s", "--out", "x", "--semantics", "sam3"]), "s")


@pytest.mark.slow
def test_real_stages_end_to_end_in_process(tmp_path):
    """The real stage table on a 20-frame synthetic sequence (2 chunks and their stitch, a few
    training steps)."""
    from pipeline.config import tiny_job
    from splatlabel.data.synthetic import generate_sequence

    seq = generate_sequence(tmp_path / "input", preset="urban", seed=0, frames=20)
    cfg = tiny_job(str(seq), str(tmp_path / "store"), {"train.optim.steps": 5})
    report = run_job(cfg, executor="inline")
    assert report.exit_code == 0, [(r.key, r.error) for r in report.failed]
    assert report.counts()["train"] == {DONE: 2} and report.counts()["stitch"] == {DONE: 1}
    out = tmp_path / "store" / "sequences" / "00"
    frames = sorted(p.stem for p in (seq / "velodyne").glob("*.bin"))
    assert sorted(p.stem for p in (out / "predictions").glob("*.label")) == frames
    assert sorted(p.stem for p in (out / "voxels").glob("*.label")) == frames
    table = report.evaluation()
    assert 0.0 <= table["points semantickitti19 mIoU"] <= 100.0
    again = run_job(cfg, executor="inline")
    assert {r.status for r in again.results.values()} == {SKIPPED}


class FakeTerminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_display_bar_on_terminal_and_lines_otherwise():
    from pipeline.manifest import UnitResult
    from pipeline.progress import ProgressDisplay

    results = [UnitResult("train", "000", FAILED, error="boom"),
               UnitResult("train", "001", SKIPPED)]
    for stream in (FakeTerminal(), io.StringIO()):
        display = ProgressDisplay(total=2, stream=stream)
        for r in results:
            display.update(r)
        display.close()
        text = stream.getvalue()
        if isinstance(stream, FakeTerminal):
            assert "100%" in text and "train 1/1 failed" in text
        else:
            assert "train/000 failed (boom) [1/2]" in text and "train/001 skipped [2/2]" in text


def test_inline_job_with_sequence_and_store_on_s3(fake_sequence, tmp_path, monkeypatch):
    """Both URIs on a local moto S3 server: open_filesystem, fetch_dir and commits on S3."""
    import socket

    import pyarrow.fs as pafs

    moto_server = pytest.importorskip("moto.server")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=port)
    server.start()
    try:
        for key, value in {"SPLATLABEL_S3_ENDPOINT": f"http://127.0.0.1:{port}",
                           "AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test",
                           "AWS_DEFAULT_REGION": "us-east-1",
                           "SPLATLABEL_CACHE": str(tmp_path / "cache")}.items():
            monkeypatch.setenv(key, value)
        fs = pafs.S3FileSystem(endpoint_override=f"http://127.0.0.1:{port}", access_key="test",
                               secret_key="test", region="us-east-1", allow_bucket_creation=True)
        fs.create_dir("bucket")
        Store("s3://bucket/in/sequences/00").put_file(fake_sequence / "times.txt", "times.txt")
        cfg = job(Path("in"), Path("out"), {"sequence": "s3://bucket/in/sequences/00",
                                            "store": "s3://bucket/out"})
        report = run_job(cfg, FAKE_STAGES, executor="inline")
        assert report.exit_code == 0 and report.frames_labelled() == FRAMES
        out = Store("s3://bucket/out")
        assert len(out.list_files("sequences/00/predictions")) == FRAMES
        assert out.exists("work/00/train/001/_manifest.json")
        again = run_job(cfg, FAKE_STAGES, executor="inline")
        assert {r.status for r in again.results.values()} == {SKIPPED}
        check_segmenter_from_s3(tmp_path)
    finally:
        server.stop()


def check_segmenter_from_s3(tmp_path):
    """A --segmenter-model on S3 is fetched once into the cache and hashed by its content."""
    pytest.importorskip("ai_edge_litert")
    from tiny_tflite import build_tiny_model

    from pipeline.config import semantics_files
    from pipeline.sources import build_source
    from splatlabel.semantics.config import SemanticsConfig
    from splatlabel.semantics.litert import file_sha256

    model = build_tiny_model(tmp_path / "tiny.tflite")
    Store("s3://bucket/models").put_file(model, "tiny.tflite")
    sem = SemanticsConfig(source="segmenter", segmenter_model="s3://bucket/models/tiny.tflite")
    source = build_source(sem)
    assert source.settings()["model_sha256"] == file_sha256(model)
    assert semantics_files(sem)["files"]["model"] == file_sha256(model)
    assert str(source.model.path).startswith(str(tmp_path / "cache"))


def test_deleted_output_file_reruns_only_its_unit(fake_sequence, tmp_path):
    store = tmp_path / "del"
    run_job(job(fake_sequence, store), FAKE_STAGES, executor="inline")
    (store / "sequences" / "00" / "predictions" / "000005.label").unlink()
    report = run_job(job(fake_sequence, store), FAKE_STAGES, executor="inline")
    assert sorted(k for k, s in statuses(report).items() if s == DONE) == ["extract/000-b001"]
    assert len(outputs(store)) == FRAMES


def fail_then_resume(fake_sequence, store, monkeypatch, stage: str):
    """Run the fake job with `stage`:1 failing (its summary names the fault), then resume it.
    Returns (the failed run's statuses, the units the resume ran, the status table's text)."""
    monkeypatch.setenv(FAULTS_ENV, f"{stage}:1")
    broken = run_job(job(fake_sequence, store), FAKE_STAGES, executor="inline")
    assert broken.failed_chunks() == [f"{stage}/001"]
    summary = io.StringIO()
    print_summary(broken, summary)
    assert f"FAILED {stage}/001: InjectedFault" in summary.getvalue()
    monkeypatch.delenv(FAULTS_ENV)
    resumed = run_job(job(fake_sequence, store), FAKE_STAGES, executor="inline")
    ran = sorted(k for k, s in statuses(resumed).items() if s == DONE)
    table = io.StringIO()
    assert status_main(["--out", str(store)], out=table) == 0
    return statuses(broken), ran, table.getvalue()


def test_failed_views_block_only_the_units_that_read_them(fake_sequence, tmp_path, monkeypatch):
    st, ran, table = fail_then_resume(fake_sequence, tmp_path / "views", monkeypatch, "views")
    assert st["train/001"] == DONE
    assert st["extract/001-b000"] == st["stitch/001-002-b000"] == BLOCKED
    # a stitch reads the views of its first chunk only
    assert st["stitch/000-001-b000"] == st["extract/002-b000"] == DONE
    assert ran == ["evaluate/all", "extract/001-b000", "extract/001-b001", "pictures/all",
                   "stitch/001-002-b000", "views/001"]
    assert "  views" in table  # a row of its own in the status table


def test_views_unit_stores_the_chunk_vote_that_extract_reads(synthetic_urban, tmp_path):
    """The real views stage votes once over the chunk's frames; an extract batch reads exactly
    what view_labels gives its frames, and a recomputed unit writes the same bytes."""
    from pipeline.config import tiny_job
    from pipeline.library import STAGES
    from pipeline.stage_inputs import (
        extract_config,
        precomputed_semantics,
        train_preset,
        with_view_labels,
    )
    from pipeline.stages import StageContext, run_unit
    from splatlabel.data import open_sequence
    from splatlabel.extract import frame_jobs, view_labels

    cfg = tiny_job(str(synthetic_urban), str(tmp_path / "store"))
    store, chunk = Store(cfg.store), {"index": 0, "start": 0, "stop": 4}
    args = {"config": cfg, "store": store, "seq": "00", "unit": "000",
            "params": {"chunk": 0, "start": 0, "stop": 4}}
    precomputed = run_unit(STAGES["precompute"], args)
    views = run_unit(STAGES["views"], args, precomputed)
    assert views.status == DONE, views.error
    assert views.manifest.inputs == {"precompute/000": precomputed.manifest.digest}
    assert views.manifest.config_hash == stage_config_hash(cfg, "views")
    ctx = StageContext(cfg, "00", "extract", "000-b000", {"chunks": [chunk]}, store, tmp_path)
    seq = open_sequence(synthetic_urban)
    jobs = with_view_labels(ctx, frame_jobs(seq, [1, 3]), {"views/000": views.manifest})
    expected = view_labels(seq, precomputed_semantics(ctx, precomputed.manifest), range(0, 4),
                           [1, 3], extract_config(ctx).view_check.voting,
                           cams=tuple(train_preset(ctx).data.cams))
    for job_ in jobs:
        assert job_.view_labels.dtype == np.int64
        assert np.array_equal(job_.view_labels, expected[job_.index])
        # the views' top classes the fusion reads start with the same label
        assert np.array_equal(job_.view_posterior.labels, job_.view_labels)
        assert job_.view_posterior.classes.shape == (len(job_.points), cfg.extract.fusion.top_k)
        # the geometry's class of every point, for those no view saw
        assert job_.completion.labels.shape == job_.view_labels.shape
        assert (job_.completion.labels >= 0).all()
        assert ((job_.completion.probability > 0) & (job_.completion.probability <= 1)).all()
    assert views.manifest.meta["completed"] is True
    again = run_unit(STAGES["views"], dict(args, config=dataclasses.replace(cfg, force=True)),
                     precomputed)
    assert again.status == DONE and again.manifest.digest == views.manifest.digest


def test_stored_view_labels_fail_clearly_naming_the_file(tmp_path, monkeypatch):
    from pipeline.frame_arrays import read_view_labels, write_view_labels
    from splatlabel.errors import DataError
    from splatlabel.extract import FrameJob

    path = tmp_path / "view_labels.npz"
    write_view_labels(path, {4: np.array([0, -1, 2]), 5: np.array([1, 1])})
    first = path.read_bytes()
    monkeypatch.setattr(time, "time", lambda: 2e9)  # another day: np.savez would stamp it
    write_view_labels(path, {4: np.array([0, -1, 2]), 5: np.array([1, 1])})
    assert path.read_bytes() == first
    with np.load(path) as stored:
        assert stored.files == ["4", "5"] and stored["4"].dtype == np.int16

    def frame(index: int, points: int) -> FrameJob:
        return FrameJob(index, f"{index:06d}", np.zeros((points, 4), np.float32), np.eye(4))

    (read,) = read_view_labels(path, "store/views.npz", [frame(4, 3)])
    assert read.view_labels.tolist() == [0, -1, 2]
    with pytest.raises(DataError, match=r"store/views.npz: no view labels of frame 6"):
        read_view_labels(path, "store/views.npz", [frame(6, 3)])
    with pytest.raises(DataError, match=r"store/views.npz: view labels of frame 5 have shape "
                                        r"\(2,\); its scan has 3 points"):
        read_view_labels(path, "store/views.npz", [frame(5, 3)])
    path.write_bytes(b"truncated")
    with pytest.raises(DataError, match="store/views.npz: not a view-label archive"):
        read_view_labels(path, "store/views.npz", [frame(4, 3)])


def test_failed_transients_block_every_unit_of_their_chunk(fake_sequence, tmp_path,
                                                           monkeypatch):
    st, ran, table = fail_then_resume(fake_sequence, tmp_path / "transients", monkeypatch,
                                      "transients")
    assert st["train/001"] == st["views/001"] == DONE  # the count needs neither
    # each chunk part of a stitch carries its own chunk's returns: both boundaries wait
    assert (st["extract/001-b000"] == st["stitch/000-001-b000"] == st["stitch/001-002-b000"]
            == BLOCKED)
    assert st["extract/000-b000"] == st["extract/002-b000"] == DONE
    assert ran == ["evaluate/all", "extract/001-b000", "extract/001-b001", "pictures/all",
                   "stitch/000-001-b000", "stitch/001-002-b000", "transients/001"]
    assert "  transients" in table  # a row of its own in the status table


def test_transients_unit_stores_the_counts_that_extract_passes_on(synthetic_urban, tmp_path,
                                                                   monkeypatch):
    """The real transients stage counts once per chunk; chunk_part hands carried_lidar exactly
    what transient_counts gives the chunk, and a recomputed unit writes the same bytes."""
    import splatlabel.extract as extract_lib
    import splatlabel.model as model_lib
    from pipeline.config import tiny_job
    from pipeline.library import STAGES
    from pipeline.stage_inputs import chunk_part, extract_config
    from pipeline.stages import StageContext, run_unit
    from splatlabel.data import open_sequence
    from splatlabel.extract import transient_counts

    cfg = tiny_job(str(synthetic_urban), str(tmp_path / "store"))
    store, chunk = Store(cfg.store), {"index": 0, "start": 0, "stop": 4}
    args = {"config": cfg, "store": store, "seq": "00", "unit": "000", "params": chunk}
    split = run_unit(STAGES["split"], dict(args, unit="all", params={}))
    transients = run_unit(STAGES["transients"], dict(args, params={"chunk": 0, **chunk}), split)
    assert transients.status == DONE, transients.error
    assert transients.manifest.inputs == {"split/all": split.manifest.digest}
    assert transients.manifest.config_hash == stage_config_hash(cfg, "transients")
    assert transients.manifest.meta["frames"] == 4
    seq = open_sequence(synthetic_urban)
    ctx = StageContext(cfg, "00", "extract", "000-b000", {"chunks": [chunk]}, store, tmp_path)
    config = extract_config(ctx)
    expected = transient_counts([0, 1, 2, 3], [seq.scan(i) for i in range(4)], seq.poses[0:4],
                                config.carry)
    assert transients.manifest.meta["returns"] == sum(v.size for v in expected.values())
    # chunk_part without a trained model: what it hands carried_lidar is the point here
    gaussians = store.local_path("work/00/train/000/gaussians.parquet")
    gaussians.parent.mkdir(parents=True)
    gaussians.write_bytes(b"stand-in")
    handed = {}
    monkeypatch.setattr(model_lib, "load_parquet", lambda path: SimpleModel())
    monkeypatch.setattr(extract_lib, "carried_lidar",
                        lambda *a, counts=None: handed.update(counts) or None)
    inputs = {"train/000": SimpleManifest(["work/00/train/000/gaussians.parquet"]),
              "transients/000": transients.manifest}
    chunk_part(ctx, seq, chunk, inputs, dataclasses.replace(config, geometry_filter=False))
    assert sorted(handed) == [0, 1, 2, 3]
    for frame, counts in expected.items():
        assert handed[frame].dtype == np.int16 and np.array_equal(handed[frame], counts)
    again = run_unit(STAGES["transients"], dict(args, params={"chunk": 0, **chunk},
                                                config=dataclasses.replace(cfg, force=True)),
                     split)
    assert again.status == DONE and again.manifest.digest == transients.manifest.digest
    # counts of another stride than extraction keeps: the error names the store file
    from pipeline.frame_arrays import TRANSIENT_COUNTS, write_frame_arrays
    from splatlabel.errors import DataError

    (rel,) = [r for r in transients.manifest.files if r.endswith("transients.npz")]
    write_frame_arrays(store.local_path(rel), {f: v[::2] for f, v in expected.items()},
                       TRANSIENT_COUNTS)
    with pytest.raises(DataError, match=r"transients/000/transients.npz: transient counts of "
                                        r"frame 0 have shape"):
        chunk_part(ctx, seq, chunk, inputs, dataclasses.replace(config, geometry_filter=False))


class SimpleModel:
    """A stand-in for a loaded model: chunk_part only passes its state_at on."""

    def state_at(self, t: float):
        raise AssertionError("not called: carried_lidar is replaced")


@dataclasses.dataclass
class SimpleManifest:
    files: list[str]


def test_stored_transient_counts_fail_clearly_naming_the_file(tmp_path):
    from pipeline.frame_arrays import TRANSIENT_COUNTS, read_frame_arrays, write_frame_arrays
    from splatlabel.errors import DataError

    path = tmp_path / "transients.npz"
    write_frame_arrays(path, {4: np.array([0, 3, 2], np.int16), 5: np.array([1, 1])},
                       TRANSIENT_COUNTS)
    read = read_frame_arrays(path, "store/t.npz", TRANSIENT_COUNTS, {4: 3, 5: 2})
    assert read[4].dtype == np.int16 and read[4].tolist() == [0, 3, 2]
    with pytest.raises(DataError, match=r"store/t.npz: no transient counts of frame 6"):
        read_frame_arrays(path, "store/t.npz", TRANSIENT_COUNTS, {6: 3})
    with pytest.raises(DataError, match=r"store/t.npz: transient counts of frame 5 have shape "
                                        r"\(2,\); its sweep keeps 3 returns"):
        read_frame_arrays(path, "store/t.npz", TRANSIENT_COUNTS, {4: 3, 5: 3})
    with pytest.raises(ValueError, match="transient counts of frame 7 do not fit int16"):
        write_frame_arrays(path, {7: np.array([40000])}, TRANSIENT_COUNTS)
    path.write_bytes(b"truncated")
    with pytest.raises(DataError, match="store/t.npz: not a transient-count archive"):
        read_frame_arrays(path, "store/t.npz", TRANSIENT_COUNTS, {4: 3})


def test_a_lone_chunk_trains_on_the_whole_node(fake_sequence, tmp_path):
    from pipeline.job import share_cpus
    from pipeline.library import STAGES

    cfg = job(fake_sequence, tmp_path)
    one = [UnitPlan("precompute", "000", {}), UnitPlan("train", "000", {})]
    three = one + [UnitPlan("train", f"00{k}", {}) for k in (1, 2)]
    assert share_cpus(cfg, 16, one, STAGES) == 16
    assert share_cpus(cfg, 16, three, STAGES) == 5
    assert share_cpus(cfg, 2, three, STAGES) == 1
    fixed = job(fake_sequence, tmp_path, {"cluster.train_cpus": 3})
    assert share_cpus(fixed, 16, one, STAGES) == 3
    train = remote_options(STAGES["train"], "00", "000", cfg, 0, shared_cpus=16)
    assert train["num_cpus"] == 16
    assert remote_options(STAGES["extract"], "00", "000-b000", cfg, 0, 16)["num_cpus"] == 1
