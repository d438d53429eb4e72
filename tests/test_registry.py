"""The driver registry: a Driver built from a URL keyed by its scheme (sim:, udp://, modbus-tcp://),
every bad URL refused naming the wrong part, and serve, the loop process and the experiments
building their drivers through it."""
from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from control_core.config import load_config
from control_core.hardware import registry
from control_core.hardware.registry import (DriverKind, DriverUrlError, build_driver, driver_mode,
                                           parse_driver_url, simulator_url)
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.hardware.udp import UdpHardwareDriver
from control_core.model.statics import Payload, PointMass
from server.settings import Settings

CFG = load_config()


@pytest.mark.parametrize("url, scheme, target, port, params, mode", [
    ("sim:ideal", "sim", "ideal", None, {}, "simulator"),
    ("sim:realistic", "sim", "realistic", None, {}, "simulator"),
    ("sim:realistic?seed=7", "sim", "realistic", None, {"seed": 7}, "simulator"),
    ("udp://10.0.0.2:9900", "udp", "10.0.0.2", 9900, {}, "hardware"),
    ("udp://[::1]:9900", "udp", "::1", 9900, {}, "hardware"),
    ("modbus-tcp://192.168.1.20:502?unit=3", "modbus-tcp", "192.168.1.20", 502, {"unit": 3}, "hardware"),
    ("modbus-tcp://io-unit.lab", "modbus-tcp", "io-unit.lab", 502, {}, "hardware"),
    ("modbus-tcp://127.0.0.1:5020?unit=0", "modbus-tcp", "127.0.0.1", 5020, {"unit": 0}, "hardware"),
])
def test_valid_urls_parse_into_their_parts(url, scheme, target, port, params, mode):
    u = parse_driver_url(url)
    assert (u.scheme, u.target, u.port, u.params) == (scheme, target, port, params)
    assert driver_mode(url) == mode


@pytest.mark.parametrize("url, named", [
    ("", "non-empty"),
    ("tcp://10.0.0.2:502", "unknown scheme 'tcp'"),
    ("10.0.0.2:9900", "unknown scheme"),
    ("sim:fast", "plant 'fast'"),
    ("sim:", "plant '(none)'"),
    ("sim://ideal", "no //"),
    ("sim:ideal?seed=1", "unknown parameter 'seed'"),
    ("sim:realistic?seed=x", "seed='x'"),
    ("sim:realistic?seed=-1", "seed='-1'"),
    ("sim:realistic?seed=1&seed=2", "'seed' given twice"),
    ("sim:realistic?noise=0", "unknown parameter 'noise'"),
    ("udp://10.0.0.2", "port is missing"),
    ("udp://10.0.0.2:99999", "port"),
    ("udp://10.0.0.2:http", "port must be an integer"),
    ("udp://:9900", "host is missing"),
    ("udp://10.0.0.2:9900/unit", "unexpected path '/unit'"),
    ("udp://10.0.0.2:9900?unit=1", "unknown parameter 'unit'"),
    ("udp://10.0.0.2:9900#x", "unexpected fragment"),
    ("modbus-tcp://10.0.0.2:502?unit=256", "unit='256'"),
    ("modbus-tcp://10.0.0.2:502?unit=", "unit=''"),
    ("modbus-tcp://10.0.0.2:502?unit=one", "unit='one'"),
    ("modbus-tcp://10.0.0.2:502?slave=1", "unknown parameter 'slave'"),
    ("modbus-tcp://10.0.0.2:502?unit", "not of the form name=value"),
    ("modbus-tcp://admin:pw@10.0.0.2:502", "no user or password"),
    ("modbus-tcp:10.0.0.2:502", "expected modbus-tcp://HOST[:PORT]"),
    ("modbus-tcp://10.0.0.2:0", "port 0 is outside 1..65535"),
])
def test_every_bad_url_is_refused_naming_the_wrong_part(url, named):
    with pytest.raises(DriverUrlError) as info:
        parse_driver_url(url)
    assert named in str(info.value)
    with pytest.raises(DriverUrlError):
        build_driver(url, CFG)


def test_a_scheme_is_registered_once_and_modes_are_checked():
    with pytest.raises(ValueError, match="already registered"):
        registry.register(DriverKind("sim", "simulator", "sim:ideal", lambda u: None, lambda *a, **k: None))
    with pytest.raises(ValueError, match="mode"):
        registry.register(DriverKind("x-test", "robot", "x-test:", lambda u: None, lambda *a, **k: None))
    assert registry.schemes()[:3] == ("sim", "udp", "modbus-tcp")


def test_simulator_urls_build_the_simulator_with_its_payload_pose_and_seed():
    payload = Payload(masses=(PointMass(weight_kgf=50.0, position_cm=(10.0, 0.0, 0.0)),))
    pose = np.array([0.0, 0.0, 80.0, 0.0, 0.0, 0.0])
    d = build_driver("sim:ideal", CFG, payload=payload, initial_pose=pose)
    assert isinstance(d, SimulatorDriver) and d.kind == "ideal"
    assert np.allclose(d.truth()["pose"], pose)
    assert d.plant.payload == payload
    # The seed reaches the realistic plant: the same seed gives the same noise, another does not.
    a, b, c = (build_driver(u, CFG) for u in ("sim:realistic?seed=3", "sim:realistic?seed=3",
                                                "sim:realistic?seed=4"))
    fa, fb, fc = (np.concatenate([x.read().lvdt_v for _ in range(5)]) for x in (a, b, c))
    assert np.array_equal(fa, fb) and not np.array_equal(fa, fc)
    direct = SimulatorDriver(CFG, plant="realistic", seed=3)
    assert np.array_equal(np.concatenate([direct.read().lvdt_v for _ in range(5)]), fa)


def test_hardware_urls_build_the_hardware_drivers_from_the_config(monkeypatch):
    # The I/O link key from the environment (docs/PROTOCOL.md section 1): the test does not
    # depend on a key file another test may or may not have created.
    monkeypatch.setenv("STEWART_IO_KEY", "5" * 64)
    udp = build_driver("udp://127.0.0.1:9", CFG)
    try:
        assert isinstance(udp, UdpHardwareDriver) and udp.address == ("127.0.0.1", 9)
        assert udp.u_max_v == CFG.actuator.u_max_v and udp.period == 1.0 / CFG.control.rate_hz
    finally:
        udp.close()
    from control_core.hardware.modbus.driver import ModbusTcpDriver

    # Nothing listens on port 9 (discard): the driver is built, not connected, and says so.
    mb = build_driver("modbus-tcp://127.0.0.1:9?unit=4", CFG)
    try:
        assert isinstance(mb, ModbusTcpDriver) and (mb.host, mb.port, mb.unit) == ("127.0.0.1", 9, 4)
        assert mb.map == CFG.hardware.modbus and not mb.connected
        frame = mb.read()
        assert not frame.valid and "cannot connect to the I/O unit at modbus-tcp://127.0.0.1:9?unit=4" in frame.fault
    finally:
        mb.close()
    default_unit = build_driver("modbus-tcp://127.0.0.1:9", CFG, payload=Payload())
    assert default_unit.unit == CFG.hardware.modbus.unit_id and default_unit.port == 9
    default_unit.close()


def test_simulator_url_of_plant_and_seed():
    assert simulator_url("ideal") == "sim:ideal"
    assert simulator_url("ideal", 5) == "sim:ideal"          # the ideal plant has no randomness
    assert simulator_url("realistic") == "sim:realistic"
    assert simulator_url("realistic", 5) == "sim:realistic?seed=5"
    for plant, seed in (("ideal", None), ("realistic", 2)):
        assert parse_driver_url(simulator_url(plant, seed)).target == plant


def test_settings_translate_plant_and_hardware_options_to_urls():
    assert Settings().driver_url == "sim:realistic"
    assert Settings(plant="ideal").driver_url == "sim:ideal"
    assert Settings(plant="realistic", seed=9).driver_url == "sim:realistic?seed=9"
    s = Settings(hardware="modbus-tcp://10.0.0.5:502?unit=2")
    assert s.driver_url == "modbus-tcp://10.0.0.5:502?unit=2" and s.hardware_address == ("10.0.0.5", 502)
    assert Settings(hardware="udp://10.0.0.2:9100").driver_url == "udp://10.0.0.2:9100"
    for bad, named in (("sim:ideal", "simulator URL"), ("modbus-tcp://10.0.0.5:502?unit=999", "unit='999'"),
                       ("tcp://10.0.0.5:502", "unknown scheme"), ("udp://10.0.0.2", "port is missing")):
        with pytest.raises(ValidationError) as info:
            Settings(hardware=bad)
        assert named in str(info.value)
    with pytest.raises(ValidationError, match="sim_speed"):
        Settings(hardware="modbus-tcp://10.0.0.5:502", sim_speed=2.0)


def test_serve_and_the_loop_process_build_through_the_registry():
    from server.loop_host.child import build_spec_driver as _build_driver, spec_url as _spec_url
    from server.operation.runtime import build_driver as runtime_build, driver_spec

    s = Settings(plant="ideal", viewer=False)
    assert driver_spec(s) == {"kind": "simulator", "url": "sim:ideal"}
    assert driver_spec(Settings(hardware="modbus-tcp://10.0.0.5:502?unit=2")) == {
        "kind": "hardware", "url": "modbus-tcp://10.0.0.5:502?unit=2"}
    assert isinstance(runtime_build(s, CFG), SimulatorDriver)
    # The loop process takes a URL, or (as before) a simulator's plant and seed.
    assert _spec_url({"kind": "simulator", "plant": "realistic", "seed": 2}) == "sim:realistic?seed=2"
    assert _spec_url({"kind": "hardware", "url": "udp://10.0.0.2:9900"}) == "udp://10.0.0.2:9900"
    with pytest.raises(ValueError, match="a url is needed"):
        _spec_url({"kind": "hardware"})
    pose = np.array([0.0, 0.0, 70.0, 0.0, 0.0, 0.0])
    d = _build_driver(CFG, {"url": "sim:ideal", "initial_pose": pose}, Payload())
    assert isinstance(d, SimulatorDriver) and np.allclose(d.truth()["pose"], pose)
    with pytest.raises(DriverUrlError, match="plant 'fast'"):
        _build_driver(CFG, {"url": "sim:fast"}, Payload())


def test_the_experiments_build_their_simulator_through_the_registry(monkeypatch):
    from control_core import paper_experiments as experiment
    from control_core.planning.trajectory import preset

    seen = []
    real = experiment.build_driver

    def spy(url, cfg, **kw):
        seen.append(url)
        return real(url, cfg, **kw)

    monkeypatch.setattr(experiment, "build_driver", spy)
    traj = preset("experiment1")
    run = experiment.run_controller(CFG, traj, Payload(), "constant", "realistic", seed=3, max_seconds=0.05)
    assert seen == ["sim:realistic?seed=3"] and run.records
