"""A new driver is its module and one registration (docs/ARCHITECTURE.md, "A new driver").

The toy driver here wraps the simulated plant under a URL scheme of its own (``toy:PLANT``) and
counts what the loop asks of it; registered with the registry's decorator, it is built from its
URL by the registry alone and a ControlLoop completes a short run on it, through the loop's
public interface only (start_run, step, status, halt)."""
from __future__ import annotations

import numpy as np
import pytest

from control_core.config import load_config
from control_core.hardware import registry
from control_core.hardware.interface import Driver, SensorFrame
from control_core.hardware.registry import (DriverKind, DriverUrl, DriverUrlError, build_driver, driver_mode,
                                           int_param, opaque_url, parse_driver_url, registers)
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.runtime.loop import ControlLoop, RunSpec
from control_core.planning.trajectory import Trajectory

BASE = load_config()
CFG = BASE.model_copy(update={"control": BASE.control.model_copy(update={"initial_test_s": 0.2, "homing_min_s": 0.3})})
# 1 s up by 5 cm from Experiment 1's start pose: ~150 cycles with the initial test and homing.
MOVE = Trajectory("short move", np.array([0.0, 1.0]),
                  np.array([[0, 0, 65.0, 0, 0, 0], [0, 0, 70.0, 0, 0, 0]]))
SCHEME = "toy"


class ToyDriver(Driver):
    """The simulated plant behind a driver of its own: counts reads, writes and safe() calls."""

    mode = "simulator"

    def __init__(self, cfg, plant: str, seed: int | None, payload=None, initial_pose=None):
        self.inner = SimulatorDriver(cfg, plant=plant, payload=payload, initial_pose=initial_pose, seed=seed)
        self.reads = self.writes = self.safes = 0
        self.last_u = np.zeros(6)

    def read(self) -> SensorFrame:
        self.reads += 1
        return self.inner.read()

    def write(self, u: np.ndarray) -> None:
        self.writes += 1
        self.last_u = np.array(u, dtype=float)
        self.inner.write(u)

    def safe(self) -> None:
        self.safes += 1
        self.inner.safe()

    def set_payload(self, payload) -> None:
        self.inner.set_payload(payload)

    def truth(self) -> dict | None:
        return self.inner.truth()


def parse_toy(url: str) -> DriverUrl:
    u = opaque_url(url, SCHEME, {"seed": int_param("seed", 0, None, "the toy plant's seed")})
    if u.target not in ("ideal", "realistic"):
        raise DriverUrlError(f"driver URL {url!r}: plant {u.target!r} must be ideal or realistic")
    return u


@pytest.fixture
def toy_registered():
    """The documented registration: the decorator on the driver's builder."""
    @registers(SCHEME, "simulator", "toy:ideal", parse_toy)
    def build(u: DriverUrl, cfg, *, payload=None, initial_pose=None) -> Driver:
        return ToyDriver(cfg, u.target, u.params.get("seed"), payload, initial_pose)

    yield build
    registry.unregister(SCHEME)


def test_a_registered_driver_is_built_from_its_url_by_the_registry(toy_registered):
    assert SCHEME in registry.schemes()
    assert driver_mode("toy:realistic?seed=4") == "simulator"
    assert parse_driver_url("toy:realistic?seed=4").params == {"seed": 4}
    drv = build_driver("toy:ideal", CFG)
    assert isinstance(drv, ToyDriver) and drv.inner.plant.kind == "ideal"


@pytest.mark.parametrize("url, part", [("toy:", "target"), ("toy://ideal", "no //"),
                                       ("toy:ideal?speed=2", "unknown parameter 'speed'"),
                                       ("toy:realistic?seed=-1", "seed='-1'"),
                                       ("toy:moon", "plant 'moon'")])
def test_a_bad_url_of_the_new_driver_names_the_wrong_part(toy_registered, url, part):
    with pytest.raises(DriverUrlError, match="driver URL") as err:
        build_driver(url, CFG)
    assert part in str(err.value)


def test_a_control_loop_completes_a_short_run_on_the_new_driver(toy_registered):
    drv = build_driver("toy:realistic?seed=3", CFG)
    loop = ControlLoop(CFG, drv)
    loop.step()
    loop.start_run(RunSpec(run_id="toy-run", trajectory=MOVE, controller="computed_force"))
    steps = 1
    while loop.status().state not in ("done", "halted") and steps < 1000:
        loop.step()
        steps += 1
    status = loop.status()
    assert status.state == "done", status.halt_reason
    assert status.run_id == "toy-run"
    assert drv.reads == steps and drv.writes >= 100
    assert 68.0 < status.pose[2] < 71.0     # the platform went up (z, cm) most of the 5 cm asked
    loop.halt("operator halt")
    loop.step()
    assert loop.status().state == "halted" and drv.safes >= 1
    assert np.all(drv.last_u == 0.0)


def test_the_builder_may_be_named_and_is_imported_at_the_first_build():
    registry.register(DriverKind("toy-named", "simulator", "toy-named:ideal",
                                 lambda url: opaque_url(url, "toy-named", {}),
                                 "control_core.hardware.sim.driver:SimulatorDriver"))
    try:
        kind = registry.DriverKind("x", "simulator", "x:", parse_toy, "control_core.hardware.sim.driver:SimulatorDriver")
        assert kind.builder() is SimulatorDriver
        with pytest.raises(ValueError, match="package.module:function"):
            registry.register(DriverKind("toy-bad", "simulator", "toy-bad:", parse_toy, "no-colon"))
    finally:
        registry.unregister("toy-named")
    with pytest.raises(KeyError, match="toy-named"):
        registry.unregister("toy-named")
