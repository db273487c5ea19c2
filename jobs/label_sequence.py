"""Label a recorded sequence with SplatLabel on Ray: 3D point labels, confidences, occupancy.

The command line is generated from the job's configuration tree (pipeline/cli.py): run
`python jobs/label_sequence.py --help`.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout or working dir

from pipeline.cli import build_parser, job_config, main  # noqa: E402

__all__ = ["build_parser", "job_config", "main"]

if __name__ == "__main__":
    sys.exit(main())
