"""One bad frame does not sink its chunk with --skip-bad-frames: split reads every frame, leaves
out the unreadable or inconsistent ones (listed in the summary, status and evaluation JSON) and
every other frame is labelled. Without it (the default) the chunk holding the frame fails with
an error naming the file and nothing of it is marked done."""

from __future__ import annotations

import dataclasses
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline.config import tiny_job
from pipeline.frames import LEFT_OUT_KEY, bad_frames
from pipeline.job import run_job
from pipeline.library import STAGES
from pipeline.manifest import BLOCKED, DONE, FAILED, SKIPPED
from pipeline.plan import plan_chunk_units
from pipeline.stage_inputs import open_run_sequence
from pipeline.stages import StageSpec, run_unit
from pipeline.status import main as status_main
from pipeline.store import Store
from pipeline.summary import print_summary
from splatlabel.data import open_sequence
from splatlabel.errors import DataError

BAD = {"000012": "image", "000014": "scan", "000016": "labels"}  # all in chunk 1's interior


def damage_frames(seq: Path) -> dict[str, str]:
    """An undecodable PNG (same size), a truncated scan, a label file one point short: what each
    file's name and the expected reason are."""
    image = seq / "image_2" / "000012.png"
    image.write_bytes(image.read_bytes()[:16] + bytes(image.stat().st_size - 16))
    scan = seq / "velodyne" / "000014.bin"
    scan.write_bytes(scan.read_bytes()[:-3])
    labels = seq / "labels" / "000016.label"
    labels.write_bytes(labels.read_bytes()[:-4])
    return {str(image): "cannot decode image",
            str(scan): "is not a multiple of 16 (x, y, z, intensity float32): truncated scan",
            str(labels): "labels (",}


@pytest.fixture
def damaged(synthetic_urban, tmp_path) -> tuple[Path, dict[str, str]]:
    """A copy of the 20-frame synthetic sequence with three bad frames."""
    seq = tmp_path / "input" / "sequences" / "00"
    shutil.copytree(synthetic_urban, seq)
    return seq, damage_frames(seq)


def test_frame_check_names_each_bad_file_and_why(damaged):
    seq, expected = damaged
    found = bad_frames(open_sequence(seq))
    assert [r["frame"] for r in found] == sorted(BAD)
    for record, (path, reason) in zip(found, expected.items(), strict=True):
        assert record["file"] == path and reason in record["reason"]
    assert "but the scan has" in found[2]["reason"]


def test_sequence_without_frames_renumbers_the_rest(synthetic_urban):
    seq = open_sequence(synthetic_urban)
    view = seq.without_frames(["000003", "000010"])
    assert len(view) == 18 and view.frame_ids[3] == "000004" and view.index_of_frame("000011") == 9
    assert np.array_equal(view.poses[3], seq.poses[4]) and view.times[9] == seq.times[11]
    assert np.array_equal(view.scan(3), seq.scan(4)) and len(seq) == 20  # the original is intact
    with pytest.raises(KeyError, match="000099"):
        seq.without_frames(["000099"])


def test_split_digest_is_unchanged_when_no_frame_is_bad(synthetic_urban, tmp_path):
    cfg = tiny_job(str(synthetic_urban), str(tmp_path / "s"))
    args = {"store": Store(cfg.store), "seq": "00", "unit": "all", "params": {}}
    strict = run_unit(STAGES["split"], dict(args, config=cfg))
    checked = run_unit(STAGES["split"], dict(args, config=dataclasses.replace(
        cfg, skip_bad_frames=True)))
    assert checked.status == DONE and LEFT_OUT_KEY not in checked.manifest.meta
    assert checked.manifest.digest == strict.manifest.digest  # nothing downstream recomputes


def digest_file(ctx, inputs) -> dict:
    ctx.output(f"work/{ctx.seq}/{ctx.stage}/{ctx.unit}/out.txt").write_text(ctx.unit)
    return {}


def reading_train(ctx, inputs) -> dict:
    """A training double that reads what training reads of every frame of its chunk."""
    seq = open_run_sequence(ctx)
    for i in range(ctx.params["start"], ctx.params["stop"]):
        seq.scan(i)
        seq.labels(i)
        for cam in seq.cameras:
            seq.image(i, cam)
    return digest_file(ctx, inputs)


def perfect_labels(ctx, inputs) -> dict:
    """An extraction double that writes the ground truth of its frames, named by frame id."""
    seq = open_run_sequence(ctx)
    out = ctx.output_dir(f"sequences/{ctx.seq}")
    for i in ctx.params["frames"]:
        (out / "predictions").mkdir(exist_ok=True)
        seq.semantic(i).astype(np.uint32).tofile(out / "predictions" / f"{seq.frame_ids[i]}.label")
    ctx.collect(f"sequences/{ctx.seq}")
    return {"frames": ctx.params["frames"]}


# the real split and evaluation around doubles of the costly stages
STAGES_UNDER_TEST = {
    "split": STAGES["split"], "evaluate": STAGES["evaluate"],
    "precompute": StageSpec("precompute", digest_file), "views": StageSpec("views", digest_file),
    "train": StageSpec("train", reading_train),
    "extract": StageSpec("extract", perfect_labels), "stitch": StageSpec("stitch", perfect_labels)}


def job_on(seq: Path, store: Path, **overrides):
    return tiny_job(str(seq), str(store), {"outputs.kinds": ("points",)}, pictures=False,
                    **overrides)


def labelled(store: Path) -> list[str]:
    return sorted(p.stem for p in (store / "sequences" / "00" / "predictions").glob("*.label"))


def test_strict_default_fails_the_chunk_and_skip_labels_every_other_frame(damaged, tmp_path):
    seq, _ = damaged
    store = tmp_path / "store"
    strict = run_job(job_on(seq, store), STAGES_UNDER_TEST, executor="inline")
    st = {k: r.status for k, r in strict.results.items()}
    assert st["train/000"] == DONE and st["train/001"] == FAILED
    assert st["extract/001-b000"] == st["stitch/000-001-b000"] == st["evaluate/all"] == BLOCKED
    assert "image_2/000012.png: cannot decode image" in strict.results["train/001"].error
    holders = strict.results["split/all"].manifest.meta["holders"]
    assert labelled(store) == [f"{i:06d}" for i, h in enumerate(holders) if h == [0]]  # chunk 0's
    text = io.StringIO()
    print_summary(strict, text)
    assert "re-run with --skip-bad-frames" in text.getvalue()

    report = run_job(job_on(seq, store, skip_bad_frames=True), STAGES_UNDER_TEST,
                     executor="inline")
    assert report.exit_code == 0, [(r.key, r.error) for r in report.failed]
    # positions shifted: no unit of the strict run is reused, even where its inputs' bytes match
    assert {r.status for r in report.results.values()} == {DONE}
    good = [f"{i:06d}" for i in range(20) if f"{i:06d}" not in BAD]
    assert labelled(store) == good and report.frames_labelled() == 17
    assert [r["frame"] for r in report.left_out()] == sorted(BAD)
    text = io.StringIO()
    print_summary(report, text)
    assert "frames left out (--skip-bad-frames): 3" in text.getvalue()
    assert f"  000012: {seq / 'image_2' / '000012.png'}: cannot decode image" in text.getvalue()
    table = io.StringIO()
    assert status_main(["--out", str(store)], out=table) == 0
    assert "frames left out (--skip-bad-frames): 3" in table.getvalue()
    assert "000014: " in table.getvalue() and "truncated scan" in table.getvalue()
    scores = json.loads((store / "work/00/evaluate/all/points.json").read_text())
    assert [r["frame"] for r in scores["left_out_frames"]] == sorted(BAD)
    assert scores["frames"] == 17  # scored: every frame left, each with its ground truth
    assert scores["sets"]["semantickitti19"]["miou_present"] == pytest.approx(100.0)
    again = run_job(job_on(seq, store, skip_bad_frames=True), STAGES_UNDER_TEST,
                    executor="inline")
    assert {r.status for r in again.results.values()} == {SKIPPED}


def test_left_out_frames_reach_every_unit_and_lose_stale_outputs(damaged, tmp_path):
    seq, _ = damaged
    store = tmp_path / "store"
    stale = store / "sequences" / "00" / "predictions" / "000014.label"
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"from a run before the scan went bad")
    report = run_job(job_on(seq, store, skip_bad_frames=True), STAGES_UNDER_TEST,
                     executor="inline")
    assert not stale.exists()
    plan = plan_chunk_units(report.results["split/all"].manifest.meta, job_on(seq, store))
    assert all([r["frame"] for r in u.params[LEFT_OUT_KEY]] == sorted(BAD) for u in plan)


def test_every_frame_bad_is_a_clear_error(synthetic_urban, tmp_path):
    seq = tmp_path / "sequences" / "00"
    shutil.copytree(synthetic_urban, seq)
    for scan in (seq / "velodyne").glob("*.bin"):
        scan.write_bytes(scan.read_bytes()[:-1])
    with pytest.raises(DataError, match="every frame is unreadable"):
        bad_frames(open_sequence(seq))


@pytest.mark.slow
def test_real_stages_label_around_an_undecodable_image(synthetic_urban, tmp_path):
    """The real stage table (a few training steps) with one corrupt PNG and --skip-bad-frames:
    the other 19 frames get labels and grids, and the evaluation lists the frame."""
    seq = tmp_path / "input" / "sequences" / "00"
    shutil.copytree(synthetic_urban, seq)
    image = seq / "image_2" / "000012.png"
    image.write_bytes(bytes(image.stat().st_size))
    cfg = tiny_job(str(seq), str(tmp_path / "store"), {"train.optim.steps": 5},
                   skip_bad_frames=True)
    report = run_job(cfg, executor="inline")
    assert report.exit_code == 0, [(r.key, r.error) for r in report.failed]
    out = tmp_path / "store" / "sequences" / "00"
    good = [f"{i:06d}" for i in range(20) if i != 12]
    assert sorted(p.stem for p in (out / "predictions").glob("*.label")) == good
    assert sorted(p.stem for p in (out / "voxels").glob("*.label")) == good
    scores = json.loads((tmp_path / "store/work/00/evaluate/all/points.json").read_text())
    assert scores["left_out_frames"] == [{"frame": "000012", "file": str(image),
                                          "reason": "cannot decode image"}]
