"""Where chunks run: this machine (one core call per chunk, all cores) or a Dask cluster
(one task per chunk; a killed worker's chunk is rerun by Dask). Rows reach the caller chunk by
chunk (locally in order, from Dask in completion order); the store sorts them."""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Callable

import numpy as np

from . import cases
from .plan import Plan


def is_client(backend: Any) -> bool:
    """Whether `backend` is a Dask client."""
    return hasattr(backend, "submit") and hasattr(backend, "scheduler_info")


def connect(address: str, timeout: float = 10.0):
    """A Dask client for a scheduler address; a clear error when it cannot be reached."""
    try:
        from distributed import Client
    except ImportError:
        raise ImportError('the Dask backend needs dask.distributed: pip install ".[dask]"') from None
    try:
        return Client(address, timeout=f"{timeout}s")
    except (OSError, TimeoutError) as e:
        raise ValueError(f"cannot reach the Dask scheduler at {address} within {timeout:g} s ({e})") from None


def run_chunk(plan_part: tuple, ids: np.ndarray, threads: int,
              kernel: str | None = None) -> tuple[dict[str, Any], dict[str, str]]:
    """One task: a chunk's input columns and metrics columns, and their kinds."""
    (inputs, input_kinds), work = plan_part
    cols, kinds = cases.run(work, threads, kernel)
    return {**inputs, **cols}, {**input_kinds, **kinds}


def chunks(todo: list[int], size: int) -> Iterator[np.ndarray]:
    """The case ids of `todo` in chunks of `size`."""
    for i in range(0, len(todo), size):
        yield np.asarray(todo[i : i + size], dtype=np.int64)


def local(plan: Plan, todo: list[int], chunk_size: int | None, threads: int | None,
          kernel: str | None = None) -> Iterator[dict]:
    """Chunks through the core on this machine, two in flight: while one chunk's last cases
    leave a core idle, the next chunk's fill it (both calls share the core's one thread pool
    and release the GIL). With `threads=1`, one in flight, so that the sweep runs on one core
    as asked (there is no idle core to fill). Rows come back in chunk order."""
    ncpu = os.cpu_count() or 1
    size = chunk_size or max(2 * ncpu, min(4096, math.ceil(len(todo) / 20)))
    nthreads = 0 if threads is None else threads
    pending = chunks(todo, size)

    def submit(pool: ThreadPoolExecutor) -> Future | None:
        ids = next(pending, None)
        if ids is None:
            return None
        return pool.submit(run_chunk, (cases.inputs(plan, ids), cases.chunk(plan, ids)), ids, nthreads, kernel)

    depth = 1 if threads == 1 else 2
    pool = ThreadPoolExecutor(max_workers=depth, thread_name_prefix="rotpen-sweep")
    try:
        flight = [f for f in (submit(pool) for _ in range(depth)) if f is not None]
        while flight:
            cols = flight.pop(0).result()
            nxt = submit(pool)
            if nxt is not None:
                flight.append(nxt)
            yield cols
    finally:
        # On an error or an interrupt, a chunk already in the core finishes; none starts.
        pool.shutdown(wait=False, cancel_futures=True)


def dask(client, plan: Plan, todo: list[int], chunk_size: int | None, threads: int | None,
         kernel: str | None = None) -> Iterator[dict]:
    """Chunks as Dask tasks on `client`'s cluster, yielded as they finish (a lost worker's chunk is rerun by Dask)."""
    from distributed import as_completed

    nthreads = max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values()))
    size = chunk_size or max(1, min(4096, math.ceil(len(todo) / (4 * nthreads))))
    task_threads = 1 if threads is None else threads
    window = max(4, 2 * nthreads)
    pending = chunks(todo, size)
    futures = []

    def submit_next(ac=None) -> bool:
        ids = next(pending, None)
        if ids is None:
            return False
        part = (cases.inputs(plan, ids), cases.chunk(plan, ids))
        fut = client.submit(run_chunk, part, ids, task_threads, kernel, pure=False)
        futures.append(fut)
        if ac is not None:
            ac.add(fut)
        return True

    for _ in range(window):
        if not submit_next():
            break
    ac = as_completed(futures)
    try:
        for fut in ac:
            cols = fut.result()
            fut.release()
            submit_next(ac)
            yield cols
    except BaseException:
        client.cancel([f for f in futures if not f.done()])
        raise


class Progress:
    """tqdm if installed, else a one-line bar on stderr; or a callback (done, total)."""

    def __init__(self, total: int, done: int, progress: bool | Callable[[int, int], Any], label: str):
        self.total, self.done, self.d0, self.label = total, done, done, label
        self.cb, self.bar, self.t0 = None, None, time.perf_counter()
        if callable(progress):
            self.cb = progress
        elif progress:
            try:
                from tqdm.auto import tqdm

                self.bar = tqdm(total=total, initial=done, unit="case", desc=label, dynamic_ncols=True)
            except ImportError:
                self.bar = "stderr"
                self._draw()

    def _draw(self) -> None:
        frac = self.done / self.total if self.total else 1.0
        rate = (self.done - self.d0) / max(time.perf_counter() - self.t0, 1e-9)
        sys.stderr.write(f"\r{self.label} [{'#' * int(frac * 30):30s}] {self.done}/{self.total} cases ({rate:.1f}/s)")
        sys.stderr.flush()

    def update(self, k: int) -> None:
        """Counts `k` more finished cases and shows them."""
        self.done += k
        if self.cb is not None:
            self.cb(self.done, self.total)
        elif isinstance(self.bar, str):  # "stderr" (a tqdm bar compares only with bars)
            self._draw()
        elif self.bar is not None:
            self.bar.update(k)

    def close(self) -> None:
        """Ends the progress display."""
        if isinstance(self.bar, str):
            sys.stderr.write("\n")
        elif self.bar is not None:
            self.bar.close()
