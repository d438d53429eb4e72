"""The simulator driver ("One driver interface, two drivers": the plant in-process).

Sources: "interface" (INTERFACES.md / drivers/base.py), "paper" (Table 1 scalings), "property".
"""
from __future__ import annotations

import threading

import numpy as np
import pytest

from control_core.config import load_config
from control_core.hardware.interface import Driver, SensorFrame
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.errors import NonFiniteInput
from control_core.model.kinematics import Geometry, inverse_kinematics
from control_core.hardware.sim.plant import make_plant
from control_core.model.statics import Payload, balanced_payload, unbalanced_payload

CFG = load_config()
GEOM = Geometry.from_config(CFG)
DT = 1.0 / CFG.control.rate_hz
Z80 = np.array([0.0, 0.0, 80.0, 0.0, 0.0, 0.0])


def test_implements_the_driver_interface():
    """interface: a Driver in mode "simulator", realistic by default."""
    d = SimulatorDriver(CFG)
    assert isinstance(d, Driver)
    assert d.mode == "simulator"
    assert d.kind == "realistic"
    assert SimulatorDriver(CFG, plant="ideal").kind == "ideal"


def test_read_advances_one_period_then_samples():
    """interface: read() advances the plant by one control period with the held u, then samples:
    seq 1, 2, ...; timestamp = plant time = n·dt; the LVDTs read 0.2 V/cm · ξ (ideal plant)."""
    d = SimulatorDriver(CFG, plant="ideal", payload=unbalanced_payload(GEOM))
    d.write(np.full(6, 1.0))
    frames = [d.read() for _ in range(3)]
    assert [f.seq for f in frames] == [1, 2, 3]
    np.testing.assert_allclose([f.timestamp for f in frames], [DT, 2 * DT, 3 * DT], rtol=1e-12)
    f = frames[-1]
    assert isinstance(f, SensorFrame) and f.valid and f.lost == 0
    assert f.lvdt_v.shape == (6,) and f.gyro_v.shape == (3,)
    truth = d.truth()
    np.testing.assert_allclose(f.lvdt_v, 0.2 * truth["xi"], atol=1e-15)
    assert truth["time"] == pytest.approx(3 * DT)


def test_zero_order_hold_matches_the_plant_stepped_directly():
    """property: the driver is the plant stepped once per period with the last written u."""
    d = SimulatorDriver(CFG, plant="realistic", payload=unbalanced_payload(GEOM), seed=11)
    p = make_plant("realistic", CFG, unbalanced_payload(GEOM), seed=11)
    us = [np.array([1, 2, 3, -1, -2, 0.5]), None, np.array([-0.5, 0, 0.5, 1, 1, 1.0])]
    held = np.zeros(6)
    for u in us:
        if u is not None:
            d.write(u)
            held = u
        frame = d.read()
        p.step(held, DT)
        np.testing.assert_array_equal(frame.lvdt_v, p.sensors()[0])
        np.testing.assert_array_equal(frame.gyro_v, p.sensors()[1])
    np.testing.assert_array_equal(d.truth()["pose"], p.pose)


def test_nan_write_raises_and_closes_the_valves():
    """interface (no NaN ever reaches a valve): writing a NaN or inf raises ValueError
    naming the valve, sets every valve to zero, and nothing moves on the next read."""
    d = SimulatorDriver(CFG, plant="ideal", payload=balanced_payload(), initial_pose=Z80)
    d.write(np.full(6, 2.0))
    d.read()
    with pytest.raises(ValueError, match="u4"):
        d.write(np.array([1.0, 1.0, 1.0, np.nan, 1.0, 1.0]))
    assert isinstance(NonFiniteInput("x"), ValueError)
    np.testing.assert_array_equal(d.valves, np.zeros(6))
    xi = d.truth()["xi"]
    d.read()
    np.testing.assert_array_equal(d.truth()["xi"], xi)
    d.write(np.full(6, 2.0))
    with pytest.raises(ValueError, match="not finite"):
        d.write(np.array([np.inf, 0, 0, 0, 0, 0]))
    np.testing.assert_array_equal(d.valves, np.zeros(6))


def test_wrong_shape_or_type_raises_and_closes_the_valves():
    """interface: u must be six numbers; anything else raises ValueError with the valves zero."""
    d = SimulatorDriver(CFG, plant="ideal")
    for bad in (np.ones(5), np.ones((2, 6)), ["a"] * 6, None):
        d.write(np.ones(6))
        with pytest.raises(ValueError):
            d.write(bad)
        np.testing.assert_array_equal(d.valves, np.zeros(6))


def test_safe_closes_every_valve():
    """interface: safe() sets u = 0; close() makes safe too; the platform stops."""
    d = SimulatorDriver(CFG, plant="ideal", payload=balanced_payload(), initial_pose=Z80)
    d.write(np.full(6, 1.0))
    d.read()
    d.safe()
    np.testing.assert_array_equal(d.valves, np.zeros(6))
    xi = d.truth()["xi"]
    d.read()
    np.testing.assert_array_equal(d.truth()["xi"], xi)
    d.write(np.full(6, 1.0))
    d.close()
    np.testing.assert_array_equal(d.valves, np.zeros(6))


def test_truth_contents():
    """interface: truth() has pose (6,) cm/rad, xi (6,), static_forces (6,), dynamic_forces (6,),
    time s; the default initial pose is the fully retracted [0, 0, 65, 0, 0, 0] (paper, Exp. 1)."""
    d = SimulatorDriver(CFG, payload=unbalanced_payload(GEOM), seed=1)
    t = d.truth()
    for key in ("pose", "xi", "static_forces", "dynamic_forces"):
        assert np.shape(t[key]) == (6,)
    assert t["time"] == 0.0
    np.testing.assert_array_equal(t["pose"], [0, 0, 65, 0, 0, 0])
    np.testing.assert_allclose(t["xi"], inverse_kinematics(GEOM, t["pose"]) - CFG.links.retracted_length_cm)
    # link 6 carries the largest compression with the unbalanced payload (paper, section 11)
    assert int(np.argmin(t["static_forces"])) == 5
    t["pose"][0] = 99.0                       # a copy: the plant is not touched
    assert d.truth()["pose"][0] == 0.0


def test_options_dt_plant_instance_and_payload():
    """interface: dt, a ready plant, initial pose and the plant's payload are options;
    set_payload changes the plant's payload only."""
    d = SimulatorDriver(CFG, plant="ideal", dt=0.002, initial_pose=Z80)
    assert d.read().timestamp == pytest.approx(0.002)
    np.testing.assert_allclose(d.truth()["static_forces"], d.plant.static_forces)
    f_bare = d.truth()["static_forces"]
    d.set_payload(balanced_payload(150.0))
    np.testing.assert_allclose(d.truth()["static_forces"], -57.4245, atol=1e-4)
    assert np.all(d.truth()["static_forces"] < f_bare)
    plant = make_plant("ideal", CFG, Payload(), Z80)
    d2 = SimulatorDriver(CFG, plant=plant)
    assert d2.plant is plant
    with pytest.raises(ValueError):
        SimulatorDriver(CFG, dt=0.0)
    with pytest.raises(ValueError):
        SimulatorDriver(CFG, plant="perfect")


def test_seeded_drivers_are_reproducible():
    """property: the same seed gives the same frames; another seed other frames."""
    def frames(seed):
        d = SimulatorDriver(CFG, payload=unbalanced_payload(GEOM), seed=seed)
        d.write(np.full(6, 1.0))
        return np.array([np.concatenate([f.lvdt_v, f.gyro_v]) for f in (d.read() for _ in range(20))])
    np.testing.assert_array_equal(frames(3), frames(3))
    assert not np.array_equal(frames(3), frames(4))


def test_safe_from_another_thread():
    """property: safe() may be called from another thread (an operator halt) while the loop reads."""
    d = SimulatorDriver(CFG, plant="ideal", payload=balanced_payload(), initial_pose=Z80)
    d.write(np.full(6, 1.0))
    t = threading.Thread(target=d.safe)
    t.start()
    t.join()
    d.read()
    np.testing.assert_array_equal(d.valves, np.zeros(6))
