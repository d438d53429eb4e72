"""The console's two hosts of the control loop implement the one declared loop-handle interface,
and the in-thread host cycles, carries the payload to the simulated platform and stops cleanly."""
from __future__ import annotations

import inspect
import time

import numpy as np
import pytest
from support.wait import hold_for

from control_core.config import load_config
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.runtime.loop import StateError
from control_core.model.statics import Payload, PointMass
from server.loop_host.handle import LoopHandle, ThreadedLoop
from server.loop_host.process import LoopProcess

CFG = load_config()


def _members(cls) -> set[str]:
    return {n for n in dir(cls) if not n.startswith("_")}


def _protocol_members() -> set[str]:
    own = {n for n, v in vars(LoopHandle).items() if not n.startswith("_")}
    return own | set(LoopHandle.__annotations__)


@pytest.mark.parametrize("variant", [ThreadedLoop, LoopProcess])
def test_each_host_has_every_member_of_the_loop_handle(variant):
    missing = {n for n in _protocol_members() - {"on_run_end"} if not hasattr(variant, n)}
    assert not missing, f"{variant.__name__} lacks {sorted(missing)}"


@pytest.mark.parametrize("variant", [ThreadedLoop, LoopProcess])
def test_each_host_takes_the_arguments_the_handle_declares(variant):
    for name in _protocol_members() - {"on_run_end"}:
        declared = getattr(LoopHandle, name)
        actual = getattr(variant, name)
        if isinstance(declared, property):
            assert isinstance(actual, property), f"{variant.__name__}.{name} is not a property"
            continue
        want = [p for p in inspect.signature(declared).parameters.values()]
        got = inspect.signature(actual).parameters
        for p in want:
            assert p.name in got, f"{variant.__name__}.{name} has no parameter {p.name!r}"
            assert got[p.name].default == p.default, f"{variant.__name__}.{name}({p.name}) default differs"


def test_the_in_thread_loop_cycles_from_start_and_releases_its_driver_at_close():
    driver = SimulatorDriver(CFG, plant="ideal")
    loop = ThreadedLoop(CFG, driver, Payload(), wall_period=0.002)
    assert isinstance(loop, LoopHandle)
    assert loop.timing()["cycles"] == 0
    loop.start()
    loop.start()  # idempotent: one thread
    deadline = time.monotonic() + 10.0
    while loop.timing()["cycles"] < 20:
        assert time.monotonic() < deadline, "the in-thread loop did not cycle"
        time.sleep(0.01)
    loop.close()
    cycles = loop.timing()["cycles"]
    hold_for(lambda: loop.timing()["cycles"] == cycles, 0.05, what="no cycle after close")
    assert np.all(driver._u == 0.0)


class _RecordingSimulator(SimulatorDriver):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.payloads = []

    def set_payload(self, payload):
        self.payloads.append(payload)
        super().set_payload(payload)


def test_the_in_thread_loop_puts_the_payload_on_the_simulated_platform_and_refuses_it_during_a_run():
    driver = _RecordingSimulator(CFG, plant="ideal")
    loop = ThreadedLoop(CFG, driver, Payload())
    payload = Payload((PointMass(50.0, (10.0, 0.0, 5.0)),))
    loop.set_payload(payload)
    assert loop.payload is payload
    assert driver.payloads == [payload]
    loop.park()
    with pytest.raises(StateError):
        loop.set_payload(Payload())
    assert driver.payloads == [payload], "a refused payload reached the simulated platform"
    loop.close()


def test_a_hardware_driver_ignores_the_declared_payload():
    from control_core.hardware.interface import Driver

    class Bare(Driver):
        mode = "hardware"

        def read(self):
            raise AssertionError("not read")

        def write(self, u):
            raise AssertionError("not written")

        def safe(self):
            pass

    assert Bare().set_payload(Payload()) is None
