"""Write the generated blocks of benchmarks/README.md from the committed results.

    python benchmarks/render_readme.py          # rewrite every generated block in place
    python benchmarks/render_readme.py --check  # exit 1 when the README differs from that

A generated block is the text between the lines ``<!-- generated:NAME -->`` and
``<!-- /generated -->``;
``readme_blocks.BLOCKS[NAME]`` writes it from ``benchmarks/results/``. Everything outside the
blocks is prose kept as it is. ``tests/test_benchmark_readme.py`` runs the check, so a figure
edited by hand, or a result committed without rendering the README again, fails CI.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from readme_blocks import BLOCKS

from splatlabel.errors import DataError

README = Path(__file__).resolve().with_name("README.md")
RESULTS = Path(__file__).resolve().with_name("results")
# one generated block: its opening marker, body and closing marker, each marker a line of its own
BLOCK = re.compile(r"^(?P<open><!-- generated:(?P<name>[\w-]+) -->\n)(?P<body>.*?)"
                   r"^(?P<close><!-- /generated -->)$", re.DOTALL | re.MULTILINE)
# a marker line left once the blocks are taken out: a block opened or closed without its pair
STRAY_MARKER = re.compile(r"^<!-- /?generated", re.MULTILINE)


def render(text: str, results: Path = RESULTS) -> str:
    """`text` with every generated block written anew from `results`."""
    unknown = sorted({m["name"] for m in BLOCK.finditer(text)} - set(BLOCKS))
    if unknown:
        raise DataError(README, f"generated blocks {unknown} have no writer in readme_blocks")
    if STRAY_MARKER.search(BLOCK.sub("", text)):
        raise DataError(README, "a generated-block marker without its pair")
    return BLOCK.sub(lambda m: m["open"] + BLOCKS[m["name"]](results) + "\n" + m["close"], text)


def stale_blocks(text: str, results: Path = RESULTS) -> list[str]:
    """Names of the blocks of `text` that differ from what `render` writes."""
    fresh = {m["name"]: m["body"] for m in BLOCK.finditer(render(text, results))}
    return [m["name"] for m in BLOCK.finditer(text) if m["body"] != fresh[m["name"]]]


def check(readme: Path = README, results: Path = RESULTS) -> list[str]:
    """Names of the README's blocks that are not what the committed results give (none: it is
    current)."""
    return stale_blocks(readme.read_text(), results)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="benchmarks/render_readme.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--check", action="store_true", help="only compare; exit 1 when it differs")
    args = p.parse_args(argv)
    try:
        if args.check:
            stale = check()
            for name in stale:
                print(f"{README}: block {name} differs from the committed results; run "
                      "python benchmarks/render_readme.py", file=sys.stderr)
            return 1 if stale else 0
        README.write_text(render(README.read_text()))
    except DataError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
