"""Leave-one-sequence-out refits of the fusion weight and the completion's scale
(benchmarks/loso.py) on hand-made runs."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import loso  # noqa: E402

from splatlabel.classes import NUM_CLASSES  # noqa: E402

CAR, ROAD = 0, 8  # class indices


def run_with_one_seen_point() -> loso.ScoredRun:
    """Three points: one a view saw (the Gaussians say car, the views road), one the completion
    labelled, one labelled by neither."""
    gaussians = np.full((1, NUM_CLASSES), 0.4 / (NUM_CLASSES - 1), np.float32)
    gaussians[0, CAR] = 0.6
    return loso.ScoredRun(
        gt=np.array([ROAD, ROAD, CAR]), pred=np.array([ROAD, ROAD, CAR]),
        confidence=np.array([0.9, 0.25, 0.05], np.float32),
        camera=np.array([True, False, False]), completed=np.array([False, True, False]),
        completion_probability=np.array([0.0, 0.5, 0.0], np.float32),
        seen=np.array([True, False, False]), gaussian_probs=gaussians,
        view_classes=np.array([[ROAD, CAR, 1]]),
        view_probs=np.array([[0.95, 0.03, 0.01]], np.float32))


def test_labels_refit_the_seen_points_by_weight_and_the_completed_ones_by_scale():
    run = run_with_one_seen_point()
    pred, confidence = run.labels(1.0, 0.5)  # the Gaussians alone
    assert pred.tolist() == [CAR, ROAD, CAR]
    assert confidence[0] == pytest.approx(0.6, abs=1e-5)
    pred, confidence = run.labels(0.3, 0.8)
    assert pred.tolist() == [ROAD, ROAD, CAR]  # the surer views win
    assert confidence[1] == pytest.approx(0.8 * 0.5)
    assert confidence[2] == pytest.approx(0.05)  # neither constant touches it


def test_each_fold_chooses_on_the_other_sequences_only():
    seeds = {"splatlabel seed 0": {}, "splatlabel seed 1": {}}
    pairs = [(0.5, 0.5), (0.7, 0.5)]
    augrc = {scene: {name: dict(zip(pairs, values, strict=True)) for name in seeds}
             for scene, values in (("a", (30.0, 20.0)), ("b", (30.0, 20.0)),
                                   ("c", (10.0, 90.0)))}
    # held out a: b (0.7 better) and c (0.5 far better) decide together -> 0.5
    assert loso.fold_choice(augrc, "a", "splatlabel seed 0") == (0.5, 0.5)
    # held out c: a and b both prefer 0.7; c's own figures do not count
    assert loso.fold_choice(augrc, "c", "splatlabel seed 1") == (0.7, 0.5)
