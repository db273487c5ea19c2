"""One measurement in a fresh spawned process, so its peak memory and threads are its own."""

from __future__ import annotations

import multiprocessing as mp

POLL_S = 1.0  # how often the parent checks that the child is still alive


def run_child(target, *args):
    """target(*args, queue) in a spawned process; its one result (an error if it dies)."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=target, args=args + (queue,))
    proc.start()
    while True:  # poll, so a child that dies does not hang the benchmark
        try:
            result = queue.get(timeout=POLL_S)
            break
        except Exception as err:  # queue.Empty
            if not proc.is_alive():
                raise RuntimeError(f"benchmark child {target.__name__}{args} exited with "
                                   f"{proc.exitcode}") from err
    proc.join()
    return result
