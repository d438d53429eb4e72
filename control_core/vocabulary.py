"""The lists of names the console's interfaces use beyond the state machine's own groups: where a
stream may start, where the loop follows a reference, and the statuses of a run in the history.
Each is defined here once; the server's models, the store and ``GET /api/config`` (``vocabulary``,
which the dashboard reads) take them from here, as they take the states, their groups, the
controllers and the pose fields from `control_core.loop`."""
from __future__ import annotations

from .loop import MOTION_STATES, RUN_STATES

__all__ = ["RUN_STATUSES", "STREAM_START_STATES", "TRACKING_STATES"]

#: States from which a stream of targets may start.
STREAM_START_STATES = ("holding",)
#: States in which the loop follows a reference (the tracking errors mean something).
TRACKING_STATES = ("homing", "running") + MOTION_STATES
#: A run's status in the run history: its state while active, how it ended, or "interrupted"
#: (the console process ended during it).
RUN_STATUSES = RUN_STATES + ("done", "halted", "interrupted")
