"""Parquet stores of per-(frame, camera) 2D maps: soft semantics and virtual LiDAR depth.

Layout (one or more ``*.parquet`` files per store; a store path is a file or a directory of them):

* one **row per (frame, camera)**, written as its own row group so a reader fetches one map without
  decoding the others; columns ``frame_id`` (string, e.g. "000042"), ``camera`` (string: "2" for a
  real camera, any name such as "v0" for a virtual one), ``height``, ``width``, ``channels``
  (int32), ``count`` (int64: values stored), ``data`` and ``index`` (binary);
* **semantics** (kind ``semantics``): ``data`` is the float16 ``[K, h, w]`` distribution in C order,
  byte-split (all low bytes, then all high bytes — groups similar bytes so zstd compresses them far
  better); ``index`` is empty;
* **virtual depth** (kind ``depth``): stored sparse: ``index`` holds the flat indices of the pixels
  with depth as uint32 *differences* from the previous one (first from 0; small numbers compress
  well), ``data`` their depth in metres (float32, exact, byte-split in 4 planes); every other pixel
  is 0 = no depth; the sparser the views, the more this saves over a dense byte-split float32
  map;
* file metadata (Parquet key-value): ``splatlabel.kind``, ``splatlabel.layout`` (version),
  ``splatlabel.classes`` (JSON list), ``splatlabel.config_hash``, ``splatlabel.source`` and
  ``splatlabel.source_settings`` (JSON: what made the maps, e.g. a segmenter's model sha256 and
  class map).

Readers return exactly what was written: the float16 values (as float16) and the float32 depths.
Files are written to a temporary name and renamed, so a crashed writer leaves no half file behind.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from splatlabel.classes import SEMANTICKITTI19
from splatlabel.errors import ConfigError, DataError
from splatlabel.semantics.base import SemanticSource, check_classes, check_size, register_source
from splatlabel.utils.zbuffer import nearest_depth

LAYOUT_VERSION = "1"
KIND_SEMANTICS = "semantics"
KIND_DEPTH = "depth"
META_PREFIX = "splatlabel."
SCHEMA = pa.schema([
    ("frame_id", pa.string()), ("camera", pa.string()), ("height", pa.int32()),
    ("width", pa.int32()), ("channels", pa.int32()), ("count", pa.int64()),
    ("data", pa.binary()), ("index", pa.binary()),
])
KEY_COLUMNS = ["frame_id", "camera"]


@dataclass(frozen=True)
class StoreConfig:
    """How maps are compressed."""

    compression: str = "zstd"  # Parquet codec
    compression_level: int = 3  # zstd level (3 = its default speed/size balance)
    byte_split: bool = True  # split float16 bytes into planes before compression
    # float16 mantissa bits kept (10 = exact float16; fewer rounds probabilities to nearest, e.g.
    # 8 bits: error <= 1e-3, smaller files for noisy maps); readers return the rounded values

    mantissa_bits: int = 10


DEFAULT_STORE = StoreConfig()


FLOAT16_MANTISSA_BITS = 10


def split_bytes(values: np.ndarray, dtype: str = "<f2") -> bytes:
    """1-D array -> its little-endian bytes as planes: every value's byte 0, then byte 1, ..."""
    raw = np.ascontiguousarray(values, dtype=dtype).view(np.uint8)
    return raw.reshape(-1, np.dtype(dtype).itemsize).T.tobytes()


def join_bytes(blob: bytes, count: int, dtype: str = "<f2") -> np.ndarray:
    """Inverse of split_bytes: array [count] of ``dtype``."""
    planes = np.frombuffer(blob, dtype=np.uint8).reshape(np.dtype(dtype).itemsize, count)
    return np.ascontiguousarray(planes.T).view(dtype).reshape(count)


def round_mantissa(values: np.ndarray, bits: int) -> np.ndarray:
    """float16 [N] (finite, >= 0) rounded to nearest with ``bits`` mantissa bits kept."""
    if not 0 <= bits <= FLOAT16_MANTISSA_BITS:
        raise ConfigError(f"mantissa_bits must be in 0..{FLOAT16_MANTISSA_BITS}, got {bits}")
    drop = FLOAT16_MANTISSA_BITS - bits
    if drop == 0:
        return values
    # Adding half an ulp then truncating rounds to nearest; a carry into the exponent is correct.
    raw = values.view(np.uint16).astype(np.uint32) + (1 << (drop - 1))
    return ((raw >> drop) << drop).astype(np.uint16).view(np.float16)


def _row(frame_id: str, camera: Any, shape: tuple[int, int, int], count: int, data: bytes,
         index: bytes) -> dict[str, list]:
    channels, height, width = shape
    return {"frame_id": [str(frame_id)], "camera": [str(camera)], "height": [height],
            "width": [width], "channels": [channels], "count": [count], "data": [data],
            "index": [index]}


class MapStoreWriter:
    """Writes one store file row by row; use as a context manager (renames into place on exit)."""

    def __init__(self, path: str | Path, kind: str, *, classes: tuple[str, ...] = (),
                 config_hash: str = "", source: str = "", source_settings: str = "{}",
                 config: StoreConfig = DEFAULT_STORE):
        if kind not in (KIND_SEMANTICS, KIND_DEPTH):
            raise ConfigError(f"unknown store kind {kind!r}")
        self.path, self.kind, self.classes, self.config = Path(path), kind, tuple(classes), config
        meta = {"kind": kind, "layout": LAYOUT_VERSION, "classes": json.dumps(list(classes)),
                "config_hash": config_hash, "source": source, "source_settings": source_settings,
                "byte_split": json.dumps(config.byte_split),
                "mantissa_bits": str(config.mantissa_bits)}
        schema = SCHEMA.with_metadata({META_PREFIX + k: v for k, v in meta.items()})
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self._writer = pq.ParquetWriter(self._tmp, schema, compression=config.compression,
                                        compression_level=config.compression_level,
                                        use_dictionary=False)
        self._keys: set[tuple[str, str]] = set()
        self.rows = 0

    def _write(self, row: dict[str, list]) -> None:
        key = (row["frame_id"][0], row["camera"][0])
        if key in self._keys:
            raise ConfigError(f"{self.path}: frame {key[0]} camera {key[1]} written twice")
        self._keys.add(key)
        self._writer.write_table(pa.Table.from_pydict(row, schema=self._writer.schema))
        self.rows += 1

    def add_semantics(self, frame_id: str, camera: Any, probs: np.ndarray) -> None:
        """Store a distribution float [K, h, w] (as float16) for (frame_id, camera)."""
        if self.kind != KIND_SEMANTICS:
            raise ConfigError(f"{self.path} is a {self.kind} store")
        probs = np.asarray(probs)
        if probs.ndim != 3 or probs.shape[0] != len(self.classes):
            raise ConfigError(f"{self.path}: probabilities must be [{len(self.classes)}, h, w], "
                              f"got {list(probs.shape)}")
        half = round_mantissa(probs.astype(np.float16).ravel(), self.config.mantissa_bits)
        data = split_bytes(half) if self.config.byte_split else half.tobytes()
        self._write(_row(frame_id, camera, probs.shape, half.size, data, b""))

    def add_depth(self, frame_id: str, camera: Any, depth: np.ndarray) -> None:
        """Store a depth map float [h, w] (0 = none; sparse, float32) for (frame_id, camera)."""
        if self.kind != KIND_DEPTH:
            raise ConfigError(f"{self.path} is a {self.kind} store")
        depth = np.asarray(depth, dtype=np.float32)
        if depth.ndim != 2:
            raise ConfigError(f"{self.path}: depth must be [h, w], got {list(depth.shape)}")
        flat = depth.ravel()
        index = np.flatnonzero(flat)
        steps = np.diff(index, prepend=0).astype("<u4")
        row = _row(frame_id, camera, (1, *depth.shape), index.size,
                   split_bytes(flat[index], "<f4"), steps.tobytes())
        self._write(row)

    def close(self) -> Path:
        self._writer.close()
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        self._writer.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> MapStoreWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


@dataclass(frozen=True)
class _Location:
    file: int  # position in MapStore.files
    row_group: int  # row group in that file
    row: int  # row inside the row group


def store_files(path: str | Path) -> list[Path]:
    """The Parquet files of a store: the file itself or every ``*.parquet`` in the directory."""
    path = Path(path)
    if path.is_file():
        return [path]
    if path.is_dir():
        files = sorted(p for p in path.rglob("*.parquet") if not p.name.startswith("."))
        if files:
            return files
        raise DataError(path, "store directory holds no .parquet files")
    raise DataError(path, "store not found")


def _open_parquet(path: Path) -> pq.ParquetFile:
    try:
        return pq.ParquetFile(path)
    except (pa.ArrowException, OSError) as err:
        raise DataError(path, f"not a readable Parquet file ({err})") from err


def _file_metadata(path: Path, pf: pq.ParquetFile) -> dict[str, str]:
    raw = pf.schema_arrow.metadata or {}
    meta = {k.decode()[len(META_PREFIX):]: v.decode() for k, v in raw.items()
            if k.decode().startswith(META_PREFIX)}
    if "kind" not in meta or "classes" not in meta:
        raise DataError(path, "not a SplatLabel map store (no splatlabel.kind / classes metadata)")
    if meta.get("layout") != LAYOUT_VERSION:
        raise DataError(path, f"store layout {meta.get('layout')!r}, this reader reads "
                        f"{LAYOUT_VERSION!r}")
    if not set(SCHEMA.names) <= set(pf.schema_arrow.names):
        raise DataError(path, f"store columns {pf.schema_arrow.names} lack some of {SCHEMA.names}")
    return meta


class MapStore:
    """Reads a store (file or directory); ``read(frame_id, camera)`` returns one map.

    With ``kind`` given, a directory's files of the other kind are skipped (a precompute directory
    holds both), and a single file of the other kind is a DataError.
    """

    def __init__(self, path: str | Path, kind: str | None = None):
        self.path = Path(path)
        files = store_files(path)
        opened = [(f, _open_parquet(f)) for f in files]
        metas = [(f, pf, _file_metadata(f, pf)) for f, pf in opened]
        if kind is not None:
            metas = [m for m in metas if m[2]["kind"] == kind]
            if not metas:
                found = sorted({_file_metadata(f, pf)["kind"] for f, pf in opened})
                raise DataError(self.path, f"expected a {kind} store, found {', '.join(found)}")
        for key in ("kind", "classes", "config_hash"):
            values = {m[2].get(key) for m in metas}
            if len(values) > 1:
                raise DataError(self.path, f"store files disagree on {key}: {sorted(values)}")
        self.files = [f for f, _, _ in metas]
        self._parquet = [pf for _, pf, _ in metas]
        self._byte_split = [json.loads(m.get("byte_split", "true")) for _, _, m in metas]
        first = metas[0][2]
        self.kind = first["kind"]
        self.classes = tuple(json.loads(first["classes"]))
        self.config_hash = first.get("config_hash", "")
        self.source = first.get("source", "")
        self.source_settings = json.loads(first.get("source_settings", "{}"))
        self._index = self._build_index()

    def _build_index(self) -> dict[tuple[str, str], _Location]:
        index: dict[tuple[str, str], _Location] = {}
        for f, pf in enumerate(self._parquet):
            for g in range(pf.num_row_groups):
                keys = self._read_group(f, g, KEY_COLUMNS)
                for r, key in enumerate(zip(keys["frame_id"], keys["camera"], strict=True)):
                    if key in index:
                        raise DataError(self.files[f], f"frame {key[0]} camera {key[1]} is "
                                        "stored twice in the store")
                    index[key] = _Location(f, g, r)
        return index

    def _read_group(self, f: int, g: int, columns: list[str]) -> dict[str, list]:
        try:
            return self._parquet[f].read_row_group(g, columns=columns).to_pydict()
        except (pa.ArrowException, OSError) as err:
            raise DataError(self.files[f], f"row group {g} is unreadable ({err})") from err

    def keys(self) -> list[tuple[str, str]]:
        """(frame_id, camera) of every stored map, sorted."""
        return sorted(self._index)

    def __contains__(self, key: tuple[str, Any]) -> bool:
        return (str(key[0]), str(key[1])) in self._index

    def __len__(self) -> int:
        return len(self._index)

    def _row(self, frame_id: str, camera: Any) -> tuple[int, dict[str, Any]]:
        key = (str(frame_id), str(camera))
        if key not in self._index:
            raise DataError(self.path, f"no {self.kind} map for frame {key[0]} camera {key[1]}")
        loc = self._index[key]
        group = self._read_group(loc.file, loc.row_group, SCHEMA.names)
        return loc.file, {name: group[name][loc.row] for name in SCHEMA.names}

    def read(self, frame_id: str, camera: Any) -> np.ndarray:
        """Semantics: float16 [K, h, w]; depth: float32 [h, w] (0 = none). Exactly as written."""
        f, row = self._row(frame_id, camera)
        if self.kind == KIND_SEMANTICS:
            return self._decode_semantics(self.files[f], row, self._byte_split[f])
        return self._decode_depth(self.files[f], row)

    def _decode_semantics(self, path: Path, row: dict[str, Any], byte_split: bool) -> np.ndarray:
        shape = (row["channels"], row["height"], row["width"])
        count = int(np.prod(shape))
        if row["count"] != count or len(row["data"]) != 2 * count or shape[0] != len(self.classes):
            raise DataError(path, f"frame {row['frame_id']} camera {row['camera']}: "
                            f"{len(row['data'])} data bytes do not match shape {list(shape)}")
        if byte_split:
            return join_bytes(row["data"], count).reshape(shape)
        return np.frombuffer(row["data"], dtype="<f2").reshape(shape).copy()

    def _decode_depth(self, path: Path, row: dict[str, Any]) -> np.ndarray:
        h, w, n = row["height"], row["width"], row["count"]
        if len(row["data"]) != 4 * n or len(row["index"]) != 4 * n:
            raise DataError(path, f"frame {row['frame_id']} camera {row['camera']}: sparse depth "
                            f"sizes do not match its {n} values")
        index = np.cumsum(np.frombuffer(row["index"], dtype="<u4"), dtype=np.int64)
        if n and int(index[-1]) >= h * w:
            raise DataError(path, f"frame {row['frame_id']} camera {row['camera']}: pixel index "
                            f"beyond the {w}x{h} image")
        depth = np.zeros(h * w, dtype=np.float32)
        depth[index] = join_bytes(row["data"], n, "<f4")
        return depth.reshape(h, w)


def open_store(path: str | Path, kind: str) -> MapStore:
    """A MapStore of the given kind: a file of that kind or a directory's files of that kind."""
    return MapStore(path, kind)


def write_semantics(path: str | Path, items: Iterable[tuple[str, Any, np.ndarray]], *,
                    classes: tuple[str, ...], config_hash: str, source: str = "",
                    source_settings: dict[str, Any] | None = None,
                    config: StoreConfig = DEFAULT_STORE) -> Path:
    """Write (frame_id, camera, probs [K, h, w]) items to one semantics file."""
    settings = json.dumps(source_settings or {}, sort_keys=True, default=str)
    with MapStoreWriter(path, KIND_SEMANTICS, classes=classes, config_hash=config_hash,
                        source=source, source_settings=settings, config=config) as writer:
        for frame_id, camera, probs in items:
            writer.add_semantics(frame_id, camera, probs)
    return Path(path)


def write_depth(path: str | Path, items: Iterable[tuple[str, Any, np.ndarray]], *,
                config_hash: str = "", config: StoreConfig = DEFAULT_STORE) -> Path:
    """Write (frame_id, camera, depth [h, w], 0 = none) items to one depth file."""
    with MapStoreWriter(path, KIND_DEPTH, config_hash=config_hash, config=config) as writer:
        for frame_id, camera, depth in items:
            writer.add_depth(frame_id, camera, depth)
    return Path(path)


# --- The "parquet" source and the precompute step ---------------------------------------------

SEMANTICS_FILE = "semantics.parquet"  # file names precompute_chunk writes in its output directory
DEPTH_FILE = "virtual_depth.parquet"
MIN_VIRTUAL_DEPTH_M = 0.1  # LiDAR returns closer than this to a virtual camera are dropped


class ParquetSource(SemanticSource):
    """Serves distributions precomputed into a semantics store.

    The stored float16 values are returned as float32, renormalised over K (float16 rounding moves
    sums by up to ~1e-3); a request at another size is bilinearly resized first.
    """

    name = "parquet"

    def __init__(self, store: MapStore, classes: tuple[str, ...]):
        if store.classes != classes:
            raise ConfigError(f"semantics store {store.path} holds classes {list(store.classes)}, "
                              f"the job uses {list(classes)}: precompute the store again")
        self.store, self.classes = store, classes

    def predict_frame(self, seq: Any, i: int, cam: int,
                      size: tuple[int, int] | None = None) -> np.ndarray:
        """float32 [K, h, w] of frame position i, camera cam, looked up by frame id."""
        probs = self.store.read(seq.frame_ids[i], cam).astype(np.float32)
        w, h = check_size(size, (probs.shape[2], probs.shape[1]))
        if (w, h) != (probs.shape[2], probs.shape[1]):
            hwk = cv2.resize(np.ascontiguousarray(probs.transpose(1, 2, 0)), (w, h),
                             interpolation=cv2.INTER_LINEAR)
            probs = hwk.reshape(h, w, -1).transpose(2, 0, 1)
        probs = np.clip(probs, 0.0, None)
        total = probs.sum(axis=0, keepdims=True)
        return np.where(total > 0, probs / np.maximum(total, 1e-12), 1.0 / len(self.classes)
                        ).astype(np.float32)

    def settings(self) -> dict[str, Any]:
        return {"stored_config_hash": self.store.config_hash, "stored_source": self.store.source}

    def describe(self) -> dict[str, Any]:
        """As every source, plus the description of the source that made the stored maps."""
        return {**super().describe(), "stored": {"source": self.store.source,
                                                 "settings": self.store.source_settings}}


@register_source("parquet")
def make_parquet(store: str | Path | None = None, classes: tuple[str, ...] | None = None,
                 config_hash: str | None = None, **unused: Any) -> ParquetSource:
    """``get_source("parquet", store=PATH, classes=..., config_hash=EXPECTED)``."""
    if unused:
        raise ConfigError(f"unknown options for the parquet source: {', '.join(sorted(unused))}")
    if store is None:
        raise ConfigError("the parquet source needs store=PATH (--parquet-store)")
    opened = open_store(store, KIND_SEMANTICS)
    if config_hash is not None and opened.config_hash != config_hash:
        raise ConfigError(f"semantics store {store} was made with source config "
                          f"{opened.config_hash}, expected {config_hash}")
    return ParquetSource(opened, check_classes(classes, SEMANTICKITTI19))


def virtual_depth(points: np.ndarray, view: Any, min_depth_m: float = MIN_VIRTUAL_DEPTH_M
                  ) -> np.ndarray:
    """Nearest LiDAR depth per pixel, float32 [h, w], 0 = none.

    points: [N, >=3] LiDAR coordinates; view: K [3, 3], T_cam_lidar [4, 4], width, height.
    Pixel (u, v) covers [u, u + 1) x [v, v + 1), as splatlabel.train.virtual.sparse_depth.
    """
    return nearest_depth(points, view, min_depth_m)


def precompute_chunk(seq: Any, chunk: Any, source: SemanticSource, out_dir: str | Path, *,
                     cams: tuple[int, ...] | None = None, image_scale: float = 1.0,
                     virtual_views: list[Any] | None = None,
                     config: StoreConfig = DEFAULT_STORE) -> list[Path]:
    """Soft semantics of frames [chunk.start, chunk.stop) for every camera, and (with
    ``virtual_views``: objects with K, T_cam_lidar, width, height) the virtual depth maps of the
    frames' LiDAR sweeps, camera names "v0", "v1", ...; returns the files written in ``out_dir``.

    Semantics are stored at the training resolution: each camera's size times ``image_scale``.
    """
    out_dir = Path(out_dir)
    cams = tuple(seq.cameras if cams is None else cams)
    frames = range(chunk.start, chunk.stop)
    sizes = {c: _scaled_size(seq.camera(c), image_scale) for c in cams}
    items = ((seq.frame_ids[i], c, source.predict_frame(seq, i, c, size=sizes[c]))
             for i in frames for c in cams)
    written = [write_semantics(out_dir / SEMANTICS_FILE, items, classes=source.classes,
                               config_hash=source.config_hash(), source=source.name,
                               source_settings=source.settings(), config=config)]
    if virtual_views:
        depth_items = ((seq.frame_ids[i], f"v{j}", virtual_depth(seq.scan(i), view))
                       for i in frames for j, view in enumerate(virtual_views))
        written.append(write_depth(out_dir / DEPTH_FILE, depth_items, config=config))
    return written


def _scaled_size(camera: Any, scale: float) -> tuple[int, int]:
    if scale <= 0:
        raise ConfigError(f"image_scale must be positive, got {scale}")
    return max(1, round(camera.width * scale)), max(1, round(camera.height * scale))
