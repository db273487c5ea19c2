"""Geometric completion of the points no camera saw (splatlabel.extract.completion)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from splatlabel.errors import ConfigError
from splatlabel.extract.completion import (
    Completion,
    CompletionConfig,
    complete_chunk,
    ground_heights,
    local_ground,
    voxel_labels,
    voxelise,
)
from splatlabel.extract.config import DEFAULT, ExtractConfig
from splatlabel.extract.points import label_points, label_scan, moving_keeps
from splatlabel.extract.shapes import ShapeEvidence
from splatlabel.extract.views import ViewPosterior
from splatlabel.model.state import GaussianFrameState

GROUND, WALL = 8, 12  # class indices of road and building


def street(seed: int = 0) -> np.ndarray:
    """[N, 4] world returns: a flat road (z = 0) and a 3 m wall at x = 20, over 40 m of y."""
    rng = np.random.default_rng(seed)
    road = np.column_stack([rng.uniform(0, 18, 20000), rng.uniform(-20, 20, 20000),
                            rng.normal(0, 0.01, 20000), rng.uniform(0.2, 0.3, 20000)])
    wall = np.column_stack([rng.normal(20, 0.01, 8000), rng.uniform(-20, 20, 8000),
                            rng.uniform(0, 3, 8000), rng.uniform(0.4, 0.5, 8000)])
    return np.concatenate([road, wall])


def classes_of(returns: np.ndarray) -> np.ndarray:
    return np.where(returns[:, 0] > 19, WALL, GROUND)


def test_voxels_average_their_returns_and_take_the_majority_label():
    frame = np.array([[0.01, 0.01, 0.01, 1.0], [0.02, 0.02, 0.02, 3.0], [0.5, 0, 0, 5.0]])
    voxels = voxelise([frame[:2], frame[2:]], 0.1)
    assert len(voxels.centres) == 2 and voxels.of_return.tolist() == [0, 0, 1]
    np.testing.assert_allclose(voxels.intensity, [2.0, 5.0])
    labels = voxel_labels(np.array([0, 0, 0, 1]), np.array([3, 3, 5, -1]), 2, 19)
    assert labels.tolist() == [3, -1]


def test_ground_is_the_low_percentile_of_the_cells_around():
    returns = street()
    keys, ground = ground_heights(returns[:, :3], 1.0, 5.0)
    top_of_wall = np.array([[20.0, 0.0, 3.0]])
    assert abs(local_ground(top_of_wall, keys, ground, 1.0)[0]) < 0.1  # the road beside it
    assert local_ground(np.array([[500.0, 0, 7.0]]), keys, ground, 1.0)[0] == 7.0  # no cell


def test_geometry_labels_the_unseen_half_of_a_street():
    returns = street()
    truth = classes_of(returns)
    seen = np.where(returns[:, 1] < 0, truth, -1)  # the cameras saw only y < 0
    (done,) = complete_chunk([returns], [seen], 19, CompletionConfig())
    unseen = seen < 0
    assert np.mean(done.labels[unseen] == truth[unseen]) > 0.95
    assert done.probability.dtype == np.float32 and 0 < done.probability.min() <= 1
    (again,) = complete_chunk([returns], [seen], 19, CompletionConfig())
    np.testing.assert_array_equal(again.labels, done.labels)  # seeded: the same labels
    np.testing.assert_array_equal(again.probability, done.probability)
    assert done.alternative is None


def test_the_completion_names_its_best_class_outside_the_left_out_ones():
    returns = street()
    truth = classes_of(returns)
    seen = np.where(returns[:, 1] < 0, truth, -1)
    (done,) = complete_chunk([returns], [seen], 19, CompletionConfig(), np.array([WALL]))
    wall = truth == WALL
    assert np.mean(done.labels[wall] == WALL) > 0.95
    assert not np.isin(done.alternative, [WALL]).any()  # the wall's runner-up instead
    assert np.mean(done.alternative[~wall] == GROUND) > 0.95  # the road is its own best


def test_too_few_seen_points_give_no_completion():
    returns = street()
    seen = np.full(len(returns), -1)
    seen[:10] = GROUND
    assert complete_chunk([returns], [seen], 19, CompletionConfig()) is None


def test_completion_takes_only_unseen_points_at_its_scaled_probability():
    completion = Completion(np.array([1, 2, -1, 4], np.int16),
                            np.array([0.9, 1.0, 0.5, 0.2], np.float32))
    index = np.array([7, 7, 7, 7])
    confidence = np.array([0.8, 0.05, 0.05, 0.7], np.float32)
    taken = completion.apply(index, confidence, np.array([3, -1, -1, -1]), 0.5)
    assert taken.tolist() == [False, True, False, True]
    assert index.tolist() == [7, 2, 7, 4]
    assert confidence[0] == pytest.approx(0.8) and confidence[2] == pytest.approx(0.05)
    assert 0.49 < confidence[1] < 0.5 and confidence[3] == pytest.approx(0.1)


def one_gaussian(cls: int, motion: float) -> GaussianFrameState:
    """One opaque Gaussian at the origin, sure of class `cls`, with motion mask `motion`."""
    k = 19
    probs = np.full((1, k), 0.01, np.float32)
    probs[0, cls] = 1 - 0.01 * (k - 1)
    return GaussianFrameState(t=0.0, means=np.zeros((1, 3), np.float32),
                              quats=np.tile(np.float32([1, 0, 0, 0]), (1, 1)),
                              scales=np.full((1, 3), 0.1, np.float32),
                              opacities=np.ones(1, np.float32), existence=np.ones(1, np.float32),
                              sem_probs=probs, motion_mask=np.full(1, motion, np.float32))


def test_what_the_gaussians_move_keeps_their_class_instead_of_the_completion():
    car = 0
    points = np.array([[0.1, 0, 0], [0.2, 0, 0]], np.float32)
    completion = Completion(np.array([WALL, WALL], np.int16), np.array([0.8, 0.8], np.float32))
    on = replace(DEFAULT, completion=replace(DEFAULT.completion, enabled=True,
                                             moving_share_max=0.5))
    unseen = np.array([-1, -1])
    moving, _, _ = label_points(one_gaussian(car, 1.0), points, np.eye(4), on,
                                view_labels=unseen, completion=completion)
    assert moving.tolist() == [10, 10]  # raw car: a tracked mover is not the wall behind it
    static, _, _ = label_points(one_gaussian(car, 0.0), points, np.eye(4), on,
                                view_labels=unseen, completion=completion)
    assert static.tolist() == [50, 50]  # a static Gaussian's unseen points take the geometry's
    off = replace(on, completion=replace(on.completion, moving_share_max=1.0))
    kept, _, _ = label_points(one_gaussian(car, 1.0), points, np.eye(4), off,
                              view_labels=unseen, completion=completion)
    assert kept.tolist() == [50, 50]  # at 1 (the default) the geometry labels movers too


def test_the_ground_beside_a_mover_takes_the_completion_and_the_share_is_kept():
    car = 0
    points = np.array([[0.1, 0, 0], [0.2, 0, 0]], np.float32)
    completion = Completion(np.array([GROUND, GROUND], np.int16),
                            np.array([0.8, 0.8], np.float32))
    on = replace(DEFAULT, completion=replace(DEFAULT.completion, enabled=True,
                                             moving_share_max=0.5),
                 points=replace(DEFAULT.points, keep_probs=True))
    height = np.array([0.05, 1.5], np.float32)  # ground, then a car's roof
    evidence = ShapeEvidence(height, np.zeros(2, np.float32))
    labels = label_scan(one_gaussian(car, 1.0), points, np.eye(4), on,
                        view_labels=np.array([-1, -1]), completion=completion,
                        shape_evidence=evidence)
    assert labels.raw.tolist() == [40, 10]  # the road at the car's foot does not move
    np.testing.assert_allclose(labels.moving_share, [1.0, 1.0])
    cars = votes([car, car], 0.9)
    assert moving_keeps(labels.moving_share, cars, completion, evidence,
                        on.completion).tolist() == [False, True]
    # without heights (the shape checks off: no evidence) the share alone decides
    assert moving_keeps(labels.moving_share, cars, completion, None,
                        on.completion).tolist() == [True, True]
    # where the completion names the Gaussians' class, it keeps the point (and its confidence)
    assert moving_keeps(labels.moving_share, votes([car, GROUND], 0.9), completion, evidence,
                        on.completion).tolist() == [False, False]
    # a vote without a majority class is no surer than the geometry
    assert moving_keeps(labels.moving_share, votes([car, car], 0.4), completion, None,
                        on.completion).tolist() == [False, False]


def votes(classes: list[int], top: float, k: int = 19) -> np.ndarray:
    """float32 [N, k]: Gaussian votes giving `top` to each point's class, the rest spread."""
    out = np.full((len(classes), k), (1 - top) / (k - 1), np.float32)
    out[np.arange(len(classes)), classes] = top
    return out


def test_label_points_uses_the_completion_where_no_view_looked():
    state = one_gaussian(GROUND, 0.0)
    points = np.array([[0.1, 0, 0], [0.2, 0, 0]], np.float32)
    views = np.array([GROUND, -1])
    completion = Completion(np.array([WALL, WALL], np.int16), np.array([0.8, 0.8], np.float32))
    on = replace(DEFAULT, completion=replace(DEFAULT.completion, enabled=True))
    raw, conf, _ = label_points(state, points, np.eye(4), on, view_labels=views,
                                completion=completion)
    assert raw.tolist() == [40, 50]  # road where a view saw it, building where none did
    assert conf[1] == pytest.approx(0.8 * on.completion.confidence_scale)
    assert conf[0] >= DEFAULT.points.low_band
    off = replace(DEFAULT, completion=replace(DEFAULT.completion, enabled=False))
    raw_off, _, _ = label_points(state, points, np.eye(4), off, view_labels=views,
                                 completion=completion)
    assert raw_off.tolist() == [40, 40]


@pytest.mark.parametrize("field, value", [("moving_share_max", 1.5), ("moving_min_vote", -0.1)])
def test_motion_guard_settings_outside_zero_one_are_refused(field, value):
    with pytest.raises(ConfigError, match=field):
        ExtractConfig(completion=replace(DEFAULT.completion, **{field: value}))


def test_a_point_a_camera_framed_but_no_view_saw_keeps_the_gaussians_class():
    state = one_gaussian(GROUND, 0.0)
    points = np.array([[0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]], np.float32)
    completion = Completion(np.full(3, WALL, np.int16), np.full(3, 0.8, np.float32))
    # the first point was seen, the second framed but hidden, the third outside every image
    posterior = ViewPosterior(np.array([[GROUND], [-1], [-1]]),
                              np.array([[0.9], [0.0], [0.0]], np.float32),
                              np.array([True, True, False]))
    assert posterior.hidden.tolist() == [False, True, False]
    on = replace(DEFAULT, completion=replace(DEFAULT.completion, enabled=True))
    raw, conf, _ = label_points(state, points, np.eye(4), on, completion=completion,
                                view_posterior=posterior)
    assert raw.tolist() == [40, 40, 50]  # the hidden point keeps the Gaussians' road
    scale = on.completion.confidence_scale
    assert conf[2] == pytest.approx(0.8 * scale)
    # ranked as a completed point: the scale times the vote's top probability
    assert conf[1] == pytest.approx(scale * state.sem_probs[0].max())
    off = replace(on, completion=replace(on.completion, hidden_keeps_gaussians=False))
    raw, _, _ = label_points(state, points, np.eye(4), off, completion=completion,
                             view_posterior=posterior)
    assert raw.tolist() == [40, 50, 50]
    unrecorded = ViewPosterior(posterior.classes, posterior.probs)  # a store without the flags
    assert not unrecorded.hidden.any()
    raw, _, _ = label_points(state, points, np.eye(4), on, completion=completion,
                             view_posterior=unrecorded)
    assert raw.tolist() == [40, 50, 50]
