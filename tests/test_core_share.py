"""Trainings sharing a machine's cores: the registry, the share rule, the step callback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from splatlabel.train.core_share import (
    ENTRY_SUFFIX,
    CoreShare,
    cores_shared,
    fair_share,
    live_requests,
)


@pytest.fixture
def threads_restored():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("asked, cores, asked_by_all, share", [
    (2, 2, 2, 2),  # alone: the threads it asked for
    (2, 2, 4, 1),  # two of 2 threads on 2 cores: one each
    (2, 4, 4, 2),  # two of 2 threads on 4 cores: no one waits
    (2, 2, 6, 1),  # three on 2 cores: never below one thread
    (4, 4, 5, 3),  # 4 and 1 asked on 4 cores: the larger keeps most of its share
    (1, 2, 4, 1),
])
def test_fair_share(asked, cores, asked_by_all, share):
    assert fair_share(asked, cores, asked_by_all) == share


def test_two_trainings_on_two_cores_take_one_thread_each(tmp_path, threads_restored):
    with CoreShare(2, cores=2, registry=tmp_path) as first:
        assert first.threads == 2 and torch.get_num_threads() == 2  # alone
        with CoreShare(2, cores=2, registry=tmp_path) as second:
            assert second.threads == 1
            assert sorted(live_requests(tmp_path)) == [2, 2]
            first(0, 100, None)  # its next look at the registry
            assert first.threads == 1 and torch.get_num_threads() == 1
        first(1, 100, None)  # between looks nothing changes
        assert first.threads == 1
        first(first.check_every, 100, None)
        assert first.threads == 2  # alone again
    assert list(tmp_path.iterdir()) == []  # entries removed on exit


def test_an_entry_nobody_holds_is_a_dead_trainings_and_is_removed(tmp_path):
    stale = tmp_path / f"12345-deadbeef{ENTRY_SUFFIX}"
    stale.write_text("2\n")
    assert live_requests(tmp_path) == []
    assert not stale.exists()


def test_a_killed_trainings_entry_stops_counting(tmp_path, threads_restored):
    code = (f"import sys, time; sys.path.insert(0, {os.getcwd()!r})\n"
            "from pathlib import Path\n"
            "from splatlabel.train.core_share import CoreShare\n"
            f"share = CoreShare(2, cores=2, registry=Path({str(tmp_path)!r})).__enter__()\n"
            "print('registered', flush=True)\n"
            "time.sleep(60)\n")
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "registered"
        assert live_requests(tmp_path) == [2]
        with CoreShare(2, cores=2, registry=tmp_path) as mine:
            assert mine.threads == 1
            child.send_signal(signal.SIGKILL)
            child.wait(timeout=30)
            time.sleep(0.1)
            assert mine.adjust() == 2  # its file is left, but nobody holds its lock
        assert list(tmp_path.glob(f"*{ENTRY_SUFFIX}")) == []
    finally:
        child.kill()
        child.wait()


def test_off_gives_no_callback(tmp_path):
    with cores_shared(False, 2) as on_step:
        assert on_step is None
    with cores_shared(True, 1) as on_step:
        assert isinstance(on_step, CoreShare) and on_step(0, 10, None) is False
