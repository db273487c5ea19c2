"""Surface noise of the oracle (class confusions tied to the world surface a pixel shows), and the
unchanged behaviour of the presets without it."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from splatlabel.classes import SEMANTICKITTI19
from splatlabel.errors import ConfigError
from splatlabel.semantics import get_source
from splatlabel.semantics.noise import (
    KITTI_CALIBRATED,
    NOISE_PRESETS,
    OracleNoise,
    PixelGeometry,
    SurfaceNoise,
    corrupt_labels,
    surface_predictions,
)

IDX = {name: i for i, name in enumerate(SEMANTICKITTI19)}
H, W = 48, 96  # image of the unit tests
SPACING_M = 0.25  # world spacing of the pixels' surface points
# Checksums (sha256, first 16 hex digits) of the presets' logits on the input of preset_input(),
# rounded to LOGIT_DECIMALS: unchanged behaviour. Rounded, because vectorised float code (blur,
# resize, exp) differs in the last bits from one CPU's instruction set to another's.
REFERENCE_LOGITS = {"clean": "eac6709a48d0b738", "realistic": "541876072f4321c7",
                    "hard": "0cc4ceca46f96875"}
LOGIT_DECIMALS = 3
# Oracle digests (seed 0) from that code: caches and stores keyed by them stay valid.
REFERENCE_HASHES = {"clean": "fb0ad8116401efbc", "realistic": "6457b06c21eafc95",
                    "hard": "0638f124e18f8adb"}


def preset_input() -> np.ndarray:
    """int64 [48, 80] blocks of random classes (-1 = none), seeded."""
    rng = np.random.default_rng(5)
    return np.repeat(np.repeat(rng.integers(-1, 19, size=(6, 10)), 8, 0), 8, 1)


def digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()[:16]


@pytest.mark.parametrize("preset", sorted(REFERENCE_LOGITS))
def test_presets_without_surface_noise_are_unchanged(preset):
    logits = corrupt_labels(preset_input(), SEMANTICKITTI19, NOISE_PRESETS[preset],
                            np.random.default_rng(3))
    assert digest(np.round(logits, LOGIT_DECIMALS)) == REFERENCE_LOGITS[preset]
    assert get_source("oracle", noise=preset, seed=0).config_hash() == REFERENCE_HASHES[preset]


def plane_geometry(h: int = H, w: int = W, seed: int = 0, frame: int = 0,
                   spacing: float = SPACING_M) -> PixelGeometry:
    """Every pixel its own surface point on a plane (a static camera over a wall)."""
    rows, cols = np.mgrid[0:h, 0:w]
    world = np.column_stack([cols.ravel() * spacing, rows.ravel() * spacing,
                             np.zeros(h * w)]).astype(np.float64)
    return PixelGeometry(point=np.arange(h * w).reshape(h, w), world=world,
                         range_m=np.full(h * w, 10.0, np.float32), seed=seed, frame_key=frame)


def road_noise(rate: float, persistence: float, **more) -> SurfaceNoise:
    return SurfaceNoise(error_rate={"road": rate}, confusion={"road": {"sidewalk": 0.5,
                                                                      "terrain": 0.5}},
                        length_m=1.0, persistence=persistence, class_persistence=persistence,
                        **more)


def flips(cfg: SurfaceNoise, seed: int, frame: int, h: int = H, w: int = W) -> np.ndarray:
    labels = np.full((h, w), IDX["road"])
    pred = surface_predictions(labels, SEMANTICKITTI19, cfg, plane_geometry(h, w, seed, frame))
    return pred != labels


def test_surface_noise_is_deterministic():
    noise = OracleNoise(name="surface", surface=road_noise(0.3, 0.5))
    labels = np.full((H, W), IDX["road"])
    a = corrupt_labels(labels, SEMANTICKITTI19, noise, np.random.default_rng(1), plane_geometry())
    b = corrupt_labels(labels, SEMANTICKITTI19, noise, np.random.default_rng(1), plane_geometry())
    np.testing.assert_array_equal(a, b)
    other = corrupt_labels(labels, SEMANTICKITTI19, noise, np.random.default_rng(1),
                           plane_geometry(seed=1))
    assert not np.array_equal(a.argmax(0), other.argmax(0))


def test_error_rate_is_near_the_configured_one():
    for rate in (0.1, 0.4):
        shares = [flips(road_noise(rate, 1.0), seed, 0, 96, 96).mean() for seed in range(4)]
        assert abs(np.mean(shares) - rate) < 0.06, (rate, shares)


def test_high_persistence_keeps_a_surface_decision_across_frames():
    agreement = {}
    for rho in (0.1, 0.95):
        cfg = road_noise(0.3, rho)
        same = [(flips(cfg, seed, 0) == flips(cfg, seed, 1)).mean() for seed in range(3)]
        agreement[rho] = np.mean(same)
    assert agreement[0.95] > agreement[0.1] + 0.15
    assert agreement[0.95] > 0.85
    full = road_noise(0.3, 1.0)
    np.testing.assert_array_equal(flips(full, 0, 0), flips(full, 0, 7))


def test_distance_shift_raises_the_far_error():
    cfg = road_noise(0.2, 1.0, distance_m=(5.0, 40.0), distance_shift=(-1.0, 1.0))
    labels = np.full((96, 96), IDX["road"])
    rates = {}
    for r in (5.0, 40.0):
        geometry = replace(plane_geometry(96, 96), range_m=np.full(96 * 96, r, np.float32))
        rates[r] = (surface_predictions(labels, SEMANTICKITTI19, cfg, geometry) != labels).mean()
    assert rates[5.0] < 0.1 < 0.35 < rates[40.0]  # configured: 0.01 and 0.56


def test_never_predicted_classes_are_never_the_argmax():
    cfg = SurfaceNoise(never_predicted=("parking",), confusion={"parking": {"road": 1.0}})
    noise = replace(KITTI_CALIBRATED, surface=cfg)
    labels = np.full((H, W), IDX["parking"])
    labels[:, :20] = IDX["road"]
    logits = corrupt_labels(labels, SEMANTICKITTI19, noise, np.random.default_rng(0),
                            plane_geometry())
    assert (logits.argmax(0) == IDX["road"]).all()
    preset = corrupt_labels(labels, SEMANTICKITTI19, KITTI_CALIBRATED, np.random.default_rng(0),
                            plane_geometry())
    for name in KITTI_CALIBRATED.surface.never_predicted:
        assert not (preset.argmax(0) == IDX[name]).any()


def test_targets_follow_the_confusion_row():
    cfg = SurfaceNoise(error_rate={"road": 0.99}, length_m=1.0,
                       confusion={"road": {"sidewalk": 0.8, "terrain": 0.2}})
    labels = np.full((96, 96), IDX["road"])
    pred = surface_predictions(labels, SEMANTICKITTI19, cfg, plane_geometry(96, 96))
    assert set(np.unique(pred)) <= {IDX["road"], IDX["sidewalk"], IDX["terrain"]}
    wrong = pred[pred != IDX["road"]]
    assert 0.65 < (wrong == IDX["sidewalk"]).mean() < 0.95


def test_surface_noise_needs_geometry_and_sound_tables():
    with pytest.raises(ConfigError, match="world surface"):
        corrupt_labels(np.zeros((8, 8), np.int64), SEMANTICKITTI19, KITTI_CALIBRATED,
                       np.random.default_rng(0))
    bad = OracleNoise(name="bad", surface=SurfaceNoise(error_rate={"road": 0.2}))
    with pytest.raises(ConfigError, match="confusion row"):
        get_source("oracle", noise=bad)
    unknown = OracleNoise(name="unknown", surface=road_noise(0.2, 1.0, never_predicted=("sky",)))
    with pytest.raises(ConfigError, match="names classes"):
        get_source("oracle", noise=unknown)


@dataclass
class TinyCamera:
    K: np.ndarray
    T_cam_lidar: np.ndarray
    width: int = W
    height: int = H


@dataclass
class LidarSequence:
    """A static wall 10 m ahead, the car driving toward it: semantic images, LiDAR, poses."""

    frames: int = 3
    path: Path = Path("/fake/sequences/00")

    @property
    def frame_ids(self) -> list[str]:
        return [f"{i:06d}" for i in range(self.frames)]

    def semantic_image(self, i: int, cam: int) -> np.ndarray:
        img = np.full((H, W), 40, np.uint16)  # road
        img[:, W // 2:] = 44  # parking: never predicted by kitti-calibrated
        return img

    def camera(self, cam: int) -> TinyCamera:
        return TinyCamera(K=np.array([[50.0, 0, W / 2], [0, 50.0, H / 2], [0, 0, 1]]),
                          T_cam_lidar=np.eye(4))

    def scan(self, i: int) -> np.ndarray:
        v, u = np.mgrid[0:H:2, 0:W:2]
        depth = 10.0 - 0.5 * i
        return np.column_stack([(u.ravel() - W / 2) * depth / 50.0,
                                (v.ravel() - H / 2) * depth / 50.0, np.full(u.size, depth)])

    def pose(self, i: int) -> np.ndarray:
        pose = np.eye(4)
        pose[2, 3] = 0.5 * i
        return pose


def test_kitti_calibrated_runs_on_a_sequence_with_lidar():
    src = get_source("oracle", noise="kitti-calibrated", seed=0)
    seq = LidarSequence()
    probs = [src.predict_frame(seq, i, 2) for i in range(seq.frames)]
    assert probs[0].shape == (19, H, W)
    np.testing.assert_allclose(probs[0].sum(0), 1.0, atol=1e-5)
    pred = [p.argmax(0) for p in probs]
    assert not any((p == IDX["parking"]).any() for p in pred)
    np.testing.assert_array_equal(pred[0], src.predict_frame(seq, 0, 2).argmax(0))
    with pytest.raises(ConfigError, match="LiDAR"):
        src.predict_frame(type("NoLidar", (), {"frame_ids": ["0"], "path": "x",
                                                "semantic_image": seq.semantic_image})(), 0, 2)


def test_kitti_calibrated_on_the_real_sample(kitti_mini):
    from splatlabel.data import open_sequence
    from splatlabel.semantics.oracle import DensifyConfig, ground_truth_index, resize_index

    seq = open_sequence(kitti_mini)
    src = get_source("oracle", noise="kitti-calibrated", seed=0)
    size = (320, 97)
    accuracies = []
    for i in (0, 1):
        gt = resize_index(ground_truth_index(seq, i, 2, DensifyConfig()), size)
        pred = src.predict_frame(seq, i, 2, size=size).argmax(0)
        accuracies.append((pred[gt >= 0] == gt[gt >= 0]).mean())
        for name in KITTI_CALIBRATED.surface.never_predicted:
            assert not (pred == IDX[name]).any()
    assert 0.4 < min(accuracies) and max(accuracies) < 0.95
