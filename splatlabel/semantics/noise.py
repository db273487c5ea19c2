"""A seeded noise model that turns a ground-truth class map into the soft output of an imperfect,
zero-shot 2D segmenter.

Given the ground-truth class index map ``[h, w]`` (-1 = no ground truth, e.g. sky) at the output
resolution, :func:`corrupt_labels` applies, in this order:

1. **Shifted boundaries** — the map is warped by a smooth random displacement field (random
   vectors on a coarse grid, bicubically upsampled, nearest-neighbour resampling of the labels), so
   region outlines wobble by up to a few pixels the way a model's masks do.
2. **Missed small / far objects** — connected regions smaller than a fraction of the image (in image
   space a far object is a small one) vanish with some probability: their pixels take the label of
   the nearest pixel outside them (which may be "no ground truth").
3. **Class confusion**, one of two kinds:

   a. *per-frame flicker* (:class:`ConfusionNoise`) — every connected region independently, per
      frame, may be relabelled *as a whole* to one of its class's documented confusion partners
      (:data:`CONFUSION_PARTNERS`: terrain<->vegetation, car<->truck/other-vehicle,
      sidewalk<->road/parking, ...), and with a smaller probability to any class. Because the draw
      is per frame, a region flickers between classes from one frame to the next.
   b. *errors tied to the surface* (:class:`SurfaceNoise`, when it is enabled) — a real model's
      mistakes are a function of what the surface looks like, so they persist from frame to frame.
      Each pixel carries the world position of the surface it shows (:class:`PixelGeometry`: the
      nearest projected LiDAR point, through the frame's pose). For each true class c, a stationary
      Gaussian random field over world space (random Fourier features, unit variance, correlation
      length ``length_m``) decides: the pixel is relabelled where the field is below
      ``probit(error_rate[c]) + shift(range)`` (a probit model of the class's error rate with a
      distance shift), and the predicted class is the one whose share of the class's row of the
      ``confusion`` table holds a second field's quantile. Each field is
      ``sqrt(rho) * F_seed + sqrt(1 - rho) * F_frame``: ``F_seed`` is drawn once per seed and class,
      ``F_frame`` once per frame (shared by the cameras), so ``rho`` (``persistence``,
      ``class_persistence``) is the correlation of a surface's decision between two frames while the
      error rate stays the same. Classes in ``never_predicted`` (no output of the modelled model)
      are always relabelled and are never the argmax.
4. **Soft confusion** — inside a region, the true class and its partners get a logit ``gap`` below
   the predicted class, so the distribution carries realistic second choices.
5. **Miscalibrated confidence** — the predicted class's logit is drawn per region from a range
   (with surface noise: one range for right pieces, another for relabelled ones; without it,
   *independently of whether the region was flipped*: wrong regions are often as confident as right
   ones). Smooth spatial logit noise is then added to every class.
6. **Blurred boundaries** — every class's logit map is Gaussian-blurred, so transitions are soft and
   wide (and confident regions bleed over into the no-ground-truth area).

Pixels with no ground truth start with all logits equal (``unlabelled_logit``), i.e. a uniform
distribution; only blur and noise make them non-uniform. Everything is drawn from the ``rng`` the
caller passes and, for surface noise, from generators seeded by (seed, class, frame) in
:class:`PixelGeometry`, so the result is a pure function of (ground truth, geometry, config, seeds).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage, special

from splatlabel.errors import ConfigError

# Which classes a zero-shot model mixes up (symmetric; names of the SemanticKITTI classes).
CONFUSION_PAIRS: tuple[tuple[str, str], ...] = (
    ("terrain", "vegetation"),
    ("car", "truck"), ("car", "other-vehicle"), ("truck", "other-vehicle"),
    ("sidewalk", "road"), ("sidewalk", "parking"), ("road", "parking"),
    ("bicyclist", "bicycle"), ("motorcyclist", "motorcycle"), ("person", "bicyclist"),
    ("pole", "trunk"), ("fence", "building"), ("other-ground", "terrain"),
)
# cv2 resampling stores labels as uint8 (index + 1): at most this many classes.
MAX_CLASSES_UINT8 = 254


def confusion_partners(
        pairs: tuple[tuple[str, str], ...] = CONFUSION_PAIRS) -> dict[str, tuple[str, ...]]:
    """Class name -> the classes it is confused with (both directions of every pair)."""
    partners: dict[str, list[str]] = {}
    for a, b in pairs:
        partners.setdefault(a, []).append(b)
        partners.setdefault(b, []).append(a)
    return {k: tuple(v) for k, v in partners.items()}


CONFUSION_PARTNERS: dict[str, tuple[str, ...]] = confusion_partners()


@dataclass(frozen=True)
class BoundaryNoise:
    """Shifted and blurred region boundaries."""

    shift_frac: float = 0.0  # std of the displacement field, as a fraction of the image width
    shift_cells: int = 8  # the displacement field is random on a grid this many cells across
    blur_frac: float = 0.0  # Gaussian blur sigma of the logits, as a fraction of the image width


@dataclass(frozen=True)
class MissNoise:
    """Small (or far) objects that the model does not see."""

    small_area_frac: float = 0.0  # regions below this fraction of the image area count as small
    miss_prob: float = 0.0  # chance that a small region is missed in a frame


@dataclass(frozen=True)
class ConfusionNoise:
    """Whole regions labelled as a similar class, drawn again every frame (flicker)."""

    pairs: tuple[tuple[str, str], ...] = CONFUSION_PAIRS  # which classes get mixed up
    flip_prob: float = 0.0  # chance per frame that a region takes one of its partners' labels
    random_flip_prob: float = 0.0  # chance per frame that a region takes any random class
    partner_gap: float = float("inf")  # partners' logit sits this far below the predicted class


@dataclass(frozen=True)
class CalibrationNoise:
    """How confident the model is, independently of being right."""

    top_logit_range: tuple[float, float] = (12.0, 12.0)  # per-region logit of the predicted class
    pixel_noise_std: float = 0.0  # std of the smooth logit noise added to every class
    noise_cells: int = 12  # that noise is random on a grid this many cells across
    unlabelled_logit: float = 0.0  # logit of every class where there is no ground truth


@dataclass(frozen=True)
class SurfaceNoise:
    """Class confusions tied to the world surface a pixel shows (step 3b; module docstring)."""

    error_rate: Mapping[str, float] = field(default_factory=dict)  # class -> share of its pixels
    # relabelled at zero distance shift; a class not named here is never relabelled (none: off)
    confusion: Mapping[str, Mapping[str, float]] = field(default_factory=dict)  # class ->
    # {predicted class: share of its errors}; every class of error_rate needs a row
    never_predicted: tuple[str, ...] = ()  # classes the modelled model cannot output: always
    # relabelled (they need a confusion row), never a target, never the argmax
    distance_m: tuple[float, ...] = ()  # ranges (m, increasing) at which distance_shift is given
    distance_shift: tuple[float, ...] = ()  # probit shift of the error rate at those ranges
    # (linear between, constant beyond; empty = no distance effect)
    length_m: float = 4.0  # correlation length of the world-space random fields (m)
    persistence: float = 1.0  # correlation of a surface's relabel decision between two frames
    class_persistence: float = 1.0  # the same for the choice of the predicted class
    features: int = 64  # random Fourier features per field (more: closer to a Gaussian field)
    partner_share: float = 0.2  # targets with at least this share of a class's errors are its
    # soft second choices (step 4)
    wrong_top_logit_range: tuple[float, float] = (12.0, 12.0)  # predicted logit of relabelled
    # pieces (right pieces: CalibrationNoise.top_logit_range)

    @property
    def enabled(self) -> bool:
        return bool(self.error_rate) or bool(self.never_predicted)


@dataclass(frozen=True)
class OracleNoise:
    """The whole noise model; see the module docstring for the order of the steps."""

    name: str  # preset name, for logs
    boundary: BoundaryNoise = field(default_factory=BoundaryNoise)  # step 1 and 6
    miss: MissNoise = field(default_factory=MissNoise)  # step 2
    confusion: ConfusionNoise = field(default_factory=ConfusionNoise)  # steps 3a and 4
    calibration: CalibrationNoise = field(default_factory=CalibrationNoise)  # step 5
    surface: SurfaceNoise = field(default_factory=SurfaceNoise)  # step 3b (replaces 3a when on)


@dataclass(frozen=True)
class PixelGeometry:
    """Where the surface each pixel shows lies: what ties a surface's noise across frames."""

    point: np.ndarray  # int64 [h, w] the surface point each pixel shows (index into world)
    world: np.ndarray  # float64 [P, 3] world position of each surface point
    range_m: np.ndarray  # float32 [P] its distance from the sensor (m)
    seed: int  # the oracle's base seed (the fields drawn once per seed)
    frame_key: int  # identifies the frame (the fields drawn per frame; shared by its cameras)


# Ground truth, nearly one-hot (softmax of a logit of 12 against 18 zeros gives 0.9999).
CLEAN = OracleNoise(name="clean")
# Roughly a good zero-shot model on driving scenes.
REALISTIC = OracleNoise(
    name="realistic",
    boundary=BoundaryNoise(shift_frac=0.008, shift_cells=8, blur_frac=0.006),
    miss=MissNoise(small_area_frac=0.002, miss_prob=0.4),
    confusion=ConfusionNoise(flip_prob=0.1, random_flip_prob=0.02, partner_gap=1.5),
    calibration=CalibrationNoise(top_logit_range=(3.0, 7.0), pixel_noise_std=0.3, noise_cells=12),
)
# A weak model: wide wobbly boundaries, frequent flicker, flat and badly calibrated confidence.
HARD = OracleNoise(
    name="hard",
    boundary=BoundaryNoise(shift_frac=0.015, shift_cells=8, blur_frac=0.01),
    miss=MissNoise(small_area_frac=0.005, miss_prob=0.8),
    confusion=ConfusionNoise(flip_prob=0.25, random_flip_prob=0.06, partner_gap=1.0),
    calibration=CalibrationNoise(top_logit_range=(1.5, 5.0), pixel_noise_std=0.5, noise_cells=12),
)
# The Cityscapes DeepLab of docs/SEMANTICS.md on real SemanticKITTI: errors tied to the surface,
# persistent over frames, one-way confusions, no output for parking / other-ground / trunk.
# Surface constants fitted by `benchmarks/segmenter_errors.py --fit` on the seven shared sequences.
KITTI_CALIBRATED = OracleNoise(
    name="kitti-calibrated",
    boundary=BoundaryNoise(shift_frac=0.008, shift_cells=8, blur_frac=0.006),
    confusion=ConfusionNoise(partner_gap=1.5),
    calibration=CalibrationNoise(top_logit_range=(4.0, 9.0), pixel_noise_std=0.3, noise_cells=12),
    surface=SurfaceNoise(
        error_rate={"car": 0.05, "bicycle": 0.09, "motorcycle": 0.24, "truck": 0.53,
                    "other-vehicle": 0.98, "person": 0.58, "bicyclist": 0.24,
                    "motorcyclist": 0.8, "road": 0.09, "sidewalk": 0.72, "building": 0.23,
                    "fence": 0.7, "vegetation": 0.27, "terrain": 0.44, "pole": 0.47,
                    "traffic-sign": 0.57},
        confusion={
            "car": {"vegetation": 0.47, "road": 0.24, "building": 0.18, "motorcycle": 0.11},
            "bicycle": {"car": 0.46, "road": 0.26, "vegetation": 0.21, "building": 0.07},
            "motorcycle": {"car": 0.35, "road": 0.32, "vegetation": 0.26, "building": 0.08},
            "truck": {"car": 0.79, "vegetation": 0.21},
            "other-vehicle": {"car": 0.89, "vegetation": 0.11},
            "person": {"other-vehicle": 0.52, "building": 0.21, "car": 0.2, "bicycle": 0.07},
            "bicyclist": {"car": 0.35, "road": 0.32, "vegetation": 0.26, "building": 0.08},
            "motorcyclist": {"motorcycle": 0.72, "road": 0.16, "vegetation": 0.07, "car": 0.06},
            "road": {"car": 0.93, "terrain": 0.07},
            "parking": {"road": 0.69, "car": 0.13, "sidewalk": 0.11, "vegetation": 0.07},
            "sidewalk": {"road": 0.75, "car": 0.17, "vegetation": 0.07},
            "other-ground": {"road": 1.0},
            "building": {"vegetation": 0.61, "car": 0.32, "person": 0.07},
            "fence": {"vegetation": 0.5, "car": 0.32, "sidewalk": 0.1, "terrain": 0.08},
            "vegetation": {"car": 0.36, "building": 0.28, "terrain": 0.19, "fence": 0.17},
            "trunk": {"vegetation": 1.0},
            "terrain": {"vegetation": 0.47, "road": 0.27, "sidewalk": 0.18, "car": 0.09},
            "pole": {"vegetation": 0.51, "building": 0.27, "car": 0.12, "fence": 0.09},
            "traffic-sign": {"building": 0.8, "vegetation": 0.2},
        },
        never_predicted=("parking", "other-ground", "trunk"),
        distance_m=(8.0, 14.0, 25.0, 45.0), distance_shift=(-0.28, 0.02, 0.1, 0.27),
        length_m=4.0, persistence=0.89, class_persistence=0.91,
        partner_share=0.2, wrong_top_logit_range=(1.5, 4.5)),
)
NOISE_PRESETS: dict[str, OracleNoise] = {
    p.name: p for p in (CLEAN, REALISTIC, HARD, KITTI_CALIBRATED)}


def corrupt_labels(index: np.ndarray, classes: tuple[str, ...], noise: OracleNoise,
                   rng: np.random.Generator, geometry: PixelGeometry | None = None) -> np.ndarray:
    """Noisy logits float32 [K, h, w] from a ground-truth class map.

    index: int [h, w] class indices into ``classes``, -1 = no ground truth; geometry: where each
    pixel's surface lies, needed by (only) a noise model with surface noise.
    """
    labels = warp_labels(index, noise.boundary, rng)
    labels = miss_small_regions(labels, noise.miss, rng)
    if noise.surface.enabled:
        if geometry is None:
            raise ConfigError(f"oracle noise {noise.name!r} ties errors to the world surface: it "
                              "needs each pixel's world position (the sequence's LiDAR and poses)")
        pred = surface_predictions(labels, classes, noise.surface, geometry)
        regions, region_class, region_pred = surface_pieces(labels, pred, len(classes))
        region_top = piece_top_logits(region_class, region_pred, noise, rng)
        related = surface_related(classes, noise.surface)
    else:
        regions, region_class = connected_regions(labels)
        region_pred = flip_regions(region_class, classes, noise.confusion, rng)
        low, high = noise.calibration.top_logit_range
        region_top = rng.uniform(low, high, size=len(region_class)).astype(np.float32)
        related = related_matrix(classes, noise.confusion.pairs)
    logits = region_logits(regions, region_class, region_pred, region_top, related, noise)
    logits += smooth_noise(logits.shape, noise.calibration, rng)
    logits = blur_logits(logits, noise.boundary)
    return suppress_never_predicted(logits, classes, noise.surface)


def smooth_field(shape: tuple[int, int, int], cells: int, std: float,
                 rng: np.random.Generator) -> np.ndarray:
    """float32 [C, h, w] random values on a coarse grid, bicubically upsampled; shape (C, h, w)."""
    c, h, w = shape
    cells_w = max(1, cells)
    cells_h = max(1, round(cells * h / w))
    coarse = rng.normal(0.0, std, size=(c, cells_h + 1, cells_w + 1)).astype(np.float32)
    return np.stack([cv2.resize(ch, (w, h), interpolation=cv2.INTER_CUBIC) for ch in coarse])


def warp_labels(index: np.ndarray, cfg: BoundaryNoise, rng: np.random.Generator) -> np.ndarray:
    """The class map [h, w] resampled through a smooth random displacement (same dtype, -1 kept)."""
    if cfg.shift_frac <= 0:
        return index
    h, w = index.shape
    flow = smooth_field((2, h, w), cfg.shift_cells, cfg.shift_frac * w, rng)
    grid_x, grid_y = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    shifted = (index + 1).astype(np.uint8)
    warped = cv2.remap(shifted, grid_x + flow[0], grid_y + flow[1], interpolation=cv2.INTER_NEAREST,
                       borderMode=cv2.BORDER_REPLICATE)
    return warped.astype(index.dtype) - 1


def connected_regions(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """8-connected regions of equal labels.

    labels: int [h, w] (-1 = none). Returns region ids int32 [h, w] (-1 where unlabelled) and the
    class of each region int64 [R].
    """
    regions = np.full(labels.shape, -1, dtype=np.int32)
    region_class: list[np.ndarray] = []
    next_id = 0
    for k in np.unique(labels[labels >= 0]):
        count, comp = cv2.connectedComponents((labels == k).astype(np.uint8), connectivity=8)
        inside = comp > 0
        regions[inside] = comp[inside] - 1 + next_id
        region_class.append(np.full(count - 1, k, dtype=np.int64))
        next_id += count - 1
    classes = np.concatenate(region_class) if region_class else np.zeros(0, dtype=np.int64)
    return regions, classes


def miss_small_regions(labels: np.ndarray, cfg: MissNoise, rng: np.random.Generator) -> np.ndarray:
    """The class map [h, w] with some small regions replaced by their nearest surroundings."""
    if cfg.miss_prob <= 0 or cfg.small_area_frac <= 0:
        return labels
    regions, region_class = connected_regions(labels)
    areas = np.bincount(regions[regions >= 0], minlength=len(region_class))
    small = areas < cfg.small_area_frac * labels.size
    missed = small & (rng.random(len(region_class)) < cfg.miss_prob)
    if not missed.any():
        return labels
    hole = np.zeros(labels.shape, dtype=bool)
    hole[regions >= 0] = missed[regions[regions >= 0]]
    if hole.all():
        return np.full_like(labels, -1)
    # The nearest pixel outside every missed region gives the label.
    _, (iy, ix) = ndimage.distance_transform_edt(hole, return_indices=True)
    return labels[iy, ix]


def flip_regions(region_class: np.ndarray, classes: tuple[str, ...], cfg: ConfusionNoise,
                 rng: np.random.Generator) -> np.ndarray:
    """The class each region is predicted as int64 [R], given its true class int64 [R]."""
    partners = confusion_partners(cfg.pairs)
    position = {c: i for i, c in enumerate(classes)}
    count = len(region_class)
    u_flip, u_rand = rng.random(count), rng.random(count)
    pick, rand_class = rng.random(count), rng.integers(0, len(classes), count)
    pred = region_class.copy()
    for r, k in enumerate(region_class):
        options = [position[p] for p in partners.get(classes[k], ()) if p in position]
        if options and u_flip[r] < cfg.flip_prob:
            pred[r] = options[int(pick[r] * len(options))]
        elif u_rand[r] < cfg.random_flip_prob:
            pred[r] = rand_class[r]
    return pred


def related_matrix(classes: tuple[str, ...], pairs: tuple[tuple[str, str], ...]) -> np.ndarray:
    """bool [K, K]: row k marks class k and its confusion partners."""
    partners = confusion_partners(pairs)
    position = {c: i for i, c in enumerate(classes)}
    related = np.eye(len(classes), dtype=bool)
    for name, others in partners.items():
        if name in position:
            for other in others:
                if other in position:
                    related[position[name], position[other]] = True
    return related


def region_logits(regions: np.ndarray, region_class: np.ndarray, region_pred: np.ndarray,
                  region_top: np.ndarray, related: np.ndarray, noise: OracleNoise) -> np.ndarray:
    """Logits float32 [K, h, w] before spatial noise and blur.

    regions: int32 [h, w] region ids (-1 none); region_class, region_pred: int64 [R] true and
    predicted class; region_top: float32 [R] the predicted class's logit; related: bool [K, K],
    row k the classes that get the partner logit in a region of true class k.
    """
    k = related.shape[0]
    h, w = regions.shape
    logits = np.full((h, w, k), noise.calibration.unlabelled_logit, dtype=np.float32)
    inside = regions >= 0
    if inside.any():
        rid = regions[inside]
        top = region_top[rid]
        partner_logit = np.maximum(top - noise.confusion.partner_gap, 0.0)
        values = np.where(related[region_class[rid]], partner_logit[:, None], 0.0)
        values = values.astype(np.float32)
        values[np.arange(len(rid)), region_pred[rid]] = top
        logits[inside] = values
    return np.ascontiguousarray(logits.transpose(2, 0, 1))


# --- step 3b: errors tied to the surface ---------------------------------------------------------

SURFACE_STREAM = 0x5F  # keeps the surface fields' generators apart from any other seeded stream
FLIP_FIELD, TARGET_FIELD = 0, 1  # the two fields of a class: relabel or not, and as what
NEVER_PREDICTED_MARGIN = 1.0  # a never-predicted class's logit sits this far below every other


def class_key(name: str) -> int:
    """A class's seed component: CRC32 of its name, so a class's fields do not depend on the
    class set's order."""
    return zlib.crc32(name.encode())


def check_surface(cfg: SurfaceNoise, classes: tuple[str, ...], preset: str) -> None:
    """Raise ConfigError when the surface tables name unknown classes or miss a row."""
    known = set(classes)
    named = set(cfg.error_rate) | set(cfg.never_predicted) | set(cfg.confusion)
    for row in cfg.confusion.values():
        named |= set(row)
    if named - known:
        raise ConfigError(f"oracle noise {preset!r} names classes {sorted(named - known)} that "
                          f"the class set {classes!r} lacks")
    for name in set(cfg.error_rate) | set(cfg.never_predicted):
        row = cfg.confusion.get(name, {})
        bad = [t for t, share in row.items() if share <= 0 or t == name
               or t in cfg.never_predicted]
        if not row or bad:
            raise ConfigError(f"oracle noise {preset!r}: class {name!r} needs a confusion row of "
                              "other, predictable classes with positive shares (bad: "
                              f"{bad or 'empty row'})")
    if len(cfg.distance_m) != len(cfg.distance_shift):
        raise ConfigError(f"oracle noise {preset!r}: distance_m and distance_shift differ in "
                          "length")


def fourier_field(points: np.ndarray, length_m: float, features: int,
                  rng: np.random.Generator) -> np.ndarray:
    """float32 [n]: a unit-variance Gaussian random field with the squared-exponential kernel
    exp(-|d|^2 / (2 length_m^2)) at world points [n, 3], by random Fourier features (the phase
    in float64, its cosine in float32: a 1e-3 rad error is far below the field's scale)."""
    omega = rng.normal(0.0, 1.0 / length_m, size=(features, 3))
    phase = rng.uniform(0.0, 2.0 * np.pi, size=features)
    angle = np.remainder(points @ omega.T + phase, 2.0 * np.pi).astype(np.float32)
    return np.float32(math.sqrt(2.0 / features)) * np.cos(angle).sum(axis=1)


def surface_field(points: np.ndarray, cfg: SurfaceNoise, geometry: PixelGeometry, name: str,
                  kind: int, rho: float) -> np.ndarray:
    """float32 [n]: sqrt(rho) x (the field drawn once per seed) + sqrt(1 - rho) x (the field
    drawn for this frame), class ``name``'s field ``kind``, at world points [n, 3]."""
    base = [int(geometry.seed), SURFACE_STREAM, kind, class_key(name)]
    fixed = fourier_field(points, cfg.length_m, cfg.features, np.random.default_rng(base))
    if rho >= 1.0:
        return fixed
    frame_rng = np.random.default_rng([*base, int(geometry.frame_key)])
    frame = fourier_field(points, cfg.length_m, cfg.features, frame_rng)
    return np.float32(math.sqrt(rho)) * fixed + np.float32(math.sqrt(1.0 - rho)) * frame


def distance_shift(range_m: np.ndarray, cfg: SurfaceNoise) -> np.ndarray:
    """float64 [...]: probit shift of the error rate at each range (0 without knots)."""
    if not cfg.distance_m:
        return np.zeros(range_m.shape)
    return np.interp(range_m, cfg.distance_m, cfg.distance_shift)


def pick_targets(points: np.ndarray, name: str, classes: tuple[str, ...], cfg: SurfaceNoise,
                 geometry: PixelGeometry) -> np.ndarray:
    """int64 [n]: the predicted class of relabelled pixels of class ``name`` at world points
    [n, 3]: the row of the confusion table split at the target field's quantile."""
    row = cfg.confusion[name]
    targets = np.array([classes.index(c) for c in row], dtype=np.int64)
    cumulative = np.cumsum(list(row.values()))
    u = special.ndtr(surface_field(points, cfg, geometry, name, TARGET_FIELD,
                                   cfg.class_persistence)) * cumulative[-1]
    return targets[np.minimum(np.searchsorted(cumulative, u, side="right"), len(targets) - 1)]


def surface_predictions(labels: np.ndarray, classes: tuple[str, ...], cfg: SurfaceNoise,
                        geometry: PixelGeometry) -> np.ndarray:
    """int64 [h, w] the predicted class of each pixel (its label where not relabelled). The
    decision is made once per surface point of each class and copied to its pixels."""
    pred = labels.astype(np.int64, copy=True)
    for k in np.unique(labels[labels >= 0]):
        name = classes[k]
        if name not in cfg.error_rate and name not in cfg.never_predicted:
            continue
        mine = labels == k
        points, pixel_point = np.unique(geometry.point[mine], return_inverse=True)
        world = geometry.world[points]
        if name in cfg.never_predicted:
            flip = np.ones(len(points), dtype=bool)
        else:
            threshold = special.ndtri(cfg.error_rate[name]) + distance_shift(
                geometry.range_m[points], cfg)
            flip = surface_field(world, cfg, geometry, name, FLIP_FIELD, cfg.persistence) \
                < threshold
        point_pred = np.full(len(points), k, dtype=np.int64)
        if flip.any():
            point_pred[flip] = pick_targets(world[flip], name, classes, cfg, geometry)
        pred[mine] = point_pred[pixel_point.reshape(-1)]
    return pred


def surface_pieces(labels: np.ndarray, pred: np.ndarray,
                   num_classes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Connected pieces of equal (true, predicted) class: ids int32 [h, w] (-1 none), and the
    true and predicted class of each piece int64 [R]."""
    combined = np.where(labels >= 0, labels * num_classes + pred, -1)
    regions, piece = connected_regions(combined)
    return regions, piece // num_classes, piece % num_classes


def piece_top_logits(region_class: np.ndarray, region_pred: np.ndarray, noise: OracleNoise,
                     rng: np.random.Generator) -> np.ndarray:
    """float32 [R] the predicted class's logit per piece: right pieces from the calibration's
    range, relabelled ones from the surface noise's."""
    right = rng.uniform(*noise.calibration.top_logit_range, size=len(region_class))
    wrong = rng.uniform(*noise.surface.wrong_top_logit_range, size=len(region_class))
    return np.where(region_pred == region_class, right, wrong).astype(np.float32)


def surface_related(classes: tuple[str, ...], cfg: SurfaceNoise) -> np.ndarray:
    """bool [K, K]: row k marks class k and the targets holding at least ``partner_share`` of its
    row of the confusion table (its soft second choices)."""
    related = np.eye(len(classes), dtype=bool)
    for name, row in cfg.confusion.items():
        total = sum(row.values())
        for target, share in row.items():
            if share >= cfg.partner_share * total:
                related[classes.index(name), classes.index(target)] = True
    return related


def suppress_never_predicted(logits: np.ndarray, classes: tuple[str, ...],
                             cfg: SurfaceNoise) -> np.ndarray:
    """Logits [K, h, w] with each never-predicted class NEVER_PREDICTED_MARGIN below the pixel's
    lowest other logit: the modelled model has no output for them, so they are never the argmax."""
    never = [classes.index(c) for c in cfg.never_predicted if c in classes]
    if not never:
        return logits
    others = np.setdiff1d(np.arange(len(classes)), never)
    logits[never] = logits[others].min(axis=0) - NEVER_PREDICTED_MARGIN
    return logits


def smooth_noise(shape: tuple[int, int, int], cfg: CalibrationNoise,
                 rng: np.random.Generator) -> np.ndarray:
    """float32 [K, h, w] smooth logit noise (zeros when the std is 0)."""
    if cfg.pixel_noise_std <= 0:
        return np.zeros(shape, dtype=np.float32)
    return smooth_field(shape, cfg.noise_cells, cfg.pixel_noise_std, rng)


def blur_logits(logits: np.ndarray, cfg: BoundaryNoise) -> np.ndarray:
    """Each class's logit map [K, h, w] Gaussian-blurred (unchanged when blur_frac is 0)."""
    if cfg.blur_frac <= 0:
        return logits
    sigma = cfg.blur_frac * logits.shape[2]
    blurred = [cv2.GaussianBlur(ch, (0, 0), sigmaX=sigma, borderType=cv2.BORDER_REPLICATE)
               for ch in logits]
    return np.stack(blurred).astype(np.float32, copy=False)
