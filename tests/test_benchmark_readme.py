"""benchmarks/README.md shows only figures generated from the committed results
(benchmarks/render_readme.py): a hand-edited figure or a result committed without rendering the
README again fails here."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import render_readme  # noqa: E402
from readme_blocks import BLOCKS  # noqa: E402

from splatlabel.errors import DataError  # noqa: E402


def block_names(text: str) -> list[str]:
    return [m["name"] for m in render_readme.BLOCK.finditer(text)]


def test_the_readme_is_what_the_committed_results_give():
    stale = render_readme.check()
    assert stale == [], (f"generated blocks {stale} of benchmarks/README.md are stale: run "
                         "python benchmarks/render_readme.py")


def test_every_block_writer_has_its_place_in_the_readme():
    names = block_names(render_readme.README.read_text())
    assert sorted(set(names)) == sorted(BLOCKS) and len(names) == len(set(names))


def test_a_hand_edited_figure_is_caught_and_rendering_restores_it(tmp_path):
    text = render_readme.README.read_text()
    edited = text.replace("| voting | 7.52 |", "| voting | 7.25 |", 1)
    assert edited != text, "the kitti-real means table no longer has voting's mIoU-19 of 7.52"
    readme = tmp_path / "README.md"
    readme.write_text(edited)
    assert render_readme.check(readme) == ["kitti-real-sequences"]
    assert render_readme.render(edited) == text


def test_prose_outside_the_blocks_is_kept_and_empty_blocks_are_filled():
    text = ("intro\n<!-- generated:checkpoints -->\n<!-- /generated -->\n"
            "outro `<!-- generated:x -->`\n")
    rendered = render_readme.render(text)
    assert rendered.startswith("intro\n<!-- generated:checkpoints -->\nFrom [")
    assert rendered.endswith("<!-- /generated -->\noutro `<!-- generated:x -->`\n")
    assert "| local |" in rendered and render_readme.stale_blocks(text) == ["checkpoints"]


@pytest.mark.parametrize("text, problem", [
    ("<!-- generated:no-such-block -->\n<!-- /generated -->\n", "no writer"),
    ("<!-- generated:checkpoints -->\nno end\n", "without its pair"),
    ("<!-- /generated -->\n", "without its pair"),
])
def test_malformed_blocks_are_refused(text, problem):
    with pytest.raises(DataError, match=problem):
        render_readme.render(text)
