"""Point labels from hand-built Gaussians with known classes (splatlabel.extract.points)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pyarrow.parquet as pq
import pytest

from splatlabel.classes import NUM_CLASSES, index_to_raw
from splatlabel.eval.predictions import read_point_predictions
from splatlabel.extract import (
    DEFAULT,
    FrameJob,
    chunk_states,
    extract_frames,
    label_points,
    normalised_certainty,
)
from splatlabel.extract.config import PointLabelConfig
from splatlabel.extract.handmade import box_cloud, gaussian_set
from splatlabel.extract.stitch import concatenate_states
from splatlabel.extract.writers import write_points

CAR, ROAD, BUILDING = 0, 8, 12  # class indices
WITH_PROBS = replace(DEFAULT, points=replace(DEFAULT.points, keep_probs=True))
CAR_RAW, ROAD_RAW, BUILDING_RAW = (int(index_to_raw(np.array([c]))[0])
                                   for c in (CAR, ROAD, BUILDING))


def two_blobs(gap: float = 2.0):
    """A car blob around x = 0 and a building blob around x = gap, each 5x5x5 Gaussians."""
    car = box_cloud(np.array([-0.5, -0.5, -0.5]), np.array([0.5, 0.5, 0.5]), 0.2)
    building = car + np.array([gap, 0.0, 0.0], np.float32)
    return concatenate_states(gaussian_set(car, CAR), gaussian_set(building, BUILDING))


def test_points_inside_a_blob_get_its_class_with_high_confidence():
    state = two_blobs()
    points = np.array([[0.0, 0.0, 0.0], [0.1, 0.2, -0.1], [2.0, 0.0, 0.0], [2.1, -0.2, 0.3]])
    raw, confidence, probs = label_points(state, points, np.eye(4), DEFAULT)
    assert raw.tolist() == [CAR_RAW, CAR_RAW, BUILDING_RAW, BUILDING_RAW]
    assert raw.dtype == np.uint32 and confidence.dtype == np.float32
    assert np.all(confidence > 0.85)
    assert probs is None


def test_a_point_amid_disagreeing_voters_is_less_confident_than_one_amid_agreeing_ones():
    # Eight voters at the same distance: 5 sure of car and 3 sure of building, or 8 that
    # each hold the mean of those. The voted distribution (and its entropy) is the same; only
    # the first is a boundary where one confident group barely outvotes another.
    ring = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0, 2 * np.pi, 8,
                                                                       endpoint=False)])
    ring = (0.3 * ring).astype(np.float32)
    split = gaussian_set(ring, np.array([CAR] * 5 + [BUILDING] * 3))
    even = replace(split, sem_probs=np.tile(split.sem_probs.mean(axis=0), (8, 1)))
    point = np.zeros((1, 3))
    _, conf_split, probs_split = label_points(split, point, np.eye(4), WITH_PROBS)
    _, conf_even, probs_even = label_points(even, point, np.eye(4), WITH_PROBS)
    np.testing.assert_allclose(probs_split, probs_even, atol=1e-6)  # same vote, same entropy
    assert conf_split[0] < conf_even[0] - 0.1
    off = replace(WITH_PROBS, points=replace(WITH_PROBS.points, consensus=False))
    assert label_points(split, point, np.eye(4), off)[1] == pytest.approx(
        label_points(even, point, np.eye(4), off)[1])


def test_the_views_cross_check_lowers_confidence_where_they_disagree_and_never_a_label():
    state = two_blobs()
    points = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [2.0, 0.0, 0.0]])
    raw, alone, _ = label_points(state, points, np.eye(4), DEFAULT)
    views = np.array([CAR, BUILDING, -1])  # agrees, names another class, never saw the point
    raw_checked, checked, _ = label_points(state, points, np.eye(4), DEFAULT, view_labels=views)
    assert raw_checked.tolist() == raw.tolist()
    low, factor = DEFAULT.points.low_band, DEFAULT.view_check.disagree_factor
    assert checked[0] == pytest.approx(alone[0])
    np.testing.assert_allclose(checked[1:] - low, factor * (alone[1:] - low), rtol=1e-5)
    off = replace(DEFAULT, view_check=replace(DEFAULT.view_check, enabled=False))
    np.testing.assert_allclose(label_points(state, points, np.eye(4), off,
                                            view_labels=views)[1], alone)
    with pytest.raises(ValueError, match=r"view_labels must be \[3\]"):
        label_points(state, points, np.eye(4), DEFAULT, view_labels=views[:2])

def test_points_between_two_classes_are_less_confident():
    state = two_blobs(gap=1.2)
    inside = np.array([[0.0, 0.0, 0.0], [1.2, 0.0, 0.0]])
    between = np.array([[0.6, 0.0, 0.0], [0.6, 0.2, 0.1]])
    _, conf_inside, _ = label_points(state, inside, np.eye(4), DEFAULT)
    _, conf_between, _ = label_points(state, between, np.eye(4), DEFAULT)
    # A 50/50 vote over 19 classes keeps c = 1 - H/log 19 near 0.7: a clear, not a huge, drop.
    assert conf_between.max() < conf_inside.min() - 0.1
    assert conf_between.min() >= DEFAULT.points.low_band  # still within the radius band


def kerb_beside_a_road_gaussian():
    """A flat, wide road Gaussian whose centre is 1 m from the point, in the point's plane, and
    a small car Gaussian 0.6 m above it: nearer, but the point lies outside its ellipsoid."""
    road = gaussian_set(np.array([[1.0, 0.0, 0.0]]), ROAD)
    road = replace(road, scales=np.array([[2.0, 2.0, 0.01]], np.float32))
    car = gaussian_set(np.array([[0.0, 0.0, 0.6]]), CAR, scale=0.1)
    return concatenate_states(road, car), np.zeros((1, 3))


def test_voters_weigh_their_density_at_the_point_not_their_centre_s_distance():
    state, point = kerb_beside_a_road_gaussian()
    raw, _, _ = label_points(state, point, np.eye(4), DEFAULT)
    assert raw.tolist() == [ROAD_RAW]  # inside the road's ellipsoid, 9 sigma from the car's
    inverse = replace(DEFAULT, points=replace(DEFAULT.points, density_min_scale=0.0))
    assert label_points(state, point, np.eye(4), inverse)[0].tolist() == [CAR_RAW]


def test_density_factors_follow_each_gaussian_s_rotated_axes():
    from splatlabel.extract.gaussians import inverse_covariances, quat_to_rotmat
    from splatlabel.extract.points import density_factors

    rng = np.random.default_rng(3)
    quats = rng.normal(size=(6, 4)).astype(np.float32)
    state = replace(gaussian_set(rng.normal(size=(6, 3)), CAR), quats=quats,
                    scales=rng.uniform(0.3, 2.0, size=(6, 3)).astype(np.float32))
    points = rng.normal(size=(4, 3))
    ids = np.tile(np.arange(6), (4, 1))
    factors = density_factors(state, np.ones((4, 6)), ids, points, min_scale=0.2)
    inverse = inverse_covariances(quat_to_rotmat(quats), state.scales)  # no scale below 0.2
    offsets = points[:, None, :] - state.means[None].astype(np.float64)
    squared = np.einsum("nki,kij,nkj->nk", offsets, inverse, offsets)
    expected = np.exp(-0.5 * (squared - squared.min(axis=1, keepdims=True)))
    np.testing.assert_allclose(factors, expected, rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="min_scale"):
        density_factors(state, np.ones((4, 6)), ids, points, min_scale=0.0)


def test_density_factors_are_relative_to_the_densest_voter_and_floor_thin_axes():
    from splatlabel.extract.points import density_factors

    state, point = kerb_beside_a_road_gaussian()
    dist = np.array([[0.6, 1.0, np.inf]])
    ids = np.array([[1, 0, 0]])
    factors = density_factors(state, dist, ids, point, min_scale=0.2)
    # road: (1 / 2)^2 = 0.25; car: its 0.1 m sigma floored at 0.2 m, (0.6 / 0.2)^2 = 9
    np.testing.assert_allclose(factors, [[np.exp(-0.5 * (9 - 0.25)), 1.0, 0.0]], rtol=1e-5)
    # a point 8 cm off the road's 1 cm thin axis, the car 0.52 m above it: floored at 0.2 m
    # the road covers it (LiDAR noise), floored at 1 cm it is 8 sigma off and the car wins
    lifted = np.array([[0.0, 0.0, 0.08]])
    two = (np.array([[0.05, 1.0]]), np.array([[0, 1]]))
    floored = density_factors(state, *two, lifted, min_scale=0.2)
    assert floored[0, 0] == 1.0 and floored[0, 1] < 0.05
    thin = density_factors(state, *two, lifted, min_scale=0.01)
    assert thin[0, 1] == 1.0 and thin[0, 0] < floored[0, 0]


def test_far_points_are_labelled_by_the_nearest_gaussian_in_the_lowest_band():
    state = two_blobs()
    points = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 5.0], [9.0, 0.0, 0.0], [40.0, 0.0, 0.0]])
    raw, confidence, _ = label_points(state, points, np.eye(4), DEFAULT)
    assert raw.tolist() == [CAR_RAW, CAR_RAW, BUILDING_RAW, BUILDING_RAW]
    assert np.all(np.isfinite(confidence))
    low = DEFAULT.points.low_band
    assert confidence[0] >= low and np.all(confidence[1:] < low) and np.all(confidence[1:] > 0)
    assert confidence[2] > confidence[3]  # farther from any Gaussian = less sure


def unseen_road_scene():
    """A seen road patch 5-7 m ahead, a car body 2.6 m to the side and 1.1 m up, a faint moving
    Gaussian 2.5 m above the origin; the origin is road no camera saw (no voter within 2 m)."""
    road = gaussian_set(box_cloud(np.array([5.0, -1.0, -0.1]), np.array([7.0, 1.0, 0.1]), 0.2),
                        ROAD)
    car = gaussian_set(box_cloud(np.array([-0.5, 2.5, 1.0]), np.array([0.5, 3.5, 2.0]), 0.2), CAR)
    faint = gaussian_set(np.array([[0.0, 0.0, 2.5]]), CAR, opacity=0.05, motion=1.0)
    return concatenate_states(concatenate_states(road, car), faint)


def test_far_points_are_labelled_by_static_opaque_gaussians_along_the_surface():
    state = unseen_road_scene()
    points = np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0]])
    raw, confidence, _ = label_points(state, points, np.eye(4), DEFAULT)
    # Not the faint moving Gaussian (nearest), not the car (nearer in 3D, but up): the road.
    assert raw.tolist() == [ROAD_RAW, ROAD_RAW]
    assert 0 < confidence[0] < DEFAULT.points.low_band <= confidence[1]
    level = replace(DEFAULT, points=replace(DEFAULT.points, fallback_vertical_weight=1.0))
    assert label_points(state, points, np.eye(4), level)[0][0] == CAR_RAW
    from splatlabel.extract.knn import StaticTreeCache

    cache = StaticTreeCache(DEFAULT.points)
    for _ in range(2):  # the fallback voters' tree is cached like the static one
        cached_raw, cached_conf, _ = label_points(state, points, np.eye(4), DEFAULT, cache=cache)
        assert cached_raw.tolist() == raw.tolist()
        np.testing.assert_allclose(cached_conf, confidence, rtol=1e-6)
    assert cache.sibling("fallback").builds == 1 and cache.sibling("fallback").reuses == 1


def test_far_point_outside_the_crop_still_finds_the_true_nearest_gaussian():
    # The KD-tree is built over Gaussians near the scan; a lone far point must not be misled by it.
    near = gaussian_set(np.array([[0.0, 0.0, 0.0]]), ROAD)
    far = gaussian_set(np.array([[30.0, 0.0, 0.0]]), BUILDING)
    state = concatenate_states(near, far)
    config = replace(DEFAULT, points=replace(DEFAULT.points, crop_margin=0.5))
    points = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [26.0, 0.0, 0.0]])
    raw, _, _ = label_points(state, points, np.eye(4), config)
    assert raw.tolist() == [ROAD_RAW, ROAD_RAW, BUILDING_RAW]


def test_dead_gaussians_do_not_vote():
    alive_road = gaussian_set(box_cloud(np.array([-1, -1, -0.1]), np.array([1, 1, 0.1]), 0.2), ROAD)
    dead_car = gaussian_set(np.array([[0.0, 0.0, 0.0], [0.1, 0.1, 0.0]]), CAR, existence=0.1)
    raw, _, _ = label_points(concatenate_states(alive_road, dead_car), np.zeros((1, 3)), np.eye(4))
    assert raw.tolist() == [ROAD_RAW]


def moving_car_state(t: float):
    """A road strip, plus a car blob driving along x from 0 m (t = 0) to 10 m (t = 1)."""
    road = gaussian_set(box_cloud(np.array([-2, -1, -0.1]), np.array([12, 1, 0.1]), 0.2), ROAD, t=t)
    car_shape = box_cloud(np.array([-0.6, -0.4, 0.2]), np.array([0.6, 0.4, 1.2]), 0.2)
    car = gaussian_set(car_shape + np.array([10.0 * t, 0, 0], np.float32), CAR, t=t, motion=1.0)
    return concatenate_states(road, car)


def test_moving_gaussian_labels_points_at_its_time_t_position_only():
    at_start = np.array([[0.0, 0.0, 0.7]])  # where the car is at t = 0
    at_end = np.array([[10.0, 0.0, 0.7]])  # where it is at t = 1
    raw_end, _, _ = label_points(moving_car_state(1.0), np.vstack([at_start, at_end]), np.eye(4))
    raw_start, _, _ = label_points(moving_car_state(0.0), np.vstack([at_start, at_end]), np.eye(4))
    assert raw_end.tolist() == [ROAD_RAW, CAR_RAW]
    assert raw_start.tolist() == [CAR_RAW, ROAD_RAW]


def test_points_are_taken_from_lidar_to_world_with_the_pose():
    state = two_blobs()  # car at world x = 0, building at world x = 2
    pose = np.eye(4)
    pose[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # LiDAR x axis = world y axis
    pose[:3, 3] = [2.0, -3.0, 0.0]
    points_lidar = np.array([[3.0, 2.0, 0.0], [3.0, 0.0, 0.0]])  # world (0, 0, 0) and (2, 0, 0)
    raw, _, _ = label_points(state, points_lidar, pose)
    assert raw.tolist() == [CAR_RAW, BUILDING_RAW]


def test_probabilities_are_returned_on_request_and_sum_to_one():
    config = replace(DEFAULT, points=replace(DEFAULT.points, keep_probs=True))
    points = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 6.0]])
    raw, _, probs = label_points(two_blobs(), points, np.eye(4), config)
    assert probs.shape == (3, NUM_CLASSES)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-5)
    assert index_to_raw(probs.argmax(axis=1)).tolist() == raw.tolist()


def test_no_gaussians_leaves_points_unlabelled_rather_than_guessing():
    empty = two_blobs().select(np.zeros(250, dtype=bool))
    raw, confidence, _ = label_points(empty, np.zeros((3, 3)), np.eye(4))
    assert raw.tolist() == [0, 0, 0] and np.all(np.isnan(confidence))


def uninformed(state):
    """The same Gaussians with uniform semantics (what no camera saw keeps from initialisation)."""
    return replace(state, sem_probs=np.full_like(state.sem_probs, 1.0 / NUM_CLASSES))


def test_gaussians_with_uniform_semantics_do_not_vote_while_informed_ones_exist():
    blob = box_cloud(np.array([-0.5, -0.5, -0.5]), np.array([0.5, 0.5, 0.5]), 0.2)
    building = gaussian_set(blob, BUILDING)
    unseen = uninformed(gaussian_set(blob + np.array([6.0, 0.0, 0.0], np.float32), ROAD))
    state = concatenate_states(building, unseen)
    points = np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0], [1.5, 0.0, 0.0]])
    raw, confidence, _ = label_points(state, points, np.eye(4), DEFAULT)
    _, alone, _ = label_points(building, points, np.eye(4), DEFAULT)
    # Inside the unseen blob: the nearest informed Gaussian's class, in the lowest band, not the
    # argmax of a uniform vote (class index 0, "car").
    assert raw.tolist() == [BUILDING_RAW] * 3
    assert confidence[1] < DEFAULT.points.low_band
    np.testing.assert_allclose(confidence, alone, rtol=1e-6)
    everyone = replace(DEFAULT, min_semantic_certainty=0.0)
    raw_all, confidence_all, _ = label_points(state, points, np.eye(4), everyone)
    assert raw_all[1] == CAR_RAW and confidence_all[1] == pytest.approx(DEFAULT.points.low_band)
    # With no informed Gaussian at all, the uniform ones still label (nothing is dropped).
    raw_u, confidence_u, _ = label_points(unseen, points, np.eye(4), DEFAULT)
    assert np.isfinite(confidence_u).all() and raw_u.shape == (3,)


def test_points_whose_near_gaussians_no_camera_saw_get_low_confidence():
    # A road nobody saw (uniform Gaussians around x = 2) next to a seen building (x <= 0.5): a
    # point on that road takes the building's class (the nearest informed voters, 1.5 m away)
    # but the uninformed Gaussians around it own most of the vote weight, so it is unsure.
    blob = box_cloud(np.array([-0.5, -0.5, -0.5]), np.array([0.5, 0.5, 0.5]), 0.2)
    building = gaussian_set(blob, BUILDING)
    road = blob + np.array([2.0, 0.0, 0.0], np.float32)
    state = concatenate_states(building, uninformed(gaussian_set(road, ROAD)))
    points = np.array([[2.0, 0.0, 0.0], [-0.2, 0.0, 0.0]])
    raw, confidence, _ = label_points(state, points, np.eye(4), DEFAULT)
    off = replace(DEFAULT, points=replace(DEFAULT.points, informed_share=False))
    raw_off, confidence_off, _ = label_points(state, points, np.eye(4), off)
    assert raw.tolist() == raw_off.tolist() == [BUILDING_RAW] * 2  # labels never change
    low = DEFAULT.points.low_band
    assert low <= confidence[0] < low + 0.2 * (1 - low) < confidence_off[0]
    assert confidence[1] == pytest.approx(confidence_off[1])  # seen point: share 1
    from splatlabel.extract.knn import StaticTreeCache

    cache = StaticTreeCache(DEFAULT.points)
    for _ in range(2):  # the usable set has its own cached tree: no rebuild on frame 2
        cached = label_points(state, points, np.eye(4), DEFAULT, cache=cache)
        np.testing.assert_allclose(cached[1], confidence, atol=1e-6)
    assert (cache.builds, cache.sibling("usable").builds) == (1, 1)


def test_normalised_certainty_is_one_for_one_hot_and_zero_for_uniform():
    probs = np.stack([np.eye(NUM_CLASSES)[3], np.full(NUM_CLASSES, 1 / NUM_CLASSES)])
    np.testing.assert_allclose(normalised_certainty(probs), [1.0, 0.0], atol=1e-6)


def test_open3d_backend_agrees_with_scipy():
    pytest.importorskip("open3d.core")
    rng = np.random.default_rng(1)
    classes = rng.integers(0, NUM_CLASSES, 2000)
    state = gaussian_set(rng.uniform(-5, 5, (2000, 3)), classes, purity=0.7)
    points = rng.uniform(-6, 6, (500, 3))
    scipy_out = label_points(state, points, np.eye(4), DEFAULT)
    config = replace(DEFAULT, points=PointLabelConfig(backend="open3d"))
    open3d_out = label_points(state, points, np.eye(4), config)
    assert np.array_equal(scipy_out[0], open3d_out[0])
    np.testing.assert_allclose(scipy_out[1], open3d_out[1], atol=1e-4)


def test_extract_frames_writes_files_the_evaluator_reads(tmp_path):
    state = two_blobs()
    points = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 7.0]], np.float32)
    config = replace(DEFAULT, points=replace(DEFAULT.points, keep_probs=True))
    jobs = [FrameJob(0, "000000", points, np.eye(4)), FrameJob(1, "000001", points[:2], np.eye(4))]
    chunk = type("OneChunk", (), {"normalised_time": staticmethod(lambda i: 0.5)})()
    summaries = extract_frames(chunk_states(chunk, lambda t: state), jobs, tmp_path, config,
                               occupancy=False)
    assert [s.num_points for s in summaries] == [3, 2]
    first = read_point_predictions(tmp_path, "000000", 3)
    assert first.raw.tolist() == [CAR_RAW, BUILDING_RAW, CAR_RAW]
    assert first.index.tolist() == [CAR, BUILDING, CAR]
    assert first.confidence[2] < config.points.low_band < first.confidence[0]
    table = pq.read_table(tmp_path / "parquet" / "points" / "000000.parquet")
    assert table.column("label").to_pylist() == first.raw.tolist()
    probs = np.asarray(table.column("probs").to_pylist())
    assert probs.shape == (3, NUM_CLASSES)
    assert "moving_share" not in table.column_names  # no completion: the motion guard is idle
    assert summaries[0].low_band_fraction == pytest.approx(1 / 3)


def test_write_points_keeps_the_moving_share_beside_the_votes(tmp_path):
    raw = np.array([10, 40], np.uint32)
    share = np.array([0.75, 0.0], np.float32)
    write_points(tmp_path, "000000", raw, np.array([0.9, 0.5], np.float32),
                 gaussian_probs=np.eye(2, NUM_CLASSES, dtype=np.float32), moving_share=share)
    table = pq.read_table(tmp_path / "parquet" / "points" / "000000.parquet")
    np.testing.assert_array_equal(np.asarray(table.column("moving_share")), share)
    assert np.asarray(table.column("gaussian_probs").to_pylist()).shape == (2, NUM_CLASSES)


def test_real_scans_labelled_from_oracle_gaussians_score_high(kitti_mini, tmp_path):
    # Gaussians placed on frames 0-2's labelled points (one per 0.15 m voxel, one-hot-ish GT
    # class): labelling frames 0 and 2 through extract_frames must score near-perfectly in the
    # evaluator, which checks poses, raw-id mapping and the file formats end to end.
    from splatlabel.classes import raw_to_index
    from splatlabel.data import open_sequence
    from splatlabel.eval.points import PointEvalConfig, evaluate_points, gather_points
    from splatlabel.extract import GeometryFilterConfig, accumulate_lidar, build_support, frame_jobs

    seq = open_sequence(kitti_mini)
    frames = [0, 1, 2]
    scans = [np.asarray(seq.scan(i)) for i in frames]
    world = accumulate_lidar(scans, [seq.pose(i) for i in frames])
    classes = np.concatenate([raw_to_index(seq.semantic(i)) for i in frames])
    labelled = classes >= 0
    _, first = np.unique(np.floor(world[labelled] / 0.15).astype(np.int64), axis=0,
                         return_index=True)
    state = gaussian_set(world[labelled][first], classes[labelled][first], scale=0.08)
    support = build_support(world, GeometryFilterConfig())
    chunk = type("OneChunk", (), {"normalised_time": staticmethod(lambda i: 0.5)})()
    jobs = frame_jobs(seq, [0, 2])
    summaries = extract_frames(chunk_states(chunk, lambda t: state), jobs, tmp_path, DEFAULT,
                               support=support, occupancy=False)
    assert all(s.num_points == len(j.points) for s, j in zip(summaries, jobs, strict=True))
    cfg = PointEvalConfig(with_domains=False)
    scores = evaluate_points(gather_points(seq, tmp_path, [0, 2], cfg), cfg)
    iou = scores["sets"]["semantickitti19"]["iou"]
    common = ("car", "road", "sidewalk", "building", "vegetation", "terrain")
    assert min(iou[c] for c in common) > 95.0


def test_a_trained_model_s_moving_gaussians_label_where_the_model_puts_them():
    # A GaussianModel (the trainer's output type): a static road and a car whose trajectory
    # kernel moves it 10 m along x over the chunk; a second car lives only until t = 0.3.
    torch = pytest.importorskip("torch")
    from splatlabel.model.params import PARAM_KEYS, GaussianModel, ModelConfig, param_shapes

    config = ModelConfig()
    road = box_cloud(np.array([-2, -1, -0.1]), np.array([12, 1, 0.1]), 0.2)
    car = box_cloud(np.array([-0.6, -0.4, 0.2]), np.array([0.6, 0.4, 1.2]), 0.2)
    means = np.vstack([road, car, car + np.array([0, 5, 0], np.float32)])
    groups = np.repeat([0, 1, 2], [len(road), len(car), len(car)])
    n = len(means)
    shapes = param_shapes(config)
    tensors = {k: torch.zeros((n, *shapes[k])) for k in PARAM_KEYS}
    tensors["means"] = torch.as_tensor(means)
    tensors["log_scales"] = torch.full((n, 3), float(np.log(0.1)))
    tensors["quats"][:, 0] = 1.0
    tensors["opacity_logit"] = torch.full((n,), 3.0)
    sem = np.where(groups == 0, ROAD, CAR)
    tensors["sem_logits"][torch.arange(n), torch.as_tensor(sem)] = 8.0
    moving = torch.as_tensor(groups > 0)
    tensors["mask_logit"] = torch.where(moving, 20.0, -20.0)
    tensors["tau"] = torch.where(moving, 0.0, 0.5)
    lifespan = torch.as_tensor(np.select([groups == 1, groups == 2], [10.0, 0.3], 1.0))
    tensors["log_lifespan"] = torch.log(lifespan.float())
    tensors["traj"][torch.as_tensor(groups == 1), 0, 0] = 10.0  # Δ(t) = 10 t along x
    model = GaussianModel.from_tensors(tensors, config)
    probes = np.array([[0.0, 0.0, 0.7], [10.0, 0.0, 0.7], [0.0, 5.0, 0.7]])
    start = label_points(model.state_at(0.0), probes, np.eye(4))[0]
    end = label_points(model.state_at(1.0), probes, np.eye(4))[0]
    assert start[:2].tolist() == [CAR_RAW, ROAD_RAW] and end[:2].tolist() == [ROAD_RAW, CAR_RAW]
    assert start[2] == CAR_RAW and end[2] == ROAD_RAW  # the short-lived car is gone at t = 1


def test_bad_scans_and_settings_are_refused_with_a_clear_error():
    from splatlabel.errors import ConfigError
    from splatlabel.extract import ExtractConfig, preset

    with pytest.raises(ValueError, match="points must be"):
        label_points(two_blobs(), np.zeros((4, 2)), np.eye(4))
    with pytest.raises(ValueError, match="pose must be"):
        label_points(two_blobs(), np.zeros((4, 3)), np.eye(3))
    with pytest.raises(ConfigError, match="low_band"):
        ExtractConfig(points=PointLabelConfig(low_band=1.5))
    with pytest.raises(ConfigError, match="backend"):
        ExtractConfig(points=PointLabelConfig(backend="faiss"))
    with pytest.raises(ConfigError, match="density_min_scale"):
        ExtractConfig(points=PointLabelConfig(density_min_scale=-0.1))
    with pytest.raises(ConfigError, match="no_geometry_filter"):
        preset("nope")
    assert preset("no_geometry_filter").geometry_filter is False


def test_the_static_tree_cache_gives_the_same_labels_and_is_rebuilt_when_needed():
    from splatlabel.extract.knn import StaticTreeCache

    rng = np.random.default_rng(5)
    points = np.vstack([rng.uniform([-2, -1, -0.1], [12, 1, 0.1], (300, 3)),
                        rng.uniform([-1, -0.5, 0.2], [11, 0.5, 1.2], (300, 3)),
                        rng.uniform([-5, -5, -3], [15, 5, 3], (50, 3))])  # some far points
    cache = StaticTreeCache(DEFAULT.points)
    for t in (0.0, 0.25, 0.5, 1.0):
        state = moving_car_state(t)
        plain = label_points(state, points, np.eye(4), DEFAULT)
        cached = label_points(state, points, np.eye(4), DEFAULT, cache=cache)
        assert np.array_equal(plain[0], cached[0])
        np.testing.assert_allclose(plain[1], cached[1], atol=1e-6)
    assert (cache.builds, cache.reuses) == (1, 3)  # the road never moves: one tree for all
    state = moving_car_state(1.0)
    state.existence[:5] = 0.0  # five road Gaussians die: the static set changed
    label_points(state, points, np.eye(4), DEFAULT, cache=cache)
    state.means[10] += np.float32(0.01)  # a "static" centre moved by 1 cm
    label_points(state, points, np.eye(4), DEFAULT, cache=cache)
    assert cache.builds == 3


def test_vote_and_shares_ignore_missing_neighbours():
    """A missing neighbour (weight 0) may carry any id, even one past the Gaussians (the KD-tree's
    "not found"): it adds nothing to the vote or to a share, and a point without weight gets the
    share's empty value."""
    from splatlabel.extract.points import neighbour_weights, vote, weight_share

    sem = np.array([[0.9, 0.1], [0.2, 0.8]], dtype=np.float32)
    dist = np.array([[0.5, np.inf], [np.inf, np.inf]])
    ids = np.array([[1, 2], [2, 2]])  # 2 is past the two Gaussians
    weights = neighbour_weights(dist, ids, 1e-3)
    np.testing.assert_allclose(vote(sem, ids, weights), [[0.2, 0.8], [0.0, 0.0]])
    member = np.array([[True, False], [True, True]])
    np.testing.assert_allclose(weight_share(member, weights, empty=1.0), [1.0, 1.0])
    np.testing.assert_allclose(weight_share(~member, weights, empty=0.0), [0.0, 0.0])
