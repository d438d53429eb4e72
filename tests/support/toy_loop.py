"""A `ControlLoop` with one command of its own, declared by one `register` call and nothing
else: the loop process must reach it through its generic proxy and dispatch."""
from __future__ import annotations

import os

from control_core.runtime.commands import REAL, Arg, Command, register
from control_core.runtime.loop import ControlLoop

ECHO = register(Command("echo_scaled", (Arg("value", REAL), Arg("times", (int,), 2)), returns=dict,
                        doc="value × times, with the loop's state and the process it ran in."))


class ToyLoop(ControlLoop):
    def echo_scaled(self, value: float, times: int = 2) -> dict:
        self.echoed = getattr(self, "echoed", 0) + 1
        return {"product": value * times, "state": self.state, "pid": os.getpid(), "calls": self.echoed}
