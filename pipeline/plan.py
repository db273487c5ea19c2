"""Planning: the units of one sequence's DAG, in dependency order, from split's chunk table.

split (one unit) runs first; its chunk table gives the rest of the plan:
precompute/<c> -> train/<c>, (with the view check) precompute/<c> -> views/<c> and (with LiDAR
occupancy carved by free space) split -> transients/<c>, then
extract/<c>-b<k> (frames of one chunk; from train/<c>, views/<c> and transients/<c>) and
stitch/<c>-<c+1>-b<k> (overlap frames, from both chunks' models and transients and the first
chunk's views) -> evaluate/all -> pictures/all (PNGs of the labels). Pure: nothing here reads
or writes the store.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from .config import JobConfig, transients_enabled, views_enabled
from .frames import LEFT_OUT_KEY
from .units import SEQUENCE_UNIT, batch_name, chunk_key, chunk_name, unit_key

SPLIT_KEY = unit_key("split", SEQUENCE_UNIT)  # the one unit every plan starts from
LABELLING_STAGES = ("extract", "stitch")  # the stages that write a sequence's labels: frames of
# one chunk, frames of an overlap


@dataclass(frozen=True)
class UnitPlan:
    """One unit to run: which stage, its name, parameters and the units it reads."""

    stage: str  # stage name
    unit: str  # unit name
    params: dict[str, Any]  # given to the stage function as ctx.params
    inputs: tuple[str, ...] = ()  # keys "stage/unit" of its input units
    chunks: tuple[int, ...] = ()  # chunks it belongs to (for --only-chunks)

    @property
    def key(self) -> str:
        return unit_key(self.stage, self.unit)


def split_plan() -> list[UnitPlan]:
    """The plan before the chunks are known: the split unit alone."""
    return [UnitPlan("split", SEQUENCE_UNIT, {})]


def sequence_name(uri: str) -> str:
    """The sequence name: the last component of its directory or URI."""
    return uri.rstrip("/").rsplit("/", 1)[-1]


def frame_holders(chunks: list[Any], count: int) -> list[list[int]]:
    """For each of `count` frames, the indices of the chunks whose range holds it (pure)."""
    return [[c.index for c in chunks if c.start <= i < c.stop] for i in range(count)]


def frame_groups(split_meta: dict[str, Any]) -> dict[tuple[int, ...], list[int]]:
    """Frames grouped by the chunks that hold them: one chunk (interior) or several (overlap)."""
    groups: dict[tuple[int, ...], list[int]] = {}
    for i, holders in enumerate(split_meta["holders"]):
        groups.setdefault(tuple(holders), []).append(i)
    return groups


def plan_chunk_units(split_meta: dict[str, Any], cfg: JobConfig) -> list[UnitPlan]:
    """Every unit after split, in dependency order, from split's chunk table (pure).

    Frames held by one chunk are labelled by `extract` from that chunk's model alone; frames in an
    overlap are labelled by `stitch` from the models of all chunks holding them (aligned and
    blended by splatlabel.extract.StitchedStates), so a failed chunk blocks only its own frames.
    """
    chunks = {c["index"]: c for c in split_meta["chunks"]}
    views, transients = views_enabled(cfg), transients_enabled(cfg)
    units = [u for c in chunks.values() for u in chunk_units(c, views, transients)]
    labelling = labelling_units(split_meta, chunks, cfg.outputs.frames_per_batch, views,
                                transients)
    units += labelling
    if split_meta.get("has_gt") and cfg.evaluate and cfg.only_chunks is None:
        units.append(UnitPlan("evaluate", SEQUENCE_UNIT, {}, tuple(u.key for u in labelling)))
    if cfg.pictures and cfg.only_chunks is None:  # they show the whole sequence's labels
        scored = tuple(u.key for u in units[-1:] if u.stage == "evaluate")  # risk-coverage
        units.append(UnitPlan("pictures", SEQUENCE_UNIT, {},
                              tuple(u.key for u in labelling) + scored))
    return with_left_out(units, split_meta.get(LEFT_OUT_KEY))


def with_left_out(units: list[UnitPlan], left_out: list[dict[str, str]] | None) -> list[UnitPlan]:
    """The units with the frames split left out in their params (their stages open the
    sequence without them; evaluation lists them); unchanged when none was."""
    if not left_out:
        return units
    return [dataclasses.replace(u, params={**u.params, LEFT_OUT_KEY: left_out}) for u in units]


def chunk_units(chunk: dict[str, int], views: bool, transients: bool) -> list[UnitPlan]:
    """precompute, train, (when `views`) the view check and (when `transients`) the free-space
    count of one chunk. Both span all the chunk's frames, so they run once here, not once per
    extract batch. The view check comes after train in the plan so that training, the longest
    unit, is handed a CPU first; the count needs no model, only split, so it runs beside
    precompute and training."""
    index = chunk["index"]
    name, own = chunk_name(index), (index,)
    params = {"chunk": index, "start": chunk["start"], "stop": chunk["stop"]}
    units = [UnitPlan("precompute", name, params, (SPLIT_KEY,), own),
             UnitPlan("train", name, params, (chunk_key("precompute", index),), own)]
    if views:  # the views vote with the soft labels the chunk was trained on
        units.append(UnitPlan("views", name, params, (chunk_key("precompute", index),), own))
    if transients:  # the chunk's scans and poses only
        units.append(UnitPlan("transients", name, params, (SPLIT_KEY,), own))
    return units


def labelling_units(split_meta: dict[str, Any], chunks: dict[int, dict[str, int]], batch: int,
                    views: bool, transients: bool) -> list[UnitPlan]:
    """extract / stitch units in batches of `batch` frames. Their inputs are the models of the
    chunks holding the frames, with the view check the views of the first of them (whose
    labels cross-check the point confidence of a stitch too) and, with free-space carving, the
    transient counts of every one of them (each chunk part carries its own chunk's returns), so
    nothing else blocks them."""
    units = []
    for holders, frames in frame_groups(split_meta).items():
        stage = "extract" if len(holders) == 1 else "stitch"
        inputs = tuple(chunk_key("train", h) for h in holders)
        if views:
            inputs += (chunk_key("views", holders[0]),)
        if transients:
            inputs += tuple(chunk_key("transients", h) for h in holders)
        for k in range(0, len(frames), batch):
            units.append(UnitPlan(
                stage, batch_name(holders, k // batch),
                {"chunk": holders[0], "chunks": [chunks[h] for h in holders],
                 "frames": frames[k:k + batch]}, inputs, holders))
    return sorted(units, key=lambda u: (u.chunks, u.stage, u.unit))


def select_chunks(plan: list[UnitPlan], only: Iterable[int] | None
                  ) -> tuple[list[UnitPlan], list[UnitPlan]]:
    """Split a plan into the units to run and those (of other chunks) to take from the store."""
    if only is None:
        return plan, []
    chosen = set(only)
    run = [u for u in plan if set(u.chunks) & chosen]
    return run, [u for u in plan if not set(u.chunks) & chosen]
