"""POST /api/halt (emergency halt, no token) and POST /api/halt/reset (token)."""
from __future__ import annotations

from fastapi import APIRouter

from ..models import HaltResponse
from .deps import Authorized, RuntimeDep, StrictJSONRoute

router = APIRouter(prefix="/api", tags=["halt"], route_class=StrictJSONRoute)

REST_HALT_REASON = "operator halt (REST)"


@router.post("/halt", response_model=HaltResponse)
def halt(runtime: RuntimeDep) -> dict:
    """Emergency halt: valves to zero at once, latched (the next cycle logs it). No token needed;
    any body is ignored."""
    runtime.loop.halt(REST_HALT_REASON)
    return {"state": "halted"}


@router.post("/halt/reset", response_model=HaltResponse,
             responses={409: {"description": "the console is not halted"}, 401: {"description": "no valid token"}})
def reset(runtime: RuntimeDep, _: Authorized) -> dict:
    """Clear a latched halt → idle (token needed; 409 when not halted)."""
    runtime.loop.reset()
    return {"state": runtime.loop.state}
