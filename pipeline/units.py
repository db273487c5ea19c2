"""How units are named: the key "<stage>/<unit>" that plans, results and manifests use, the unit
names of chunks and frame batches, and each unit's store directory, files and Ray task name.

Every unit key, unit name and unit path is made here. The strings are the store's format: a
store written before resumes only while they stay the same.
"""

from __future__ import annotations

from collections.abc import Iterable

from .store import sequence_layout

SEQUENCE_UNIT = "all"  # unit name of the stages that run once per sequence (split, evaluate,
# pictures)
KEY_SEPARATOR = "/"  # between a unit's stage and its name in the unit key
CHUNK_DIGITS = 3  # a chunk's unit name is its index, zero-padded: "003"
HOLDER_SEPARATOR = "-"  # between the chunks of a frame batch's name: "000-001-b002"
BATCH_MARK = "b"  # before a frame batch's index within its chunks
BATCH_DIGITS = 3  # a frame batch's index, zero-padded


def unit_key(stage: str, unit: str) -> str:
    """The key of one unit: "precompute/003", "split/all"."""
    return f"{stage}{KEY_SEPARATOR}{unit}"


def parse_key(key: str) -> tuple[str, str]:
    """(stage, unit) of a unit key."""
    stage, unit = key.split(KEY_SEPARATOR, 1)
    return stage, unit


def key_stage(key: str) -> str:
    """The stage of a unit key."""
    return key.split(KEY_SEPARATOR, 1)[0]


def chunk_name(index: int) -> str:
    """The unit name of a chunk's per-chunk units (precompute, train, views, transients)."""
    return f"{index:0{CHUNK_DIGITS}d}"


def chunk_key(stage: str, index: int) -> str:
    """The key of chunk `index`'s unit of a per-chunk stage: "train/003"."""
    return unit_key(stage, chunk_name(index))


def batch_name(holders: Iterable[int], batch: int) -> str:
    """The unit name of a labelling batch: the chunks holding its frames, then its index among
    the batches of those frames ("001-b000", "000-001-b002")."""
    chunks = HOLDER_SEPARATOR.join(chunk_name(h) for h in holders)
    return f"{chunks}{HOLDER_SEPARATOR}{BATCH_MARK}{batch:0{BATCH_DIGITS}d}"


def unit_dir(seq: str, stage: str, unit: str) -> str:
    """The store directory of one unit: work/<seq>/<stage>/<unit>."""
    return f"{sequence_layout(seq)['work']}/{stage}/{unit}"


def unit_file(seq: str, stage: str, unit: str, name: str) -> str:
    """The store path of file (or folder) `name` in one unit's directory."""
    return f"{unit_dir(seq, stage, unit)}/{name}"


def task_name(stage: str, seq: str, unit: str) -> str:
    """The Ray task name of one unit, as the dashboard lists it: "<stage>/<seq>/<unit>"."""
    return f"{stage}/{seq}/{unit}"
