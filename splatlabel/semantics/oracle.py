"""The oracle source: soft probabilities made from a sequence's ground truth, then corrupted by the
seeded noise model of :mod:`splatlabel.semantics.noise` so that benchmarks see errors resembling a
zero-shot 2D model's.

Ground truth per pixel comes from

* the synthetic generator's semantic images (``seq.semantic_image(i, cam)``: uint16 raw ids, 0 = sky
  or nothing), mapped to class indices with :func:`splatlabel.classes.raw_to_index`; or, when a
  sequence has none (real SemanticKITTI),
* the frame's labelled LiDAR points projected into the camera (``seq.camera(cam)``: K and
  T_cam_lidar), keeping the nearest point per pixel (z-buffer), then **densified by
  nearest-neighbour fill**: every pixel within ``DensifyConfig.max_fill_px`` native pixels of a
  projected labelled point takes that point's class; farther pixels (e.g. above the LiDAR's field
  of view) have no ground truth.
  Unlabelled LiDAR points (raw ids mapping to 0) are dropped before projection.

The class map is resized to the requested size with nearest-neighbour sampling, then corrupted.
Pixels with no ground truth get a uniform distribution before blur and noise.
Randomness is seeded by (seed, CRC32 of the frame id, camera): the same call gives the same result.

A noise model with surface noise (:class:`splatlabel.semantics.noise.SurfaceNoise`) also needs
where each pixel's surface lies (:func:`pixel_geometry`): the frame's LiDAR points (all of them,
labelled or not) are projected into the camera, the nearest per pixel kept, every other pixel takes
its nearest such pixel's point, and the points go to the world frame through the frame's pose. The
same on synthetic and real sequences; it needs only the KITTI layout (scans, poses, calibration).
Above the LiDAR's field of view the position is that of the highest point below it: a stable
stand-in, which is all the noise needs (the same surface keeps the same decision over frames).
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import cv2
import numpy as np
from scipy import ndimage

from splatlabel.classes import CLASS_SETS, SEMANTICKITTI19, raw_to_index
from splatlabel.errors import ConfigError, DataError
from splatlabel.semantics.base import (
    SemanticSource,
    check_classes,
    check_size,
    register_source,
    softmax_channels,
)
from splatlabel.semantics.noise import (
    MAX_CLASSES_UINT8,
    NOISE_PRESETS,
    OracleNoise,
    PixelGeometry,
    check_surface,
    corrupt_labels,
)


@dataclass(frozen=True)
class DensifyConfig:
    """How sparse projected LiDAR labels become a dense class map (real sequences only)."""

    max_fill_px: float = 12.0  # fill pixels at most this far (native px) from a projected point
    min_depth_m: float = 0.5  # drop points closer than this to the camera plane


@dataclass(frozen=True)
class OracleConfig:
    """Everything that defines the oracle's output."""

    noise: OracleNoise  # the noise model (a preset from NOISE_PRESETS or a custom one)
    seed: int = 0  # base seed; combined with frame id and camera
    densify: DensifyConfig = field(default_factory=DensifyConfig)  # LiDAR label densification


def frame_key(frame_id: str) -> int:
    """A frame's seed component: CRC32 of its id."""
    return zlib.crc32(str(frame_id).encode())


def frame_rng(seed: int, frame_id: str, cam: int) -> np.random.Generator:
    """The generator for one (seed, frame, camera); independent of call order."""
    return np.random.default_rng([int(seed), frame_key(frame_id), int(cam)])


def nearest_point_image(points: np.ndarray, keep: np.ndarray, camera: Any,
                        min_depth_m: float) -> np.ndarray:
    """int64 [H, W]: the index of the nearest kept point projected into each pixel, -1 = none.

    points: float [N, >=3] LiDAR coordinates; keep: bool [N]; camera: has K [3, 3],
    T_cam_lidar [4, 4], width, height.
    """
    width, height = int(camera.width), int(camera.height)
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    cam_xyz = xyz @ np.asarray(camera.T_cam_lidar)[:3, :3].T + np.asarray(camera.T_cam_lidar)[:3, 3]
    depth = cam_xyz[:, 2]
    front = np.flatnonzero((depth > min_depth_m) & keep)
    pix = cam_xyz[front] @ np.asarray(camera.K).T
    u = np.rint(pix[:, 0] / pix[:, 2]).astype(np.int64)
    v = np.rint(pix[:, 1] / pix[:, 2]).astype(np.int64)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    flat = v[inside] * width + u[inside]
    which, z = front[inside], depth[front][inside]
    # Nearest point per pixel: sort by (pixel, depth), keep the first of each pixel.
    order = np.lexsort((z, flat))
    first = np.unique(flat[order], return_index=True)[1]
    nearest = np.full(height * width, -1, dtype=np.int64)
    nearest[flat[order][first]] = which[order][first]
    return nearest.reshape(height, width)


def fill_nearest(image: np.ndarray, max_px: float = np.inf) -> np.ndarray:
    """image int64 [H, W] (-1 = empty) with each empty pixel within ``max_px`` of a filled one
    taking the nearest filled pixel's value."""
    empty = image < 0
    if empty.all() or not empty.any():
        return image
    dist, (iy, ix) = ndimage.distance_transform_edt(empty, return_indices=True)
    return np.where(dist <= max_px, image[iy, ix], -1)


def lidar_label_image(points: np.ndarray, index: np.ndarray, camera: Any,
                      densify: DensifyConfig) -> np.ndarray:
    """Dense class map int64 [H, W] (-1 = none) from labelled LiDAR points.

    points: float [N, >=3] LiDAR coordinates; index: int [N] class indices (-1 = unlabelled);
    camera: has K [3, 3], T_cam_lidar [4, 4], width, height.
    """
    index = np.asarray(index)
    nearest = nearest_point_image(points, index >= 0, camera, densify.min_depth_m)
    sparse = np.where(nearest >= 0, index[np.maximum(nearest, 0)], -1).astype(np.int64)
    return fill_nearest(sparse, densify.max_fill_px)


def pixel_geometry(seq: Any, i: int, cam: int, size: tuple[int, int], densify: DensifyConfig,
                   seed: int) -> PixelGeometry:
    """Each output pixel's surface (size = (w, h)): the frame's nearest LiDAR point projected
    there, or, where none is, the nearest such pixel's point (the surface noise only needs a
    stable position per surface, not an exact one), with its world position and range."""
    frame_id = _frame_id(seq, i)
    try:
        points = np.asarray(seq.scan(i), dtype=np.float64)[:, :3]
        pose, camera = np.asarray(seq.pose(i)), seq.camera(cam)
    except AttributeError as exc:
        raise ConfigError(f"{getattr(seq, 'path', seq)}: this oracle noise needs the sequence's "
                          f"LiDAR scans, poses and cameras ({exc})") from exc
    nearest = nearest_point_image(points, np.ones(len(points), bool), camera, densify.min_depth_m)
    nearest = fill_nearest(resize_nearest(nearest, size))
    if (nearest < 0).any():
        raise DataError(seq.path, f"frame {frame_id}: no LiDAR point in the view of camera {cam}"
                        ": the surface noise places pixels by them")
    used, pixel_point = np.unique(nearest, return_inverse=True)
    world = points[used] @ pose[:3, :3].T + pose[:3, 3]
    return PixelGeometry(point=pixel_point.reshape(nearest.shape), world=world,
                         range_m=np.linalg.norm(points[used], axis=1).astype(np.float32),
                         seed=int(seed), frame_key=frame_key(frame_id))


def resize_nearest(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """int64 [H, W] (values below 2^31) resized to size (w, h) by nearest-neighbour sampling, at
    the pixels resize_index samples."""
    if (image.shape[1], image.shape[0]) == size:
        return image
    small = cv2.resize(image.astype(np.int32), size, interpolation=cv2.INTER_NEAREST)
    return small.astype(np.int64)


def resize_index(index: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Class map int64 [H, W] (-1 = none) resized to size (w, h) by nearest-neighbour sampling."""
    if (index.shape[1], index.shape[0]) == size:
        return index
    shifted = (index + 1).astype(np.uint8)
    return cv2.resize(shifted, size, interpolation=cv2.INTER_NEAREST).astype(np.int64) - 1


def _frame_id(seq: Any, i: int) -> str:
    frame_ids = seq.frame_ids
    if not 0 <= i < len(frame_ids):
        raise ConfigError(f"frame position {i} out of range for {len(frame_ids)} frames")
    return frame_ids[i]


def ground_truth_index(seq: Any, i: int, cam: int, densify: DensifyConfig) -> np.ndarray:
    """Class indices (19 classes) int64 [H, W] at the camera's native size, -1 = none."""
    semantic_image = getattr(seq, "semantic_image", None)
    raw = semantic_image(i, cam) if semantic_image is not None else None
    if raw is not None:
        raw = np.asarray(raw)
        if raw.ndim != 2:
            raise DataError(f"{seq.path}/semantic_{cam}/{_frame_id(seq, i)}.png",
                            f"semantic image must be [H, W], got {list(raw.shape)}")
        return raw_to_index(raw)
    raw_points = seq.semantic(i)
    if raw_points is None:
        raise DataError(seq.path, f"frame {_frame_id(seq, i)} has neither semantic images nor "
                        "LiDAR labels: the oracle source needs ground truth")
    points = seq.scan(i)
    if len(raw_points) != len(points):
        raise DataError(seq.path, f"frame {_frame_id(seq, i)}: {len(raw_points)} labels for "
                        f"{len(points)} points")
    return lidar_label_image(points, raw_to_index(raw_points), seq.camera(cam), densify)


class OracleSource(SemanticSource):
    """Noisy ground truth; see the module docstring."""

    name = "oracle"

    def __init__(self, config: OracleConfig, classes: tuple[str, ...] = SEMANTICKITTI19):
        self.config = config
        self.classes = classes
        self._from19 = _class_map(classes)
        check_surface(config.noise.surface, classes, config.noise.name)

    def predict_frame(self, seq: Any, i: int, cam: int,
                      size: tuple[int, int] | None = None) -> np.ndarray:
        """float32 [K, h, w] noisy probabilities of frame position i, camera cam; size = (w, h)."""
        frame_id = _frame_id(seq, i)
        gt = ground_truth_index(seq, i, cam, self.config.densify)
        out_size = check_size(size, (gt.shape[1], gt.shape[0]))
        gt = self.map_classes(resize_index(gt, out_size))
        geometry = None
        if self.config.noise.surface.enabled:
            geometry = pixel_geometry(seq, i, cam, out_size, self.config.densify, self.config.seed)
        logits = corrupt_labels(gt, self.classes, self.config.noise,
                                frame_rng(self.config.seed, frame_id, cam), geometry)
        return softmax_channels(logits)

    def map_classes(self, index19: np.ndarray) -> np.ndarray:
        """Class map int64 [h, w] of the 19 classes mapped onto this source's classes."""
        out = np.full(index19.shape, -1, dtype=np.int64)
        valid = index19 >= 0
        out[valid] = self._from19[index19[valid]]
        return out

    def settings(self) -> dict[str, Any]:
        """The config as JSON; surface noise only when enabled, so that the digest of a preset
        without it (and every cache or store keyed by it) is what it was before surface noise."""
        settings = asdict(self.config)
        if not self.config.noise.surface.enabled:
            del settings["noise"]["surface"]
        return settings


def _class_map(classes: tuple[str, ...]) -> np.ndarray:
    """int64 [19]: index in ``classes`` of each SemanticKITTI class (a known class set only)."""
    if len(classes) > MAX_CLASSES_UINT8:
        raise ConfigError(f"the oracle supports at most {MAX_CLASSES_UINT8} classes")
    for class_set in CLASS_SETS.values():
        if class_set.classes == classes:
            return class_set.from19
    known = ", ".join(CLASS_SETS)
    raise ConfigError(f"the oracle can only produce a known class set ({known}), got {classes!r}")


def resolve_noise(noise: str | OracleNoise) -> OracleNoise:
    """A noise preset by name, or a custom OracleNoise as given."""
    if isinstance(noise, OracleNoise):
        return noise
    if noise not in NOISE_PRESETS:
        known = ", ".join(NOISE_PRESETS)
        raise ConfigError(f"unknown oracle noise preset {noise!r}; known: {known}")
    return NOISE_PRESETS[noise]


DEFAULT_NOISE = "realistic"  # noise preset when none is named (benchmarks' default)
DEFAULT_SEED = 0  # base seed of the noise when none is named


@register_source("oracle")
def make_oracle(noise: str | OracleNoise = DEFAULT_NOISE, seed: int = DEFAULT_SEED,
                classes: tuple[str, ...] | None = None,
                densify: DensifyConfig | None = None, **unused: Any) -> OracleSource:
    """``get_source("oracle", noise=NAME (a NOISE_PRESETS key) | OracleNoise, seed=0, ...)``."""
    if unused:
        raise ConfigError(f"unknown options for the oracle source: {', '.join(sorted(unused))}")
    config = OracleConfig(noise=resolve_noise(noise), seed=int(seed))
    if densify is not None:
        config = replace(config, densify=densify)
    return OracleSource(config, check_classes(classes, SEMANTICKITTI19))
