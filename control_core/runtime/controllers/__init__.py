"""The loop's controllers, one interface (:class:`~.base.LoopController`): ``update(cycle input)
-> Command``, ``on_activate``, ``on_deactivate``, ``status()``. The loop keeps ONE active.

- :class:`~.run.RunController`: a trajectory run (initial test → homing → running → done);
- :class:`~.park.ParkController`: a jerk-limited move to the park pose → parked (valves zero);
- :class:`~.move.MoveController`: engage and move (→ holding), and holding a pose;
- :class:`~.stream.StreamController`: following streamed targets (lost → park).

The motion controllers follow a :class:`~.path.MotionPath` (the online generator through the
envelope); what they share lives in ``base`` and ``path``.
"""
from .base import Command, ControllerContext, CycleInput, LoopController
from .move import MoveController
from .park import ParkController
from .path import MotionPath
from .run import RunController
from .stream import StreamController

__all__ = ["Command", "ControllerContext", "CycleInput", "LoopController", "MotionPath", "MoveController",
           "ParkController", "RunController", "StreamController"]
