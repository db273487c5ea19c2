"""The leave-one-sequence-out choice of the vote's density floor (benchmarks/vote_density.py):
each fold chooses on the other sequences, and a re-extraction copy leaves its source alone."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import vote_density  # noqa: E402
from loso import FIGURES  # noqa: E402


def figures(augrc: float) -> dict[str, float]:
    return {name: augrc if name == "augrc_all" else 50.0 for name in FIGURES}


def test_each_fold_chooses_the_floor_best_on_the_other_sequences():
    # "a" prefers 0.5 by so much that a choice over all three would take 0.5; the others
    # prefer 0.1, so held out "a" must get 0.1 (and "b", "c" the 0.5 that "a" votes for)
    table = {"a": {0.1: [figures(40.0)], 0.5: [figures(10.0)]},
             "b": {0.1: [figures(30.0), figures(32.0)], 0.5: [figures(35.0), figures(35.0)]},
             "c": {0.1: [figures(30.0)], 0.5: [figures(35.0)]}}
    chosen = vote_density.folds(table, (0.1, 0.5), default=0.5)
    assert {s: c["floor"] for s, c in chosen.items()} == {"a": 0.1, "b": 0.5, "c": 0.5}
    assert chosen["a"]["held_out"]["augrc_all"] == pytest.approx(40.0)
    assert chosen["c"]["held_out"]["augrc_all"] == pytest.approx(35.0)
    assert chosen["a"]["in_sample"]["augrc_all"] == pytest.approx(10.0)


def test_a_copy_for_re_extraction_links_the_model_drops_the_labels_and_keeps_the_source(tmp_path):
    store = tmp_path / "store-seed0"
    work = store / "work" / "00"
    for rel in ("train/000/model.pt", "views/000/view_labels.npz", "extract/000-b000/x",
                "pictures/all/y"):
        (work / rel).parent.mkdir(parents=True, exist_ok=True)
        (work / rel).write_text("data")
    (work / "_plan.json").write_text("{}")
    (work / "config.yaml").write_text("a: 1\n")
    (store / "sequences" / "00" / "predictions").mkdir(parents=True)
    copy = tmp_path / "copy"
    vote_density.copy_store(store, "00", copy)
    kept = copy / "work" / "00"
    assert (kept / "train/000/model.pt").read_text() == "data"
    assert (kept / "views/000/view_labels.npz").stat().st_ino == \
        (work / "views/000/view_labels.npz").stat().st_ino  # hard-linked, not copied
    assert not (kept / "extract").exists() and not (kept / "pictures").exists()
    assert not (kept / "_plan.json").exists() and not (copy / "sequences").exists()
    assert (work / "extract/000-b000/x").is_file() and (work / "_plan.json").is_file()
    assert (store / "sequences" / "00" / "predictions").is_dir()
