"""GET /api/events: the console's event journal (server/persistence/journal.py), newest first, a bounded
page at a time (``limit``; ``before_id`` pages further back, ``after_id`` asks for what is newer).

Worst-case cost: one indexed query returning at most MAX_LIMIT events, each at most a few kB
(the journal bounds message and data sizes), over a table pruned to its configured size."""
from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, Request
from pydantic import BaseModel, ConfigDict, Field

from ...persistence.journal import KINDS
from .deps import StoreDep

router = APIRouter(prefix="/api", tags=["events"])

EventKind = Literal["command", "refused", "halt", "fault", "warning", "state", "alarm"]
EventSource = Literal["rest", "ws", "viewer", "cli", "loop", "io", "halt port"]
MAX_LIMIT = 1000


class Event(BaseModel):
    """One journal event."""

    model_config = ConfigDict(extra="ignore")

    id: int = Field(description="event number, increasing with time (dimensionless)")
    time: float = Field(description="when it happened, unix time, s")
    kind: EventKind = Field(description="command (accepted), refused (a command refused, with the status and "
                                         "reason), halt (an operator's or the console's halt), fault (a halt "
                                         "the loop decided), warning, state (a state change), alarm (an alarm "
                                         "raised, cleared, acknowledged or shelved: server/operation/alarms.py) (text)")
    source: EventSource = Field(description="where it came from: rest, ws (websocket), viewer (3D view), "
                                            "cli, loop, io, halt port (the halt port's listener) (text)")
    message: str = Field(description="what happened and why (text)")
    data: dict[str, Any] = Field(description="the details: request, status, reason, values, trajectory t (s), "
                                             "run id (JSON object)")


def _kinds(kind: str | None) -> tuple[str, ...] | None:
    if kind is None:
        return None
    kinds = tuple(k.strip() for k in kind.split(",") if k.strip())
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        raise HTTPException(422, detail={"message": f"kind must be one or more of {', '.join(KINDS)} "
                                                    f"(comma-separated), got {kind!r}", "field": "kind",
                                         "value": kind})
    return kinds


@router.get("/events", response_model=list[Event], responses={422: {"description": "bad kind, since or limit"}})
def list_events(request: Request,
                kind: Annotated[str | None, Query(max_length=100, description=(
                    "only events of this kind, or of these comma-separated kinds "
                    "(command, refused, halt, fault, warning, state) (text)"))] = None,
                since: Annotated[float | None, Query(ge=0, le=1e11, allow_inf_nan=False,
                                                     description="only events at or after this unix time, s")] = None,
                after_id: Annotated[int | None, Query(ge=0, le=2**62,
                                                      description="only events with a larger id (dimensionless)")] = None,
                before_id: Annotated[int | None, Query(ge=0, le=2**62, description=(
                    "only events with a smaller id: the next page back is before_id = the last id of "
                    "this one (dimensionless)"))] = None,
                limit: Annotated[int, Query(ge=1, le=MAX_LIMIT,
                                            description=f"at most this many events, 1..{MAX_LIMIT} (dimensionless)")] = 100,
                *, store: StoreDep) -> list[dict]:
    """The event journal, newest first: commands (accepted and refused), halts, faults, warning
    bursts and state changes, each with its time, source, message and details. One page of at
    most `limit`; before_id pages back through the history."""
    journal = request.app.state.journal
    journal.flush(timeout=0.5)
    return store.list_events(kinds=_kinds(kind), since=since, after_id=after_id, before_id=before_id, limit=limit)
