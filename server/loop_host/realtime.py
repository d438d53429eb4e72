"""Real-time scheduling of the console's threads: the control loop's thread under SCHED_FIFO,
the server's threads at a raised nice value, and the interpreter's GIL switch interval.

Its own module because both hosts of the loop use it: the console process (server/operation/runtime.py,
the in-thread loop of server/loop_host/handle.py) and the loop process (server/loop_host/child.py)."""
from __future__ import annotations

import gc
import logging
import os

__all__ = ["LOOP_SWITCH_INTERVAL_S", "SERVER_NICE", "freeze_heap", "raise_server_priority",
           "set_realtime_priority"]

log = logging.getLogger(__name__)

#: A thread waiting for the GIL gets it after at most this interval (s): neither the loop thread
#: waking at its deadline nor the event loop answering a halt may wait the default 5 ms.
LOOP_SWITCH_INTERVAL_S = 0.0005
#: Nice value of the console server's threads (event loop, halt, telemetry) with real-time
#: scheduling on; heavy request work runs in worker processes at normal priority.
SERVER_NICE = -10


def freeze_heap() -> None:
    """Collect, then freeze the heap built so far (imports, configuration, the plant, the app)
    out of the garbage collector's scans: a full collection of it holds the GIL for longer than
    a control period, so the loop's thread would stall behind it; after the freeze a collection
    only walks what was allocated since. Called once before the loop starts cycling."""
    gc.collect()
    gc.freeze()


def set_realtime_priority(priority: int) -> bool:
    """Put the calling thread under SCHED_FIFO at `priority` (1-99; 0: leave it as it is).

    Woken at its deadline, a real-time thread gets a CPU at once instead of waiting behind the
    other processes of the machine, which is what keeps the loop's jitter low on a busy machine.
    It needs CAP_SYS_NICE; without it the loop runs at normal priority, with a warning. Linux's
    real-time throttling keeps a runaway FIFO thread from freezing the machine.
    """
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:
        log.warning("control loop at normal priority (SCHED_FIFO %d refused: %s): expect more jitter",
                    priority, exc)
        return False
    log.info("control loop thread at real-time priority SCHED_FIFO %d", priority)
    return True


def raise_server_priority(nice: int = SERVER_NICE) -> bool:
    """Give the calling thread, and the threads and processes it starts from now on, the nice
    value `nice`: on a busy machine the event loop answering a halt is scheduled before the
    normal-priority work. Needs CAP_SYS_NICE; without it, a warning."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)  # Linux: the calling thread
    except (AttributeError, OSError) as exc:
        log.warning("console server at normal priority (nice %d refused: %s)", nice, exc)
        return False
    return True
