"""What a timing benchmark records about its run beside its figures: the machine's load before
and after (`uptime`), and the JSON result file."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def close_record(result: dict, json_path: Path | None) -> None:
    """Adds and prints the load after the run; writes `result` to json_path when given."""
    result["uptime_after"] = uptime()
    print(f"uptime after: {result['uptime_after']}")
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(result, indent=2) + "\n")
