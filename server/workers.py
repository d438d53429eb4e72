"""Heavy request work away from the event loop, so that nothing delays an emergency halt.

The event loop answers ``POST /api/halt``; every Python thread of the server shares one GIL with
it. Work that only runs Python code (and numpy that releases the GIL) can go to a worker thread:
`offload` runs it there, at most `HEAVY_THREADS` at a time (more threads would only compete with
the event loop for the GIL). Work that holds the GIL for long stretches inside C code (parsing a
100k-line CSV into arrays, ``json.dumps`` of a 100k-sample document: a few hundred ms each in one
call) would still stop the event loop from a thread; `offload_process` runs it in a worker
process of its own (`HEAVY_PROCESSES`, started once, spawned, so they share nothing with the
server but what is sent to them). Functions, arguments and results sent there must be picklable.
"""
from __future__ import annotations

import asyncio
import functools
import logging
import multiprocessing as mp
import os
import threading
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, Callable, TypeVar

import anyio
import anyio.to_thread

log = logging.getLogger(__name__)

__all__ = ["HEAVY_PROCESSES", "HEAVY_THREADS", "offload", "offload_process", "start", "stop", "store_trajectory"]

#: Heavy request work running at once in worker threads.
HEAVY_THREADS = 2
#: Worker processes for the work that holds the GIL in C code.
HEAVY_PROCESSES = 1

_T = TypeVar("_T")
_limiter: anyio.CapacityLimiter | None = None
_pool: ProcessPoolExecutor | None = None
_pool_lock = threading.Lock()
_users = 0


async def offload(fn: Callable[..., _T], *args: Any, **kwargs: Any) -> _T:
    """``fn(*args, **kwargs)`` in a worker thread (at most HEAVY_THREADS at a time)."""
    global _limiter
    if _limiter is None:
        _limiter = anyio.CapacityLimiter(HEAVY_THREADS)
    return await anyio.to_thread.run_sync(functools.partial(fn, *args, **kwargs), limiter=_limiter)


def _worker_init() -> None:
    # Heavy work at normal priority, whatever the server's (server.runtime.raise_server_priority).
    try:
        os.setpriority(os.PRIO_PROCESS, 0, 0)
    except OSError:
        pass


def _executor() -> ProcessPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ProcessPoolExecutor(max_workers=HEAVY_PROCESSES, mp_context=mp.get_context("spawn"),
                                        initializer=_worker_init)
        return _pool


async def offload_process(fn: Callable[..., _T], *args: Any, **kwargs: Any) -> _T:
    """``fn(*args, **kwargs)`` in a worker process; its exceptions are raised here. A worker
    that died (killed, out of memory) is replaced and the call made once more."""
    global _pool
    for attempt in (1, 2):
        pool = _executor()
        try:
            return await asyncio.wrap_future(pool.submit(fn, *args, **kwargs))
        except BrokenProcessPool:
            with _pool_lock:
                if _pool is pool:
                    _pool = None
            pool.shutdown(wait=False)
            if attempt == 2:
                raise
            log.warning("a worker process died; starting a new one")
    raise AssertionError("unreachable")


def _ready() -> bool:
    return True


def start() -> None:
    """An application starts using the workers: start the processes now (they take a second or
    two to import), not at the first upload."""
    global _users
    with _pool_lock:
        _users += 1
    _executor().submit(_ready)


def stop() -> None:
    """An application stops using the workers; the last one stops the processes."""
    global _pool, _users
    with _pool_lock:
        _users = max(0, _users - 1)
        if _users:
            return
        pool, _pool = _pool, None
    if pool is not None:
        pool.shutdown(wait=False, cancel_futures=True)


# --------------------------------------------------------------- run in a worker process
_stores: dict[Path, Any] = {}


def store_trajectory(data_dir: Path, traj_id: str, traj, check: dict) -> int:
    """Store a validated trajectory's document (degrees, API.md form) with its safety report, in
    the worker: the 100k-sample document is built and encoded there. Returns its sample count."""
    from .store import Store

    store = _stores.get(Path(data_dir))
    if store is None:
        store = _stores[Path(data_dir)] = Store(data_dir)
    doc = traj.to_document()
    store.add_trajectory(traj_id, traj.name, doc, traj.duration, len(doc["samples"]), check)
    return len(doc["samples"])
