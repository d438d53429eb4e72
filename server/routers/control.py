"""Control authority (server/control.py) and who a token names: GET /api/control,
POST /api/control/take, POST /api/control/release, GET /api/session."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Depends, Request
from fastapi.security import HTTPAuthorizationCredentials

from ..auth import _bearer, user_of_token
from ..models.operators import ControlStatus, ControlTake, SessionInfo
from ..settings import is_loopback
from .deps import Operator, RuntimeDep, SettingsDep, StrictJSONRoute

router = APIRouter(prefix="/api", tags=["control"], route_class=StrictJSONRoute)

_TAKE = {401: {"description": "no valid token"}, 403: {"description": "the role does not allow it (operator needed)"},
         409: {"description": "another user is in control (named in detail.value); force is for engineers"}}


@router.get("/control", response_model=ControlStatus)
async def get_control(runtime: RuntimeDep) -> dict:
    """Who is in control now (null: nobody; an operator's first motion command takes it)."""
    return runtime.control.status()


@router.post("/control/take", response_model=ControlStatus, responses=_TAKE)
async def take_control(runtime: RuntimeDep, user: Operator,
                       req: Annotated[ControlTake | None, Body()] = None) -> dict:
    """Take control (operator or engineer). 409 while another user holds it, naming them, unless
    an engineer sends ``{"force": true}`` (journaled with the previous holder)."""
    return runtime.control.take(user, force=bool(req and req.force))


@router.post("/control/release", response_model=ControlStatus, responses={
    **_TAKE, 409: {"description": "this user is not in control"}})
async def release_control(runtime: RuntimeDep, user: Operator) -> dict:
    """Release control (only its holder may: 409 otherwise)."""
    return runtime.control.release(user)


@router.get("/session", response_model=SessionInfo)
async def session(request: Request, settings: SettingsDep,
                  credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> dict:
    """Who the bearer token names (no token or a wrong one: null, never 401), and whether this is
    a single-user, loopback-only console."""
    presented = credentials.credentials if credentials is not None else None
    user = user_of_token(request.app, presented)
    throttle = getattr(request.app.state, "auth_throttle", None)
    if presented and user is None and throttle is not None:  # no oracle for guessing tokens
        client = request.client.host if request.client is not None else "?"
        _, delay = throttle.failed(client)
        if delay:
            await throttle.wait(client, delay)
    users = request.app.state.users
    try:
        named = sum(1 for u in users.list() if u["revoked"] is None)
    except (OSError, ValueError):
        named = 0
    return {"user": user.name if user else None, "role": user.role if user else None, "named_users": named,
            "loopback_only": is_loopback(settings.host), "single_user": named == 0}
