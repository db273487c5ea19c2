"""Semantic occupancy from hand-built Gaussians (splatlabel.extract.occupancy)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from splatlabel.classes import NUM_CLASSES, index_to_raw
from splatlabel.data.grid import SSC_GRID, VoxelGrid
from splatlabel.eval.predictions import read_voxel_prediction
from splatlabel.extract import DEFAULT, FrameJob, chunk_states, extract_frames, occupancy_grid
from splatlabel.extract.gaussians import quat_to_rotmat
from splatlabel.extract.handmade import box_cloud, gaussian_set, ground_scan
from splatlabel.extract.occupancy import LidarGaussians, occupied_voxels
from splatlabel.extract.stitch import concatenate_states
from splatlabel.extract.writers import read_voxels, write_voxels

CAR, ROAD, BUILDING = 0, 8, 12
CAR_RAW, ROAD_RAW, BUILDING_RAW = (int(index_to_raw(np.array([c]))[0])
                                   for c in (CAR, ROAD, BUILDING))
# 8 x 6.4 x 3.2 m in front of the sensor: small enough for 0.1 m voxels in a unit test.
SMALL_GRID = VoxelGrid(origin=(0.0, -3.2, -1.6), voxel_size=0.2, dims=(40, 32, 16))


def voxel_at(grid: VoxelGrid, xyz) -> tuple[int, int, int]:
    return tuple(int(v) for v in grid.index_of(np.array([xyz]))[0])


def test_a_blob_occupies_its_voxels_with_its_class_and_nothing_else():
    state = gaussian_set(np.array([[3.0, 0.0, 0.0]]), BUILDING, scale=0.5)
    labels, invalid = occupancy_grid(state, np.eye(4), DEFAULT, SMALL_GRID)
    assert labels.shape == SMALL_GRID.dims and labels.dtype == np.uint16
    assert labels[voxel_at(SMALL_GRID, [3.0, 0.0, 0.0])] == BUILDING_RAW
    assert labels[voxel_at(SMALL_GRID, [6.0, 0.0, 0.0])] == 0
    assert set(np.unique(labels).tolist()) == {0, BUILDING_RAW}
    assert not invalid.any()  # no scan given: nothing is declared unobserved


def test_occupied_voxels_match_a_brute_force_mahalanobis_test():
    rng = np.random.default_rng(3)
    state = gaussian_set(rng.uniform([1, -2, -1], [7, 2, 1], (20, 3)), ROAD, scale=0.3)
    quats = rng.normal(size=(20, 4)).astype(np.float32)
    state.quats = quats / np.linalg.norm(quats, axis=1, keepdims=True)
    state.scales = rng.uniform(0.1, 0.6, (20, 3)).astype(np.float32)
    pose = np.eye(4)
    pose[:3, 3] = [0.5, -0.3, 0.2]
    gaussians = LidarGaussians(state, pose, 0.25 * SMALL_GRID.voxel_size)
    fast = occupied_voxels(gaussians, SMALL_GRID, replace(DEFAULT.occupancy, max_pairs=500))
    centres = SMALL_GRID.centers().reshape(-1, 3)
    reference = np.zeros(len(centres), dtype=bool)
    rotations = quat_to_rotmat(state.quats)
    scales = np.maximum(state.scales, 0.25 * SMALL_GRID.voxel_size)
    for g in range(len(gaussians)):
        covariance = rotations[g] @ np.diag(scales[g] ** 2) @ rotations[g].T  # world = LiDAR axes
        delta = centres - (state.means[g] - pose[:3, 3])
        m_sq = np.einsum("pi,ij,pj->p", delta, np.linalg.inv(covariance), delta)
        reference |= m_sq <= 4.0
    assert fast.sum() > 100
    assert np.array_equal(fast.reshape(-1), reference)


def test_lidar_frame_uses_the_pose_and_the_gaussian_rotation():
    # A flat Gaussian (a wall along world x) seen from a LiDAR rotated by 90 degrees about z.
    angle = np.pi / 4
    quat = np.array([np.cos(angle), 0, 0, np.sin(angle)], np.float32)  # 90 degrees about z
    np.testing.assert_allclose(quat_to_rotmat(quat[None])[0] @ [1, 0, 0], [0, 1, 0], atol=1e-6)
    state = gaussian_set(np.array([[0.0, 4.0, 0.0]]), BUILDING)
    state.scales = np.array([[1.5, 0.1, 0.5]], np.float32)  # long along world x
    pose = np.eye(4)
    pose[:3, :3] = quat_to_rotmat(quat[None])[0]  # LiDAR x = world y
    labels, _ = occupancy_grid(state, pose, DEFAULT, SMALL_GRID)
    # In LiDAR coordinates the wall's centre is (4, 0, 0) and it extends along LiDAR y.
    assert labels[voxel_at(SMALL_GRID, [4.0, 2.0, 0.0])] == BUILDING_RAW
    assert labels[voxel_at(SMALL_GRID, [6.0, 0.0, 0.0])] == 0


def test_two_adjacent_classes_keep_their_sides():
    road = gaussian_set(box_cloud(np.array([1, -2, -1.0]), np.array([7, 2, -0.6]), 0.25), ROAD)
    car = gaussian_set(box_cloud(np.array([3, -1, -0.6]), np.array([5, 1, 0.6]), 0.25), CAR)
    labels, _ = occupancy_grid(concatenate_states(road, car), np.eye(4), DEFAULT, SMALL_GRID)
    assert labels[voxel_at(SMALL_GRID, [2.0, 0.0, -0.8])] == ROAD_RAW
    assert labels[voxel_at(SMALL_GRID, [4.0, 0.0, 0.0])] == CAR_RAW
    assert labels[voxel_at(SMALL_GRID, [4.0, 0.0, 1.4])] == 0


def moving_car(t: float):
    """A car blob moving from x = 2 m at t = 0 to x = 6 m at t = 1."""
    shape = box_cloud(np.array([-0.6, -0.6, -0.6]), np.array([0.6, 0.6, 0.6]), 0.3)
    return gaussian_set(shape + np.array([2.0 + 4.0 * t, 0, 0], np.float32), CAR, t=t, motion=1.0)


def test_moving_gaussian_leaves_no_trail():
    for t, here, elsewhere in ((0.0, 2.0, 6.0), (1.0, 6.0, 2.0)):
        labels, _ = occupancy_grid(moving_car(t), np.eye(4), DEFAULT, SMALL_GRID)
        assert labels[voxel_at(SMALL_GRID, [here, 0, 0])] == CAR_RAW
        assert labels[voxel_at(SMALL_GRID, [elsewhere, 0, 0])] == 0
        assert labels[voxel_at(SMALL_GRID, [4.0, 0, 0])] == 0  # nor between the two positions


def test_uninformed_gaussians_occupy_voxels_but_take_their_informed_neighbours_class():
    road = gaussian_set(box_cloud(np.array([4.0, -1.0, -1.9]), np.array([6.0, 1.0, -1.7]), 0.2),
                        ROAD)
    unseen = gaussian_set(box_cloud(np.array([6.0, -1.0, -1.9]), np.array([7.0, 1.0, -1.7]),
                                    0.2), BUILDING)
    unseen = replace(unseen, sem_probs=np.full_like(unseen.sem_probs, 1.0 / NUM_CLASSES))
    state = concatenate_states(road, unseen)
    labels, _ = occupancy_grid(state, np.eye(4), DEFAULT)
    cell = voxel_at(SSC_GRID, (6.5, 0.0, -1.8))
    assert labels[cell] == ROAD_RAW
    everyone = replace(DEFAULT, min_semantic_certainty=0.0)
    labels_all, _ = occupancy_grid(state, np.eye(4), everyone)
    assert labels_all[cell] == CAR_RAW  # the argmax of a uniform field is class index 0
    assert np.array_equal(labels > 0, labels_all > 0)  # the same voxels are occupied


def test_dead_and_faint_gaussians_occupy_nothing():
    dead = gaussian_set(np.array([[3.0, 0.0, 0.0]]), CAR, scale=0.5, existence=0.2)
    faint = gaussian_set(np.array([[5.0, 0.0, 0.0]]), CAR, scale=0.5, opacity=0.01)
    labels, _ = occupancy_grid(concatenate_states(dead, faint), np.eye(4), DEFAULT, SMALL_GRID)
    assert not labels.any()


@pytest.mark.parametrize("voxel_size", [0.1, 0.4])
def test_occupied_volume_is_stable_across_voxel_sizes(voxel_size):
    rng = np.random.default_rng(0)
    state = gaussian_set(rng.uniform([1.5, -1.5, -0.5], [6.5, 1.5, 0.5], (6, 3)),
                         rng.integers(0, 19, 6), scale=rng.uniform(0.3, 0.5, 6))
    def volume(grid: VoxelGrid) -> float:
        labels, _ = occupancy_grid(state, np.eye(4), DEFAULT, grid)
        return np.count_nonzero(labels) * grid.voxel_size ** 3
    reference = volume(SMALL_GRID)
    assert reference > 5.0
    assert volume(SMALL_GRID.with_voxel_size(voxel_size)) == pytest.approx(reference, rel=0.10)


def test_voxels_behind_the_scanned_surface_are_invalid():
    wall = box_cloud(np.array([5.0, -3.0, -1.5]), np.array([5.05, 3.0, 1.5]), 0.05)  # at x = 5 m
    state = gaussian_set(np.array([[5.0, 0.0, 0.0]]), BUILDING, scale=0.3)
    _, invalid = occupancy_grid(state, np.eye(4), DEFAULT, SMALL_GRID, points_lidar=wall)
    assert not invalid[voxel_at(SMALL_GRID, [2.0, 0.0, 0.0])]  # the rays crossed it
    assert not invalid[voxel_at(SMALL_GRID, [5.0, 0.0, 0.0])]  # holds the returns
    assert invalid[voxel_at(SMALL_GRID, [7.0, 0.0, 0.0])]  # hidden behind the wall
    assert invalid[voxel_at(SMALL_GRID, [2.0, 0.0, 1.5])].item() is True  # above all rays


def test_scans_from_other_poses_also_mark_voxels_observed():
    wall = box_cloud(np.array([5.0, -3.0, -1.5]), np.array([5.05, 3.0, 1.5]), 0.05)
    state = gaussian_set(np.array([[5.0, 0.0, 0.0]]), BUILDING, scale=0.3)
    behind = np.eye(4)
    behind[:3, 3] = [10.0, 0.0, 0.0]  # a second sensor beyond the wall, looking back at it
    extra = [(wall - np.array([10.0, 0.0, 0.0], np.float32), behind)]
    _, alone = occupancy_grid(state, np.eye(4), DEFAULT, SMALL_GRID, points_lidar=wall)
    _, both = occupancy_grid(state, np.eye(4), DEFAULT, SMALL_GRID, points_lidar=wall,
                             extra_scans=extra)
    hidden = voxel_at(SMALL_GRID, [7.0, 0.0, 0.0])
    assert alone[hidden] and not both[hidden]
    assert not both[voxel_at(SMALL_GRID, [2.0, 0.0, 0.0])]
    assert np.all(both <= alone)  # more rays never un-observe a voxel


def test_ssc_grid_files_are_read_back_by_the_evaluator(tmp_path):
    state = gaussian_set(box_cloud(np.array([10, -2, -1.8]), np.array([14, 2, -1.4]), 0.2), ROAD)
    scan = ground_scan(height=-1.7)
    chunk = type("OneChunk", (), {"normalised_time": staticmethod(lambda i: 0.5)})()
    summaries = extract_frames(chunk_states(chunk, lambda t: state),
                               [FrameJob(0, "000007", scan, np.eye(4))], tmp_path, DEFAULT)
    flat = read_voxel_prediction(tmp_path, "000007")
    labels, invalid = read_voxels(tmp_path, "000007", SSC_GRID)
    assert np.array_equal(flat.reshape(SSC_GRID.dims), labels)
    assert summaries[0].occupied_voxels == np.count_nonzero(labels) > 0
    assert labels[voxel_at(SSC_GRID, [12.0, 0.0, -1.6])] == ROAD_RAW
    assert invalid.dtype == bool
    assert not invalid[voxel_at(SSC_GRID, [12.0, 0.0, -1.0])]  # crossed by a beam to 20 m
    assert invalid[voxel_at(SSC_GRID, [12.0, 0.0, -1.9])]  # under the ground
    assert invalid[voxel_at(SSC_GRID, [12.0, 0.0, 1.0])]  # above the highest beam
    assert (tmp_path / "parquet" / "voxels" / "000007.parquet").is_file()
    # The SSC evaluator scores the written grid against a ground truth equal to it: 100 % IoU.
    from splatlabel.data.voxels import VoxelFrame
    from splatlabel.eval.occupancy import evaluate_occupancy

    class StandInSequence:
        path, frame_ids = tmp_path / "gt", ["000007"]

        def voxels(self, i):
            return VoxelFrame(bin=labels > 0, invalid=np.zeros(SSC_GRID.dims, bool),
                              occluded=None, label=labels)

    write_voxels(tmp_path / "gt", "000007", labels, np.zeros(SSC_GRID.dims, bool), parquet=False)
    scores = evaluate_occupancy(StandInSequence(), tmp_path, [0])["accumulated"]
    assert scores["iou"] == pytest.approx(100.0) and scores["precision"] == pytest.approx(100.0)


def test_other_grids_go_to_their_own_directory(tmp_path):
    grid = SMALL_GRID.with_voxel_size(0.4)
    labels = np.zeros(grid.dims, np.uint16)
    labels[1, 2, 3] = ROAD_RAW
    invalid = np.zeros(grid.dims, bool)
    invalid[0, 0, :] = True
    write_voxels(tmp_path, "000001", labels, invalid, grid)
    back_labels, back_invalid = read_voxels(tmp_path, "000001", grid)
    assert np.array_equal(back_labels, labels) and np.array_equal(back_invalid, invalid)
    assert (tmp_path / "voxels_40cm" / "grid.json").is_file()
    assert not (tmp_path / "voxels").exists()


def test_frame_jobs_gather_neighbouring_scans_within_the_chunk():
    from splatlabel.extract import frame_jobs

    class StandInSequence:
        frame_ids = [f"{i:06d}" for i in range(6)]

        def __len__(self):
            return 6

        def scan(self, i):
            return np.full((3, 4), i, np.float32)

        def pose(self, i):
            return np.eye(4)

    jobs = frame_jobs(StandInSequence(), [0, 3, 5], observe_neighbours=1, frames=range(0, 5))
    assert [j.frame_id for j in jobs] == ["000000", "000003", "000005"]
    assert [[int(s[0][0, 0]) for s in j.extra_scans] for j in jobs] == [[1], [2, 4], [4]]
    assert frame_jobs(StandInSequence(), [2])[0].extra_scans == ()


def test_real_scan_occupancy_lands_on_the_ground_truth_voxels(kitti_mini):
    # Oracle Gaussians on frames 0-2's labelled points, seen from frame 0's LiDAR: the occupied
    # voxels must cover the SemanticKITTI occupancy (.bin) of that frame, which pins the grid
    # convention and the world-to-LiDAR transform on real data.
    from splatlabel.classes import raw_to_index
    from splatlabel.data import open_sequence
    from splatlabel.extract import accumulate_lidar

    seq = open_sequence(kitti_mini)
    frames = [0, 1, 2]
    world = accumulate_lidar([np.asarray(seq.scan(i)) for i in frames], seq.poses[:3])
    classes = np.concatenate([raw_to_index(seq.semantic(i)) for i in frames])
    labelled = classes >= 0
    _, first = np.unique(np.floor(world[labelled] / 0.15).astype(np.int64), axis=0,
                         return_index=True)
    state = gaussian_set(world[labelled][first], classes[labelled][first], scale=0.08)
    labels, invalid = occupancy_grid(state, seq.pose(0), DEFAULT, points_lidar=seq.scan(0))
    truth = seq.voxels(0)
    valid = ~truth.invalid
    occupied = labels > 0
    hits = np.count_nonzero(occupied & truth.bin & valid)
    assert hits / np.count_nonzero(truth.bin & valid) > 0.9  # recall of the GT occupancy
    assert hits / np.count_nonzero(occupied & valid) > 0.3  # GT is thinner than 2-sigma blobs
    scan_voxels = SSC_GRID.index_of(seq.scan(0)[:, :3])
    scan_voxels = scan_voxels[SSC_GRID.contains_index(scan_voxels)]
    assert not invalid[tuple(scan_voxels.T)].any()  # voxels holding a return are observed
