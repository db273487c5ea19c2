"""The fusion's headroom measures (benchmarks/fusion_headroom.py) on hand-made points."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import fusion_headroom as fh  # noqa: E402

from splatlabel.classes import NUM_CLASSES  # noqa: E402

CAR, ROAD, SIDEWALK = 0, 8, 10  # class indices


def distribution(classes: list[int], top: float) -> np.ndarray:
    """[N, K] rows with `top` on each row's class and the rest spread evenly."""
    rows = np.full((len(classes), NUM_CLASSES), (1 - top) / (NUM_CLASSES - 1), np.float32)
    rows[np.arange(len(classes)), classes] = top
    return rows


def points(gt: list[int], gaussian: list[int], views: list[int],
           top_g: float = 0.6, top_v: float = 0.8) -> fh.SeenPoints:
    """Seen points whose views keep `top_v` on their class and 0.01 on the next two classes."""
    classes = np.stack([np.array(views) + k for k in range(3)], axis=1) % NUM_CLASSES
    probs = np.tile(np.float32([top_v, 0.01, 0.01]), (len(views), 1))
    return fh.SeenPoints(np.array(gt), np.array(views), np.ones(len(gt), bool),
                         *fh.experts(distribution(gaussian, top_g), classes, probs))


def test_gate_features_read_each_experts_maximum_margin_and_their_agreement():
    g, v = distribution([CAR, ROAD], 0.6), distribution([CAR, SIDEWALK], 0.8)
    features = fh.gate_features(g, v)
    assert features.shape == (2, 6)
    np.testing.assert_allclose(features[:, 0], 1.0)
    np.testing.assert_allclose(features[:, 1], 0.6)
    np.testing.assert_allclose(features[:, 2], 0.8)
    assert features[:, 5].tolist() == [1.0, 0.0]


def test_the_oracle_bounds_both_experts_and_the_product_follows_the_surer_one():
    gt = [CAR, ROAD, SIDEWALK, ROAD]
    run = points(gt, gaussian=[CAR, SIDEWALK, SIDEWALK, ROAD], views=[ROAD, ROAD, ROAD, ROAD])
    gates = {fh.ROWS[3]: fh.fit_gate([run], with_bias=False),
             fh.ROWS[4]: fh.fit_gate([run], with_bias=True)}
    result = fh.figures(run, gates)
    assert result["oracle of the two"] == pytest.approx(100.0 * 3 / 19)  # every class right
    assert result["oracle of the two"] >= max(result["views alone"], result["Gaussians alone"])
    assert result["product (pipeline weight)"] == pytest.approx(result["views alone"])  # 0.8 > 0.6
    assert result["gate + class bias (LOSO)"] >= result["views alone"]  # fitted on this run
