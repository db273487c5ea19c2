"""Manifests: the small records stages pass to each other and commit last into the store.

A unit (one stage applied to one chunk, boundary or frame batch) is committed when its
`_manifest.json` exists; the manifest names the config hash, the digests of the input manifests
and every file written with its size and sha256. A later run skips the unit when all still match.
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from splatlabel.errors import DataError

from .files import ERROR_NAME, MANIFEST_NAME, RUNNING_NAME
from .store import Store
from .units import unit_file, unit_key

MANIFEST_VERSION = 1  # bump when the manifest fields change meaning

# Outcomes of one unit in one run.
DONE = "done"  # computed in this run and committed
SKIPPED = "skipped"  # a matching manifest was already committed; nothing recomputed
FAILED = "failed"  # the stage raised (traceback recorded in the store) or its worker kept dying
BLOCKED = "blocked"  # not run because an input unit failed or was blocked


@dataclass(frozen=True)
class Manifest:
    """What a committed unit is: identity, what it depends on, what it wrote."""

    seq: str  # sequence name
    stage: str  # stage name (split, precompute, train, views, transients, extract, stitch, ...)
    unit: str  # unit name within the stage, e.g. "003" or "003-004" or "000120-000127"
    config_hash: str  # stage_config_hash of the settings it ran with
    inputs: dict[str, str]  # "<stage>/<unit>" of each input -> that manifest's digest
    files: dict[str, dict[str, Any]]  # store path -> {"size": bytes, "sha256": hex}
    meta: dict[str, Any] = field(default_factory=dict)  # small results (chunk table, counts)
    timing: dict[str, Any] = field(default_factory=dict)  # start, duration_s, host (not hashed)
    version: int = MANIFEST_VERSION  # manifest format version

    @property
    def key(self) -> str:
        return unit_key(self.stage, self.unit)

    @functools.cached_property
    def digest(self) -> str:
        """Identity of the content (files and meta): a unit recomputed under new settings that
        writes the same bytes keeps its digest, so its dependants stay valid and are skipped.
        Computed once: every dependant's skip check asks for it, and the split of a long
        sequence is costly to serialise (a manifest is never changed once made)."""
        body = {"seq": self.seq, "stage": self.stage, "unit": self.unit, "files": self.files,
                "meta": self.meta, "version": self.version}
        text = json.dumps(body, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True, indent=1)

    @staticmethod
    def from_json(text: str, where: str) -> Manifest:
        try:
            data = json.loads(text)
            return Manifest(**data)
        except (ValueError, TypeError) as exc:
            raise DataError(where, f"not a valid manifest: {exc}") from exc


@dataclass(frozen=True)
class UnitResult:
    """The outcome of one unit, passed between tasks (small: no arrays)."""

    stage: str  # stage name
    unit: str  # unit name
    status: str  # DONE, SKIPPED, FAILED or BLOCKED
    manifest: Manifest | None = None  # set for DONE and SKIPPED
    error: str | None = None  # one-line reason for FAILED / BLOCKED

    @property
    def key(self) -> str:
        return unit_key(self.stage, self.unit)

    @property
    def ok(self) -> bool:
        return self.status in (DONE, SKIPPED)


def manifest_path(seq: str, stage: str, unit: str) -> str:
    return unit_file(seq, stage, unit, MANIFEST_NAME)


def error_path(seq: str, stage: str, unit: str) -> str:
    return unit_file(seq, stage, unit, ERROR_NAME)


def running_path(seq: str, stage: str, unit: str) -> str:
    """The marker of a running attempt (host, pid, start), deleted when the attempt ends."""
    return unit_file(seq, stage, unit, RUNNING_NAME)


def read_manifest(store: Store, seq: str, stage: str, unit: str) -> Manifest | None:
    """The committed manifest of a unit, None when there is none."""
    rel = manifest_path(seq, stage, unit)
    if not store.exists(rel):
        return None
    return Manifest.from_json(store.read_bytes(rel).decode(), store.full(rel))


def commit_manifest(store: Store, manifest: Manifest) -> None:
    """Write the manifest last (atomically) and clear an old failure record."""
    store.write_bytes(manifest_path(manifest.seq, manifest.stage, manifest.unit),
                      manifest.to_json().encode())
    store.delete(error_path(manifest.seq, manifest.stage, manifest.unit))


def record_error(store: Store, seq: str, stage: str, unit: str, error: dict[str, Any]) -> None:
    """Record a failure (message, traceback, attempt time) beside the unit's files."""
    store.write_bytes(error_path(seq, stage, unit), json.dumps(error, indent=1).encode())


def read_error(store: Store, seq: str, stage: str, unit: str) -> dict[str, Any] | None:
    rel = error_path(seq, stage, unit)
    return json.loads(store.read_bytes(rel)) if store.exists(rel) else None


def manifest_matches(store: Store, manifest: Manifest | None, config_hash: str,
                     inputs: dict[str, str],
                     size_of: Callable[[str], int | None] | None = None) -> bool:
    """True when a committed manifest is still valid for these settings and inputs and its files
    have their recorded sizes (cheap on S3; the driver also compares content hashes when its
    verification asks for them: `files_problem`). size_of: a faster lookup than one request per
    file (the driver passes sizes from one listing of the sequence's folders).
    """
    return (settings_match(manifest, config_hash, inputs)
            and files_problem(manifest, size_of or store.size) is None)


def settings_match(manifest: Manifest | None, config_hash: str, inputs: dict[str, str]) -> bool:
    """True when a committed manifest was made with these settings from these inputs."""
    return (manifest is not None and manifest.version == MANIFEST_VERSION
            and manifest.config_hash == config_hash and manifest.inputs == inputs)


def files_problem(manifest: Manifest, size_of: Callable[[str], int | None],
                  hash_of: Callable[[str], str] | None = None) -> str | None:
    """The first committed file that is missing or does not match the manifest (size, and the
    sha256 when `hash_of` is given), as "path: what differs"; None when all match."""
    for path, info in manifest.files.items():
        size = size_of(path)
        if size is None:
            return f"{path}: missing"
        if size != info["size"]:
            return f"{path}: {size} bytes, the manifest says {info['size']}"
    for path, info in manifest.files.items() if hash_of is not None else ():
        if hash_of(path) != info["sha256"]:
            return f"{path}: content differs from the manifest (sha256)"
    return None


def stored_file(manifest: Manifest, name: str) -> str:
    """The store path of the committed file called `name` (StopIteration when there is none)."""
    return next(rel for rel in manifest.files if rel.endswith(name))


def listed_sizes(store: Store, folders: list[str]) -> dict[str, int]:
    """Store path -> size of every file under `folders`, from one recursive listing each."""
    return {e.path: e.size for folder in folders for e in store.list_files(folder)}


def describe_files(store: Store, paths: list[str]) -> dict[str, dict[str, Any]]:
    """Size and sha256 of committed store files, for a manifest."""
    return {p: {"size": store.size(p), "sha256": store.sha256(p)} for p in sorted(paths)}
