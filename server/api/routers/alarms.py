"""Alarms held by the server (server/operation/alarms.py): GET /api/alarms, POST /api/alarms/{id}/ack,
POST /api/alarms/{id}/shelve. Reading is open; acknowledging and shelving need the operator role
and are journaled with who did it."""
from __future__ import annotations

from fastapi import APIRouter, Path

from ..models.operators import AlarmRecord, ShelveRequest
from .deps import Operator, RuntimeDep, StrictJSONRoute

router = APIRouter(prefix="/api/alarms", tags=["alarms"], route_class=StrictJSONRoute)

AlarmId = Path(max_length=32, description="the alarm's id (text)")
_REFUSED = {401: {"description": "no valid token"}, 403: {"description": "the operator role is needed"},
            404: {"description": "no such alarm"}}


@router.get("", response_model=list[AlarmRecord])
async def list_alarms(runtime: RuntimeDep) -> list[dict]:
    """The standing alarms (not both cleared and acknowledged), then the recent others, newest first."""
    return runtime.alarms.list()


@router.post("/{alarm_id}/ack", response_model=AlarmRecord, responses=_REFUSED)
async def acknowledge_alarm(runtime: RuntimeDep, user: Operator, alarm_id: str = AlarmId) -> dict:
    """Acknowledge the alarm, for every browser at once (acknowledging it again changes nothing)."""
    return runtime.alarms.acknowledge(alarm_id, user.name)


@router.post("/{alarm_id}/shelve", response_model=AlarmRecord, responses={
    **_REFUSED, 409: {"description": "the alarm is cleared and acknowledged"},
    422: {"description": "minutes outside (0, console.alarm_max_shelve_min]"}})
async def shelve_alarm(req: ShelveRequest, runtime: RuntimeDep, user: Operator, alarm_id: str = AlarmId) -> dict:
    """Hide a standing alarm from the alarm bar (and the frames' ``alarms``) for ``minutes``; it
    stands again after them."""
    return runtime.alarms.shelve(alarm_id, req.minutes, user.name)
