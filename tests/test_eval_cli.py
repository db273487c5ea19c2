"""The ``python -m splatlabel.eval`` command line: JSON layout (docs/FORMATS.md), tables, report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from splatlabel.classes import is_moving_raw, raw_to_index
from splatlabel.data import open_sequence
from splatlabel.eval.__main__ import main, parse_frames, parse_labellers
from splatlabel.eval.domains import DomainConfig, domain_masks
from splatlabel.eval.predictions import write_point_predictions

FRAMES = "0:3"


def _write_perfect(seq_dir, out, constant: bool = False) -> None:
    """Ground truth as predictions; confidence random (or constant) per point."""
    seq = open_sequence(seq_dir)
    rng = np.random.default_rng(0)
    for i in range(3):
        raw = seq.semantic(i)
        conf = np.ones(raw.size) if constant else rng.random(raw.size)
        conf = conf.astype(np.float32)
        write_point_predictions(out, seq.frame_ids[i], raw, conf)


def test_points_json_layout_and_perfect_labeller(kitti_mini, tmp_path, capsys):
    _write_perfect(kitti_mini, tmp_path / "perfect")
    out = tmp_path / "points.json"
    assert main(["points", "--gt", str(kitti_mini), "--pred", str(tmp_path / "perfect"),
                 "--frames", FRAMES, "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert set(result) >= {"num_points", "sets", "domains"}
    assert set(result["sets"]) == {"semantickitti19", "merged11", "categories6"}
    k19 = result["sets"]["semantickitti19"]
    assert set(k19) >= {"miou", "iou", "augrc", "augrc_per_class", "at_recall"}
    assert set(k19["at_recall"]) == {"65.3", "47.32"}
    assert set(k19["at_recall"]["65.3"]) >= {"miou", "iou", "recall"}
    assert set(result["domains"]) == {"all", "camera", "unoccluded", "own_view", "moving"}
    assert set(result["domains"]["camera"]) >= {"recall", "augrc"}
    assert k19["augrc"] == pytest.approx(0.0) and k19["miou_present"] == pytest.approx(100.0)
    for name in ("merged11", "categories6"):  # both sides remapped once, still perfect
        assert result["sets"][name]["miou_present"] == pytest.approx(100.0)
        assert result["sets"][name]["augrc"] == pytest.approx(0.0)
    # official mean: classes absent from the three frames count as 0
    absent = sum(v == 0 for v in k19["iou"].values())
    assert k19["miou"] == pytest.approx(100 * (19 - absent) / 19)
    assert k19["at_recall"]["65.3"]["recall"] <= 65.3
    domains = result["domains"]
    assert 0 < domains["unoccluded"]["recall"] <= domains["camera"]["recall"] < 100
    assert 0 < domains["own_view"]["recall"] <= domains["unoccluded"]["recall"]
    raw = np.concatenate([open_sequence(kitti_mini).semantic(i) for i in range(3)])
    gt = raw_to_index(raw)
    assert result["num_points"] == int((gt >= 0).sum())
    moving = is_moving_raw(raw)[gt >= 0]  # the ground truth's moving points, whatever the views
    assert domains["moving"]["num_points"] == int(moving.sum()) > 0  # 00 has moving cars
    assert domains["moving"]["accuracy"] == pytest.approx(100.0)
    assert domains["moving"]["miou_present"] == pytest.approx(100.0)
    assert "| labeller |" in capsys.readouterr().out


def test_constant_confidence_gives_half_of_one_minus_miou(kitti_mini, tmp_path):
    seq = open_sequence(kitti_mini)
    out = tmp_path / "const"
    for i in range(3):
        raw = seq.semantic(i).copy()
        raw[::3] = 40  # a third of the points claim "road"
        write_point_predictions(out, seq.frame_ids[i], raw, np.full(raw.size, 0.7, np.float32))
    json_path = tmp_path / "c.json"
    assert main(["points", "--gt", str(kitti_mini), "--pred", str(out), "--frames", FRAMES,
                 "--no-domains", "--json", str(json_path)]) == 0
    k19 = json.loads(json_path.read_text())["sets"]["semantickitti19"]
    assert k19["augrc"] == pytest.approx((100 - k19["miou_present"]) / 2, abs=1e-6)
    assert k19["at_recall"]["65.3"]["recall"] == 0.0  # one tie group: nothing fits below 100 %


def test_domains_subsampled_candidates_are_a_subset(kitti_mini):
    seq = open_sequence(kitti_mini)
    frames = list(range(6))
    dense = domain_masks(seq, frames, DomainConfig(candidate_stride=1))
    sparse = domain_masks(seq, frames, DomainConfig(candidate_stride=3))
    for name in ("camera", "unoccluded"):
        for d, s in zip(dense[name], sparse[name], strict=True):
            assert not (s & ~d).any()
    cam = np.concatenate(dense["camera"])
    unocc = np.concatenate(dense["unoccluded"])
    own = np.concatenate(dense["own_view"])
    assert not (unocc & ~cam).any() and unocc.sum() < cam.sum()
    # seen by its own frame is a special case of seen by some frame
    assert not (own & ~unocc).any() and 0 < own.sum() < unocc.sum()


def test_report_writes_markdown_json_and_figures(kitti_mini, tmp_path):
    _write_perfect(kitti_mini, tmp_path / "perfect")
    _write_perfect(kitti_mini, tmp_path / "flat", constant=True)
    out = tmp_path / "report"
    assert main(["report", "--gt", str(kitti_mini), "--pred", f"perfect={tmp_path / 'perfect'}",
                 f"flat={tmp_path / 'flat'}", "--frames", FRAMES, "--out", str(out)]) == 0
    markdown = (out / "report.md").read_text()
    assert "## Summary" in markdown and "perfect" in markdown and "flat" in markdown
    payload = json.loads((out / "report.json").read_text())
    assert set(payload["labellers"]) == {"perfect", "flat"}
    for name in ("risk_coverage.png", "class_iou.png", "bev_perfect.png", "bev_flat.png"):
        assert (out / name).stat().st_size > 10_000


def test_cli_errors_name_the_problem(kitti_mini, tmp_path, capsys):
    assert main(["points", "--gt", str(kitti_mini), "--pred", str(tmp_path / "none"),
                 "--frames", FRAMES]) == 2
    assert "prediction file is missing" in capsys.readouterr().err
    assert main(["points", "--gt", str(kitti_mini), "--pred", str(tmp_path),
                 "--recall", "120"]) == 2
    assert parse_frames("2:5", 10) == [2, 3, 4] and parse_frames(None, 3) is None
    assert parse_labellers(["a=/x", "/y/b"]) == {"a": Path("/x"), "b": Path("/y/b")}
