"""Which Ray the driver uses, decided so that a stale address never hangs a job.

* No `--address`, no `RAY_ADDRESS`, not under `ray job submit`: an embedded local Ray, always
  (`ray.init(address="local")`). A plain `ray.init()` would instead join the address that the
  last `ray start` left in Ray's address file, even when that head's processes died long ago,
  and retry "Failed to connect to GCS" for minutes.
* Otherwise the address to join comes from `--address`, from `RAY_ADDRESS` (which `ray job
  submit` sets for its entrypoint) or, for `--address auto` with neither, from Ray's address
  file. Before `ray.init` the driver opens a TCP connection to it for at most
  `ClusterConfig.connect_timeout_s`; one that does not answer ends the job with a message naming
  the address, where it came from and what to do.
"""

from __future__ import annotations

import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from splatlabel.errors import SplatLabelError

from .settings import ClusterConfig

RAY_JOB_ENV = "RAY_JOB_ID"  # set by `ray job submit` in the entrypoint's environment
RAY_ADDRESS_ENV = "RAY_ADDRESS"  # Ray's own variable; `ray job submit` sets it to the GCS
AUTO = "auto"  # Ray's "find the cluster" address
RAY_ADDRESS_FILE = "ray/ray_current_cluster"  # under Ray's temp dir, written by `ray start`
RAY_TMPDIR_ENV = "RAY_TMPDIR"  # overrides the temp dir Ray keeps its address file in
DEFAULT_TEMP_DIR = "/tmp"  # Ray's temp dir on Linux without $RAY_TMPDIR and $TMPDIR
PROBE_PAUSE_S = 0.5  # between connection attempts while the address still has time


class ClusterUnreachable(SplatLabelError):
    """The Ray address the job was told (or inherited) to join does not answer."""


@dataclass(frozen=True)
class RayAddress:
    """An address to join and where it came from (for messages)."""

    address: str  # host:port, ray://host:port or "auto"
    source: str  # e.g. "--address", "RAY_ADDRESS", "Ray's address file /tmp/ray/..."
    remedy: str  # what to do when it does not answer


def ray_address_file() -> Path:
    """Where `ray start` leaves the head's address: Ray 2.61's rule ($RAY_TMPDIR, else $TMPDIR,
    else /tmp; a test compares it with Ray's own function)."""
    temp = os.environ.get(RAY_TMPDIR_ENV) or os.environ.get("TMPDIR") or DEFAULT_TEMP_DIR
    return Path(temp) / RAY_ADDRESS_FILE


def resolve_address(cluster: ClusterConfig) -> RayAddress | None:
    """The cluster to join, None for an embedded local Ray (see the module docstring)."""
    flag = cluster.address
    if flag and flag != AUTO:
        return RayAddress(flag, "--address", "check the address, or leave --address out to run "
                          "on an embedded local Ray")
    inherited = os.environ.get(RAY_ADDRESS_ENV, "")
    submitted = bool(os.environ.get(RAY_JOB_ENV))
    if inherited and inherited != AUTO:
        source = (f"{RAY_ADDRESS_ENV}, set by `ray job submit`" if submitted else
                  f"the {RAY_ADDRESS_ENV} environment variable")
        return RayAddress(inherited, source, f"point {RAY_ADDRESS_ENV} at a live head, or unset "
                          "it to run on an embedded local Ray")
    if not (flag or inherited or submitted):
        return None
    path = ray_address_file()
    written = path.read_text().strip() if path.is_file() else ""
    if written:
        return RayAddress(written, f"Ray's address file {path}, left by `ray start`",
                          f"if that cluster is gone, run `ray stop` or delete {path}; to run "
                          "on an embedded local Ray, leave --address auto out")
    return RayAddress(AUTO, "Ray's auto-detection", "start a head with `ray start --head`")


def host_port(address: str) -> tuple[str, int] | None:
    """(host, port) of "host:port" or "scheme://host:port"; None when it names no port."""
    rest = address.split("://", 1)[-1].split("/", 1)[0]
    host, _, port = rest.rpartition(":")
    return (host.strip("[]"), int(port)) if host and port.isdigit() else None


def probe(target: RayAddress, timeout_s: float) -> None:
    """Return once the address accepts a TCP connection; ClusterUnreachable after timeout_s."""
    endpoint = host_port(target.address)
    if endpoint is None:
        return  # "auto" or a form Ray itself resolves: ray.init reports what it finds
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection(endpoint, timeout=max(deadline - time.monotonic(),
                                                                PROBE_PAUSE_S)):
                return
        except OSError as exc:
            if time.monotonic() + PROBE_PAUSE_S >= deadline:
                raise ClusterUnreachable(
                    f"the Ray cluster at {target.address} (from {target.source}) did not answer "
                    f"within {timeout_s:g} s ({exc.strerror or exc}): {target.remedy}; or give "
                    "a slow head more time with --connect-timeout SECONDS") from None
            time.sleep(PROBE_PAUSE_S)


def connect(cluster: ClusterConfig) -> str:
    """Join the cluster the job names or inherits, else start an embedded Ray; says which."""
    import ray

    if ray.is_initialized():
        return "using the Ray already connected in this process"
    target = resolve_address(cluster)
    if target is None:
        ray.init(address="local", num_cpus=cluster.num_cpus, include_dashboard=False)
        return "started an embedded local Ray"
    probe(target, cluster.connect_timeout_s)
    try:
        context = ray.init(address=target.address)
    except ConnectionError as exc:
        raise ClusterUnreachable(f"cannot join the Ray cluster at {target.address} (from "
                                 f"{target.source}): {exc}; {target.remedy}") from None
    return (f"joined the Ray cluster at {context.address_info.get('gcs_address')} (from "
            f"{target.source})")
