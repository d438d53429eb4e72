"""POST /api/halt (emergency halt, no token) and POST /api/halt/reset (token)."""
from __future__ import annotations

import time

from fastapi import APIRouter

from control_core.loop import StateError

from ..models import HaltResponse
from .deps import Authorized, RuntimeDep, StrictJSONRoute

router = APIRouter(prefix="/api", tags=["halt"], route_class=StrictJSONRoute)

REST_HALT_REASON = "operator halt (REST)"
_LATCH_WAIT_CYCLES = 50  # 0.5 s at 100 Hz


@router.post("/halt", response_model=HaltResponse)
async def halt(runtime: RuntimeDep) -> dict:
    """Emergency halt: valves to zero at once, latched (the next cycle logs it). No token needed;
    any body is ignored."""
    # Called on the event loop itself, ahead of anything queued for the thread pool: the halt
    # only takes the loop's lock for the valve write.
    runtime.loop.halt(REST_HALT_REASON)
    return {"state": "halted"}


@router.post("/halt/reset", response_model=HaltResponse,
             responses={409: {"description": "the console is not halted"}, 401: {"description": "no valid token"}})
def reset(runtime: RuntimeDep, _: Authorized) -> dict:
    """Clear a latched halt → idle (token needed; 409 when not halted). A halt requested less
    than one cycle ago is latched by the next cycle: the reset waits for it (a few periods)."""
    loop = runtime.loop
    period = 1.0 / runtime.cfg.control.rate_hz
    deadline = time.monotonic() + _LATCH_WAIT_CYCLES * period
    while True:
        try:
            loop.reset()
            break
        except StateError:
            # Halted but not latched yet: wait for the next cycle. Not halted at all: 409.
            if loop.state != "halted" or time.monotonic() > deadline:
                raise
            time.sleep(period / 4)
    return {"state": loop.state}
