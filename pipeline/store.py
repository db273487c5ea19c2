"""The shared store: one URI (local path or s3://bucket/prefix) read and written through pyarrow.fs.

Layout under the store root (documented in docs/PIPELINE.md):

    sequences/<seq>/predictions|confidence|voxels/...   the evaluator's files (the product)
    work/<seq>/<stage>/<unit>/...                        a stage unit's files
    work/<seq>/<stage>/<unit>/_manifest.json             written last: the unit is committed
    work/<seq>/<stage>/<unit>/_error.json                traceback of the last failed attempt
    work/<seq>/<stage>/<unit>/_running.json              an attempt is running (host, pid, start)
    work/<seq>/_plan.json                                every unit of the last run (for status)
    work/<seq>/_driver/<generation>.json                 the driver lock (pipeline/lock.py)

Every path handed to a Store is relative to its root and uses "/". The file names are in
pipeline/files.py, a unit's directory and key in pipeline/units.py.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import tempfile
import uuid
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlparse

import pyarrow.fs as pafs

from splatlabel.errors import ConfigError, DataError

COPY_BUFFER_BYTES = 4 << 20  # chunk size when streaming files in and out of the store
SCRATCH_DIR = "splatlabel-scratch"  # under the system temp dir: local working files of units
S3_ENDPOINT_ENV = "SPLATLABEL_S3_ENDPOINT"  # e.g. http://127.0.0.1:9000 (MinIO); with the scheme
S3_PRECONDITION_FAILED = "PreconditionFailed"  # S3's answer to a conditional PUT of an existing key
S3_CONDITIONAL_CONFLICT = "ConditionalRequestConflict"  # a concurrent conditional PUT: retry it
S3_CONFLICT_RETRIES = 5  # conditional PUTs retried after such a conflict before giving up


@dataclass(frozen=True)
class FileEntry:
    """One file of a store listing."""

    path: str  # relative to the store root
    size: int  # bytes


def open_filesystem(uri: str) -> tuple[pafs.FileSystem, str]:
    """The pyarrow filesystem and root path of a store URI."""
    parsed = urlparse(uri)
    if parsed.scheme in ("", "file") or (len(parsed.scheme) == 1 and os.name == "nt"):
        root = Path(parsed.path if parsed.scheme == "file" else uri).expanduser().resolve()
        return pafs.LocalFileSystem(), root.as_posix()
    if parsed.scheme == "s3":
        endpoint = os.environ.get(S3_ENDPOINT_ENV)
        fs = pafs.S3FileSystem(endpoint_override=endpoint) if endpoint else pafs.S3FileSystem()
        return fs, f"{parsed.netloc}{parsed.path}".rstrip("/")
    raise ConfigError(f"store URI {uri!r}: scheme {parsed.scheme!r} not supported (path or s3://)")


class Store:
    """Files under one root URI; writes are atomic per file (temporary name, then move)."""

    def __init__(self, uri: str, filesystem: pafs.FileSystem | None = None,
                 root: str | None = None):
        self.uri = uri
        if filesystem is None:
            filesystem, root = open_filesystem(uri)
        self.fs = filesystem
        self.root = (root or "").rstrip("/")
        self.is_local = isinstance(self.fs, pafs.LocalFileSystem)

    def full(self, rel: str) -> str:
        """The filesystem path of a relative store path."""
        return f"{self.root}/{rel.strip('/')}" if rel else self.root

    def local_path(self, rel: str) -> Path | None:
        """The local file path, for local stores only (else None)."""
        return Path(self.full(rel)) if self.is_local else None

    def exists(self, rel: str) -> bool:
        return self.fs.get_file_info(self.full(rel)).type != pafs.FileType.NotFound

    def size(self, rel: str) -> int | None:
        """Size in bytes, None when the file does not exist."""
        info = self.fs.get_file_info(self.full(rel))
        return info.size if info.type == pafs.FileType.File else None

    def read_bytes(self, rel: str) -> bytes:
        try:
            with self.fs.open_input_stream(self.full(rel)) as f:
                return f.read()
        except (FileNotFoundError, OSError) as exc:
            raise DataError(self.full(rel), f"cannot read from store {self.uri}: {exc}") from exc

    def write_bytes(self, rel: str, data: bytes) -> None:
        """Write under a temporary name, then move onto the final name (atomic on local disks;
        on S3 a PUT is atomic by itself, so the object is written directly)."""
        target = self.full(rel)
        parent = target.rsplit("/", 1)[0]
        self.fs.create_dir(parent, recursive=True)
        if not self.is_local:
            with self.fs.open_output_stream(target) as f:
                f.write(data)
            return
        temp = f"{parent}/.tmp-{uuid.uuid4().hex}-{target.rsplit('/', 1)[1]}"
        with self.fs.open_output_stream(temp) as f:
            f.write(data)
        self.fs.move(temp, target)

    def put_file(self, local: Path, rel: str) -> None:
        """Copy a local file into the store, atomically as write_bytes does."""
        target = self.full(rel)
        parent = target.rsplit("/", 1)[0]
        self.fs.create_dir(parent, recursive=True)
        temp = target if not self.is_local else f"{parent}/.tmp-{uuid.uuid4().hex}"
        with open(local, "rb") as src, self.fs.open_output_stream(temp) as dst:
            shutil.copyfileobj(src, dst, COPY_BUFFER_BYTES)
        if temp != target:
            self.fs.move(temp, target)

    def create_exclusive(self, rel: str, data: bytes) -> bool:
        """Write a new file only if none exists under that name: True when this call created it,
        False when it already existed. Atomic: of several callers exactly one gets True, and a
        reader never sees a partial file (local: a hard link of a complete temporary file; S3: a
        conditional PUT, If-None-Match: *, which pyarrow cannot send, hence boto3)."""
        target = self.full(rel)
        parent = target.rsplit("/", 1)[0]
        self.fs.create_dir(parent, recursive=True)
        if self.is_local:
            temp = f"{parent}/.tmp-{uuid.uuid4().hex}"
            with open(temp, "wb") as f:
                f.write(data)
            try:
                os.link(temp, target)
                return True
            except FileExistsError:
                return False
            finally:
                os.unlink(temp)
        return s3_put_if_absent(target, data)

    def get_file(self, rel: str, local: Path) -> Path:
        """Copy a store file to a local path (returns it)."""
        local.parent.mkdir(parents=True, exist_ok=True)
        with self.fs.open_input_stream(self.full(rel)) as src, open(local, "wb") as dst:
            shutil.copyfileobj(src, dst, COPY_BUFFER_BYTES)
        return local

    def list_files(self, rel: str) -> list[FileEntry]:
        """Every file below a directory (recursive), sorted; empty when it does not exist."""
        base = self.full(rel)
        if self.fs.get_file_info(base).type != pafs.FileType.Directory:
            return []
        infos = self.fs.get_file_info(pafs.FileSelector(base, recursive=True))
        prefix = len(self.root) + 1 if self.root else 0
        files = [FileEntry(i.path[prefix:], i.size) for i in infos if i.type == pafs.FileType.File]
        return sorted(files, key=lambda e: e.path)

    def list_dirs(self, rel: str) -> list[str]:
        """Names of the immediate sub-directories of a directory, sorted."""
        base = self.full(rel)
        if self.fs.get_file_info(base).type != pafs.FileType.Directory:
            return []
        infos = self.fs.get_file_info(pafs.FileSelector(base, recursive=False))
        return sorted(i.base_name for i in infos if i.type == pafs.FileType.Directory)

    def delete(self, rel: str) -> None:
        """Delete a file or a whole directory; missing is fine."""
        info = self.fs.get_file_info(self.full(rel))
        if info.type == pafs.FileType.Directory:
            self.fs.delete_dir(self.full(rel))
        elif info.type == pafs.FileType.File:
            self.fs.delete_file(self.full(rel))

    def sha256(self, rel: str) -> str:
        """Content hash of a store file."""
        digest = hashlib.sha256()
        with self.fs.open_input_stream(self.full(rel)) as f:
            while block := f.read(COPY_BUFFER_BYTES):
                digest.update(block)
        return digest.hexdigest()

    def fetch_dir(self, rel: str, cache: Path) -> Path:
        """A local directory with the files under `rel`: the directory itself for a local store,
        else a copy under `cache` (files whose size already matches are not copied again), named
        as the remote directory is (a sequence's name is its directory's)."""
        if self.is_local:
            return Path(self.full(rel))
        remote = self.full(rel).rstrip("/")
        name = remote.rsplit("/", 1)[-1] or "root"
        target = cache / hashlib.sha256(remote.encode()).hexdigest()[:16] / name
        prefix = rel.strip("/")
        for entry in self.list_files(rel):
            local = target / (entry.path[len(prefix) + 1:] if prefix else entry.path)
            if not (local.exists() and local.stat().st_size == entry.size):
                self.get_file(entry.path, local)
        return target


@functools.lru_cache(maxsize=4)
def s3_client(boto3, endpoint: str | None):
    """One boto3 S3 client per endpoint (making one is slow beside a request)."""
    return boto3.client("s3", endpoint_url=endpoint)


def s3_put_if_absent(path: str, data: bytes) -> bool:
    """A conditional PUT of "bucket/key" (True: created, False: the key exists), with the
    endpoint and credentials pyarrow uses ($SPLATLABEL_S3_ENDPOINT, the AWS environment)."""
    try:
        import boto3
        from botocore.exceptions import ClientError
    except ImportError as exc:
        raise ConfigError("an s3:// store needs boto3 for its driver lock (conditional writes): "
                          "pip install boto3") from exc
    bucket, _, key = path.partition("/")
    client = s3_client(boto3, os.environ.get(S3_ENDPOINT_ENV))
    for _ in range(S3_CONFLICT_RETRIES):
        try:
            client.put_object(Bucket=bucket, Key=key, Body=data, IfNoneMatch="*")
            return True
        except ClientError as exc:
            code = exc.response.get("Error", {}).get("Code")
            if code == S3_PRECONDITION_FAILED:
                return False
            if code != S3_CONDITIONAL_CONFLICT:
                raise DataError(f"s3://{path}", f"conditional write failed: {exc}") from exc
    raise DataError(f"s3://{path}", f"conditional write kept conflicting "
                                    f"({S3_CONFLICT_RETRIES} tries)")


def scratch_dir(store: Store, seq: str, stage: str, unit: str) -> Path:
    """The local scratch directory of a unit, emptied first: its name is fixed per store and unit,
    so the retry of a killed attempt clears what that attempt left behind."""
    key = hashlib.sha256(f"{store.uri}|{seq}|{stage}|{unit}".encode()).hexdigest()[:16]
    path = Path(tempfile.gettempdir()) / SCRATCH_DIR / f"{stage}-{unit}-{key}"
    shutil.rmtree(path, ignore_errors=True)
    path.mkdir(parents=True)
    return path


def sequence_layout(seq: str) -> dict[str, str]:
    """Where a sequence's products and work live, relative to the store root."""
    return {"outputs": f"sequences/{seq}", "work": f"work/{seq}"}


def split_file_uri(uri: str) -> tuple[Store, str]:
    """(the store of a file URI's directory, the file's name in it)."""
    parent, _, name = uri.rstrip("/").rpartition("/")
    return Store(parent or "."), name


def local_file(uri: str, cache: Path) -> Path:
    """A local path of a file given by path or URI: the path itself, or a copy of a remote file
    under `cache` (kept by the URI's hash and the file's size, so it is fetched once)."""
    if "://" not in uri:
        return Path(uri)
    store, name = split_file_uri(uri)
    target = cache / hashlib.sha256(uri.encode()).hexdigest()[:16] / name
    size = store.size(name)
    if size is None:
        raise DataError(uri, "file not found in its store")
    if not (target.is_file() and target.stat().st_size == size):
        store.get_file(name, target)
    return target

