"""The .npz codec of the per-chunk units' frame arrays: one integer or float array per frame (key:
its position), written byte-stable and read back checked against the frames' lengths.

The views and transients units store their results in this form; the labelling units read them.
"""

from __future__ import annotations

import dataclasses
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from splatlabel.errors import DataError

if TYPE_CHECKING:
    from splatlabel.extract import FrameJob

VIEW_LABEL_DTYPE = np.int16  # stored class indices and -1 (unseen): a quarter of int64's bytes
ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)  # the earliest zip timestamp, fixed: equal arrays, equal bytes
PER_POINT = "its scan has {} points"  # what fixes the length of an array of one value per point


@dataclass(frozen=True)
class FrameArrays:
    """A per-chunk unit's .npz of one array per frame (key: frame position): the stored
    dtype and the words its errors use, so views and transients share one byte-stable writer
    and one reader that names the store file."""

    dtype: type  # stored dtype (integer values must fit it)
    what: str  # the arrays in errors, e.g. "view labels"
    archive: str  # the file in errors, e.g. "view-label" ("not a view-label archive")
    length: str  # what fixes an array's length, "{}" = that length: "its scan has {} points"
    columns: int | None = None  # values per point ([length, columns]); None = one ([length])


VIEW_LABELS = FrameArrays(VIEW_LABEL_DTYPE, "view labels", "view-label", PER_POINT)
TRANSIENT_COUNTS = FrameArrays(np.int16, "transient counts", "transient-count",
                               "its sweep keeps {} returns")  # int16: what transient_counts gives
COMPLETION_LABELS = FrameArrays(np.int16, "completion labels", "completion-label", PER_POINT)
COMPLETION_PROBABILITY = FrameArrays(np.float16, "completion probabilities",
                                     "completion-probability", PER_POINT)
COMPLETION_ALTERNATIVE = FrameArrays(np.int16, "completion alternatives",
                                     "completion-alternative", PER_POINT)
VIEW_FRAMED = FrameArrays(np.uint8, "view framing flags", "view-framed", PER_POINT)
SHAPE_HEIGHT = FrameArrays(np.float16, "heights above the ground", "shape-height", PER_POINT)
SHAPE_COLUMN = FrameArrays(np.float16, "column shares", "shape-column", PER_POINT)


def view_top_arrays(top_k: int) -> tuple[FrameArrays, FrameArrays]:
    """The kinds of the views' top classes and their probabilities, `top_k` per point."""
    return (FrameArrays(VIEW_LABEL_DTYPE, "view top classes", "view-top-class", PER_POINT, top_k),
            FrameArrays(np.float16, "view top probabilities", "view-top-probability", PER_POINT,
                        top_k))


def write_frame_arrays(path: Path, arrays: Mapping[int, np.ndarray], kind: FrameArrays) -> None:
    """Frame position -> array, as an .npz of `kind.dtype` arrays (key: position).

    Written member by member with a fixed timestamp (np.savez stamps the time), so the same arrays
    give the same bytes and a recomputed per-chunk unit leaves its extract units valid.
    """
    integer = np.issubdtype(kind.dtype, np.integer)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        for index in sorted(arrays):
            values = np.asarray(arrays[index])
            limit = np.iinfo(kind.dtype) if integer else None
            if limit and values.size and (values.min() < limit.min or values.max() > limit.max):
                raise ValueError(f"{kind.what} of frame {index} do not fit {limit.dtype}")
            info = zipfile.ZipInfo(f"{index}.npy", date_time=ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            with archive.open(info, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, values.astype(kind.dtype), allow_pickle=False)


def read_frame_arrays(path: Path, where: str, kind: FrameArrays,
                      lengths: Mapping[int, int]) -> dict[int, np.ndarray]:
    """Frame -> its stored array (`kind.dtype`) for each frame of `lengths` (frame -> expected
    length); a DataError naming the file `where` when the file is no archive, a frame is
    missing or its length does not match, rather than a bare KeyError or ValueError later."""
    try:
        stored = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise DataError(where, f"not a {kind.archive} archive: {exc}") from exc
    out = {}
    with stored:
        for frame, length in lengths.items():
            if str(frame) not in stored.files:
                raise DataError(where, f"no {kind.what} of frame {frame} "
                                       f"({len(stored.files)} frames stored)")
            values = stored[str(frame)]
            if values.shape != ((length,) if kind.columns is None else (length, kind.columns)):
                raise DataError(where, f"{kind.what} of frame {frame} have shape "
                                       f"{values.shape}; {kind.length.format(length)}")
            out[frame] = values
    return out


def write_view_labels(path: Path, labels: Mapping[int, np.ndarray]) -> None:
    """Frame position -> class per point, as VIEW_LABEL_DTYPE arrays (`write_frame_arrays`)."""
    write_frame_arrays(path, labels, VIEW_LABELS)


def read_view_labels(path: Path, where: str, jobs: list[FrameJob]) -> list[FrameJob]:
    """The jobs with their stored view labels (int64, as `view_labels` returns them); a
    DataError naming the file `where` when a frame is missing or its points do not match."""
    labels = read_frame_arrays(path, where, VIEW_LABELS, {job.index: len(job.points)
                                                          for job in jobs})
    return [dataclasses.replace(job, view_labels=labels[job.index].astype(np.int64))
            for job in jobs]

