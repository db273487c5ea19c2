"""Label a recorded sequence with SplatLabel on Ray: 3D point labels, confidences, occupancy.

The command line is derived from the job's configuration tree (pipeline/cli.py): run
`python jobs/label_sequence.py --help`.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout or working dir

from pipeline.cli import job_config, main, parse_args  # noqa: E402

__all__ = ["job_config", "main", "parse_args"]

if __name__ == "__main__":
    sys.exit(main())
