"""Labels with known content for the view tests: a labeller's files made from the ground truth of
a synthetic sequence, with some points wrong and some unlabelled, so every colour code occurs."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from splatlabel.eval.predictions import write_point_predictions, write_voxel_prediction

UNLABELLED_EVERY = 11  # every 11th point carries no label
WRONG_EVERY = 7  # every 7th point (from the second) is labelled road
ROAD_RAW = 40  # raw SemanticKITTI id of road
BUILDING_RAW, VEGETATION_RAW = 50, 70  # the labeller calls every building vegetation
CONFIDENCE_PERIOD = 100  # confidence runs 0.00, 0.01, ... 0.99 along the points
FRAMES = 6  # synthetic frames (tiny preset): ground-truth voxels at frames 0 and 5


def tiny_sequence_in(root: Path):
    """The view tests' sequence: FRAMES tiny synthetic frames (seed 0) generated under `root`."""
    from splatlabel.data import open_sequence
    from splatlabel.data.synthetic import generate_sequence

    return open_sequence(generate_sequence(root, preset="tiny", seed=0, frames=FRAMES))


def labelled_raw(seq, i: int) -> np.ndarray:
    """uint32 [N] raw ids: the ground truth with buildings called vegetation, every
    WRONG_EVERY-th point road, every UNLABELLED_EVERY-th point unlabelled (raw 0)."""
    raw = seq.semantic(i).copy()
    raw[raw == BUILDING_RAW] = VEGETATION_RAW
    raw[1::WRONG_EVERY] = ROAD_RAW
    raw[::UNLABELLED_EVERY] = 0
    return raw


def write_labels(seq, out: Path, frames) -> None:
    """A labeller's files for `frames`: point labels and confidence, and the ground-truth grid
    as the predicted grid of each frame that has one."""
    for i in frames:
        raw = labelled_raw(seq, i)
        confidence = (np.arange(raw.size) % CONFIDENCE_PERIOD / CONFIDENCE_PERIOD)
        write_point_predictions(out, seq.frame_ids[i], raw, confidence.astype(np.float32))
        voxels = seq.voxels(i)
        if voxels is not None and voxels.label is not None:
            write_voxel_prediction(out, seq.frame_ids[i], voxels.label)
