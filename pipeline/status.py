"""`status`: what is done, running, failed or pending per stage and unit (reads the store only)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TextIO

import yaml

from splatlabel.errors import DataError
from splatlabel.eval.predictions import SEMANTICS_NOTE  # in sequences/<seq>/: the 2D source

from .files import CONFIG_FILE, ERROR_NAME, MANIFEST_NAME, PLAN_FILE, RUNNING_NAME
from .frames import LEFT_OUT_KEY, left_out_lines
from .lock import current_driver
from .manifest import read_error, read_manifest, running_path
from .settings import LockConfig
from .store import Store, sequence_layout
from .units import SEQUENCE_UNIT, parse_key, unit_key

STAGE_ORDER = ("split", "precompute", "train", "views", "transients", "extract", "stitch",
               "evaluate", "pictures")  # as planned per chunk, then labelling
DONE, RUNNING, FAILED, PENDING = "done", "running", "failed", "pending"  # states status shows
HASH_SHOWN = 12  # leading hex digits of a stage hash that status prints
STATUS_READERS = 16  # unit files read at once (on S3 each read is a round trip)


@dataclass(frozen=True)
class UnitStatus:
    """The state of one unit as the store shows it."""

    stage: str  # stage name
    unit: str  # unit name
    state: str  # DONE, RUNNING, FAILED or PENDING
    detail: str = ""  # error line, running host, or duration


def listed_units(store: Store, seq: str) -> dict[tuple[str, str], set[str]]:
    """(stage, unit) -> the names of the files directly in its directory (_manifest.json,
    _running.json, _error.json, ...), from one listing of the sequence's work folder: a request
    per thousand files on S3 instead of two or three per unit."""
    work = sequence_layout(seq)["work"]
    units: dict[tuple[str, str], set[str]] = {}
    for entry in store.list_files(work):
        parts = entry.path[len(work) + 1:].split("/")
        if len(parts) >= 3 and parts[0] in STAGE_ORDER:
            names = units.setdefault((parts[0], parts[1]), set())
            if len(parts) == 3:
                names.add(parts[2])
    return units


def planned_units(store: Store, seq: str, listed: Iterable[tuple[str, str]]
                  ) -> list[tuple[str, str]]:
    """(stage, unit) of the last run's plan plus every unit the store holds files of."""
    work = sequence_layout(seq)["work"]
    keys: list[str] = []
    if store.exists(f"{work}/{PLAN_FILE}"):
        keys = json.loads(store.read_bytes(f"{work}/{PLAN_FILE}"))
    pairs = [("split", SEQUENCE_UNIT), *(parse_key(k) for k in keys), *listed]
    return sorted(dict.fromkeys(pairs), key=lambda p: (
        STAGE_ORDER.index(p[0]) if p[0] in STAGE_ORDER else 99, p[1]))


def unit_status(store: Store, seq: str, stage: str, unit: str, names: set[str],
                detailed: bool) -> UnitStatus:
    """A unit's state from the files its directory holds (`names`); its detail (error line,
    running host; with `detailed` also a committed unit's duration) read from them."""
    if MANIFEST_NAME in names:
        if not detailed:
            return UnitStatus(stage, unit, DONE)
        try:
            manifest = read_manifest(store, seq, stage, unit)
        except DataError as exc:
            return UnitStatus(stage, unit, DONE, f"unreadable manifest: {exc.problem}")
        if manifest is not None:
            return UnitStatus(stage, unit, DONE,
                              f"{manifest.timing.get('duration_s', 0.0):.1f} s")
    if RUNNING_NAME in names:
        rel = running_path(seq, stage, unit)
        info = json.loads(store.read_bytes(rel)) if store.exists(rel) else {}
        since = time.time() - float(info.get("start", time.time()))
        return UnitStatus(stage, unit, RUNNING, f"on {info.get('host')} for {since:.0f} s")
    error = read_error(store, seq, stage, unit) if ERROR_NAME in names else None
    if error is not None:
        return UnitStatus(stage, unit, FAILED, error.get("error", ""))
    return UnitStatus(stage, unit, PENDING)


def sequence_status(store: Store, seq: str, detailed: bool = False) -> list[UnitStatus]:
    """Every unit's state (one listing, then only the files of failed and running units and,
    `detailed`, every manifest, read STATUS_READERS at a time)."""
    listed = listed_units(store, seq)
    units = planned_units(store, seq, listed)
    with ThreadPoolExecutor(STATUS_READERS) as pool:
        return list(pool.map(lambda p: unit_status(store, seq, *p, listed.get(p, set()),
                                                   detailed), units))


def semantics_line(store: Store, seq: str) -> str:
    """The 2D source of the sequence's last run, from its semantics note."""
    from splatlabel.semantics.base import describe_line

    rel = f"{sequence_layout(seq)['outputs']}/{SEMANTICS_NOTE}"
    if not store.exists(rel):
        return "not recorded"
    return describe_line(json.loads(store.read_bytes(rel)))


def print_status(rows: list[UnitStatus], seq: str, verbose: bool, out: TextIO,
                 semantics: str = "not recorded") -> None:
    print(f"sequence {seq}", file=out)
    print(f"  2D semantics: {semantics}", file=out)
    print(f"  {'stage':<11}{DONE:>6}{RUNNING:>9}{FAILED:>8}{PENDING:>9}", file=out)
    for stage in STAGE_ORDER:
        mine = [r for r in rows if r.stage == stage]
        if mine:
            counts = [sum(r.state == s for r in mine) for s in (DONE, RUNNING, FAILED, PENDING)]
            row = f"{counts[0]:>6}{counts[1]:>9}{counts[2]:>8}{counts[3]:>9}"
            print(f"  {stage:<11}{row}", file=out)
    for r in rows:
        if verbose or r.state in (FAILED, RUNNING):
            print(f"  {unit_key(r.stage, r.unit)}: {r.state} {r.detail}".rstrip(), file=out)


def print_config(store: Store, seq: str, out: TextIO, full: bool) -> None:
    """Where the last run's resolved settings are, its preset and stage hashes; with `full`,
    the whole file."""
    rel = f"{sequence_layout(seq)['work']}/{CONFIG_FILE}"
    if not store.exists(rel):
        print("  config: not recorded", file=out)
        return
    text = store.read_bytes(rel).decode()
    if full:
        print(f"  config ({rel}):", file=out)
        print("".join(f"    {line}\n" for line in text.splitlines()), end="", file=out)
        return
    tree = yaml.safe_load(text)
    hashes = " ".join(f"{k}={v[:HASH_SHOWN]}" for k, v in tree.get("stage_hashes", {}).items())
    print(f"  config: {rel} (preset {tree.get('preset')}; --config re-runs it)", file=out)
    print(f"  stage hashes: {hashes}", file=out)


def print_run_notes(store: Store, seq: str, out: TextIO) -> None:
    """The driver running the sequence (if any) and the frames its split left out."""
    driver = current_driver(store, seq, LockConfig.lease_s)
    print(f"  driver: {driver.describe() if driver else 'none running'}", file=out)
    split = read_manifest(store, seq, "split", SEQUENCE_UNIT)
    left_out = split.meta.get(LEFT_OUT_KEY, []) if split is not None else []
    if left_out:
        print(f"  frames left out (--skip-bad-frames): {len(left_out)}", file=out)
        for line in left_out_lines(left_out):
            print(f"  {line}", file=out)


def main(argv: list[str] | None = None, out: TextIO = sys.stdout) -> int:
    parser = argparse.ArgumentParser(
        prog="status", description="Print what is done, running, failed and pending per stage "
        "and unit of the sequences in a SplatLabel store (reads only the store's manifests).")
    parser.add_argument("--out", required=True, help="store URI (local path or s3://bucket/prefix)")
    parser.add_argument("--sequence", action="append", help="sequence name(s); default: all")
    parser.add_argument("-v", "--verbose", action="store_true", help="list every unit")
    parser.add_argument("--config", action="store_true", help="print each sequence's resolved "
                        "settings (work/<seq>/config.yaml) in full")
    args = parser.parse_args(argv)
    store = Store(args.out)
    seqs = args.sequence or store.list_dirs("work")
    if not seqs:
        print(f"no sequence in store {args.out}", file=out)
        return 1
    incomplete = False
    for seq in seqs:
        rows = sequence_status(store, seq, detailed=args.verbose)
        print_status(rows, seq, args.verbose, out, semantics_line(store, seq))
        print_config(store, seq, out, args.config)
        print_run_notes(store, seq, out)
        incomplete |= any(r.state != DONE for r in rows)
    return 1 if incomplete else 0


if __name__ == "__main__":
    sys.exit(main())
