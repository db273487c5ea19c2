"""Motion-aware LiDAR initialisation (splatlabel.train.motion) on a hand-made scene.

A static LiDAR 1.7 m above a ground plane, with a wall behind, scans 16 frames (0.1 s apart) while
a 4 x 2 x 1.5 m box drives past at 10 m/s along x: the detector must find the box's points (and
not the plane's or wall's), fit its velocity, and initialise Gaussians that follow the box. A
second scene holds what a voxel test of "empty at distant frames" misses: a car longer than it
moves in many frames, and a walker.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from splatlabel.classes import is_moving_raw
from splatlabel.data.kitti import open_sequence
from splatlabel.model import temporal
from splatlabel.model.params import ModelConfig
from splatlabel.train.config import InitConfig
from splatlabel.train.data import ChunkData
from splatlabel.train.init import init_model
from splatlabel.train.motion import (
    MotionInitConfig,
    find_moving,
    frame_clusters,
    link_tracks,
    path_offset,
    path_to_coeffs,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from motion import chunk_lidar  # noqa: E402  (benchmarks/motion.py)

FRAMES = 16
FRAME_DT_S = 0.1  # seconds between sweeps
SPEED = np.array([10.0, 0.0, 0.0])  # m/s of the box
BOX_SIZE = np.array([4.0, 2.0, 1.5])  # length, width, height (m)
SENSOR_HEIGHT = 1.7  # m above the ground plane z = 0
WALL_Y = 14.0  # m, static wall plane y = WALL_Y behind the box's lane
MAX_RANGE = 40.0  # m
CONFIG = MotionInitConfig(enabled=True)


@dataclass(frozen=True)
class Mover:
    """A box moving at constant velocity in front of the sensor."""

    start: np.ndarray  # [3] centre at frame 0 (m)
    velocity: np.ndarray  # [3] m/s
    size: np.ndarray  # [3] extent (m)

    def centre(self, f: int) -> np.ndarray:
        """Centre [3] at frame f (world = LiDAR frame, the sensor does not move)."""
        return self.start + self.velocity * FRAME_DT_S * f


CAR = Mover(np.array([-7.5, 6.0, BOX_SIZE[2] / 2]), SPEED, BOX_SIZE)
SLOW_CAR = Mover(np.array([-4.0, 7.0, 0.75]), np.array([4.0, 0.0, 0.0]), np.array([4.5, 1.8, 1.5]))
WALKER = Mover(np.array([2.0, -5.0, 0.85]), np.array([0.0, -1.0, 0.0]), np.array([0.5, 0.5, 1.7]))


def ray_directions() -> np.ndarray:
    """Unit directions [R, 3] of a 0.5° x 0.5° scan grid, elevation −30°..+10°."""
    az, el = np.meshgrid(np.radians(np.arange(0, 360, 0.5)), np.radians(np.arange(-30, 10, 0.5)))
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(
        -1, 3)


def box_hit(origin: np.ndarray, dirs: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Range [R] at which rays dirs [R, 3] from origin [3] enter the box [lo, hi] (inf = miss)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (lo - origin) / dirs, (hi - origin) / dirs
    near = np.nanmax(np.minimum(a, b), axis=1)
    far = np.nanmin(np.maximum(a, b), axis=1)
    return np.where((near <= far) & (near > 0), near, np.inf)


def sweep(f: int, movers: tuple[Mover, ...] = (CAR,)) -> np.ndarray:
    """Points [P, 3] in LiDAR coordinates (sensor at (0, 0, 1.7)) of frame f."""
    dirs = ray_directions()
    origin = np.array([0.0, 0.0, SENSOR_HEIGHT])
    with np.errstate(divide="ignore"):
        ground = np.where(dirs[:, 2] < 0, -SENSOR_HEIGHT / dirs[:, 2], np.inf)
        wall = np.where(dirs[:, 1] > 0, WALL_Y / dirs[:, 1], np.inf)
    rng = np.minimum(ground, wall)
    for mover in movers:
        half = mover.size / 2
        rng = np.minimum(rng, box_hit(origin, dirs, mover.centre(f) - half, mover.centre(f) + half))
    keep = rng < MAX_RANGE
    return (dirs[keep] * rng[keep, None]).astype(np.float32)


def make_scene(movers: tuple[Mover, ...]):
    """(world points [P, 3], frame [P], mover index int [P] (−1 = static), sweeps, poses [F, 4, 4],
    times [F]) of the sensor scanning the movers for FRAMES frames."""
    pose = np.eye(4)
    pose[2, 3] = SENSOR_HEIGHT
    poses = np.repeat(pose[None], FRAMES, axis=0)
    sweeps = [sweep(f, movers) for f in range(FRAMES)]
    points = np.concatenate([s + poses[0, :3, 3].astype(np.float32) for s in sweeps])
    frame = np.concatenate([np.full(len(s), f) for f, s in enumerate(sweeps)])
    owner = np.full(len(points), -1)
    for k, mover in enumerate(movers):
        centres = np.stack([mover.centre(f) for f in range(FRAMES)])[frame]
        owner[(np.abs(points - centres) <= mover.size / 2 + 1e-3).all(axis=1)] = k
    return points, frame, owner, sweeps, poses, np.linspace(0.0, 1.0, FRAMES)


@pytest.fixture(scope="module")
def scene():
    """(world points [P, 3], frame [P], in-box bool [P], sweeps, poses [F, 4, 4], times [F])."""
    points, frame, owner, sweeps, poses, times = make_scene((CAR,))
    return points, frame, owner == 0, sweeps, poses, times


def test_detector_finds_the_box_and_fits_its_velocity(scene):
    points, frame, in_box, sweeps, poses, times = scene
    tracks, members = find_moving(points, frame, sweeps, poses, times, CONFIG)
    assert len(tracks) == 1
    found = members[0]
    assert in_box[found].mean() > 0.99  # no plane or wall points
    clear = in_box & (points[:, 2] >= CONFIG.ground_clearance)
    assert np.isin(np.flatnonzero(clear), found).mean() > 0.9  # most of the box above the ground
    duration_s = FRAME_DT_S * (FRAMES - 1)
    velocity = tracks[0].path[0] / duration_s  # m/s (path is per unit normalised time)
    assert np.abs(velocity - SPEED).max() < 0.1  # 1 % (measured: 7 cm/s of 10 m/s)
    assert set(tracks[0].frames) == set(range(FRAMES))


def chunk(sweeps: list[np.ndarray], poses: np.ndarray, times: np.ndarray) -> ChunkData:
    """A ChunkData around the sweeps with one tiny black camera."""
    K = np.array([[4.0, 0, 4], [0, 4.0, 2], [0, 0, 1]])
    return ChunkData(times, np.arange(FRAMES), (0,), (8, 4), np.zeros((FRAMES, 1, 4, 8, 3),
                     np.float32), K[None], np.eye(4)[None], poses, sweeps)


def test_initialised_gaussians_follow_the_box(scene):
    _, _, _, sweeps, poses, times = scene
    model_config = ModelConfig(poly_degree=2, fourier_degree=1)
    config = InitConfig(voxel_size=0.3, max_gaussians=100_000, motion=CONFIG)
    model = init_model(chunk(sweeps, poses, times), config, model_config)
    mask = model.mask().detach()
    moving = mask > 0.5
    assert 30 < int(moving.sum()) < 0.2 * len(model)
    tau = model.params["tau"][moving]
    assert torch.allclose(tau, tau[0].expand_as(tau))  # one reference frame
    for f in (0, 5, 15):
        state = model.state_at(float(times[f]))
        offset = np.abs(state.means[moving.numpy()] - CAR.centre(f)) - BOX_SIZE / 2
        assert offset.max() < config.voxel_size  # every moving Gaussian on the box
        assert (state.existence[moving.numpy()] > 0.5).all()  # window covers the track
        static = state.means[~moving.numpy()]
        inside = (np.abs(static - CAR.centre(f)) <= BOX_SIZE / 2 - 0.3).all(axis=1)
        assert inside.sum() == 0  # no static Gaussian left inside the box's trail ...
    near_ground = np.abs(model.params["means"][~moving][:, 2].detach().numpy()) < 0.1
    assert near_ground.mean() > 0.5  # ... while the plane stays static


def test_path_to_coeffs_matches_the_decoupled_kernel():
    path = np.array([[3.0, -1.0, 0.5], [2.0, 0.0, -4.0]])  # c1, c2 per axis
    tau = 0.3
    coeffs = torch.from_numpy(path_to_coeffs(path, tau, 2, 1)).float()[None]  # [1, 4, 3]
    for t in (0.0, 0.55, 1.0):
        moved = temporal.position_at(torch.zeros(1, 3), coeffs, torch.ones(1), torch.tensor([tau]),
                                     t, 2, 1)
        assert np.allclose(moved[0].numpy(), path_offset(path, t - tau), atol=1e-5)
    with pytest.raises(ValueError):
        path_to_coeffs(path, tau, 1, 1)


def test_clusters_and_links_are_per_frame_and_speed_bounded():
    points = np.array([[0, 0, 1], [0.3, 0, 1], [0, 0, 1], [0.3, 0, 1], [9, 0, 1], [9.3, 0, 1.0]])
    frame = np.array([0, 0, 1, 1, 2, 2])
    config = MotionInitConfig(min_cluster_points=2, max_speed=4.0)
    labels = frame_clusters(points, frame, config)
    assert len(set(labels)) == 3 and labels[0] == labels[1] != labels[2]  # same place, two frames
    centroids = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [10.0, 0, 0]])
    track = link_tracks(centroids, np.array([0, 1, 2, 3]), config)
    assert track[0] == track[1] == track[2] != track[3]  # a jump of 8 m/frame starts a new track


def test_detector_finds_a_long_slow_car_and_a_walker():
    # The car moves 0.4 m a frame, under a tenth of its length; the walker 0.1 m: both overlap
    # their own earlier places for many frames, but later sweeps see through those places.
    movers = (SLOW_CAR, WALKER)
    points, frame, owner, sweeps, poses, times = make_scene(movers)
    tracks, members = find_moving(points, frame, sweeps, poses, times, CONFIG)
    assert len(tracks) == 2
    duration_s = FRAME_DT_S * (FRAMES - 1)
    for index, mover in enumerate(movers):
        k = int(np.argmin([np.abs(t.path[0] / duration_s - mover.velocity).max() for t in tracks]))
        # partial views bias the centroids: measured 0.15 m/s off (car) and 0.14 (walker)
        assert np.abs(tracks[k].path[0] / duration_s - mover.velocity).max() < 0.2
        found = members[k]
        assert (owner[found] == index).mean() > 0.99  # its own points only
        clear = (owner == index) & (points[:, 2] >= CONFIG.ground_clearance)
        assert np.isin(np.flatnonzero(clear), found).mean() > 0.75  # measured: 1.0 and 0.82


def test_real_sweeps_give_tracks_on_moving_points_only(kitti_mini):
    # On the real sample only one actor moves (a motorcyclist, raw label 255). The edges of a few
    # static objects are seen through as the car drives by; their clusters' centroids drift, but
    # aligned they stand still, and are dropped (before that check: 2 more tracks, 13 % precision).
    points, frame, raw, _, sweeps, poses, times = chunk_lidar(open_sequence(kitti_mini), 0, 10, 2)
    moving = is_moving_raw(raw)
    tracks, members = find_moving(points, frame, sweeps, poses, times, CONFIG)
    assert len(tracks) == 1
    assert moving[members[0]].mean() > 0.95  # measured: 0.99
    assert np.isin(np.flatnonzero(moving), members[0]).mean() > 0.5  # measured: 0.69
