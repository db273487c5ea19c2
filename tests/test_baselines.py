"""Baselines: projection, voting and aggregated-LiDAR occupancy on toy scenes, the real sample and a
synthetic scene; the evaluator must accept what they write."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from splatlabel.baselines.__main__ import main as baselines_main
from splatlabel.baselines.occupancy import fill_unseen, frame_occupancy
from splatlabel.baselines.projection import SoftView, project_labels
from splatlabel.baselines.voting import (
    VotingConfig,
    add_view_votes,
    build_voxel_map,
    voxel_posterior,
)
from splatlabel.data.calib import CameraModel
from splatlabel.data.grid import SSC_GRID
from splatlabel.eval.__main__ import main as eval_main
from splatlabel.eval.predictions import read_point_predictions, read_voxel_prediction
from splatlabel.extract.config import DEFAULT as DEFAULT_EXTRACT
from splatlabel.extract.shapes import class_indices, object_classes
from splatlabel.semantics.litert import file_sha256

K = 3  # classes of the toy scenes
SHAPES = DEFAULT_EXTRACT.shapes
VEHICLES, OBJECTS = class_indices(SHAPES.vehicle_classes), object_classes(SHAPES.object_categories)
VEGETATION, TRUNK = class_indices((SHAPES.column_class, SHAPES.column_target))


def _camera(width: int = 40, height: int = 20) -> CameraModel:
    """Looks along LiDAR +x: camera z = lidar x, camera x = -lidar y, camera y = -lidar z."""
    T = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], dtype=np.float64)
    K_ = np.array([[20.0, 0, width / 2], [0, 20.0, height / 2], [0, 0, 1]])
    return CameraModel(K=K_, T_cam_lidar=T, width=width, height=height)


def _probs(left_class: int, right_class: int, width: int = 40, height: int = 20) -> np.ndarray:
    """float32 [K, h, w]: 0.8 on `left_class` in the left half, on `right_class` in the right."""
    probs = np.full((K, height, width), 0.1, dtype=np.float32)
    probs[left_class, :, : width // 2] = 0.8
    probs[right_class, :, width // 2:] = 0.8
    return probs


def test_projection_takes_pixel_label_and_max_probability():
    points = np.array([[10.0, 2.0, 0.0], [10.0, -2.0, 0.0], [-10.0, 0.0, 0.0], [10.0, 50.0, 0.0]])
    index, conf = project_labels(points, [SoftView(_camera(), _probs(0, 2))], min_depth=0.5)
    # +y (left in LiDAR) is the image's left half
    np.testing.assert_array_equal(index, [0, 2, -1, -1])
    np.testing.assert_allclose(conf[:2], 0.8)
    assert np.isnan(conf[2:]).all()  # behind the camera / outside the image


def test_projection_keeps_most_confident_camera():
    sure = _probs(1, 1)
    sure[1] = 0.9
    views = [SoftView(_camera(), _probs(0, 2)), SoftView(_camera(), sure)]
    index, conf = project_labels(np.array([[10.0, 2.0, 0.0]]), views, 0.5)
    assert index[0] == 1 and conf[0] == pytest.approx(0.9)


def _toy_sequence(scans: list[np.ndarray]):
    return SimpleNamespace(
        frame_ids=[f"{i:06d}" for i in range(len(scans))], cameras=(2,),
        scan=lambda i: scans[i], pose=lambda i: np.eye(4))


def test_voting_posterior_is_normalised_product_and_occlusion_blocks_votes():
    # a wall voxel at 10 m in front, a voxel hidden 5 m behind it, one far to the side (unseen)
    scans = [np.array([[10.05, 0.05, 0.05, 0], [15.05, 0.05, 0.05, 0], [0.05, 30.05, 0.05, 0]])]
    cfg = VotingConfig(voxel_size_m=0.2)
    vmap = build_voxel_map(_toy_sequence(scans), [0], K, cfg)
    depth = np.full((20, 40), np.inf, dtype=np.float32)
    depth[10, 19] = 10.05  # the wall's pixel (u = 20 - 0.05*20/10.05 -> column 19/20 boundary)
    depth[:, 18:22] = 10.05
    world_to_cam = _camera().T_cam_lidar
    for probs in (_probs(0, 0), _probs(1, 0)):  # the wall is right of centre: class 0 twice
        add_view_votes(vmap, SoftView(_camera(), probs), world_to_cam, depth, cfg)
    np.testing.assert_array_equal(vmap.views[vmap.point_voxel[0]], [2, 0, 0])
    # the hidden voxel lay inside both images, the one to the side inside none
    np.testing.assert_array_equal(vmap.framed[vmap.point_voxel[0]], [2, 2, 0])
    index, conf = voxel_posterior(vmap, cfg)
    voxel = vmap.point_voxel[0]
    assert index[voxel[0]] == 0
    # geometric mean of two identical views (0.8, 0.1, 0.1) normalised = the same distribution
    assert conf[voxel[0]] == pytest.approx(0.8, rel=1e-5)
    assert index[voxel[1]] == -1 and np.isnan(conf[voxel[2]])
    plain = voxel_posterior(vmap, VotingConfig(normalise_by_views=False))[1][voxel[0]]
    assert plain == pytest.approx(0.64 / (0.64 + 0.01 + 0.01), rel=1e-5)


def test_voting_rejects_votes_seen_through_a_voxel():
    # a voxel 5 m in front of the surface the LiDAR sees at its pixel: it held a moving object
    scans = [np.array([[5.05, 0.05, 0.05, 0]])]
    depth = np.full((20, 40), 10.05, dtype=np.float32)
    votes = {}
    for reject in (True, False):
        cfg = VotingConfig(voxel_size_m=0.2, reject_free_space=reject)
        vmap = build_voxel_map(_toy_sequence(scans), [0], K, cfg)
        votes[reject] = add_view_votes(vmap, SoftView(_camera(), _probs(0, 0)),
                                       _camera().T_cam_lidar, depth, cfg)
    assert votes == {True: 0, False: 1}


def test_aggregated_occupancy_marks_scanned_cells():
    scans = [np.array([[10.1, 0.1, 0.1, 0], [20.1, 5.1, -1.0, 0]], dtype=np.float32)]
    seq = _toy_sequence(scans)
    cfg = VotingConfig(voxel_size_m=0.2)
    vmap = build_voxel_map(seq, [0], K, cfg)
    assert vmap.keys.size == 2
    index = fill_unseen(vmap, np.array([2, -1]))  # the never-seen voxel takes its neighbour's class
    np.testing.assert_array_equal(index, [2, 2])
    grid = frame_occupancy(seq, 0, vmap, index)
    assert grid.dtype == np.uint16 and grid.shape == SSC_GRID.dims
    np.testing.assert_array_equal(np.argwhere(grid > 0), SSC_GRID.index_of(scans[0][:, :3]))
    assert set(np.unique(grid[grid > 0]).tolist()) == {15}  # class index 2 = motorcycle, raw 15


def _run_both(seq_dir, out, frames, semantics=("--semantics", "oracle")):
    for method in ("projection", "voting"):
        assert baselines_main([method, "--sequence", str(seq_dir), "--out", str(out / method),
                               "--frames", frames, *semantics]) == 0


def test_baselines_name_their_source(tmp_path, capsys):
    with pytest.raises(SystemExit):  # no silent oracle: the source must be named
        baselines_main(["voting", "--sequence", str(tmp_path), "--out", str(tmp_path / "o")])
    assert "--semantics" in capsys.readouterr().err


def test_baselines_take_the_real_segmenter(kitti_mini, segmenter_model, tmp_path):
    _run_both(kitti_mini, tmp_path, "0:2", ("--semantics", "segmenter", "--segmenter-model",
                                           str(segmenter_model)))
    out = tmp_path / "voting.json"
    assert eval_main(["points", "--gt", str(kitti_mini), "--pred", str(tmp_path / "voting"),
                      "--frames", "0:2", "--no-domains", "--json", str(out)]) == 0
    note = json.loads(out.read_text())["semantics"]
    assert note["source"] == "segmenter"
    assert note["settings"]["model_sha256"] == file_sha256(segmenter_model)
    projection = json.loads((tmp_path / "projection" / "semantics.json").read_text())
    assert projection["config_hash"] == note["config_hash"]  # one 2D input for both


def test_baselines_on_real_sample_are_accepted_by_the_evaluator(kitti_mini, tmp_path, capsys):
    _run_both(kitti_mini, tmp_path, "0:3")
    results = {}
    for method in ("projection", "voting"):
        out = tmp_path / f"{method}.json"
        assert eval_main(["points", "--gt", str(kitti_mini), "--pred", str(tmp_path / method),
                          "--frames", "0:3", "--json", str(out)]) == 0
        results[method] = json.loads(out.read_text())
    proj, vote = (results[m]["sets"]["semantickitti19"] for m in ("projection", "voting"))
    assert 5 < proj["labelled"] < vote["labelled"] < 60  # voting also labels voxels seen earlier
    assert vote["augrc"] < proj["augrc"]
    assert (tmp_path / "voting" / "voxels" / "000000.label").is_file()
    assert "mIoU@65.3" in capsys.readouterr().out


def test_baselines_on_synthetic_scene(synthetic_urban, tmp_path):
    _run_both(synthetic_urban, tmp_path, "0:10")
    for method in ("projection", "voting"):
        pred = read_point_predictions(tmp_path / method, "000000", len(np.fromfile(
            synthetic_urban / "velodyne" / "000000.bin", dtype=np.float32)) // 4)
        assert (pred.index >= 0).any()
    assert eval_main(["points", "--gt", str(synthetic_urban), "--pred", str(tmp_path / "voting"),
                      "--frames", "0:10"]) == 0
    assert read_voxel_prediction(tmp_path / "voting", "000000").max() > 0
    assert eval_main(["occupancy", "--gt", str(synthetic_urban), "--pred",
                      str(tmp_path / "voting"), "--frames", "0:10"]) == 0


def test_views_completion_keeps_the_vote_where_a_view_saw_and_completes_the_rest(
        synthetic_urban, tmp_path):
    frames = "0:6"  # one chunk: the views vote over the same frames as the voting baseline
    for method in ("voting", "views+completion"):
        assert baselines_main([method, "--sequence", str(synthetic_urban), "--out",
                               str(tmp_path / method), "--frames", frames,
                               "--semantics", "oracle"]) == 0
    seen_somewhere = completed_somewhere = False
    for frame in ("000000", "000005"):
        n = len(np.fromfile(synthetic_urban / "velodyne" / f"{frame}.bin", dtype=np.float32)) // 4
        vote = read_point_predictions(tmp_path / "voting", frame, n)
        hybrid = read_point_predictions(tmp_path / "views+completion", frame, n)
        seen = vote.index >= 0
        # the shape checks relabel only vegetation (to trunk) and vehicles (to no object), at a
        # lowered confidence; everything else a view saw keeps the vote
        checked = seen & (hybrid.index != vote.index)
        vehicle = np.isin(vote.index, VEHICLES)
        assert (vehicle | (vote.index == VEGETATION))[checked].all()
        assert not np.isin(hybrid.index[checked & vehicle], OBJECTS).any()
        assert (hybrid.index[checked & ~vehicle] == TRUNK).all()
        np.testing.assert_allclose(hybrid.confidence[checked], vote.confidence[checked]
                                   * DEFAULT_EXTRACT.shapes.confidence_scale, rtol=1e-6)
        kept = seen & ~checked
        np.testing.assert_array_equal(hybrid.raw[kept], vote.raw[kept])
        np.testing.assert_allclose(hybrid.confidence[kept], vote.confidence[kept], rtol=1e-6)
        assert (hybrid.index >= 0).all()  # the completion labels every point no view saw
        seen_somewhere |= bool(seen.any())
        completed_somewhere |= bool((~seen).any())
    assert seen_somewhere and completed_somewhere
    assert eval_main(["points", "--gt", str(synthetic_urban), "--pred",
                      str(tmp_path / "views+completion"), "--frames", frames]) == 0


@pytest.mark.slow
def test_done_when_60_frame_synthetic_report(tmp_path):
    """The issue's end-to-end check: both baselines and the report on a 60-frame synthetic scene."""
    from splatlabel.data.synthetic import generate_sequence

    seq_dir = generate_sequence(tmp_path / "data", preset="urban", seed=0, frames=60)
    _run_both(seq_dir, tmp_path, "0:60")
    out = tmp_path / "report"
    assert eval_main(["report", "--gt", str(seq_dir), "--pred",
                      f"projection={tmp_path / 'projection'}", f"voting={tmp_path / 'voting'}",
                      "--out", str(out)]) == 0
    payload = json.loads((out / "report.json").read_text())["labellers"]
    proj, vote = (payload[m]["points"] for m in ("projection", "voting"))
    for domain in ("all", "camera", "unoccluded"):
        assert vote["domains"][domain]["augrc"] < proj["domains"][domain]["augrc"]
    assert payload["voting"]["occupancy"]["accumulated"]["iou"] > 0
    assert "## Occupancy (SSC)" in (out / "report.md").read_text()
    for name in ("risk_coverage", "class_iou", "bev_voting", "occupancy_voting"):
        assert (out / f"{name}.png").is_file()
