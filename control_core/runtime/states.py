"""The console's state machine: the states (defined once), the events that move between them, and
every allowed transition in one table.

States (valves are non-zero only in ``homing``, ``running``, ``parking``, ``moving``,
``holding`` and ``streaming``):

- ``idle``: no run; sensors read and the pose estimated, valves zero.
- ``initial_test``: a run has been accepted; the platform is held at rest while the gyro bias is
  averaged ("initial testing" of the paper).
- ``homing``: a smooth move from the pose at rest to the trajectory's first pose.
- ``running``: the trajectory is tracked; trajectory time t starts at 0.
- ``done``: the trajectory ended; valves zero; a new run may start.
- ``halted``: latched after an emergency halt or an on-line fault, until a reset (→ ``idle``).
- ``parking`` → ``parked``: a jerk-limited move to the park pose, then valves zero there.
- ``moving`` → ``holding``: a jerk-limited move, then closed-loop at the target.
- ``streaming``: following streamed targets (from ``holding``); stream lost → ``parking``.

The string values are the API's (``GET /api/state``, telemetry, the run log's ``state`` column);
the machine hands out those plain strings, so nothing outside needs the enum.
"""
from __future__ import annotations

from enum import Enum

__all__ = ["State", "Event", "TRANSITIONS", "StateMachine", "StateError", "STATES", "RUN_STATES",
           "MOTION_STATES", "ACTIVE_STATES", "START_STATES", "RESTING_STATES",
           "STREAM_START_STATES", "TRACKING_STATES", "RUN_STATUSES"]


class StateError(RuntimeError):
    """An action not allowed in the console's current state (HTTP 409 at the edge)."""


class State(str, Enum):
    IDLE = "idle"
    INITIAL_TEST = "initial_test"
    HOMING = "homing"
    RUNNING = "running"
    DONE = "done"
    HALTED = "halted"
    PARKING = "parking"
    PARKED = "parked"
    MOVING = "moving"
    HOLDING = "holding"
    STREAMING = "streaming"


class Event(str, Enum):
    START_RUN = "start_run"            # a run accepted: hold at rest for the initial test
    BIAS_DONE = "bias_done"            # the initial test is over: home
    HOMED = "homed"                    # homing is over: track the trajectory
    TRAJECTORY_END = "trajectory_end"  # the trajectory's duration has passed
    PARK = "park"                      # a move to the park pose
    MOVE = "move"                      # a move to a pose (engage: the neutral pose)
    PARK_SETTLED = "park_settled"      # at the park pose: valves zero
    MOVE_SETTLED = "move_settled"      # at the move's target: hold it
    STREAM_START = "stream_start"
    STREAM_STOP = "stream_stop"
    STREAM_LOST = "stream_lost"        # no streamed target for stream_park_s: park
    HALT = "halt"                      # an emergency halt or an on-line fault
    RESET = "reset"                    # the halt cleared


S, E = State, Event
#: States from which a run, park, engage or move may start.
_START = (S.IDLE, S.DONE, S.PARKED, S.HOLDING)
_RUN = (S.INITIAL_TEST, S.HOMING, S.RUNNING)
_MOTION = (S.PARKING, S.MOVING, S.HOLDING, S.STREAMING)

#: Every allowed transition: (state, event) → next state. Anything else is refused.
TRANSITIONS: dict[tuple[State, Event], State] = {
    **{(s, E.START_RUN): S.INITIAL_TEST for s in _START},
    **{(s, E.PARK): S.PARKING for s in _START},
    **{(s, E.MOVE): S.MOVING for s in _START},
    (S.INITIAL_TEST, E.BIAS_DONE): S.HOMING,
    (S.HOMING, E.HOMED): S.RUNNING,
    (S.RUNNING, E.TRAJECTORY_END): S.DONE,
    (S.PARKING, E.PARK_SETTLED): S.PARKED,
    (S.MOVING, E.MOVE_SETTLED): S.HOLDING,
    (S.HOLDING, E.STREAM_START): S.STREAMING,
    (S.STREAMING, E.STREAM_STOP): S.HOLDING,
    (S.STREAMING, E.STREAM_LOST): S.PARKING,
    **{(s, E.HALT): S.HALTED for s in State if s is not S.HALTED},
    (S.HALTED, E.RESET): S.IDLE,
}
del S, E

STATES: tuple[str, ...] = tuple(s.value for s in State)
RUN_STATES: tuple[str, ...] = tuple(s.value for s in _RUN)
MOTION_STATES: tuple[str, ...] = tuple(s.value for s in _MOTION)
#: States in which the platform is under way (a run or a motion): no payload change.
ACTIVE_STATES: tuple[str, ...] = RUN_STATES + MOTION_STATES
START_STATES: tuple[str, ...] = tuple(s.value for s in _START)
#: States in which the valves are zero and no run or motion is under way.
RESTING_STATES: tuple[str, ...] = ("idle", "done", "halted", "parked")
#: States from which a stream of targets may start.
STREAM_START_STATES: tuple[str, ...] = tuple(s.value for (s, e) in TRANSITIONS if e is Event.STREAM_START)
#: States in which the loop follows a reference (the tracking errors mean something).
TRACKING_STATES: tuple[str, ...] = ("homing", "running") + MOTION_STATES
#: A run's status in the run history: its state while active, how it ended, or "interrupted"
#: (the console process ended during it).
RUN_STATUSES: tuple[str, ...] = RUN_STATES + ("done", "halted", "interrupted")

# (state value, event) → next state value: what `fire` looks up each time (no enum hashing).
_TABLE: dict[tuple[str, Event], str] = {(s.value, e): n.value for (s, e), n in TRANSITIONS.items()}


class StateMachine:
    """The current state (a plain string of :data:`STATES`) and its moves through :data:`TRANSITIONS`.

    ``state`` may be read from any thread; :meth:`fire` is called with the loop's lock held.
    """

    __slots__ = ("state",)

    def __init__(self, state: str = "idle"):
        if state not in STATES:
            raise ValueError(f"unknown state {state!r}; one of {', '.join(STATES)}")
        self.state = state

    def allows(self, event: Event) -> bool:
        return (self.state, event) in _TABLE

    def fire(self, event: Event) -> str:
        """Move on `event`; StateError naming the state and the event when the table has no such move."""
        nxt = _TABLE.get((self.state, event))
        if nxt is None:
            raise StateError(f"{event.value} is not allowed when the console is {self.state}")
        self.state = nxt
        return nxt

    def halt(self) -> bool:
        """→ ``halted`` from any state; False when it was latched already."""
        if self.state == "halted":
            return False
        self.state = _TABLE[(self.state, Event.HALT)]
        return True
