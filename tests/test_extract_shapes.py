"""Shape checks: vehicles too low to be one, trunks inside the vegetation
(splatlabel.extract.shapes)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from splatlabel.classes import SEMANTICKITTI19
from splatlabel.extract.completion import Completion, CompletionConfig
from splatlabel.extract.config import DEFAULT
from splatlabel.extract.points import label_points
from splatlabel.extract.shapes import (
    NO_CLASS,
    ShapeConfig,
    ShapeEvidence,
    check_shapes,
    chunk_evidence,
    cluster_tops,
    column_shares,
    non_object_alternative,
)
from splatlabel.extract.views import ViewPosterior
from splatlabel.model.state import GaussianFrameState

CAR, PERSON, ROAD, FENCE, VEGETATION, TRUNK = (SEMANTICKITTI19.index(c) for c in (
    "car", "person", "road", "fence", "vegetation", "trunk"))
CFG = ShapeConfig()


def box(rng, centre, size, n) -> np.ndarray:
    """[n, 3] points filling an axis-aligned box with its lowest face at z = centre[2]."""
    low = np.asarray(centre, float) - [size[0] / 2, size[1] / 2, 0]
    return low + rng.uniform(0, 1, (n, 3)) * size


def trunk_and_canopy(rng) -> tuple[np.ndarray, np.ndarray]:
    """([N, 3] points, bool [N] in the trunk): a 0.3 m wide trunk up to 2.5 m under a
    4 x 4 m canopy from 2.5 to 4 m, on a road."""
    trunk = box(rng, (0, 0, 0), (0.3, 0.3, 2.5), 3000)
    canopy = box(rng, (0, 0, 2.5), (4, 4, 1.5), 12000)
    road = box(rng, (0, 0, -0.02), (8, 8, 0.02), 6000)
    points = np.concatenate([trunk, canopy, road])
    return points, np.arange(len(points)) < len(trunk)


def test_a_free_standing_column_has_a_high_share_and_foliage_a_low_one():
    points, in_trunk = trunk_and_canopy(np.random.default_rng(0))
    share = column_shares(points, CFG)
    low_trunk = in_trunk & (points[:, 2] > 0.5) & (points[:, 2] < 2.0)
    inner_canopy = ~in_trunk & (points[:, 2] > 2.8) & (np.abs(points[:, :2]) < 1.5).all(axis=1)
    assert np.median(share[low_trunk]) > 0.9
    # foliage spreads: about the inner disc's share of the outer one, (0.4 / 1.5)^2
    assert np.median(share[inner_canopy]) < 0.15


def test_chunk_evidence_gives_each_return_its_height_above_the_ground_and_column_share():
    rng = np.random.default_rng(1)
    points, in_trunk = trunk_and_canopy(rng)
    returns = np.column_stack([points, np.zeros(len(points))])
    halves = [returns[: len(returns) // 2], returns[len(returns) // 2:]]
    evidence = chunk_evidence(halves, CompletionConfig(), CFG)
    assert [len(e.height) for e in evidence] == [len(h) for h in halves]
    height = np.concatenate([e.height for e in evidence])
    share = np.concatenate([e.column_share for e in evidence])
    # the voxels' mean position: heights within the voxel size of the truth
    assert np.abs(height - points[:, 2]).max() < 0.15
    mid_trunk = in_trunk & (points[:, 2] > 0.5) & (points[:, 2] < 2.0)
    assert np.median(share[mid_trunk]) > 0.9


def test_cluster_tops_name_each_members_cluster_top_and_nan_for_the_rest():
    rng = np.random.default_rng(2)
    rail = box(rng, (0, 0, 0), (8, 0.2, 0.8), 2000)  # a guard rail the 2D model calls car
    car = box(rng, (0, 5, 0), (4.5, 1.8, 1.5), 3000)
    road = box(rng, (0, 2.5, -0.02), (10, 1, 0.02), 500)
    points = np.concatenate([rail, car, road])
    members = np.arange(len(points)) < len(rail) + len(car)
    tops = cluster_tops(points, members, points[:, 2].astype(np.float32), CFG)
    assert np.isnan(tops[~members]).all()
    assert tops[: len(rail)] == pytest.approx(0.78, abs=0.03)
    assert tops[len(rail): len(rail) + len(car)] == pytest.approx(1.47, abs=0.03)
    assert np.isnan(cluster_tops(points, np.zeros(len(points), bool), points[:, 2], CFG)).all()


def test_the_alternative_of_a_rejected_vehicle_is_never_an_object():
    classes = np.array([[CAR, PERSON, FENCE], [CAR, -1, -1], [CAR, -1, -1], [CAR, ROAD, FENCE]])
    probs = np.array([[0.6, 0.3, 0.1], [1, 0, 0], [1, 0, 0], [0.5, 0.3, 0.2]], np.float32)
    completion = Completion(np.array([ROAD, VEGETATION, CAR, ROAD], np.int16),
                            np.full(4, 0.9, np.float32))
    objects = np.array([CAR, PERSON])
    alternative = non_object_alternative(4, objects, ViewPosterior(classes, probs), completion)
    # person skipped; no other view class: the completion's; the completion a car too: none
    assert alternative.tolist() == [FENCE, VEGETATION, NO_CLASS, ROAD]
    assert non_object_alternative(2, objects, None, None).tolist() == [NO_CLASS, NO_CLASS]
    second = replace(completion, alternative=np.array([ROAD, ROAD, FENCE, ROAD], np.int16))
    # the completion's best class that is no object, where nothing else offers one
    assert non_object_alternative(4, objects, ViewPosterior(classes, probs),
                                  second).tolist() == [FENCE, VEGETATION, FENCE, ROAD]


def test_check_shapes_rejects_low_vehicles_finds_trunks_and_lowers_their_confidence():
    rng = np.random.default_rng(3)
    rail = box(rng, (0, 0, 0), (8, 0.2, 0.8), 2000)
    car = box(rng, (0, 5, 0), (4.5, 1.8, 1.5), 3000)
    tree, in_trunk = trunk_and_canopy(rng)
    tree = tree + [0, 20, 0]
    points = np.concatenate([rail, car, tree])
    index = np.concatenate([np.full(len(rail) + len(car), CAR),
                            np.where(np.arange(len(tree)) < 15000, VEGETATION, ROAD)])
    confidence = np.full(len(points), 0.8, np.float32)
    second = np.full(len(points), FENCE)
    posterior = ViewPosterior(np.column_stack([index, second, np.full(len(points), -1)]),
                              np.tile(np.float32([0.7, 0.3, 0.0]), (len(points), 1)))
    evidence = ShapeEvidence(points[:, 2].astype(np.float32), column_shares(points, CFG))
    changed = check_shapes(index, confidence, points, evidence, CFG, posterior)
    n_rail, n_car = len(rail), len(car)
    assert (index[:n_rail] == FENCE).all()  # the rail: too low for a car
    assert (index[n_rail:n_rail + n_car] == CAR).all()
    trunk_rows = n_rail + n_car + np.flatnonzero(in_trunk & (tree[:, 2] > 0.5)
                                                 & (tree[:, 2] < 2.0))
    assert np.mean(index[trunk_rows] == TRUNK) > 0.9
    assert np.mean(index[n_rail + n_car:][~in_trunk] == TRUNK) < 0.05  # canopy and road stay
    assert confidence[changed] == pytest.approx(0.8 * CFG.confidence_scale)
    assert (confidence[~changed] == np.float32(0.8)).all()


def one_gaussian(cls: int) -> GaussianFrameState:
    """One opaque static Gaussian at the origin, sure of class `cls`."""
    probs = np.full((1, 19), 0.01, np.float32)
    probs[0, cls] = 1 - 0.01 * 18
    return GaussianFrameState(t=0.0, means=np.zeros((1, 3), np.float32),
                              quats=np.float32([[1, 0, 0, 0]]),
                              scales=np.full((1, 3), 0.1, np.float32),
                              opacities=np.ones(1, np.float32), existence=np.ones(1, np.float32),
                              sem_probs=probs, motion_mask=np.zeros(1, np.float32))


def test_label_points_runs_the_checks_only_with_evidence_and_when_on():
    points = np.array([[0.1, 0, 0.1], [0.2, 0, 0.2]], np.float32)
    low = ShapeEvidence(np.float32([0.1, 0.2]), np.float32([0.0, 0.0]))
    posterior = ViewPosterior(np.array([[CAR, ROAD], [CAR, ROAD]]),
                              np.float32([[0.8, 0.2], [0.8, 0.2]]))
    raw, conf, _ = label_points(one_gaussian(CAR), points, np.eye(4), DEFAULT,
                                view_posterior=posterior, shape_evidence=low)
    assert raw.tolist() == [40, 40]  # a car 0.2 m tall is road
    before, conf_before, _ = label_points(one_gaussian(CAR), points, np.eye(4), DEFAULT,
                                          view_posterior=posterior)
    assert before.tolist() == [10, 10]
    assert conf == pytest.approx(conf_before * DEFAULT.shapes.confidence_scale)
    keeping = replace(DEFAULT, points=replace(DEFAULT.points, keep_probs=True))
    _, _, probs = label_points(one_gaussian(CAR), points, np.eye(4), keeping,
                               view_posterior=posterior, shape_evidence=low)
    assert probs.argmax(axis=1).tolist() == [ROAD, ROAD]  # the written distribution agrees
    off = replace(DEFAULT, shapes=replace(DEFAULT.shapes, enabled=False))
    kept, _, _ = label_points(one_gaussian(CAR), points, np.eye(4), off,
                              view_posterior=posterior, shape_evidence=low)
    assert kept.tolist() == [10, 10]
