"""The chunk-length benchmark (benchmarks/chunk_length.py): a real sequence cut to its last
frames reads as those frames of the whole one, and the margins are SplatLabel's seed mean
minus views+completion."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import chunk_length  # noqa: E402

from splatlabel.data import open_sequence  # noqa: E402


def test_a_cut_sequence_is_the_last_frames_of_the_whole_one(kitti_real, tmp_path):
    source = kitti_real[0]
    whole = open_sequence(source)
    kept = chunk_length.cut_sequence(source, tmp_path / source.name, 3)
    cut = open_sequence(tmp_path / source.name)
    assert kept == whole.frame_ids[-3:] == cut.frame_ids
    offset = len(whole.frame_ids) - 3
    for i in range(3):
        np.testing.assert_array_equal(cut.scan(i), whole.scan(offset + i))
        np.testing.assert_array_equal(cut.semantic(i), whole.semantic(offset + i))
        np.testing.assert_allclose(cut.pose(i), whole.pose(offset + i))
        np.testing.assert_array_equal(cut.image(i, 2), whole.image(offset + i, 2))
        assert cut.times[i] == pytest.approx(whole.times[offset + i])
    with pytest.raises(SystemExit, match="cannot keep"):
        chunk_length.cut_sequence(source, tmp_path / "more", len(whole.frame_ids) + 1)


def test_margins_are_the_seed_mean_minus_views_completion():
    def run(augrc: float, share: float) -> dict[str, float]:
        return {k: (share if k == "camera_share" else augrc) for k in chunk_length.MEASURES}

    by_length = {length: {chunk_length.SPLATLABEL: [run(30.0, 40.0), run(32.0, 40.0)],
                          chunk_length.HYBRID: [run(33.0, 45.0)]}
                 for length in chunk_length.LENGTHS}
    margins = chunk_length.margins(by_length)
    assert margins["whole"]["augrc_all"] == pytest.approx(-2.0)
    assert margins["cut"]["camera_share"] == pytest.approx(40.0)  # SplatLabel's own share


def test_the_whole_runs_frames_are_those_the_cut_labels():
    ids = [f"{i:06d}" for i in range(10)]
    frames = [0, 2, 4, 5, 6, 7, 8, 9]  # labelled positions of the whole sequence
    assert chunk_length.matching_frames(ids, frames, ["000005", "000007"]) == [3, 5]
    with pytest.raises(SystemExit, match="000003"):
        chunk_length.matching_frames(ids, frames, ["000003"])


def test_an_out_folder_made_with_other_settings_is_refused(tmp_path):
    chunk_length.check_settings(tmp_path, 5, "0,1")
    chunk_length.check_settings(tmp_path, 5, "0,1")  # the same request reuses it
    with pytest.raises(SystemExit, match="was made with"):
        chunk_length.check_settings(tmp_path, 3, "0,1")
    with pytest.raises(SystemExit, match="was made with"):
        chunk_length.check_settings(tmp_path, 5, "0")
