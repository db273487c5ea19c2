"""Spatial evaluation domains of LiDAR points: ``all``, ``camera`` and ``unoccluded``.

* ``all``: every evaluated point (the full 360° scan).
* ``camera``: the point projects inside some camera image, in front of the camera, at some frame of
  the evaluated window (occluded or not). The world point (frame pose) is carried into each tested
  frame's camera with that frame's pose: ``T_cam_lidar · pose_j⁻¹ · pose_i · p``.
* ``unoccluded``: in such a view, the point's depth is at most the depth seen at its pixel plus
  :attr:`DomainConfig.occlusion_margin_m` (0.5 m).
* ``own_view``: unoccluded in a camera of the point's **own** frame: the points a single-frame
  2D model labels directly, so scores there compare a 3D labeller with its 2D input.

**Depth map of a view** (frame j, camera c): frame j's own LiDAR scan projected into camera c,
keeping the nearest return per pixel (a z-buffer), then densified by **filling the empty pixels
with a rectangular min filter** (grey-scale erosion of :attr:`DomainConfig.densify_kernel_deg`,
converted to pixels with the camera's focal length and rounded to odd sizes: 5 x 9 px on KITTI;
taller than wide because the gaps between LiDAR rings are vertical). Filling closes the holes
between rings and beams so a point behind a wall cannot be seen "through" a gap; pixels that hold
a return keep it, so ground seen at a grazing angle does not hide itself (a full min filter would
compare each ground point with the nearer ring above it, metres closer). A background point in a
hole next to a foreground edge counts as hidden in that view (conservative). Pixels with no
return within the kernel (sky, above the LiDAR's field of view) hold +inf: nothing hides a point
there.

**Candidate views** (what keeps a long window of dense scans fast): a point of frame
i is tested against its own frame's cameras and the cameras of every
:attr:`DomainConfig.candidate_stride`-th frame of the window within
:attr:`DomainConfig.max_offset_frames` of i. Points already found unoccluded skip later views, and
depth maps are built once per view and released once the window has moved past them (memory stays
bounded on long sequences). Sparser candidates can only shrink the two domains slightly
(a point seen only between two candidate frames is missed).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from splatlabel.data.calib import CameraModel

DOMAINS: tuple[str, ...] = ("all", "camera", "unoccluded", "own_view")
# Depth-map min filter, as angles: 5 x 9 px on KITTI's 718-px focal length, i.e. wider than the
# HDL-64's ~0.42 deg ring spacing vertically and its azimuth step horizontally.
DENSIFY_KERNEL_DEG: tuple[float, float] = (0.4, 0.72)


@dataclass(frozen=True)
class DomainConfig:
    """How the camera and unoccluded domains are computed."""

    occlusion_margin_m: float = 0.5  # unoccluded if depth <= seen depth + this (paper: 0.5 m)
    candidate_stride: int = 5  # test the views of every n-th frame of the window (+ own frame)
    max_offset_frames: int = 100  # ignore candidate frames further than this from the point's frame
    densify_kernel_deg: tuple[float, float] = DENSIFY_KERNEL_DEG  # hole-fill (width, height), deg
    min_depth_m: float = 0.1  # nearer than this to the camera counts as out of view


DEFAULT_DOMAINS = DomainConfig()


@dataclass(frozen=True)
class View:
    """One camera at one frame: how world points reach its pixels and what depth it sees."""

    frame: int  # frame position in the sequence
    camera: CameraModel  # the camera's intrinsics and image size
    world_to_cam: np.ndarray  # float64 [4, 4] world -> this camera at this frame
    depth: np.ndarray  # float32 [H, W] densified LiDAR depth, +inf where nothing is seen


def kernel_pixels(camera: CameraModel, kernel_deg: tuple[float, float]) -> tuple[int, int]:
    """Odd (width, height) in pixels of a (width, height) angle in degrees at the image centre."""
    focal = (camera.K[0, 0], camera.K[1, 1])
    sizes = [np.deg2rad(a) * f for a, f in zip(kernel_deg, focal, strict=True)]
    return tuple(2 * int(s // 2) + 1 for s in sizes)  # type: ignore[return-value]


def lidar_depth_map(points: np.ndarray, camera: CameraModel, kernel_deg: tuple[float, float],
                    min_depth: float) -> np.ndarray:
    """float32 [H, W] nearest LiDAR depth per pixel, min-filtered; +inf where empty.

    points: [N, >=3] the frame's scan in its LiDAR coordinates.
    """
    uv, depth = camera.project(points)
    inside = camera.in_image(uv, depth, min_depth)
    col, row = camera.pixel_of(uv[inside]).T
    flat = np.full(camera.height * camera.width, np.inf, dtype=np.float32)
    np.minimum.at(flat, row * camera.width + col, depth[inside].astype(np.float32))
    image = flat.reshape(camera.height, camera.width)
    width, height = kernel_pixels(camera, kernel_deg)
    kernel = np.ones((height, width), dtype=np.uint8)
    filled = cv2.erode(image, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=np.inf)
    return np.where(np.isfinite(image), image, filled)


def build_view(seq, frame: int, cam: int, cfg: DomainConfig) -> View:
    """The view of camera `cam` at `frame` of `seq` (a :class:`splatlabel.data.Sequence`)."""
    camera = seq.camera(cam)
    depth = lidar_depth_map(seq.scan(frame), camera, cfg.densify_kernel_deg, cfg.min_depth_m)
    world_to_cam = camera.T_cam_lidar @ np.linalg.inv(seq.pose(frame))
    return View(frame, camera, world_to_cam, depth)


def classify_in_views(points_world: np.ndarray, views: list[View],
                      cfg: DomainConfig) -> tuple[np.ndarray, np.ndarray]:
    """bool [N] in some camera image, bool [N] unoccluded in some view, for world points [N, 3]."""
    count = points_world.shape[0]
    in_camera = np.zeros(count, dtype=bool)
    unoccluded = np.zeros(count, dtype=bool)
    for view in views:
        todo = np.flatnonzero(~unoccluded)
        if todo.size == 0:
            break
        cam = points_world[todo] @ view.world_to_cam[:3, :3].T + view.world_to_cam[:3, 3]
        z = cam[:, 2]
        front = z > cfg.min_depth_m
        todo, cam, z = todo[front], cam[front], z[front]
        col = np.floor(view.camera.K[0, 0] * cam[:, 0] / z + view.camera.K[0, 2] + 0.5)
        row = np.floor(view.camera.K[1, 1] * cam[:, 1] / z + view.camera.K[1, 2] + 0.5)
        inside = (col >= 0) & (col < view.camera.width) & (row >= 0) & (row < view.camera.height)
        todo, z = todo[inside], z[inside]
        in_camera[todo] = True
        seen = view.depth[row[inside].astype(np.int64), col[inside].astype(np.int64)]
        unoccluded[todo[z <= seen + cfg.occlusion_margin_m]] = True
    return in_camera, unoccluded


def candidate_frames(frame: int, window: list[int], cfg: DomainConfig) -> list[int]:
    """Frames whose views test the points of `frame`: its own, then every stride-th one."""
    strided = [j for n, j in enumerate(window) if n % cfg.candidate_stride == 0
               and abs(j - frame) <= cfg.max_offset_frames and j != frame]
    return [frame, *sorted(strided, key=lambda j: abs(j - frame))]


def domain_masks(seq, frames: list[int],
                 cfg: DomainConfig = DEFAULT_DOMAINS) -> dict[str, list[np.ndarray]]:
    """Per domain, per frame of `frames` (the window), bool [N_i] membership of each scan point.

    seq: a :class:`splatlabel.data.Sequence` with poses and at least one camera (else only ``all``
    and empty camera domains are returned).
    """
    views: dict[tuple[int, int], View] = {}
    strided = set(frames[:: cfg.candidate_stride])
    masks: dict[str, list[np.ndarray]] = {name: [] for name in DOMAINS}
    for i in frames:
        scan = np.asarray(seq.scan(i))[:, :3].astype(np.float64)
        pose = seq.pose(i)
        world = scan @ pose[:3, :3].T + pose[:3, 3]
        frame_views = []
        for j in candidate_frames(i, frames, cfg):
            for cam in seq.cameras:
                if (j, cam) not in views:
                    views[(j, cam)] = build_view(seq, j, cam, cfg)
                frame_views.append(views[(j, cam)])
        in_camera, unoccluded = classify_in_views(world, frame_views, cfg)
        _, own_view = classify_in_views(world, frame_views[:len(seq.cameras)], cfg)
        # frames come in order: views behind the window or of a non-candidate frame are done
        for key in [k for k in views if k[0] < i - cfg.max_offset_frames
                    or (k[0] == i and i not in strided)]:
            del views[key]
        masks["all"].append(np.ones(scan.shape[0], dtype=bool))
        masks["camera"].append(in_camera)
        masks["unoccluded"].append(unoccluded)
        masks["own_view"].append(own_view)
    return masks
