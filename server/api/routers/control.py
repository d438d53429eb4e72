"""Control authority (server/operation/control.py) and who a token names: GET /api/control,
POST /api/control/take, POST /api/control/release, POST /api/control/arm,
POST /api/control/hand_over, GET /api/session."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Depends, Request
from fastapi.security import HTTPAuthorizationCredentials

from ..auth import _bearer, user_of_token
from ...operation.control import ControlRefused
from ..models.operators import ControlHandOver, ControlStatus, ControlTake, SessionInfo
from ...persistence.users import CONSOLE_USER, User
from ...settings import is_loopback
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


@router.post("/control/arm", response_model=ControlStatus, responses={
    **_TAKE, 409: {"description": "this user is not in control, or the platform is halted"}})
async def arm(runtime: RuntimeDep, user: Operator) -> dict:
    """Arm the platform for one motion command (a run, park, engage, move, stream start), for
    ``arm_timeout_s`` (the holder only: 409 otherwise). Needed on live hardware (``arm_required``);
    a halt disarms. Journaled with who armed."""
    return runtime.control.arm(user)


@router.post("/control/hand_over", response_model=ControlStatus, responses={
    **_TAKE, 404: {"description": "no active user of that name (detail.field: to)"},
    409: {"description": "this user neither holds control nor is an engineer"},
    422: {"description": "that user's role may not hold control (observer)"}})
async def hand_over(req: ControlHandOver, request: Request, runtime: RuntimeDep, user: Operator) -> dict:
    """Make ``to`` the holder (an active user with the operator or engineer role): by the holder or
    by an engineer. Journaled with both names; any arm is dropped."""
    return runtime.control.hand_over(user, _active_user(request, req.to))


def _role_of(app, name: str) -> str | None:
    """The role of the active user ``name`` (the console token's user: engineer), or None."""
    if name == CONSOLE_USER:
        return "engineer"
    try:
        found = [u for u in app.state.users.list() if u["name"] == name and u["revoked"] is None]
    except (OSError, ValueError):
        found = []
    return found[0]["role"] if found else None


def may_hold_control(app, name: str) -> bool:
    """Whether ``name`` is an active user with the operator or engineer role."""
    return _role_of(app, name) in ("operator", "engineer")


def _active_user(request: Request, name: str) -> User:
    """The active user ``name`` may hold control: 404 when there is none, 422 for an observer."""
    shown = name if len(name) <= 64 else name[:64] + "…"
    role = _role_of(request.app, name)
    if role is None:
        raise ControlRefused(f"to: no active user {shown!r} (see stewart-console users list)", None, status=404,
                             field="to", value=shown)
    if role not in ("operator", "engineer"):
        raise ControlRefused(f"to: {shown} has the {role} role; control goes to an operator or an engineer", None,
                             status=422, field="to", value=shown)
    return User(shown, role)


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
