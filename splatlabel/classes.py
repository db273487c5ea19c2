"""SemanticKITTI class maps and the merged class sets used for comparisons.

Conventions (semantic-kitti-api, ``config/semantic-kitti.yaml``):

* *raw ids* are what ``.label`` files hold in their lower 16 bits (10 car, 252 moving-car, ...);
* *learning ids* are 0 (unlabeled) plus 19 classes 1..19; the official evaluator maps raw ids of
  both ground truth and predictions through :data:`LEARNING_MAP`, so prediction files hold raw ids
  (:data:`LEARNING_MAP_INV` maps a learning id back to its canonical raw id);
* a *class index* (0..18) is a learning id minus one; it indexes the K = 19 channels of soft
  probabilities everywhere in this project.

The merged sets (11 classes of the LeAP / KITTI-360 comparisons, 6 KITTI-360 categories, 18
occupancy classes) are defined on top of the 19 classes by explicit tables below; the uncertain
choices are documented where they are made.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Raw SemanticKITTI ids and their names.
RAW_NAMES: dict[int, str] = {
    0: "unlabeled", 1: "outlier", 10: "car", 11: "bicycle", 13: "bus", 15: "motorcycle",
    16: "on-rails", 18: "truck", 20: "other-vehicle", 30: "person", 31: "bicyclist",
    32: "motorcyclist", 40: "road", 44: "parking", 48: "sidewalk", 49: "other-ground",
    50: "building", 51: "fence", 52: "other-structure", 60: "lane-marking", 70: "vegetation",
    71: "trunk", 72: "terrain", 80: "pole", 81: "traffic-sign", 99: "other-object",
    252: "moving-car", 253: "moving-bicyclist", 254: "moving-person", 255: "moving-motorcyclist",
    256: "moving-on-rails", 257: "moving-bus", 258: "moving-truck", 259: "moving-other-vehicle",
}

# Raw id -> learning id (0 = unlabeled, 1..19), exactly as the official config.
LEARNING_MAP: dict[int, int] = {
    0: 0, 1: 0, 10: 1, 11: 2, 13: 5, 15: 3, 16: 5, 18: 4, 20: 5, 30: 6, 31: 7, 32: 8,
    40: 9, 44: 10, 48: 11, 49: 12, 50: 13, 51: 14, 52: 0, 60: 9, 70: 15, 71: 16, 72: 17,
    80: 18, 81: 19, 99: 0, 252: 1, 253: 7, 254: 6, 255: 8, 256: 5, 257: 5, 258: 4, 259: 5,
}

# Learning id -> canonical raw id (what prediction files hold).
LEARNING_MAP_INV: dict[int, int] = {
    0: 0, 1: 10, 2: 11, 3: 15, 4: 18, 5: 20, 6: 30, 7: 31, 8: 32, 9: 40, 10: 44,
    11: 48, 12: 49, 13: 50, 14: 51, 15: 70, 16: 71, 17: 72, 18: 80, 19: 81,
}

# The 19 evaluated classes; position i is learning id i + 1 and class index i.
SEMANTICKITTI19: tuple[str, ...] = (
    "car", "bicycle", "motorcycle", "truck", "other-vehicle", "person", "bicyclist",
    "motorcyclist", "road", "parking", "sidewalk", "other-ground", "building", "fence",
    "vegetation", "trunk", "terrain", "pole", "traffic-sign",
)
NUM_CLASSES = len(SEMANTICKITTI19)

# Raw ids of moving objects and the static raw id each one corresponds to.
MOVING_TO_STATIC: dict[int, int] = {
    252: 10, 253: 31, 254: 30, 255: 32, 256: 16, 257: 13, 258: 18, 259: 20,
}
STATIC_TO_MOVING: dict[int, int] = {v: k for k, v in MOVING_TO_STATIC.items()}
_MOVING_RAW_IDS = np.array(sorted(MOVING_TO_STATIC), dtype=np.uint32)

# Official colour map, converted from the config's BGR to RGB, per raw id.
RAW_COLORS_RGB: dict[int, tuple[int, int, int]] = {
    0: (0, 0, 0), 1: (255, 0, 0), 10: (100, 150, 245), 11: (100, 230, 245), 13: (100, 80, 250),
    15: (30, 60, 150), 16: (0, 0, 255), 18: (80, 30, 180), 20: (0, 0, 255), 30: (255, 30, 30),
    31: (255, 40, 200), 32: (150, 30, 90), 40: (255, 0, 255), 44: (255, 150, 255),
    48: (75, 0, 75), 49: (175, 0, 75), 50: (255, 200, 0), 51: (255, 120, 50),
    52: (255, 150, 0), 60: (150, 255, 170), 70: (0, 175, 0), 71: (135, 60, 0),
    72: (150, 240, 80), 80: (255, 240, 150), 81: (255, 0, 0), 99: (50, 255, 255),
    252: (100, 150, 245), 253: (255, 40, 200), 254: (255, 30, 30), 255: (150, 30, 90),
    256: (0, 0, 255), 257: (100, 80, 250), 258: (80, 30, 180), 259: (0, 0, 255),
}

# --- Merged class sets, each a table from the 19 class names --------------------------------------

# The 11 merged classes of the LeAP / KITTI-360 comparisons. Documented choices:
# riders (bicyclist, motorcyclist) are humans, so they merge into "person" as KITTI-360's human
# category does; parking merges into "other-ground" (it is neither road nor sidewalk in KITTI-360);
# truck joins "other-vehicle"; pole, traffic-sign, fence and building are "manmade"; trunk is
# "vegetation".
MERGED11: tuple[str, ...] = (
    "car", "bicycle", "motorcycle", "other-vehicle", "person", "road", "sidewalk",
    "other-ground", "manmade", "vegetation", "terrain",
)
TO_MERGED11: dict[str, str] = {
    "car": "car", "bicycle": "bicycle", "motorcycle": "motorcycle", "truck": "other-vehicle",
    "other-vehicle": "other-vehicle", "person": "person", "bicyclist": "person",
    "motorcyclist": "person", "road": "road", "parking": "other-ground", "sidewalk": "sidewalk",
    "other-ground": "other-ground", "building": "manmade", "fence": "manmade",
    "vegetation": "vegetation", "trunk": "vegetation", "terrain": "terrain", "pole": "manmade",
    "traffic-sign": "manmade",
}

# The 6 KITTI-360 categories, computed from the 19 classes. Documented choices: parking is flat;
# pole and traffic-sign are "object"; trunk is "nature"; riders are "human"; two-wheelers are
# "vehicle" (as in the Cityscapes/KITTI-360 category table).
CATEGORIES6: tuple[str, ...] = ("flat", "construction", "object", "nature", "human", "vehicle")
TO_CATEGORIES6: dict[str, str] = {
    "car": "vehicle", "bicycle": "vehicle", "motorcycle": "vehicle", "truck": "vehicle",
    "other-vehicle": "vehicle", "person": "human", "bicyclist": "human", "motorcyclist": "human",
    "road": "flat", "parking": "flat", "sidewalk": "flat", "other-ground": "flat",
    "building": "construction", "fence": "construction", "vegetation": "nature",
    "trunk": "nature", "terrain": "nature", "pole": "object", "traffic-sign": "object",
}

# The 18-class occupancy set of AutoOcc's protocol: the 19 classes without other-ground.
OCCUPANCY18: tuple[str, ...] = tuple(c for c in SEMANTICKITTI19 if c != "other-ground")


@dataclass(frozen=True)
class ClassSet:
    """A named set of classes and how the 19 SemanticKITTI classes map onto it."""

    name: str  # key used in reports and JSON ("semantickitti19", "merged11", ...)
    classes: tuple[str, ...]  # class names, in index order
    from19: np.ndarray  # int64 [19]: index in this set of each of the 19 classes, -1 = dropped

    @property
    def num_classes(self) -> int:
        return len(self.classes)

    def map_indices(self, index19: np.ndarray) -> np.ndarray:
        """Map class indices of the 19 classes (-1 = none) to this set (-1 = none or dropped)."""
        index19 = np.asarray(index19)
        out = np.full(index19.shape, -1, dtype=np.int64)
        valid = index19 >= 0
        out[valid] = self.from19[index19[valid]]
        return out


def _class_set(name: str, classes: tuple[str, ...], table: dict[str, str] | None) -> ClassSet:
    position = {c: i for i, c in enumerate(classes)}
    if table is None:
        from19 = [position.get(c, -1) for c in SEMANTICKITTI19]
    else:
        from19 = [position[table[c]] for c in SEMANTICKITTI19]
    return ClassSet(name, classes, np.asarray(from19, dtype=np.int64))


CLASS_SETS: dict[str, ClassSet] = {
    "semantickitti19": _class_set("semantickitti19", SEMANTICKITTI19, None),
    "merged11": _class_set("merged11", MERGED11, TO_MERGED11),
    "categories6": _class_set("categories6", CATEGORIES6, TO_CATEGORIES6),
    "occupancy18": _class_set("occupancy18", OCCUPANCY18, None),
}

# --- Lookup tables for vectorised mapping -----------------------------------------------------

_LUT_SIZE = 1 << 16


def _lut(mapping: dict[int, int], default: int) -> np.ndarray:
    lut = np.full(_LUT_SIZE, default, dtype=np.int64)
    for key, value in mapping.items():
        lut[key] = value
    return lut


# Raw ids not in the official map are treated as unlabeled (0), as the official evaluator's
# remap LUT does for unknown keys.
_RAW_TO_LEARNING_LUT = _lut(LEARNING_MAP, 0)
_LEARNING_TO_RAW_LUT = np.asarray([LEARNING_MAP_INV[i] for i in range(NUM_CLASSES + 1)],
                                  dtype=np.uint32)


def raw_to_learning(raw: np.ndarray) -> np.ndarray:
    """Learning ids (int64, 0 = unlabeled) of raw ids; the upper 16 instance bits are ignored.

    raw: any shape; the result has the same shape.
    """
    return _RAW_TO_LEARNING_LUT[np.asarray(raw).astype(np.uint32) & 0xFFFF]


def is_moving_raw(raw: np.ndarray) -> np.ndarray:
    """bool, raw's shape: the raw id (upper 16 instance bits ignored) is a moving class."""
    return np.isin(np.asarray(raw).astype(np.uint32) & 0xFFFF, _MOVING_RAW_IDS)


def raw_to_index(raw: np.ndarray) -> np.ndarray:
    """Class indices 0..18 of raw ids (any shape, kept); -1 where the raw id is unlabeled."""
    return raw_to_learning(raw) - 1


def index_to_raw(index: np.ndarray) -> np.ndarray:
    """Canonical raw ids (uint32) of class indices 0..18; index -1 gives raw 0 (unlabeled).

    index: any shape; the result has the same shape.
    """
    return _LEARNING_TO_RAW_LUT[np.asarray(index).astype(np.int64) + 1]


def is_valid_raw(raw: np.ndarray) -> np.ndarray:
    """True where a raw id (lower 16 bits) is one of the official SemanticKITTI raw ids."""
    valid = np.zeros(_LUT_SIZE, dtype=bool)
    valid[list(RAW_NAMES)] = True
    return valid[np.asarray(raw).astype(np.uint32) & 0xFFFF]


def index_colors() -> np.ndarray:
    """uint8 [19, 3] RGB colour of each class index (official colour map)."""
    return np.asarray([RAW_COLORS_RGB[LEARNING_MAP_INV[i + 1]] for i in range(NUM_CLASSES)],
                      dtype=np.uint8)
