"""The pictures of a labelled sequence (splatlabel.view.pictures), decoded and checked for the
class colours of the frame's labels, and the pipeline's `pictures` unit that draws them after
labelling."""

from __future__ import annotations

import io
import json

import cv2
import numpy as np
import pytest
from view_labels import (  # tests/ is on sys.path (conftest rootdir)
    FRAMES,
    tiny_sequence_in,
    write_labels,
)

from splatlabel.classes import index_colors
from splatlabel.data import open_sequence
from splatlabel.view.labels import decimate, read_frame_labels
from splatlabel.view.palette import (
    UNLABELLED_ID,
    class_palette,
    confidence_bins,
    confidence_palette,
    error_codes,
    error_palette,
)
from splatlabel.view.pictures import (
    DEFAULT_PICTURES,
    PictureFrames,
    bev_cells,
    bev_figure,
    choose_frames,
    plot_predicted_occupancy,
    spread,
    write_pictures,
)

MIN_PIXELS = 20  # a colour drawn on purpose covers at least this many pixels
MIN_SHARE = 0.01  # classes with at least this share of a frame's points must show


@pytest.fixture(scope="module")
def tiny_sequence(tmp_path_factory):
    return tiny_sequence_in(tmp_path_factory.mktemp("tiny"))


@pytest.fixture(scope="module")
def labels_dir(tiny_sequence, tmp_path_factory):
    out = tmp_path_factory.mktemp("labels") / "sequences" / "00"
    write_labels(tiny_sequence, out, range(FRAMES))
    return out


def decoded_rgb(path) -> np.ndarray:
    """uint8 [H, W, 3] RGB of a PNG file."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert bgr is not None, f"{path} is not a decodable image"
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def pixel_count(image: np.ndarray, colour) -> int:
    return int(np.all(image == np.asarray(colour, dtype=np.uint8), axis=2).sum())


def unique_class_colours() -> dict[int, tuple[int, ...]]:
    """Class index -> colour, for the classes whose colour no other palette entry shares."""
    others = np.vstack([confidence_palette(), error_palette()])
    colours = [tuple(c) for c in index_colors()]
    return {k: c for k, c in enumerate(colours) if colours.count(c) == 1
            and not np.all(others == c, axis=1).any()}


def panel_pixels(fig, path) -> list[np.ndarray]:
    """The decoded pixels inside each axes of a saved figure (spines left out)."""
    image = decoded_rgb(path)
    height = image.shape[0]
    crops = []
    for ax in fig.axes:
        box = ax.get_window_extent()
        top, bottom = int(height - box.y1) + 2, int(height - box.y0) - 2
        crops.append(image[top:bottom, int(box.x0) + 2:int(box.x1) - 2])
    return crops


def test_bev_picture_shows_the_class_colours_of_the_frame_labels(tiny_sequence, labels_dir,
                                                                 tmp_path):
    seq, frame = tiny_sequence, 2
    labels = read_frame_labels(seq, labels_dir, frame, truth=seq)
    fig = bev_figure(labels, DEFAULT_PICTURES)
    fig.savefig(tmp_path / "bev.png")
    classes_panel, confidence_panel, errors_panel = panel_pixels(fig, tmp_path / "bev.png")[:3]
    near = np.all(np.abs(labels.points[:, :2]) < DEFAULT_PICTURES.report.bev_range_m, axis=1)
    predicted = labels.predicted[near]
    classes, counts = np.unique(predicted[predicted >= 0], return_counts=True)
    frequent = set(classes[counts >= MIN_SHARE * near.sum()].tolist())
    colours = unique_class_colours()
    building, vegetation = 12, 14  # the labeller called every building vegetation
    assert vegetation in frequent & set(colours) and building in colours
    for k in frequent & set(colours):
        assert pixel_count(classes_panel, colours[k]) >= MIN_PIXELS, f"class {k} not drawn"
    for k in set(colours) - set(classes.tolist()):
        assert pixel_count(classes_panel, colours[k]) < MIN_PIXELS, f"class {k} drawn, not labelled"
    assert pixel_count(classes_panel, class_palette()[UNLABELLED_ID]) >= MIN_PIXELS
    # the confidence and right / wrong panels: every code of the frame shows in its colour
    for panel, palette, codes in (
            (confidence_panel, confidence_palette(), confidence_bins(labels.confidence)),
            (errors_panel, error_palette(), error_codes(labels.predicted, labels.truth))):
        for code in np.unique(codes[near]):
            assert pixel_count(panel, palette[code]) >= MIN_PIXELS, (palette[code], code)
        assert pixel_count(panel, colours[vegetation]) == 0  # no class colour there
    written = write_pictures(seq, labels_dir, tmp_path, PictureFrames((frame,), None), truth=seq)
    assert np.array_equal(decoded_rgb(written[0]), decoded_rgb(tmp_path / "bev.png"))
    index = json.loads((tmp_path / "index.json").read_text())
    assert index["pictures"] == ["bev_000002.png"] and index["frames"]["bev"] == ["000002"]
    assert [p.name for p in written] == ["bev_000002.png", "index.json"]


def test_bev_cells_show_the_highest_point_forward_up_and_left_at_left():
    points = np.array([[10.1, 5.1, 0.0],    # ahead, left: low
                       [10.2, 5.2, 2.0],    # the same 0.5 m cell: higher, so shown
                       [-10.0, -5.0, 0.0],  # behind, right
                       [50.0, 0.0, 0.0]])   # outside a 40 m window
    rows, cols, top, side = bev_cells(points, range_m=40.0, cell_m=0.5)
    assert side == 160 and sorted(top.tolist()) == [1, 2]
    ahead_left = rows[top == 1][0], cols[top == 1][0]
    behind_right = rows[top == 2][0], cols[top == 2][0]
    assert ahead_left[0] < side / 2 < behind_right[0] and ahead_left[1] < side / 2 < behind_right[1]


def test_predicted_occupancy_without_ground_truth_shows_its_classes(tmp_path):
    grid = np.full((64, 64, 8), -1, dtype=np.int64)
    grid[:, :, 0] = 8  # road on the ground
    grid[20:30, 20:26, 0:4] = 0  # a car on it
    path = tmp_path / "occupancy.png"
    plot_predicted_occupancy(grid, "000007", path, DEFAULT_PICTURES)
    image = decoded_rgb(path)
    palette = class_palette()
    assert pixel_count(image, palette[8]) >= MIN_PIXELS and pixel_count(image, palette[0]) >= \
        MIN_PIXELS
    assert pixel_count(image, palette[14]) == 0  # vegetation: neither drawn nor in the legend


def test_frames_are_spread_and_the_occupancy_frame_has_ground_truth(tiny_sequence):
    assert spread(list(range(30)), 3) == (0, 14, 29)
    assert spread([4, 5], 3) == (4, 5)
    frames = choose_frames(tiny_sequence, list(range(FRAMES)), list(range(FRAMES)))
    assert frames.bev == (0, 2, 5) and frames.occupancy == 5  # nearest the middle with voxel GT
    assert choose_frames(tiny_sequence, [1, 2, 3], []).occupancy is None


def test_decimation_keeps_every_kth_point(tiny_sequence, labels_dir):
    labels = read_frame_labels(tiny_sequence, labels_dir, 0, truth=tiny_sequence)
    kept = decimate(labels, 1000)
    assert len(kept.points) <= 1000 and len(kept.points) >= 900
    stride = -(-len(labels.points) // 1000)
    assert np.array_equal(kept.points, labels.points[::stride])
    assert np.array_equal(kept.truth, labels.truth[::stride])
    assert decimate(labels, 0) is labels
    assert (labels.predicted[::11] == -1).all() and np.isnan(labels.confidence[::11]).all()
    assert UNLABELLED_ID == 19


# ---- the pipeline's pictures unit ---------------------------------------------------------------
def fake_labelling(ctx, inputs):
    """The extract / stitch double: writes the known labels of view_labels for its frames."""
    seq = open_sequence(ctx.sequence_dir())
    rel = f"sequences/{ctx.seq}"
    write_labels(seq, ctx.output_dir(rel), ctx.params["frames"])
    ctx.collect(rel)
    return {"frames": ctx.params["frames"]}


def no_output(ctx, inputs):
    return {}


def test_pictures_unit_runs_after_evaluate_and_is_skipped_on_resume(tiny_sequence, tmp_path):
    from pipeline.config import tiny_job
    from pipeline.job import run_job
    from pipeline.library import STAGES
    from pipeline.manifest import DONE, SKIPPED
    from pipeline.plan import plan_chunk_units
    from pipeline.stages import StageSpec
    from pipeline.summary import print_summary

    stages = dict(STAGES, **{name: StageSpec(name, no_output) for name in
                             ("precompute", "train", "views", "transients")},
                  extract=StageSpec("extract", fake_labelling),
                  stitch=StageSpec("stitch", fake_labelling))
    cfg = tiny_job(str(tiny_sequence.path), str(tmp_path / "store"))
    report = run_job(cfg, stages=stages, executor="inline")
    assert report.exit_code == 0, [(r.key, r.error) for r in report.failed]
    pictures = report.results["pictures/all"]
    assert pictures.status == DONE
    assert set(pictures.manifest.inputs) == {"evaluate/all"} | {
        k for k in report.results if k.startswith(("extract/", "stitch/"))}
    folder = tmp_path / "store" / "sequences" / "00" / "pictures"
    names = ["bev_000000.png", "bev_000002.png", "bev_000005.png", "risk_coverage.png",
             "occupancy_000005.png", "index.json"]
    assert pictures.manifest.meta["pictures"] == names
    assert sorted(p.name for p in folder.iterdir()) == sorted(names)
    assert sorted(pictures.manifest.files) == sorted(f"sequences/00/pictures/{n}" for n in names)
    for name in names[:-1]:
        assert decoded_rgb(folder / name).shape[0] > 100
    car = tuple(index_colors()[0])  # the tiny scene's parked cars, labelled right
    assert pixel_count(decoded_rgb(folder / "occupancy_000005.png"), car) >= MIN_PIXELS
    assert json.loads((folder / "index.json").read_text())["input"] == str(tiny_sequence.path)
    text = io.StringIO()
    print_summary(report, text)
    assert "  pictures" in text.getvalue()  # its row in the stage table
    pictures_line, view_line = text.getvalue().splitlines()[-2:]
    assert pictures_line == f"pictures: {tmp_path / 'store'}/sequences/00/pictures/"
    assert view_line.startswith("see the labels over time (Rerun viewer): ")
    assert view_line.endswith(f"python -m splatlabel.view --store {tmp_path / 'store'} "
                              f"--sequence 00 --gt {tiny_sequence.path}")
    again = run_job(cfg, stages=stages, executor="inline")
    assert again.results["pictures/all"].status == SKIPPED
    assert not [u for u in plan_chunk_units({"holders": [[0]] * FRAMES, "has_gt": True,
                                             "chunks": [{"index": 0, "start": 0, "stop": FRAMES}]},
                                            tiny_job("s", "o", pictures=False))
                if u.stage == "pictures"]
