"""The views' posterior fused with the Gaussians' vote (splatlabel.extract.fusion)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from splatlabel.baselines.voting import VotingConfig, VoxelMap, voxel_posterior
from splatlabel.classes import NUM_CLASSES, index_to_raw
from splatlabel.errors import ConfigError
from splatlabel.extract import DEFAULT, ExtractConfig, ViewFusionConfig, ViewPosterior, label_scan
from splatlabel.extract.fusion import fuse, fuse_seen, view_distribution
from splatlabel.extract.handmade import box_cloud, gaussian_set
from splatlabel.extract.views import voxel_top_classes

CAR, ROAD, BUILDING = 0, 8, 12  # class indices
WITH_PROBS = replace(DEFAULT, points=replace(DEFAULT.points, keep_probs=True))


def soft(main: int, mass: float) -> np.ndarray:
    """float32 [K]: `mass` on class `main`, the rest spread evenly."""
    row = np.full(NUM_CLASSES, (1.0 - mass) / (NUM_CLASSES - 1), np.float32)
    row[main] = mass
    return row


def test_view_distribution_keeps_the_top_classes_and_spreads_the_rest():
    classes = np.array([[ROAD, CAR, BUILDING]])
    dist = view_distribution(classes, np.array([[0.6, 0.2, 0.1]], np.float32), NUM_CLASSES)
    assert dist.shape == (1, NUM_CLASSES)
    np.testing.assert_allclose(dist.sum(axis=1), 1.0, atol=1e-6)
    assert dist[0, ROAD] == pytest.approx(0.6) and dist[0, CAR] == pytest.approx(0.2)
    others = np.delete(dist[0], [ROAD, CAR, BUILDING])
    np.testing.assert_allclose(others, 0.1 / (NUM_CLASSES - 3), rtol=1e-5)


def test_fusion_is_the_weighted_product_of_the_two_distributions():
    gaussians = np.stack([soft(CAR, 0.5), soft(ROAD, 0.9)])
    classes = np.array([[BUILDING, CAR, ROAD], [ROAD, CAR, BUILDING]])
    probs = np.array([[0.8, 0.15, 0.01], [0.7, 0.2, 0.05]], np.float32)
    cfg = ViewFusionConfig(gaussian_weight=0.3)
    views = view_distribution(classes, probs, NUM_CLASSES)
    expected = gaussians ** 0.3 * views ** 0.7
    expected /= expected.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(fuse(gaussians, classes, probs, cfg), expected, rtol=1e-4)
    # the ends of the weight are one expert alone
    only_gaussians = fuse(gaussians, classes, probs, replace(cfg, gaussian_weight=1.0))
    only_views = fuse(gaussians, classes, probs, replace(cfg, gaussian_weight=0.0))
    assert only_gaussians.argmax(axis=1).tolist() == [CAR, ROAD]
    assert only_views.argmax(axis=1).tolist() == [BUILDING, ROAD]
    # two experts that agree are surer than either alone
    fused = fuse(gaussians, classes, probs, ViewFusionConfig(gaussian_weight=0.5))
    assert fused[1, ROAD] > probs[1, 0]


def test_rows_no_view_saw_keep_the_gaussians_vote_and_confidence():
    gaussians = np.stack([soft(CAR, 0.3), soft(ROAD, 0.6)])
    confidence = np.array([0.4, 0.3], np.float32)
    classes = np.array([[BUILDING, CAR, ROAD], [-1, -1, -1]])
    probs = np.array([[0.9, 0.05, 0.01], [0.0, 0.0, 0.0]], np.float32)
    out, conf = fuse_seen(gaussians, confidence, classes, probs, ViewFusionConfig())
    np.testing.assert_array_equal(out[1], gaussians[1])
    assert conf[1] == confidence[1]
    assert out[0].argmax() == BUILDING and conf[0] == pytest.approx(out[0].max())


def car_blob():
    cloud = box_cloud(np.array([-0.5, -0.5, -0.5]), np.array([0.5, 0.5, 0.5]), 0.2)
    state = gaussian_set(cloud, CAR)
    # the Gaussians lean to car only a little: the views may outvote them
    return replace(state, sem_probs=np.tile(soft(CAR, 0.3), (len(cloud), 1)))


def test_label_scan_fuses_where_a_view_saw_the_point_and_reports_both_distributions():
    state = car_blob()
    points = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    posterior = ViewPosterior(np.array([[BUILDING, CAR, ROAD], [-1, -1, -1]]),
                              np.array([[0.9, 0.05, 0.01], [0.0, 0.0, 0.0]], np.float32))
    fused = label_scan(state, points, np.eye(4), WITH_PROBS, view_posterior=posterior)
    assert fused.raw.tolist() == index_to_raw(np.array([BUILDING, CAR])).tolist()
    assert fused.confidence[0] == pytest.approx(fused.probs[0].max())
    assert fused.gaussian_probs[0].argmax() == CAR  # the Gaussians' own vote is kept apart
    plain = label_scan(state, points, np.eye(4), WITH_PROBS, view_labels=posterior.labels)
    np.testing.assert_allclose(fused.gaussian_probs, plain.probs, atol=1e-6)
    assert fused.confidence[1] == pytest.approx(plain.confidence[1])  # unseen: unchanged
    off = replace(WITH_PROBS, fusion=replace(DEFAULT.fusion, enabled=False))
    unfused = label_scan(state, points, np.eye(4), off, view_posterior=posterior)
    assert unfused.raw.tolist() == plain.raw.tolist()
    np.testing.assert_array_equal(unfused.confidence, plain.confidence)


def test_the_voxels_top_classes_start_with_the_posteriors_label_and_confidence():
    rng = np.random.default_rng(0)
    evidence = np.log(rng.dirichlet(np.ones(NUM_CLASSES), size=6)).astype(np.float32) * 3
    views = np.array([3, 1, 0, 2, 5, 1], np.int32)
    vmap = VoxelMap(np.arange(6), np.zeros((6, 3)), evidence, views, {}, np.zeros((0, 3)),
                    np.zeros(0, np.int64), views)
    cfg = VotingConfig()
    index, conf = voxel_posterior(vmap, cfg)
    classes, probs = voxel_top_classes(vmap, cfg, 3)
    np.testing.assert_array_equal(classes[:, 0], index)
    np.testing.assert_array_equal(probs[views > 0, 0], conf[views > 0])
    assert np.all(classes[views == 0] == -1) and np.all(probs[views == 0] == 0)
    assert np.all(np.diff(probs[views > 0], axis=1) <= 0)  # most probable first


@pytest.mark.parametrize("field, value", [("gaussian_weight", 1.5), ("top_k", 0),
                                          ("min_probability", 0.0)])
def test_invalid_fusion_settings_are_refused(field, value):
    with pytest.raises(ConfigError, match="fusion"):
        ExtractConfig(fusion=replace(ViewFusionConfig(), **{field: value}))
