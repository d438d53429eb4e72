"""The API models of named operators, the control authority and alarms (server/persistence/users.py,
server/operation/control.py, server/operation/alarms.py; docs/API.md)."""
from __future__ import annotations

from typing import Literal

from pydantic import ConfigDict, Field

from .common import _Request, _Response


# --- named operators, control authority, alarms (server/persistence/users.py, server/operation/control.py, server/operation/alarms.py) ---

class ControlStatus(_Response):
    """Who is in control (the one user whose commands move the platform)."""

    holder: str | None = Field(description="the user in control, or null: nobody (text)")
    since: float | None = Field(description="when they took it, unix time s (null: nobody)")
    last_command: float | None = Field(None, description="the holder's last command, unix time s")
    idle_release_s: float = Field(description="control is released after this long without a command from the "
                                              "holder while the platform is at rest, s")
    armed: bool = Field(False, description="the holder has armed the platform for one motion command (live hardware)")
    armed_until: float | None = Field(None, description="the arm expires then, unix time s (null: not armed)")
    armed_left_s: float | None = Field(None, description="time left of the arm as the server answered, s (null: "
                                                         "not armed; a browser counts down from it, whatever its clock)")
    arm_required: bool = Field(False, description="motion commands need an arm first (POST /api/control/arm): "
                                                  "true on live hardware, false on the simulator")
    arm_timeout_s: float | None = Field(None, description="an arm expires after this long, s")


class ControlHandOver(_Request):
    """POST /api/control/hand_over: the user who is to hold control."""

    to: str = Field(min_length=1, max_length=64, description="name of an active user with the operator or "
                                                             "engineer role (text)")


class ControlTake(_Request):
    """POST /api/control/take: ``force`` (engineers only) takes control from another holder."""

    force: bool = Field(False, description="take it even while another user holds it (engineer role; journaled)")


class SessionInfo(_Response):
    """Who the presented token names, and how the console authenticates."""

    user: str | None = Field(description="the user of the bearer token, or null: none or not valid (text)")
    role: Literal["observer", "operator", "engineer"] | None = Field(description="their role (text)")
    named_users: int = Field(description="live named users of this console, a count (0: only the console token)")
    loopback_only: bool = Field(description="the console listens on loopback only: reachable from this machine only")
    single_user: bool = Field(description="no named users: one console token (an engineer's) for everything, a "
                                          "single-user bench")


class AlarmRecord(_Response):
    """One alarm held by the server (server/operation/alarms.py): one per cause."""

    id: str = Field(description="the alarm's id (text)")
    cause: str = Field(description="what it is about, its key: one alarm per cause (text)")
    priority: Literal["low", "medium", "high", "critical"] = Field(description="its priority (text)")
    text: str = Field(description="what happened, in words (text)")
    raised: float = Field(description="when it was raised, unix time s")
    last_raised: float | None = Field(None, description="when its cause last came back, unix time s")
    count: int = Field(1, description="how often its cause came while it stood (count)")
    cleared: float | None = Field(description="when its condition went away, unix time s (null: still present)")
    acknowledged: float | None = Field(None, description="when it was acknowledged, unix time s (null: not yet)")
    acknowledged_by: str | None = Field(description="who acknowledged it (text; null: nobody yet)")
    shelved_until: float | None = Field(description="hidden from the alarm bar until then, unix time s (null: not "
                                                    "shelved)")
    shelved_by: str | None = Field(None, description="who shelved it (text)")
    reason: str | None = Field(None, description="a halt's reason, as the loop gave it (text)")
    kind: str | None = Field(None, description="halt (an operator's or the console's) or fault (the loop's) (text)")
    t: float | None = Field(None, description="trajectory time when it was raised, s")
    run_id: str | None = Field(None, description="the run in progress or last run then (text)")
    during: str | None = Field(None, description="the console's state before (text)")


class ShelveRequest(_Request):
    """POST /api/alarms/{id}/shelve: hide the alarm for a limited time."""

    model_config = ConfigDict(extra="forbid", strict=False, allow_inf_nan=False)

    minutes: float = Field(gt=0, description="how long, minutes of 60 s (at most GET /api/config "
                                             "console.alarm_max_shelve_min)")
