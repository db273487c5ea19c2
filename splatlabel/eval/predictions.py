"""Prediction files every labeller writes and the evaluator reads (docs/FORMATS.md, "Output").

Per sequence output directory ``DIR``:

* ``DIR/predictions/<frame>.label``: uint32 [N] **raw** SemanticKITTI ids (the official evaluator
  remaps predictions with the same learning map as the ground truth); only the lower 16 bits count.
* ``DIR/confidence/<frame>.bin``: float32 [N], higher = surer; NaN or a negative value means "not
  labelled". When a frame has no confidence file every labelled point gets confidence 1 (a
  labeller without confidence is one tie group, as a constant-confidence labeller).
* ``DIR/voxels/<frame>.label``: uint16 raw ids in the SSC layout (256 x 256 x 32, C order).

A predicted raw id that maps to learning id 0 (unlabeled, outlier, other-structure, ...) is an
unassigned point, whatever its confidence says: it ranks with the unlabelled points.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from splatlabel.classes import raw_to_index
from splatlabel.errors import DataError

PREDICTIONS_DIR = "predictions"
CONFIDENCE_DIR = "confidence"
VOXELS_DIR = "voxels"
SEMANTICS_NOTE = "semantics.json"  # which 2D source made the labels (SemanticSource.describe())
SSC_VOXEL_COUNT = 256 * 256 * 32


@dataclass
class FramePrediction:
    """One frame's point predictions as read back for evaluation."""

    raw: np.ndarray  # uint32 [N] raw ids (lower 16 bits semantic)
    confidence: np.ndarray  # float32 [N]; NaN / < 0 = not labelled

    @property
    def index(self) -> np.ndarray:
        """int64 [N] class indices 0..18; -1 where the point is not labelled."""
        index = raw_to_index(self.raw)
        return np.where(labelled_mask(self.confidence), index, -1)


def labelled_mask(confidence: np.ndarray) -> np.ndarray:
    """bool [N]: the confidence [N] marks a labelled point (finite-or-inf and >= 0)."""
    confidence = np.asarray(confidence)
    return ~np.isnan(confidence) & (confidence >= 0)


def write_point_predictions(out_dir: str | Path, frame_id: str, raw: np.ndarray,
                            confidence: np.ndarray) -> None:
    """Write ``predictions/<frame>.label`` (uint32 [N] raw ids), ``confidence/<frame>.bin``.

    raw: [N] raw class ids; confidence: [N] (stored as float32).
    """
    raw = np.asarray(raw)
    confidence = np.asarray(confidence, dtype=np.float32)
    if raw.shape != confidence.shape or raw.ndim != 1:
        raise ValueError(f"raw {raw.shape} and confidence {confidence.shape} must be equal 1-D")
    out_dir = Path(out_dir)
    (out_dir / PREDICTIONS_DIR).mkdir(parents=True, exist_ok=True)
    (out_dir / CONFIDENCE_DIR).mkdir(parents=True, exist_ok=True)
    raw.astype(np.uint32).tofile(out_dir / PREDICTIONS_DIR / f"{frame_id}.label")
    confidence.tofile(out_dir / CONFIDENCE_DIR / f"{frame_id}.bin")


def read_point_predictions(pred_dir: str | Path, frame_id: str, num_points: int) -> FramePrediction:
    """Read one frame's predictions; raises DataError naming the file when missing or mis-sized."""
    pred_dir = Path(pred_dir)
    label_path = pred_dir / PREDICTIONS_DIR / f"{frame_id}.label"
    raw = _read_array(label_path, np.uint32, num_points)
    conf_path = pred_dir / CONFIDENCE_DIR / f"{frame_id}.bin"
    if conf_path.exists():
        confidence = _read_array(conf_path, np.float32, num_points)
    else:
        confidence = np.ones(num_points, dtype=np.float32)
    confidence = np.where(raw_to_index(raw) >= 0, confidence, np.float32(np.nan))
    return FramePrediction(raw=raw, confidence=confidence.astype(np.float32))


def write_voxel_prediction(out_dir: str | Path, frame_id: str, raw: np.ndarray) -> None:
    """Write ``voxels/<frame>.label``: raw uint16 ids, grid [256, 256, 32] (or its flat form)."""
    raw = np.asarray(raw)
    if raw.size != SSC_VOXEL_COUNT:
        raise ValueError(f"voxel prediction has {raw.size} cells, {SSC_VOXEL_COUNT} expected")
    path = Path(out_dir) / VOXELS_DIR / f"{frame_id}.label"
    path.parent.mkdir(parents=True, exist_ok=True)
    raw.astype(np.uint16).reshape(-1).tofile(path)


def read_voxel_prediction(pred_dir: str | Path, frame_id: str) -> np.ndarray:
    """uint16 [256*256*32] raw ids of ``voxels/<frame>.label``; DataError if missing/mis-sized."""
    path = Path(pred_dir) / VOXELS_DIR / f"{frame_id}.label"
    return _read_array(path, np.uint16, SSC_VOXEL_COUNT)


def _read_array(path: Path, dtype: type, count: int) -> np.ndarray:
    if not path.is_file():
        raise DataError(path, "prediction file is missing")
    data = np.fromfile(path, dtype=dtype)
    if data.size != count:
        raise DataError(path, f"holds {data.size} values of {np.dtype(dtype).name}, "
                              f"{count} expected")
    return data


def write_semantics_note(out_dir: str | Path, description: dict) -> Path:
    """Write the description of the 2D source beside a labeller's predictions."""
    path = Path(out_dir) / SEMANTICS_NOTE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(description, sort_keys=True, indent=1))
    return path


def read_semantics_note(pred_dir: str | Path) -> dict | None:
    """The 2D source's description a labeller wrote beside its predictions, or None."""
    path = Path(pred_dir) / SEMANTICS_NOTE
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DataError(path, f"not a readable JSON semantics note ({exc})") from exc
