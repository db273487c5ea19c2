"""Output files of extraction, in the evaluator's formats (docs/FORMATS.md, "Output").

Per sequence output directory ``DIR`` (``<store>/sequences/<seq>/``):

* ``predictions/<frame>.label`` uint32 raw ids and ``confidence/<frame>.bin`` float32 — written with
  `splatlabel.eval.predictions.write_point_predictions`;
* ``voxels/<frame>.label`` uint16 raw ids (0 = empty) and ``voxels/<frame>.invalid`` (bit-packed,
  most significant bit first) for the SSC grid; another grid goes to ``voxels_<size>cm/`` with a
  ``grid.json`` (origin, voxel_size, dims), in the same C-order layout, so `voxels/` always holds
  what the SSC evaluator expects;
* Parquet tables of the same data: ``parquet/points/<frame>.parquet`` (columns ``label`` uint32,
  ``confidence`` float32 and, when kept, ``probs`` and ``gaussian_probs``: fixed-size lists of
  K float32, the final distribution and the Gaussians' own vote before the views' fusion and
  the completion, and ``moving_share`` float32, the vote weight of moving Gaussians, where the
  completion's motion guard is on) and
  ``parquet/<voxel dir>/<frame>.parquet`` (occupied voxels only: ``i, j, k`` uint16, ``label``
  uint16, ``invalid`` bool; grid in the schema metadata).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from splatlabel.data.grid import SSC_GRID, VoxelGrid, pack_bits, unpack_bits
from splatlabel.errors import DataError
from splatlabel.eval.predictions import write_point_predictions, write_voxel_prediction

PARQUET_DIR = "parquet"
GAUSSIAN_PROBS_COLUMN = "gaussian_probs"  # the Gaussians' own vote in the point tables
MOVING_SHARE_COLUMN = "moving_share"  # the motion guard's vote share in the point tables
CM_PER_M = 100


def voxel_dir_name(grid: VoxelGrid) -> str:
    """``voxels`` for the SSC grid, ``voxels_<size>cm`` for any other."""
    if grid == SSC_GRID:
        return "voxels"
    return f"voxels_{round(grid.voxel_size * CM_PER_M)}cm"


def write_points(out_dir: str | Path, frame_id: str, raw: np.ndarray, confidence: np.ndarray,
                 probs: np.ndarray | None = None, parquet: bool = True,
                 gaussian_probs: np.ndarray | None = None,
                 moving_share: np.ndarray | None = None) -> None:
    """Point labels raw [N] uint32, confidence [N] float32 and optional probs [N, K],
    gaussian_probs [N, K] and moving_share [N] (Parquet only)."""
    write_point_predictions(out_dir, frame_id, raw, confidence)
    if not parquet:
        return
    columns = {"label": pa.array(np.asarray(raw, np.uint32)),
               "confidence": pa.array(np.asarray(confidence, np.float32))}
    for name, values in (("probs", probs), (GAUSSIAN_PROBS_COLUMN, gaussian_probs)):
        if values is not None:
            flat = pa.array(np.asarray(values, np.float32).reshape(-1))
            columns[name] = pa.FixedSizeListArray.from_arrays(flat, values.shape[1])
    if moving_share is not None:
        columns[MOVING_SHARE_COLUMN] = pa.array(np.asarray(moving_share, np.float32))
    _write_table(Path(out_dir) / PARQUET_DIR / "points" / f"{frame_id}.parquet", pa.table(columns))


def write_voxels(out_dir: str | Path, frame_id: str, labels: np.ndarray, invalid: np.ndarray,
                 grid: VoxelGrid = SSC_GRID, parquet: bool = True) -> None:
    """Occupancy labels uint16 [nx, ny, nz] (raw ids, 0 = empty) and invalid bool [nx, ny, nz]."""
    labels = np.asarray(labels, dtype=np.uint16)
    if labels.shape != tuple(grid.dims) or np.shape(invalid) != tuple(grid.dims):
        raise ValueError(f"labels {labels.shape} / invalid {np.shape(invalid)} != grid {grid.dims}")
    name = voxel_dir_name(grid)
    directory = Path(out_dir) / name
    if grid == SSC_GRID:
        write_voxel_prediction(out_dir, frame_id, labels)
    else:
        directory.mkdir(parents=True, exist_ok=True)
        labels.reshape(-1).tofile(directory / f"{frame_id}.label")
        _write_grid_json(directory / "grid.json", grid)
    pack_bits(invalid).tofile(directory / f"{frame_id}.invalid")
    if parquet:
        occupied = np.argwhere(labels > 0)
        columns = {axis: occupied[:, a].astype(np.uint16) for a, axis in enumerate("ijk")}
        columns.update(label=labels[labels > 0], invalid=np.asarray(invalid)[labels > 0])
        table = pa.table(columns)
        table = table.replace_schema_metadata({"grid": json.dumps(_grid_dict(grid))})
        _write_table(Path(out_dir) / PARQUET_DIR / name / f"{frame_id}.parquet", table)


def read_voxels(out_dir: str | Path, frame_id: str,
                grid: VoxelGrid = SSC_GRID) -> tuple[np.ndarray, np.ndarray]:
    """(labels uint16 [nx, ny, nz], invalid bool [nx, ny, nz]) written by `write_voxels`."""
    directory = Path(out_dir) / voxel_dir_name(grid)
    label_path = directory / f"{frame_id}.label"
    if not label_path.is_file():
        raise DataError(label_path, "voxel label file is missing")
    labels = np.fromfile(label_path, dtype=np.uint16)
    if labels.size != int(np.prod(grid.dims)):
        raise DataError(label_path, f"holds {labels.size} voxels, grid {grid.dims} expected")
    invalid_path = directory / f"{frame_id}.invalid"
    if not invalid_path.is_file():
        raise DataError(invalid_path, "voxel invalid file is missing")
    invalid = unpack_bits(np.fromfile(invalid_path, dtype=np.uint8), tuple(grid.dims))
    return labels.reshape(grid.dims), invalid


def _grid_dict(grid: VoxelGrid) -> dict:
    return {"origin": list(grid.origin), "voxel_size": grid.voxel_size, "dims": list(grid.dims)}


def _write_grid_json(path: Path, grid: VoxelGrid) -> None:
    path.write_text(json.dumps(_grid_dict(grid)))


def _write_table(path: Path, table: pa.Table) -> None:
    """Write through a temporary name so a crashed, retried task never leaves half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_suffix(".parquet.tmp")
    pq.write_table(table, temporary)
    temporary.replace(path)
