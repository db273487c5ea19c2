"""The camera views' vote per point that cross-checks the confidence (splatlabel.extract.views)."""

from __future__ import annotations

import numpy as np
import pytest

from splatlabel.baselines import VotingConfig
from splatlabel.classes import raw_to_index
from splatlabel.data import open_sequence
from splatlabel.extract import view_labels
from splatlabel.semantics import get_source

FAST = VotingConfig(label_width=320)


@pytest.mark.parametrize("fixture", ["kitti_mini", "synthetic_urban"])
def test_the_views_name_the_true_class_of_the_points_they_saw(fixture, request):
    seq = open_sequence(request.getfixturevalue(fixture))
    source = get_source("oracle", noise="clean")
    window = range(0, 4)
    labels = view_labels(seq, source, window, [1, 3], FAST)
    assert sorted(labels) == [1, 3]
    for i, index in labels.items():
        assert index.shape == (len(seq.scan(i)),) and index.dtype == np.int64
        seen = index >= 0
        # the cameras look forward: part of the 360° sweep only, never all of it
        assert 0.05 < seen.mean() < 0.9
        gt = raw_to_index(seq.semantic(i))
        known = seen & (gt >= 0)
        assert np.mean(index[known] == gt[known]) > 0.8


def test_frames_outside_the_window_are_refused(synthetic_urban):
    seq = open_sequence(synthetic_urban)
    with pytest.raises(ValueError, match=r"frames \[5\] lie outside"):
        view_labels(seq, get_source("oracle", noise="clean"), range(0, 3), [1, 5], FAST)
