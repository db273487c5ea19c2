"""Leave-one-sequence-out refits of the fusion weight, the completion's scale and the shape
checks' thresholds (benchmarks/loso.py) on hand-made runs."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import loso  # noqa: E402

from splatlabel.classes import NUM_CLASSES  # noqa: E402

CAR, ROAD, VEGETATION, TRUNK = 0, 8, 14, 15  # class indices


def frame_with_one_seen_point(column_share: float = 0.0) -> loso.FrameInputs:
    """Three points: one a view saw (the Gaussians say car, the views road), one the completion
    labelled (vegetation), one labelled by neither; all kept, no vehicle cluster."""
    gaussians = np.full((3, NUM_CLASSES), 0.4 / (NUM_CLASSES - 1), np.float32)
    gaussians[:, CAR] = 0.6
    classes = np.array([[ROAD, CAR, 1], [-1, -1, -1], [-1, -1, -1]])
    probs = np.array([[0.95, 0.03, 0.01], [0, 0, 0], [0, 0, 0]], np.float32)
    return loso.FrameInputs(
        points=np.array([[0, 0, 0], [10, 0, 0], [20, 0, 0]], np.float32),
        keep=np.ones(3, bool), gaussian=gaussians,
        posterior=loso.ViewPosterior(classes, probs),
        completion=loso.Completion(np.array([-1, VEGETATION, -1], np.int16),
                                   np.array([0.0, 0.5, 0.0], np.float32)),
        evidence=loso.ShapeEvidence(np.full(3, 2.0, np.float32),
                                    np.array([0.0, column_share, 0.0], np.float32)),
        written=(np.array([ROAD, VEGETATION, CAR]), np.array([0.9, 0.25, 0.05], np.float32)))


def scored(frame: loso.FrameInputs) -> loso.ScoredRun:
    nothing = np.zeros(3, bool)
    return loso.ScoredRun(gt=np.array([ROAD, VEGETATION, CAR]), pred=frame.written[0],
                          confidence=frame.written[1], camera=np.array([True, False, False]),
                          completed=nothing, completion_probability=nothing.astype(np.float32),
                          frames=[frame])


def test_labels_refit_the_seen_points_by_weight_and_the_completed_ones_by_scale():
    run = scored(frame_with_one_seen_point())
    pred, confidence = run.labels(1.0, 0.5)  # the Gaussians alone
    assert pred.tolist() == [CAR, VEGETATION, CAR]
    assert confidence[0] == pytest.approx(0.6, abs=1e-5)
    pred, confidence = run.labels(0.3, 0.8)
    assert pred.tolist() == [ROAD, VEGETATION, CAR]  # the surer views win
    assert confidence[1] == pytest.approx(0.8 * 0.5)
    assert confidence[2] == pytest.approx(0.05)  # neither constant touches it


def test_a_completed_point_the_gaussians_move_keeps_their_class():
    frame = frame_with_one_seen_point()
    frame.moving = np.array([0.0, 0.9, 0.0], np.float32)  # the unseen point moves, 2 m high
    frame.guard = replace(frame.guard, moving_share_max=0.5)  # the run's guard was on
    frame.written[0][1] = CAR  # so the job wrote the Gaussians' class there
    pred, _ = scored(frame).labels(0.3, 0.8)
    assert pred.tolist() == [ROAD, CAR, CAR]  # the Gaussians' car, not the completion's tree
    frame.evidence.height[1] = 0.0  # on the ground: the completion's class
    frame.fused.clear()
    pred, _ = scored(frame).labels(0.3, 0.8)
    assert pred.tolist() == [ROAD, VEGETATION, CAR]


def test_a_hidden_point_keeps_the_gaussians_class_at_the_refitted_scale():
    frame = frame_with_one_seen_point()
    posterior = frame.posterior
    frame.posterior = loso.ViewPosterior(posterior.classes, posterior.probs,
                                         np.array([True, True, False]))  # a camera framed it
    pred, confidence = scored(frame).labels(0.3, 0.8)
    assert pred.tolist() == [ROAD, CAR, CAR]  # the Gaussians' car, not the completion's tree
    assert confidence[1] == pytest.approx(0.8 * 0.6)  # the scale x their vote's maximum


def test_labels_refit_the_shape_checks_thresholds():
    run = scored(frame_with_one_seen_point(column_share=0.5))
    pred, confidence = run.labels(0.3, 0.8, (0.45, 1.1, 0.3))
    assert pred[1] == TRUNK and confidence[1] == pytest.approx(0.8 * 0.5 * 0.3)
    pred, confidence = run.labels(0.3, 0.8, (0.55, 1.1, 0.3))
    assert pred[1] == VEGETATION and confidence[1] == pytest.approx(0.8 * 0.5)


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
