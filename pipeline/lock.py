"""One driver at a time per store and sequence: a lock kept in the store itself (local or S3).

The lock is a series of claim files `work/<seq>/_driver/<generation>.json`, each naming its
driver (host, boot id, pid, start) and its last heartbeat. The claim with the highest generation
is the current one; the lock is free when there is none, when it is released, or when its driver
is judged dead:

* its heartbeat (rewritten every `lease_s / HEARTBEATS_PER_LEASE` seconds while the driver runs)
  is older than `LockConfig.lease_s` (the age compares the holder's clock with the reader's, so
  the hosts' clocks must agree to well within the lease, as NTP keeps them), or
* it ran on this host (same host name and boot id) and its process is gone: taken over at once.

A driver takes the lock by creating the next generation's file with `Store.create_exclusive`
(a hard link on a local disk, a conditional PUT with If-None-Match on S3): of drivers racing for
one generation exactly one succeeds, the others look again. Released claims stay (marked), so
generations only grow; older claims are deleted by the next holder, and a holder checks after
its create that no higher generation exists (a pruned number can be created again).

A holder that finds a higher generation at a heartbeat was judged dead while it stalled (a
suspended process, a partitioned host) and another driver took over: `check` then raises, the
scheduler stops dispatching and the job exits with an error. Units it had in flight may still
commit; a unit's files and manifest are written whole, and the same inputs give the same bytes.
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TextIO

from splatlabel.errors import SplatLabelError

from .settings import LockConfig
from .store import Store, sequence_layout

LOCK_FOLDER = "_driver"  # under work/<seq>/: the claim files
CLAIM_SUFFIX = ".json"  # claim file name: the generation, zero-padded, and this suffix
GENERATION_DIGITS = 9  # zero padding of a claim's generation (sorts by name)
HEARTBEATS_PER_LEASE = 4  # heartbeats a holder writes per lease: a few may be late or lost
BOOT_ID_FILE = Path("/proc/sys/kernel/random/boot_id")  # tells a reboot (pids reused) apart
TIME_FORMAT = "%Y-%m-%d %H:%M:%S"  # a claim's start time in messages


class DriverBusy(SplatLabelError):
    """Another live driver holds the lock of this store and sequence."""


class DriverLockLost(SplatLabelError):
    """This driver's lock was taken over (it was judged dead); it must stop dispatching."""


@dataclass(frozen=True)
class Claim:
    """One generation of the lock: who holds it and since when."""

    generation: int  # the lock's generation; the highest one is the current claim
    host: str  # socket.gethostname() of the driver
    boot_id: str  # the host's boot id ("" where unknown): the same pid after a reboot is another
    pid: int  # the driver's process id
    start: float  # when the driver took the lock (time.time())
    heartbeat: float  # the driver's last sign of life (time.time())
    released: bool = False  # the driver ended and gave the lock back

    def describe(self, now: float | None = None) -> str:
        age = (now or time.time()) - self.heartbeat
        started = time.strftime(TIME_FORMAT, time.localtime(self.start))
        return (f"pid {self.pid} on {self.host}, started {started} (last heartbeat {age:.0f} s "
                "ago)")


def boot_id() -> str:
    try:
        return BOOT_ID_FILE.read_text().strip()
    except OSError:
        return ""


def lock_folder(seq: str) -> str:
    return f"{sequence_layout(seq)['work']}/{LOCK_FOLDER}"


def claim_path(seq: str, generation: int) -> str:
    return f"{lock_folder(seq)}/{generation:0{GENERATION_DIGITS}d}{CLAIM_SUFFIX}"


def read_claims(store: Store, seq: str) -> list[Claim]:
    """Every claim of the lock, by generation. A claim file that is not a claim counts as one
    whose driver is dead (no heartbeat), so a damaged file cannot block the store for ever; one
    pruned between the listing and the read is left out."""
    claims = []
    for entry in store.list_files(lock_folder(seq)):
        name = entry.path.rsplit("/", 1)[-1]
        stem = name[:-len(CLAIM_SUFFIX)]
        if not name.endswith(CLAIM_SUFFIX) or not stem.isdigit():
            continue
        try:
            text = store.read_bytes(entry.path)
        except SplatLabelError:
            if not store.exists(entry.path):
                continue
            raise  # the store failed: no guess about a driver that may be alive
        try:
            claims.append(Claim(**json.loads(text)))
        except (ValueError, TypeError):
            claims.append(Claim(int(stem), "?", "", 0, 0.0, 0.0))
    return sorted(claims, key=lambda c: c.generation)


def process_gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # another user's process: alive
        return False
    return False


def dead_reason(claim: Claim, lease_s: float, now: float) -> str | None:
    """Why the claim's driver is judged dead, None while it counts as alive."""
    if now - claim.heartbeat > lease_s:
        return f"no heartbeat for {now - claim.heartbeat:.0f} s (lease {lease_s:g} s)"
    same_host = claim.host == socket.gethostname() and claim.boot_id == boot_id()
    if same_host and process_gone(claim.pid):
        return f"process {claim.pid} on this host is gone"
    return None


def current_driver(store: Store, seq: str, lease_s: float) -> Claim | None:
    """The live claim holding the lock, None when the lock is free."""
    claims = read_claims(store, seq)
    current = claims[-1] if claims else None
    if current is None or current.released or dead_reason(current, lease_s, time.time()):
        return None
    return current


class DriverLock:
    """The lock of one store and sequence for this driver: `with DriverLock(...) as lock:`."""

    def __init__(self, store: Store, seq: str, config: LockConfig, stream: TextIO):
        self.store, self.seq, self.config, self.stream = store, seq, config, stream
        self.claim: Claim | None = None  # ours, once acquired
        self.lost: str | None = None  # why the lock was lost (set by the heartbeat)
        self.stopping = threading.Event()
        self.heartbeat: threading.Thread | None = None

    def __enter__(self) -> DriverLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def say(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def acquire(self) -> None:
        """Take the lock: at once when free, after the running driver when `wait`, else raise
        DriverBusy naming the running driver."""
        waiting = False
        while True:
            claims = read_claims(self.store, self.seq)
            current = claims[-1] if claims else None
            now = time.time()
            dead = current and not current.released and dead_reason(current,
                                                                     self.config.lease_s, now)
            if current is None or current.released or dead:
                if self.try_claim(current.generation + 1 if current else 0, claims):
                    if dead:
                        self.say(f"took over the lock of a dead driver ({current.describe(now)}: "
                                 f"{dead})")
                    return
                continue  # another driver took that generation first: look again
            if not self.config.wait:
                raise DriverBusy(self.busy_message(current, now))
            if not waiting:
                self.say(f"waiting for the running driver of {self.where}: "
                         f"{current.describe(now)}")
                waiting = True
            time.sleep(self.config.poll_s)

    @property
    def where(self) -> str:
        return f"sequence {self.seq} of store {self.store.uri}"

    def busy_message(self, current: Claim, now: float) -> str:
        return (f"another driver is running {self.where}: {current.describe(now)}. Wait for it "
                f"to end (`status --out {self.store.uri}` shows its units), or re-run with "
                "--wait-for-driver to start when it ends; if that driver is gone, its lock "
                f"expires {self.config.lease_s:g} s after its last heartbeat.")

    def try_claim(self, generation: int, seen: list[Claim]) -> bool:
        """Create our claim of `generation`; True when it is ours and the highest."""
        now = time.time()
        claim = Claim(generation, socket.gethostname(), boot_id(), os.getpid(), now, now)
        path = claim_path(self.seq, generation)
        if not self.store.create_exclusive(path, json.dumps(asdict(claim)).encode()):
            return False
        if any(c.generation > generation for c in read_claims(self.store, self.seq)):
            self.store.delete(path)  # we recreated a pruned number: a newer claim rules
            return False
        self.claim = claim
        for old in seen:
            if old.generation < generation:
                self.store.delete(claim_path(self.seq, old.generation))
        self.heartbeat = threading.Thread(target=self.beat, name="driver-lock-heartbeat",
                                          daemon=True)
        self.heartbeat.start()
        return True

    def beat(self) -> None:
        """Rewrite our heartbeat until released; notice a takeover (a higher generation)."""
        interval = self.config.lease_s / HEARTBEATS_PER_LEASE
        while not self.stopping.wait(interval):
            try:
                newer = [c for c in read_claims(self.store, self.seq)
                         if c.generation > self.claim.generation]
                if newer:
                    self.lost = f"taken over by {newer[-1].describe()}"
                    return
                self.write(replace(self.claim, heartbeat=time.time()))
            except Exception:  # any hiccup (store, network): the next beat tries again, and
                continue  # the thread must not die while the driver runs on without heartbeats

    def write(self, claim: Claim) -> None:
        self.store.write_bytes(claim_path(self.seq, claim.generation),
                               json.dumps(asdict(claim)).encode())

    def check(self) -> None:
        """Raise DriverLockLost when another driver took the lock over."""
        if self.lost:
            raise DriverLockLost(f"this driver lost the lock of {self.where}: {self.lost}; it "
                                 "stops here (the other driver goes on)")

    def release(self) -> None:
        """Mark our claim released (kept: generations only grow)."""
        if self.claim is None:
            return
        self.stopping.set()
        if self.heartbeat is not None:
            self.heartbeat.join()
        if not self.lost:
            self.write(replace(self.claim, heartbeat=time.time(), released=True))
        self.claim = None
