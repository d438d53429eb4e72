"""POST /api/halt (emergency halt, no token) and POST /api/halt/reset (token).

The halt is the first thing its request does and it waits for nothing: the handler is a
coroutine with coroutine dependencies (no thread pool), reads no body (the body-size limit does
not apply to it: a halt with a huge body still halts), and ``loop.halt`` only posts the request
(server/loop_host/process.py). The reset may take a while: after a loop process failure it starts a
new one."""
from __future__ import annotations

import time

from fastapi import APIRouter
from starlette.exceptions import HTTPException as StarletteHTTPException

from control_core.runtime.loop import StateError

from ..models.config import HaltResponse, ResetResponse
from .deps import Operator, RuntimeDep, StrictJSONRoute

router = APIRouter(prefix="/api", tags=["halt"], route_class=StrictJSONRoute)

REST_HALT_REASON = "operator halt (REST)"
HALT_PATH = "/api/halt"
_LATCH_WAIT_CYCLES = 50  # 0.5 s at 100 Hz


async def warm_up(app) -> None:
    """Route one request that matches nothing through the app's router once, at start: FastAPI
    builds the state of every route (their models) at the first request that reaches it, and
    the first halt after a start must not wait for that."""
    async def receive() -> dict:
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(message: dict) -> None:
        pass

    path = HALT_PATH + "/-"
    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "GET",
             "scheme": "http", "path": path, "raw_path": path.encode(), "root_path": "", "query_string": b"",
             "headers": [], "client": ("127.0.0.1", 0), "server": ("127.0.0.1", 0), "app": app}
    try:
        await app.router(scope, receive, send)
    except StarletteHTTPException:  # the 404 of the path that matches nothing
        pass


@router.post("/halt", response_model=HaltResponse)
async def halt(runtime: RuntimeDep) -> dict:
    """Emergency halt: valves to zero at once, latched (the next cycle logs it). No token needed;
    any body, of any size, is ignored (never read)."""
    runtime.loop.halt(REST_HALT_REASON)
    runtime.control.disarm()
    return {"state": "halted"}


@router.post("/halt/reset", response_model=ResetResponse,
             responses={409: {"description": "the console is not halted"}, 401: {"description": "no valid token"},
                        503: {"description": "the control loop process failed and a new one did not start"}})
def reset(runtime: RuntimeDep, user: Operator) -> dict:
    """Clear a latched halt → idle (token needed; 409 when not halted). A halt requested less
    than one cycle ago is latched by the next cycle: the reset waits for it (a few periods).
    After the control loop process died or stalled, the reset starts a new one (same driver,
    payload and thresholds; a few seconds) and the console is idle again. Only the user in
    control (taking it when nobody holds it) or an engineer may reset."""
    runtime.control.require(user, "reset halt", engineer_overrides=True)
    loop = runtime.loop
    period = 1.0 / runtime.cfg.control.rate_hz
    deadline = time.monotonic() + _LATCH_WAIT_CYCLES * period
    while True:
        try:
            cleared = loop.reset()
            break
        except StateError:
            # Halted but not latched yet: wait for the next cycle. Not halted at all: 409.
            if loop.state != "halted" or time.monotonic() > deadline:
                raise
            time.sleep(period / 4)
    runtime.control.disarm()   # an arm from before the halt does not carry over
    state = loop.state
    return {"state": state, "halt_reason": loop.halt_reason if state == "halted" else None, "cycle": cleared}
