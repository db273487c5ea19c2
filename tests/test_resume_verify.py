"""A damaged store heals: before a re-run skips a committed unit its files are checked against the
manifest (sizes always, sha256 on a small local store or with --verify); a mismatch recomputes
the unit and the summary names it. The stages are test_pipeline's deterministic doubles."""

from __future__ import annotations

import io
import json

import pytest
from test_pipeline import FAKE_STAGES, FRAMES, fake_pictures, job, outputs, statuses

from pipeline.faults import FAULTS_ENV
from pipeline.job import run_job
from pipeline.manifest import DONE, FAILED, SKIPPED
from pipeline.settings import VerifyConfig
from pipeline.stages import StageSpec
from pipeline.status import main as status_main
from pipeline.summary import print_summary

MODEL = "work/00/train/001/gaussians.txt"  # the chunk model a fake train unit commits


def pictures_naming_input(ctx, inputs):
    """test_pipeline's pictures double plus the input sequence the summary prints."""
    return fake_pictures(ctx, inputs) | {"input": ctx.config.sequence}


STAGES = dict(FAKE_STAGES, pictures=StageSpec("pictures", pictures_naming_input))
PREDICTED = "predictions/000005.label"  # a frame of extract/000-b001 ...
PREDICTION = f"sequences/00/{PREDICTED}"  # ... in the store


@pytest.fixture(scope="module")
def fake_sequence(tmp_path_factory):
    import numpy as np

    seq = tmp_path_factory.mktemp("seq") / "sequences" / "00"
    seq.mkdir(parents=True)
    np.savetxt(seq / "times.txt", np.arange(FRAMES) * 0.1, fmt="%.6f")
    return seq


@pytest.fixture(scope="module")
def clean(fake_sequence, tmp_path_factory):
    """The outputs and model of an undamaged run."""
    store = tmp_path_factory.mktemp("clean")
    run_job(job(fake_sequence, store), STAGES, executor="inline")
    return outputs(store), (store / MODEL).read_bytes()


def damage(store) -> None:
    """Truncate chunk 1's model and flip one byte of a prediction file (same size)."""
    model = store / MODEL
    model.write_bytes(model.read_bytes()[:10])
    prediction = bytearray((store / PREDICTION).read_bytes())
    prediction[7] ^= 0xFF
    (store / PREDICTION).write_bytes(bytes(prediction))


def test_rerun_repairs_a_truncated_model_and_a_flipped_prediction(fake_sequence, clean, tmp_path):
    store = tmp_path / "store"
    run_job(job(fake_sequence, store), STAGES, executor="inline")
    damage(store)
    report = run_job(job(fake_sequence, store), STAGES, executor="inline")
    assert report.exit_code == 0
    assert report.damaged == {
        "train/001": f"{MODEL}: 10 bytes, the manifest says {len(clean[1])}",
        "extract/000-b001": f"{PREDICTION}: content differs from the manifest (sha256)"}
    st = statuses(report)
    assert sorted(k for k, s in st.items() if s == DONE) == ["extract/000-b001", "train/001"]
    # the repaired model has the bytes its dependants were made from: they stay valid
    assert st["extract/001-b000"] == st["stitch/000-001-b000"] == SKIPPED
    assert outputs(store) == clean[0] and (store / MODEL).read_bytes() == clean[1]
    text = io.StringIO()
    print_summary(report, text)
    assert "damaged in the store, recomputed: 2 unit(s)" in text.getvalue()
    assert f"  extract/000-b001: {PREDICTION}: content differs" in text.getvalue()
    again = run_job(job(fake_sequence, store), STAGES, executor="inline")
    assert set(statuses(again).values()) == {SKIPPED} and again.damaged == {}


@pytest.mark.parametrize("verify", [VerifyConfig(mode="size"),
                                    VerifyConfig(mode="auto", hash_limit_bytes=1)])
def test_size_checks_alone_miss_an_equal_size_change(fake_sequence, clean, tmp_path, verify):
    # sizes only (asked for, or a store above the auto limit): the truncation is caught, the
    # flipped byte is not; `--verify` (sha256) is what finds it
    store = tmp_path / "store"
    run_job(job(fake_sequence, store), STAGES, executor="inline")
    damage(store)
    report = run_job(job(fake_sequence, store, verify=verify), STAGES, executor="inline")
    assert list(report.damaged) == ["train/001"]
    assert outputs(store)[PREDICTED] != clean[0][PREDICTED]
    forced = run_job(job(fake_sequence, store, verify=VerifyConfig(mode="sha256",
                                                                   hash_limit_bytes=1)),
                     STAGES, executor="inline")
    assert list(forced.damaged) == ["extract/000-b001"] and outputs(store) == clean[0]


def test_unreadable_manifest_is_damage_and_recomputed(fake_sequence, tmp_path):
    store = tmp_path / "store"
    run_job(job(fake_sequence, store), STAGES, executor="inline")
    (store / "work/00/views/002/_manifest.json").write_text('{"seq": "00", "sta')
    report = run_job(job(fake_sequence, store), STAGES, executor="inline")
    assert report.damaged["views/002"].startswith("not a valid manifest")
    assert statuses(report)["views/002"] == DONE
    json.loads((store / "work/00/views/002/_manifest.json").read_text())  # whole again


def test_damaged_unit_is_not_done_while_its_recompute_fails(fake_sequence, tmp_path,
                                                            monkeypatch):
    store = tmp_path / "store"
    run_job(job(fake_sequence, store), STAGES, executor="inline")
    damage(store)
    monkeypatch.setenv(FAULTS_ENV, "train:1")
    report = run_job(job(fake_sequence, store), STAGES, executor="inline")
    assert statuses(report)["train/001"] == FAILED and "train/001" in report.damaged
    table = io.StringIO()
    assert status_main(["--out", str(store)], out=table) == 1
    assert "train/001: failed InjectedFault" in table.getvalue()  # not listed as done
