"""The viewer: `python -m splatlabel.view` writes a Rerun recording that is read back here with
rerun's own reader (no display): points by class, confidence and right / wrong, the camera images
with the projected labels, the occupancy grid, the ego path; and its errors name the problem."""

from __future__ import annotations

import collections
import json
import sys

import cv2
import numpy as np
import pytest
from view_labels import (  # tests/ is on sys.path (conftest rootdir)
    FRAMES,
    tiny_sequence_in,
    write_labels,
)

from splatlabel.classes import index_colors
from splatlabel.view.__main__ import main
from splatlabel.view.labels import (
    decimate,
    occupied_voxels,
    predicted_voxels,
    read_frame_labels,
)
from splatlabel.view.palette import class_ids, confidence_bins, error_codes
from splatlabel.view.pictures import INDEX_FILE, PICTURES_DIR
from splatlabel.view.recording import VIZ_HINT, RecordingConfig, ViewerMissing, record_sequence

MAX_POINTS = 4000  # points per frame in the test recordings


@pytest.fixture(scope="module")
def tiny_sequence(tmp_path_factory):
    return tiny_sequence_in(tmp_path_factory.mktemp("tiny"))


@pytest.fixture(scope="module")
def store(tiny_sequence, tmp_path_factory):
    """A store whose sequence 00 holds known labels (no pictures index: no input recorded)."""
    root = tmp_path_factory.mktemp("store")
    write_labels(tiny_sequence, root / "sequences" / "00", range(FRAMES))
    return root


def read_recording(path) -> dict[tuple[str, str], list]:
    """(entity, component) -> [(frame or None when static, pyarrow value)] of an .rrd file."""
    from rerun.chunk import RrdReader

    columns = collections.defaultdict(list)
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        frames = (batch.column("frame").to_pylist() if "frame" in names
                  else [None] * batch.num_rows)
        for name in (n for n in names if ":" in n):
            columns[(chunk.entity_path, name)] += zip(frames, batch.column(name), strict=True)
    return {key: sorted(rows, key=lambda r: -1 if r[0] is None else r[0])
            for key, rows in columns.items()}


def flat(value, width: int | None = None) -> np.ndarray:
    """A list value (optionally of fixed-size lists of `width`) as a numpy array."""
    values = value.values
    if width is not None:
        return values.flatten().to_numpy().reshape(-1, width)
    return values.to_numpy(zero_copy_only=False)


def test_recording_reads_back_labels_images_grid_and_path(tiny_sequence, store, tmp_path):
    pytest.importorskip("rerun", reason="the optional extra [viz] (rerun-sdk) is missing")
    seq, labels_dir = tiny_sequence, store / "sequences" / "00"
    out = tmp_path / "view.rrd"
    config = RecordingConfig(max_points=MAX_POINTS, voxel_every=1)
    done = record_sequence(seq, labels_dir, out, range(1, FRAMES), truth=seq, config=config)
    assert done.size_bytes == out.stat().st_size > 0 and done.voxel_frames == 1  # frame 5
    rec = read_recording(out)
    labels = rec[("/world/lidar/labels", "Points3D:class_ids")]
    assert [frame for frame, _ in labels] == list(range(1, FRAMES))
    for frame in (1, 4):
        expected = decimate(read_frame_labels(seq, labels_dir, frame, seq), MAX_POINTS)
        positions = flat(rec[("/world/lidar/labels", "Points3D:positions")][frame - 1][1], 3)
        assert len(positions) <= MAX_POINTS and np.allclose(positions, expected.points)
        assert np.array_equal(flat(labels[frame - 1][1]), class_ids(expected.predicted))
        confidence = rec[("/world/lidar/confidence", "Points3D:class_ids")][frame - 1][1]
        assert np.array_equal(flat(confidence), confidence_bins(expected.confidence))
        errors = rec[("/world/lidar/errors", "Points3D:class_ids")][frame - 1][1]
        assert np.array_equal(flat(errors), error_codes(expected.predicted, expected.truth))
        pose = rec[("/world/lidar", "Transform3D:translation")][frame - 1][1]
        assert np.allclose(flat(pose, 3)[0], seq.pose(frame)[:3, 3])
    # the class colours the viewer paints the ids with: the official SemanticKITTI colours
    (_, context), = rec[("/", "AnnotationContext:context")]
    infos = {entry["class_id"]: entry["class_description"]["info"] for entry in context.as_py()[0]}
    car_rgba = int.from_bytes(bytes([*index_colors()[0], 255]), "big")
    assert infos[0]["label"] == "car" and infos[0]["color"] == car_rgba and len(infos) == 20
    # the camera image, and the labelled points projected inside it
    cam = seq.camera(2)
    _, blob = rec[("/world/lidar/cam2/image", "EncodedImage:blob")][0]
    image = cv2.imdecode(np.asarray(blob.as_py()[0], np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (cam.height, cam.width, 3) and image.std() > 0
    uv = flat(rec[("/world/lidar/cam2/labels", "Points2D:positions")][0][1], 2)
    assert len(uv) > 100 and (uv >= -0.5).all() and (uv[:, 0] < cam.width).all()
    # the occupancy grid of frame 5 at its pose, by class
    (frame, ids), = rec[("/world/occupancy", "Boxes3D:class_ids")]
    centres, index = occupied_voxels(predicted_voxels(labels_dir, seq.frame_ids[5]))
    assert frame == 5 and np.array_equal(flat(ids), class_ids(index)) and len(index) > 1000
    (_, strip), = rec[("/world/trajectory", "LineStrips3D:strips")]
    assert np.allclose(np.asarray(strip.as_py()[0]), seq.poses[:, :3, 3])
    assert len(rec[("/metrics/accuracy", "Scalars:scalars")]) == FRAMES - 1


def test_view_command_finds_the_input_through_the_pictures_index(tiny_sequence, store,
                                                                tmp_path, capsys):
    pytest.importorskip("rerun", reason="the optional extra [viz] (rerun-sdk) is missing")
    labels_dir = store / "sequences" / "00"
    args = ["--store", str(store), "--sequence", "00", "--frames", "2:4"]
    assert main(args) == 2
    assert "index.json: missing" in capsys.readouterr().err  # no input known yet: says --input
    index = labels_dir / PICTURES_DIR / INDEX_FILE
    index.parent.mkdir(exist_ok=True)
    index.write_text(json.dumps({"input": str(tiny_sequence.path)}))
    try:
        assert main(args + ["--out", str(tmp_path / "v.rrd")]) == 0
    finally:
        index.unlink()
    text = capsys.readouterr().out
    assert "2 frames" in text and f"rerun {tmp_path / 'v.rrd'}" in text
    rec = read_recording(tmp_path / "v.rrd")
    assert [f for f, _ in rec[("/world/lidar/labels", "Points3D:class_ids")]] == [2, 3]
    assert ("/world/lidar/errors", "Points3D:class_ids") not in rec  # no --gt: no right / wrong


def test_view_command_errors_name_the_file_and_the_problem(tiny_sequence, store, tmp_path,
                                                          capsys):
    base = ["--store", str(store), "--sequence", "00", "--input", str(tiny_sequence.path)]
    cases = [(["--store", str(store), "--sequence", "07"], "sequences/07: no labelled sequence"),
             (base + ["--frames", "4:2"], "--frames '4:2'"),
             (base + ["--frames", "a:b"], "--frames wants A:B"),
             (base + ["--cameras", "x"], "--cameras wants e.g. 2,3"),
             (base + ["--gt", str(tmp_path / "none")], "none: sequence directory does not exist")]
    for argv, message in cases:
        assert main(argv) == 2, argv
        assert message in capsys.readouterr().err, argv


def test_viewer_without_rerun_says_how_to_install_it(tiny_sequence, store, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "rerun", None)  # what `import rerun` meets when absent
    with pytest.raises(ViewerMissing, match=r"pip install -e '\.\[viz\]'"):
        record_sequence(tiny_sequence, store / "sequences" / "00", store / "x.rrd", [0])
    argv = ["--store", str(store), "--sequence", "00", "--input", str(tiny_sequence.path)]
    assert main(argv) == 2
    assert VIZ_HINT in capsys.readouterr().err
