"""Splitting a sequence into overlapping chunks of about `length_s` seconds (one 4D model each).

Rule of :func:`split_chunks` (pure, deterministic):

1. A chunk starting at frame s takes every frame whose timestamp is within `length_s` of frame s's
   (at least ``overlap_frames + 1`` frames, so that consecutive chunks always advance).
2. The next chunk starts ``overlap_frames`` frames before this one stops, so consecutive chunks
   share exactly `overlap_frames` frames (fewer only where a chunk is shorter than that).
3. No tiny tail: when the frames left after a chunk span less than ``min_tail_fraction * length_s``
   seconds (measured from the chunk's last frame to the sequence's last), the chunk absorbs them.
   The last chunk therefore lasts at most ``(1 + min_tail_fraction) * length_s`` (plus one frame
   interval); a sequence shorter than one chunk is one chunk.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np

from splatlabel.errors import ConfigError
from splatlabel.utils.configtree import require

TIME_TOLERANCE_S = (
    1e-6  # timestamps this close to a chunk's end still belong to it (float rounding)
)


@dataclass(frozen=True)
class ChunkConfig:
    """How a sequence is cut into chunks."""

    length_s: float = 20.0
    """Target chunk duration, seconds."""
    overlap_frames: int = 10
    """Frames shared by consecutive chunks (for stitching)."""
    min_tail_fraction: float = 0.5
    """A remainder shorter than this x length_s joins the last chunk."""

    def validate(self, where: str) -> None:
        """Raise ConfigError on settings `split_chunks` refuses, naming the field's path."""
        require(_is_number(self.length_s) and math.isfinite(self.length_s) and self.length_s > 0,
                where, "length_s", "must be > 0 s", self.length_s)
        require(self.overlap_frames >= 0, where, "overlap_frames", "must be >= 0 frames",
                self.overlap_frames)
        require(0.0 <= self.min_tail_fraction <= 1.0, where, "min_tail_fraction",
                "must lie in [0, 1]", self.min_tail_fraction)


@dataclass(frozen=True, eq=False)
class Chunk:
    """Frames ``[start, stop)`` of a sequence, modelled together; time is normalised to [0, 1]."""

    index: int  # position in the list returned by split_chunks
    start: int  # first frame (inclusive), a sequence frame position
    stop: int  # one past the last frame
    times: np.ndarray = field(
        repr=False
    )  # float64 [stop - start] timestamps of the frames, seconds

    def __len__(self) -> int:
        return self.stop - self.start

    @property
    def frames(self) -> range:
        return range(self.start, self.stop)

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return float(self.times[-1] - self.times[0])

    def contains(self, i: int) -> bool:
        return self.start <= i < self.stop

    def normalised_time(self, i: int) -> float:
        """Timestamp of sequence frame i mapped linearly onto [0, 1] over the chunk's span.

        A chunk whose frames share one timestamp maps them all to 0.
        """
        if not self.contains(i):
            raise IndexError(
                f"frame {i} is not in chunk {self.index} (frames {self.start}..{self.stop - 1})"
            )
        return float(self.normalised_times()[i - self.start])

    def normalised_times(self) -> np.ndarray:
        """float64 [len] the chunk's timestamps mapped onto [0, 1]."""
        span = self.duration
        if span <= 0:
            return np.zeros(len(self))
        return (self.times - self.times[0]) / span

    def edge_margin(self, i: int) -> int:
        """Frames between frame i and the nearer end of the chunk (0 at either end)."""
        if not self.contains(i):
            raise IndexError(
                f"frame {i} is not in chunk {self.index} (frames {self.start}..{self.stop - 1})"
            )
        return min(i - self.start, self.stop - 1 - i)


def _validated_times(times: np.ndarray) -> np.ndarray:
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1 or times.size == 0:
        raise ConfigError(f"times must be a non-empty 1-D array, got shape {times.shape}")
    if not np.all(np.isfinite(times)):
        raise ConfigError("times hold NaN or inf")
    if np.any(np.diff(times) < 0):
        raise ConfigError("times must not decrease")
    return times


def _is_number(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _validate_arguments(length_s: float, overlap_frames: int, min_tail_fraction: float) -> None:
    if not (_is_number(length_s) and math.isfinite(length_s) and length_s > 0):
        raise ConfigError(f"length_s must be a positive number of seconds, got {length_s!r}")
    if (
        isinstance(overlap_frames, bool)
        or not isinstance(overlap_frames, (int, np.integer))
        or overlap_frames < 0
    ):
        raise ConfigError(f"overlap_frames must be a non-negative integer, got {overlap_frames!r}")
    if not (_is_number(min_tail_fraction) and 0.0 <= min_tail_fraction <= 1.0):
        raise ConfigError(f"min_tail_fraction must lie in [0, 1], got {min_tail_fraction!r}")


def _chunk_stop(
    times: np.ndarray, start: int, length_s: float, overlap_frames: int, min_tail_s: float
) -> int:
    count = times.size
    within = int(np.searchsorted(times, times[start] + length_s + TIME_TOLERANCE_S, side="right"))
    stop = min(count, max(within, start + overlap_frames + 1))
    if stop < count and times[-1] - times[stop - 1] < min_tail_s:
        stop = count
    return stop


def split_chunks(
    times: np.ndarray,
    length_s: float = ChunkConfig.length_s,
    overlap_frames: int = ChunkConfig.overlap_frames,
    min_tail_fraction: float = ChunkConfig.min_tail_fraction,
) -> list[Chunk]:
    """Consecutive overlapping chunks covering every frame (rule in the module docstring).

    times: float64 [F] non-decreasing timestamps in seconds.
    """
    times = _validated_times(times)
    _validate_arguments(length_s, overlap_frames, min_tail_fraction)
    chunks: list[Chunk] = []
    start = 0
    while True:
        stop = _chunk_stop(
            times, start, float(length_s), int(overlap_frames), min_tail_fraction * length_s
        )
        chunks.append(Chunk(len(chunks), start, stop, times[start:stop].copy()))
        if stop == times.size:
            return chunks
        start = stop - int(overlap_frames)


def chunks_for(times: np.ndarray, config: ChunkConfig) -> list[Chunk]:
    """:func:`split_chunks` of frame times [F] (seconds) with the settings of `config`."""
    return split_chunks(times, config.length_s, config.overlap_frames, config.min_tail_fraction)


def central_chunk_for_frame(chunks: list[Chunk], i: int) -> Chunk:
    """The chunk in which frame i lies farthest from a chunk end (ties: the earlier chunk).

    Used by stitching: in an overlap, each frame is taken from the chunk whose model saw the most
    context on both sides of it.
    """
    holding = [c for c in chunks if c.contains(i)]
    if not holding:
        raise IndexError(f"frame {i} lies in none of the {len(chunks)} chunks")
    return max(holding, key=lambda c: (c.edge_margin(i), -c.index))
