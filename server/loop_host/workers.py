"""Heavy request work away from the event loop, so that nothing delays an emergency halt.

The event loop answers ``POST /api/halt``; every Python thread of the server shares one GIL with
it. Work that only runs Python code (and numpy that releases the GIL) can go to a worker thread:
`offload` runs it there, at most `HEAVY_THREADS` at a time (more threads would only compete with
the event loop for the GIL). Work that holds the GIL for long stretches inside C code (parsing a
100k-line CSV into arrays, ``json.dumps`` of a 100k-sample document: a few hundred ms each in one
call) would still stop the event loop from a thread; `offload_process` runs it in a worker
process of its own (`HEAVY_PROCESSES`, started once, spawned, so they share nothing with the
server but what is sent to them). Functions, arguments and results sent there must be picklable.
`offload_work` picks one of the two by the size of what the work is on (`is_large`): a small
upload is not worth the hop to another process.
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

__all__ = ["HEAVY_PROCESSES", "HEAVY_THREADS", "is_large", "offload", "offload_process", "offload_work",
           "save_trajectory", "start", "stop", "store_trajectory"]

#: Heavy request work running at once in worker threads.
HEAVY_THREADS = 2
#: Worker processes for the work that holds the GIL in C code.
HEAVY_PROCESSES = 1

#: A body this large (bytes), or a trajectory with this many samples or this long (s), is worked
#: on in a worker process; anything smaller in a worker thread.
LARGE_BODY_BYTES = 256 * 1024
LARGE_SAMPLES = 10_000
LARGE_DURATION_S = 300.0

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
    # Heavy work at normal priority, whatever the server's (server.operation.runtime.raise_server_priority).
    try:
        os.setpriority(os.PRIO_PROCESS, 0, 0)
    except OSError:
        pass
    _die_with_parent()


def _die_with_parent() -> None:
    """Linux: this process gets SIGTERM when the server dies, even by SIGKILL (nothing is left
    behind waiting for work that will never come)."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() == 1:   # the server died before the line above: go now
        os._exit(0)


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


def is_large(obj: Any) -> bool:
    """Whether work on `obj` (a request body, or a trajectory) goes to a worker process."""
    if isinstance(obj, (bytes, bytearray, str)):
        return len(obj) >= LARGE_BODY_BYTES
    t = getattr(obj, "t", None)
    return (t is not None and len(t) >= LARGE_SAMPLES) or float(getattr(obj, "duration", 0.0)) >= LARGE_DURATION_S


async def offload_work(obj: Any, fn: Callable[..., _T], *args: Any, **kwargs: Any) -> _T:
    """``fn(*args, **kwargs)``, work on `obj`: in a worker process when `obj` is large, else in a
    worker thread."""
    if is_large(obj):
        return await offload_process(fn, *args, **kwargs)
    return await offload(fn, *args, **kwargs)


async def save_trajectory(store, traj_id: str, traj, check: dict) -> None:
    """Store a validated trajectory with its safety report (`store_trajectory`), a large one from
    a worker process."""
    if is_large(traj):
        await offload_process(store_trajectory, store.data_dir, traj_id, traj, check)
    else:
        await offload(store_trajectory, store, traj_id, traj, check)


def start() -> None:
    """An application starts using the workers (the processes start at the first large job: a
    console that never gets one never pays for them)."""
    global _users
    with _pool_lock:
        _users += 1


def stop() -> None:
    """An application stops using the workers; the last one stops the processes."""
    global _pool, _users
    with _pool_lock:
        _users = max(0, _users - 1)
        if _users:
            return
        pool, _pool = _pool, None
    if pool is not None:
        _shutdown(pool)


#: Time a worker process is given to end once asked, s (then it is killed).
STOP_TIMEOUT_S = 2.0


def _shutdown(pool: ProcessPoolExecutor) -> None:
    """Stop the pool and its processes: queued work cancelled, the worker ended (terminated when it
    is busy: a half-parsed upload is not worth waiting for), killed if it does not end."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(STOP_TIMEOUT_S)
        if proc.is_alive():
            proc.kill()
            proc.join(STOP_TIMEOUT_S)


# --------------------------------------------------------------- run in a worker process
_stores: dict[Path, Any] = {}


def store_trajectory(store, traj_id: str, traj, check: dict) -> int:
    """Store a validated trajectory's document (degrees, docs/API.md form) with its safety report.
    `store` is a Store, or (in a worker process) its data directory: the document is then built
    and encoded in the worker. Returns its sample count."""
    from ..persistence import Store

    if not isinstance(store, Store):
        data_dir = Path(store)
        store = _stores.get(data_dir)
        if store is None:
            store = _stores[data_dir] = Store(data_dir)
    doc = traj.to_document()
    store.add_trajectory(traj_id, traj.name, doc, traj.duration, len(doc["samples"]), check)
    return len(doc["samples"])
