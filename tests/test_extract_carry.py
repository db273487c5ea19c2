"""The chunk's LiDAR kept at a frame's time by the 4D model, and occupancy made from it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from splatlabel.classes import index_to_raw
from splatlabel.data.grid import SSC_GRID, VoxelGrid
from splatlabel.errors import ConfigError
from splatlabel.extract import (
    DEFAULT,
    GAUSSIAN_OCCUPANCY,
    CarriedLidar,
    ChunkPart,
    ExtractConfig,
    FreeSpaceConfig,
    StitchedStates,
    carried_lidar,
    free_space,
    lidar_at,
    occupancy_grid,
)
from splatlabel.extract.config import CarryConfig, OccupancyConfig
from splatlabel.extract.handmade import gaussian_set
from splatlabel.extract.stitch import concatenate_states

CAR, BUILDING = 0, 12
CAR_RAW, BUILDING_RAW = (int(index_to_raw(np.array([c]))[0]) for c in (CAR, BUILDING))
GRID = VoxelGrid(origin=(-2.0, -4.0, -1.0), voxel_size=0.2, dims=(80, 40, 10))
EYE = np.eye(4)


class TwoFrameChunk:
    """Frames 0 and 1 at normalised times 0 and 1."""

    start, stop = 0, 2

    def normalised_time(self, i: int) -> float:
        return float(i)


def wall_and_car(t: float, wall_existence: float = 1.0):
    """A static wall Gaussian at (0, 2, 0) and a car Gaussian driving from x = 0 to x = 10."""
    wall = gaussian_set(np.array([[0.0, 2.0, 0.0]]), BUILDING, t=t, existence=wall_existence)
    car = gaussian_set(np.array([[10.0 * t, 0.0, 0.0]]), CAR, t=t, motion=1.0)
    return concatenate_states(wall, car)


SCANS = [np.array([[0.0, 2.0, 0.05], [0.05, 0.0, 0.0]], np.float32),  # frame 0: wall, car
         np.array([[0.0, 2.0, -0.05], [10.05, 0.0, 0.0]], np.float32)]  # frame 1


def tagged(state_at=wall_and_car, config: ExtractConfig = DEFAULT):
    return carried_lidar(state_at, [0.0, 1.0], [0, 1], SCANS, [EYE, EYE], config)


def as_set(points: np.ndarray) -> set[tuple[float, ...]]:
    return {tuple(np.round(np.asarray(p, np.float64), 3).tolist()) for p in points}


def test_returns_are_owned_by_their_nearest_gaussian_at_their_time():
    lidar = tagged()
    assert lidar.owner.tolist() == [0, 1, 0, 1]  # wall, car, wall, car
    assert lidar.frame.tolist() == [0, 0, 1, 1]
    np.testing.assert_allclose(lidar.owner_means[3], [10.0, 0.0, 0.0])


def test_static_returns_of_every_sweep_stay_and_moved_ones_are_dropped():
    kept = lidar_at(tagged(), wall_and_car(1.0), 1, DEFAULT)
    # frame 1's own sweep, plus frame 0's wall return; frame 0's car return is a trail
    assert as_set(kept) == as_set(np.concatenate([SCANS[1], SCANS[0][:1]]))


def test_moved_returns_travel_with_their_gaussian_when_asked():
    config = replace(DEFAULT, carry=CarryConfig(carry_moving=True))
    kept = lidar_at(tagged(config=config), wall_and_car(1.0), 1, config)
    # frame 0's car return moves 10 m with the car, onto frame 1's own car return
    assert len(kept) == 4
    assert as_set(kept) == as_set(SCANS[1]) | {(0.0, 2.0, 0.05)}


def test_returns_of_gaussians_dead_at_the_frame_are_dropped():
    def state_at(t):
        return wall_and_car(t, wall_existence=1.0 if t < 0.5 else 0.0)

    kept = lidar_at(tagged(state_at), state_at(1.0), 1, DEFAULT)
    assert as_set(kept) == as_set(SCANS[1])  # the wall of frame 0 is gone at frame 1


def test_lidar_occupancy_fills_the_voxels_of_the_kept_returns_with_the_gaussians_class():
    state = wall_and_car(1.0)
    surface = lidar_at(tagged(), state, 1, DEFAULT)
    labels, _ = occupancy_grid(state, EYE, DEFAULT, GRID, surface_world=surface)
    expected = np.zeros(GRID.dims, dtype=bool)
    index = GRID.index_of(surface)
    expected[tuple(index.T)] = True
    assert np.array_equal(labels > 0, expected)
    assert labels[tuple(GRID.index_of(np.array([[0.0, 2.0, 0.05]]))[0])] == BUILDING_RAW
    assert labels[tuple(GRID.index_of(np.array([[10.05, 0.0, 0.0]]))[0])] == CAR_RAW
    assert labels[tuple(GRID.index_of(np.array([[0.05, 0.0, 0.0]]))[0])] == 0  # no trail


def test_gaussian_geometry_ignores_the_lidar_and_lidar_falls_back_without_it():
    state = wall_and_car(1.0)
    surface = np.array([[5.0, -3.0, 0.0]], np.float32)  # a return where no Gaussian is
    ellipsoids, _ = occupancy_grid(state, EYE, GAUSSIAN_OCCUPANCY, GRID, surface_world=surface)
    fallback, _ = occupancy_grid(state, EYE, DEFAULT, GRID)
    assert np.array_equal(ellipsoids, fallback)
    assert ellipsoids[tuple(GRID.index_of(surface)[0])] == 0
    from_lidar, _ = occupancy_grid(state, EYE, DEFAULT, GRID, surface_world=surface)
    assert np.count_nonzero(from_lidar) == 1


def test_stitched_states_give_the_union_of_their_parts_kept_returns():
    chunk = TwoFrameChunk()
    lidar = tagged()
    one = StitchedStates([ChunkPart(chunk, wall_and_car, None, lidar)], DEFAULT)
    both = StitchedStates([ChunkPart(chunk, wall_and_car, None, lidar),
                           ChunkPart(chunk, wall_and_car, None, lidar)], DEFAULT)
    assert as_set(both.surface(1)) == as_set(one.surface(1))
    assert len(both.surface(1)) == 2 * len(one.surface(1))
    assert StitchedStates([ChunkPart(chunk, wall_and_car)], DEFAULT).surface(1) is None


def test_a_frame_evaluates_each_chunk_model_once_for_labels_and_surface():
    calls = []

    def counted(t):
        calls.append(t)
        return wall_and_car(t)

    states = StitchedStates([ChunkPart(TwoFrameChunk(), counted, None, tagged())], DEFAULT)
    for index in (0, 1):
        states(index)
        states.surface(index)
    assert calls == [0.0, 1.0]


def static_road_lidar(points: np.ndarray) -> tuple[CarriedLidar, object]:
    """Returns [P, 3] of frame 0, each owned by its own static Gaussian (the road under a
    car that drove on keeps owning the car's returns), and that Gaussian state."""
    points = np.asarray(points, np.float32)
    state = gaussian_set(points.astype(np.float64), BUILDING)
    owner = np.arange(len(points), dtype=np.int64)
    return CarriedLidar(points, np.zeros(len(points), np.int32), owner, points.copy()), state


def test_carried_returns_the_frame_sees_through_are_dropped():
    # frame 1's sweep hits a wall 20 m ahead; frame 0 left returns along that ray: in front of
    # the wall (the sensor saw empty space there: a trail), within the margin of it, behind it
    wall = np.array([[20.0, 0.0, 0.0]], np.float32)
    lidar, state = static_road_lidar([[5.0, 0.0, 0.0], [19.85, 0.0, 0.0], [30.0, 0.0, 0.0],
                                      [0.0, 8.0, 0.0]])  # the last: a ray with no return
    free = free_space(wall, EYE, FreeSpaceConfig())
    assert free.passed(np.array([[5.0, 0.0, 0.0], [0.0, 0.0, 5.0]])).tolist() == [True, False]
    kept = lidar_at(lidar, state, 1, DEFAULT, free)
    assert as_set(kept) == {(19.85, 0.0, 0.0), (30.0, 0.0, 0.0), (0.0, 8.0, 0.0)}
    assert len(lidar_at(lidar, state, 1, DEFAULT)) == 4  # no carving without the free space


def test_the_frames_own_returns_are_never_carved():
    lidar, state = static_road_lidar([[5.0, 0.0, 0.0]])
    free = free_space(np.array([[20.0, 0.0, 0.0]], np.float32), EYE, FreeSpaceConfig())
    assert as_set(lidar_at(lidar, state, 0, DEFAULT, free)) == {(5.0, 0.0, 0.0)}


def test_a_ray_grazing_an_edge_counts_as_stopped_by_it():
    # a pole 10 m ahead, one azimuth bin (0.2 deg) beside the ray to a carried return at 12 m
    # whose own bin saw the wall behind: the 3x3 neighbourhood's nearest return stops it
    beside = 10.0 * np.array([np.cos(np.radians(0.25)), np.sin(np.radians(0.25)), 0.0])
    sweep = np.array([[20.0, 0.0, 0.0], beside], np.float32)
    lidar, state = static_road_lidar([[12.0, 0.0, 0.0]])
    grazed = lidar_at(lidar, state, 1, DEFAULT, free_space(sweep, EYE, FreeSpaceConfig()))
    narrow = free_space(sweep, EYE, FreeSpaceConfig(window=1))
    assert len(grazed) == 1 and len(lidar_at(lidar, state, 1, DEFAULT, narrow)) == 0


def test_returns_later_sweeps_saw_through_are_transient():
    # a car stands at 5 m in sweep 0 and has gone in sweeps 1 and 2, which see a wall at 20 m
    # through its place; the static road Gaussian under it owns its return
    state = gaussian_set(np.array([[5.0, 0.0, -0.3], [20.0, 0.0, 0.0]]), BUILDING)
    scans = [np.array([[5.0, 0.0, 0.0]], np.float32)] + 2 * [np.array([[20.0, 0.0, 0.0]],
                                                                       np.float32)]
    lidar = carried_lidar(lambda t: state, [0.0, 0.5, 1.0], [0, 1, 2], scans, [EYE] * 3, DEFAULT)
    assert lidar.seen_through.tolist() == [2, 0, 0]
    assert as_set(lidar_at(lidar, state, 0, DEFAULT)) == {(5.0, 0.0, 0.0), (20.0, 0.0, 0.0)}
    assert as_set(lidar_at(lidar, state, 1, DEFAULT)) == {(20.0, 0.0, 0.0)}  # no trail
    lenient = replace(DEFAULT, carry=CarryConfig(free_space=FreeSpaceConfig(transient_sweeps=3)))
    assert len(lidar_at(lidar, state, 1, lenient)) == 3
    off = replace(DEFAULT, carry=CarryConfig(carve_free_space=False))
    assert carried_lidar(lambda t: state, [0.0, 0.5, 1.0], [0, 1, 2], scans, [EYE] * 3,
                         off).seen_through is None


def test_the_azimuth_neighbourhood_wraps_around_behind_the_sensor():
    # a return at +179.95 deg whose own bin saw a wall at 20 m; a pole at 10 m at -179.95 deg,
    # one bin over across the +-180 deg seam, stops the ray as the 3x3 neighbourhood should
    def at(azimuth_deg: float, r: float) -> list[float]:
        a = np.radians(azimuth_deg)
        return [r * np.cos(a), r * np.sin(a), 0.0]

    lidar, state = static_road_lidar([at(179.95, 12.0)])
    sweep = np.array([at(179.95, 20.0), at(-179.95, 10.0)], np.float32)
    assert len(lidar_at(lidar, state, 1, DEFAULT, free_space(sweep, EYE, FreeSpaceConfig()))) == 1
    alone = free_space(sweep[:1], EYE, FreeSpaceConfig())
    assert len(lidar_at(lidar, state, 1, DEFAULT, alone)) == 0


def test_only_sweeps_within_the_window_count():
    state = gaussian_set(np.array([[5.0, 0.0, -0.3], [20.0, 0.0, 0.0]]), BUILDING)
    scans = [np.array([[5.0, 0.0, 0.0]], np.float32)] + 4 * [np.array([[20.0, 0.0, 0.0]],
                                                                       np.float32)]
    times, frames = [0.0, 0.25, 0.5, 0.75, 1.0], [0, 1, 2, 3, 4]
    narrow = replace(DEFAULT, carry=CarryConfig(free_space=FreeSpaceConfig(sweep_window=2)))
    for config, expected in ((DEFAULT, 4), (narrow, 2)):
        lidar = carried_lidar(lambda t: state, times, frames, scans, [EYE] * 5, config)
        assert lidar.seen_through[0] == expected  # the car's return, seen through by sweeps 1-4


def test_stitched_frames_carve_with_the_frames_own_rays(tmp_path):
    # frame 1 of a two-frame chunk: its sweep sees a wall at 20 m through the place where frame
    # 0's car stood, whose return the static road Gaussian owns; the written grid has no trail
    from splatlabel.extract import FrameJob, extract_frames, read_voxels

    road, both = static_road_lidar([[5.0, 0.0, 0.0], [20.0, 0.0, 0.0]])
    lidar = replace(road, frame=np.array([0, 1], np.int32))  # the wall return is frame 1's own
    states = StitchedStates([ChunkPart(TwoFrameChunk(), lambda t: both, None, lidar)], DEFAULT)
    sweep = np.array([[20.0, 0.0, 0.0]], np.float32)
    assert len(states.surface(1)) == 2  # without the frame's rays the trail return is kept
    assert as_set(states.surface(1, free_space(sweep, EYE, FreeSpaceConfig()))) == as_set(sweep)
    grid = VoxelGrid(origin=(-2.0, -4.0, -1.0), voxel_size=0.2, dims=(120, 40, 10))
    config = replace(DEFAULT, occupancy=replace(DEFAULT.occupancy, grid=grid))
    extract_frames(states, [FrameJob(1, "000001", sweep, EYE)], tmp_path, config, points=False)
    labels, _ = read_voxels(tmp_path, "000001", grid)
    assert labels[tuple(grid.index_of(np.array([[5.0, 0.0, 0.0]]))[0])] == 0
    assert labels[tuple(grid.index_of(sweep)[0])] == BUILDING_RAW


def test_counts_computed_once_per_chunk_give_the_same_lidar_and_are_checked():
    from splatlabel.extract import transient_counts

    state = gaussian_set(np.array([[5.0, 0.0, -0.3], [20.0, 0.0, 0.0]]), BUILDING)
    scans = [np.array([[5.0, 0.0, 0.0]], np.float32)] + 2 * [np.array([[20.0, 0.0, 0.0]],
                                                                       np.float32)]
    args = (lambda t: state, [0.0, 0.5, 1.0], [4, 5, 6], scans, [EYE] * 3, DEFAULT)
    counts = transient_counts([4, 5, 6], scans, [EYE] * 3, DEFAULT.carry)
    assert {f: c.tolist() for f, c in counts.items()} == {4: [2], 5: [0], 6: [0]}
    given = carried_lidar(*args, counts=counts)
    assert np.array_equal(given.seen_through, carried_lidar(*args).seen_through)
    with pytest.raises(ValueError, match="frame 5 have shape"):
        carried_lidar(*args, counts={**counts, 5: np.zeros(3, np.int16)})
    with pytest.raises(ValueError, match="no transient counts for frame 6"):
        carried_lidar(*args, counts={4: counts[4], 5: counts[5]})


def test_bad_carry_and_geometry_settings_are_refused():
    with pytest.raises(ConfigError, match="geometry"):
        ExtractConfig(occupancy=OccupancyConfig(geometry="voxels"))
    with pytest.raises(ConfigError, match="carry"):
        ExtractConfig(carry=CarryConfig(stride=0))
    for bad in (FreeSpaceConfig(window=0), FreeSpaceConfig(window=2),
                FreeSpaceConfig(margin=float("nan")), FreeSpaceConfig(sweep_window=0)):
        with pytest.raises(ConfigError, match="free_space"):
            ExtractConfig(carry=CarryConfig(free_space=bad))


def test_real_static_scene_keeps_every_sweep_and_covers_the_input_occupancy(kitti_mini):
    # Real frames 0-2 with static Gaussians on their points: every return of every sweep holds
    # at frame 0, so the LiDAR occupancy is the voxelised accumulated cloud in frame 0's grid.
    # It must hold SemanticKITTI's voxelised input scan of frame 0 (voxels/000000.bin), which
    # pins the world-to-grid transform on real poses.
    from splatlabel.classes import raw_to_index
    from splatlabel.data import open_sequence
    from splatlabel.extract import accumulate_lidar
    from splatlabel.extract.occupancy import surface_voxels

    seq = open_sequence(kitti_mini)
    frames = [0, 1, 2]
    scans = [np.asarray(seq.scan(i)) for i in frames]
    world = accumulate_lidar(scans, seq.poses[:3])
    classes = np.concatenate([raw_to_index(seq.semantic(i)) for i in frames])
    labelled = classes >= 0
    _, first = np.unique(np.floor(world[labelled] / 0.3).astype(np.int64), axis=0,
                         return_index=True)
    state = gaussian_set(world[labelled][first], classes[labelled][first], scale=0.15)
    uncarved = replace(DEFAULT, carry=CarryConfig(carve_free_space=False))
    lidar = carried_lidar(lambda t: state, [0.0, 0.5, 1.0], frames, scans, seq.poses[:3],
                          uncarved)
    kept = lidar_at(lidar, state, 0, uncarved)
    assert len(kept) == len(world)
    # the scene is static: the sweeps' rays see through almost none of each other's returns
    carved = carried_lidar(lambda t: state, [0.0, 0.5, 1.0], frames, scans, seq.poses[:3],
                           DEFAULT)
    free = free_space(scans[0], seq.pose(0), DEFAULT.carry.free_space)
    dropped = len(kept) - len(lidar_at(carved, state, 0, DEFAULT, free))
    assert 0 < dropped < 0.01 * (len(world) - len(scans[0]))
    labels, _ = occupancy_grid(state, seq.pose(0), DEFAULT, surface_world=kept,
                               points_lidar=seq.scan(0))
    assert labels.shape == SSC_GRID.dims
    assert np.array_equal(labels > 0, surface_voxels(world, seq.pose(0), SSC_GRID))
    scanned = seq.voxels(0).bin
    assert np.count_nonzero((labels > 0) & scanned) / np.count_nonzero(scanned) > 0.99
    assert np.count_nonzero(labels > 0) > 1.2 * np.count_nonzero(scanned)  # frames 1-2 add
