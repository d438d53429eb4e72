"""The loop's on-line rules, one class each, and the rules configured in seconds."""
from __future__ import annotations

import numpy as np
import pytest

from control_core.config import config_from_dict, load_config
from control_core.errors import ConfigError
from control_core.safety.rules import (CondHalt, CondRate, CycleData, GyroSaturation, Jump, LinkRange, LoadMargin,
                                   LostFrames, SensorValues, Stall, StuckSensor, cycles_for)
from control_core.safety.offline import length_range, margin_violation

CFG = load_config()
DT = 1.0 / CFG.control.rate_hz
V_PER_CM = CFG.sensors.lvdt_v_per_cm


def at_rate(rate_hz: float, **safety):
    doc = CFG.model_dump()
    doc["control"]["rate_hz"] = rate_hz
    doc["safety"].update(safety)
    return config_from_dict(doc)


def data(lv, gv=(0.0, 0.0, 0.0), cycle=1, state="running", u_last=None) -> CycleData:
    c = CycleData()
    c.lv, c.gv = np.asarray(lv, float), np.asarray(gv, float)
    c.lv_list, c.gv_list = c.lv.tolist(), c.gv.tolist()
    with np.errstate(over="ignore"):
        xi = c.lv / V_PER_CM
    c.xi, c.xi_list = xi, xi.tolist()
    c.cycle, c.state = cycle, state
    c.u_last = None if u_last is None else np.asarray(u_last, float)
    return c


MID = [10.0 * V_PER_CM] * 6   # every link 10 cm out


def test_cycles_for_keeps_the_seconds_at_any_rate():
    assert cycles_for(0.25, 0.01) == 25 and cycles_for(0.25, 0.001) == 250
    assert cycles_for(0.03, 0.01) == 3 and cycles_for(0.0, 0.01) == 0 and cycles_for(0.004, 0.01) == 1


def test_the_default_seconds_keep_the_old_cycle_counts_at_100_hz():
    assert StuckSensor(CFG, DT).n == 25 and LostFrames(CFG, DT).n == 3
    assert Stall(CFG, DT).limit(DT) == pytest.approx(2 * DT)
    fast = at_rate(1000.0)
    assert StuckSensor(fast, 1e-3).n == 250 and LostFrames(fast, 1e-3).n == 30
    assert Stall(fast, 1e-3).limit(1e-3) == pytest.approx(0.02)


@pytest.mark.parametrize("doc,named", [
    ({"stall_s": 0.0005}, "safety.stall_s"), ({"lost_frames_s": 0.0002}, "safety.lost_frames_s"),
    ({"stuck_sensor_s": 0.0004}, "safety.stuck_sensor_s"), ({"stall_s": float("nan")}, "stall_s"),
    ({"lost_frames_s": 0.0}, "lost_frames_s"), ({"stuck_sensor_s": -1.0}, "stuck_sensor_s"),
    ({"stall_s": 2.0}, "stall_s"),
])
def test_impossible_seconds_are_refused_naming_the_field(doc, named):
    with pytest.raises(ConfigError) as info:
        at_rate(1000.0, **doc)
    assert named in str(info.value)


def test_stuck_sensor_zero_is_off_and_valid_at_any_rate():
    assert StuckSensor(at_rate(1000.0, stuck_sensor_s=0.0), 1e-3).n == 0


@pytest.mark.parametrize("old,new", [("stuck_sensor_cycles", "stuck_sensor_s"), ("max_lost_frames", "lost_frames_s"),
                                     ("stall_periods", "stall_s")])
def test_the_old_cycle_counted_names_are_refused_with_the_new_name(old, new):
    doc = CFG.model_dump()
    doc["safety"][old] = 3
    with pytest.raises(ConfigError) as info:
        config_from_dict(doc)
    assert old in str(info.value) and new in str(info.value) and "seconds" in str(info.value)


def test_sensor_values_name_the_channel_and_value():
    rule = SensorValues(CFG, DT)
    assert rule.check(data(MID)) is None
    bad = list(MID)
    bad[3] = float("nan")
    assert rule.check(data(bad)) == "LVDT 4 reads a non-finite value (nan)"
    assert rule.check(data(MID, (0.0, float("-inf"), 0.0))) == "gyro Q reads a non-finite value (-inf)"
    assert "malformed sensor frame (lvdt (5,)" in rule.check(data(MID[:5]))
    assert rule.check(data([1e308] * 6)) is None   # finite values whose sum overflows are finite


def test_link_range_shares_the_off_line_length_range_with_the_sensor_margin():
    rule = LinkRange(CFG, DT)
    lo, hi = length_range(CFG.links, CFG.safety.sensor_range_margin_cm)
    assert (lo, hi) == pytest.approx((CFG.links.min_length_cm - CFG.links.length_tolerance_cm
                                      - CFG.safety.sensor_range_margin_cm,
                                      CFG.links.max_length_cm + CFG.links.length_tolerance_cm
                                      + CFG.safety.sensor_range_margin_cm))
    top = (hi - CFG.links.retracted_length_cm) * V_PER_CM
    ok = list(MID)
    ok[2] = top * (1 - 1e-12)
    assert rule.check(data(ok)) is None
    bad = list(MID)
    bad[2] = top + 1e-6
    msg = rule.check(data(bad))
    assert msg.startswith("link 3 length") and "out of range" in msg and "V)" in msg


def test_gyro_saturation_at_full_scale():
    fs = CFG.sensors.gyro_full_scale_v
    rule = GyroSaturation(CFG, DT)
    assert rule.check(data(MID, (0.0, 0.0, fs * 0.999))) is None
    assert rule.check(data(MID, (0.0, -fs, 0.0))).startswith("gyro Q saturated")


def test_jump_judges_the_change_since_the_last_good_reading():
    rule = Jump(CFG, DT)
    assert rule.check(data(MID, cycle=1)) is None
    limit_v = (rule.per_cycle_cm + rule.margin_cm) * V_PER_CM
    near = [v + 0.9 * limit_v for v in MID]
    assert rule.check(data(near, cycle=2)) is None
    far = list(near)
    far[5] += 1.1 * limit_v
    assert rule.check(data(far, cycle=3)).startswith("LVDT 6 jumped by")
    # after the jump the last good reading is kept: two cycles later twice the distance is allowed
    assert rule.check(data([v + 1.5 * limit_v for v in near], cycle=4)) is None
    rule.reset()
    assert rule.check(data([0.0] * 6, cycle=5)) is None   # no history: nothing to compare


def test_gyro_step_only_while_driven_on_a_run_and_between_consecutive_cycles():
    rule = Jump(CFG, DT)
    step_v = 1.5 * CFG.safety.gyro_step_dps / rule.dps_per_v
    rule.check(data(MID, cycle=1, state="homing"))
    assert rule.check(data(MID, (step_v, 0, 0), cycle=2, state="idle")) is None
    assert rule.check(data(MID, (0, 0, 0), cycle=3, state="running")).startswith("gyro P jumped by")
    assert rule.check(data(MID, (step_v, 0, 0), cycle=5, state="running")) is None   # not consecutive


def test_stuck_sensor_counts_identical_readings_while_driven():
    rule = StuckSensor(CFG, DT)
    driven, idle = [5.0] * 6, [0.0] * 6
    out = [rule.check(data(MID, u_last=driven)) for _ in range(26)]   # the first reading has nothing to compare
    assert out[:25] == [None] * 25 and out[25] == f"LVDT 1 stuck at {MID[0]:.4f} V for 25 cycles while driven"
    rule.reset()
    assert all(rule.check(data(MID, u_last=idle)) is None for _ in range(100))


def test_cond_rules_and_load_margin():
    c = data(MID)
    halt, rate = CondHalt(CFG, DT), CondRate(CFG, DT)
    c.cond = CFG.safety.cond_halt + 1
    assert halt.check(c).startswith(f"cond(D) = {c.cond:.1f} above the halt threshold")
    halt.halt = c.cond + 1
    assert halt.check(c) is None
    for k in range(3):
        c.cond = 100.0 + k * CFG.safety.cond_rate_warn * DT * 2
        assert rate.check(c) is None
    assert any("cond(D) rising" in w for w in c.warnings)
    c.margins = np.full((6, 2), 10.0)
    assert LoadMargin(CFG, DT).check(c) is None and margin_violation(c.margins) is None
    c.margins[4, 1] = -0.5
    assert LoadMargin(CFG, DT).check(c) == "link 5 load margin pull -0.50 kgf <= 0"
    c.margins[4, 1] = float("nan")
    assert margin_violation(c.margins) == (4, 1)


def test_lost_frames_in_row_and_in_a_gap():
    rule = LostFrames(CFG, DT)
    assert rule.check_frame(False, 0) is None and rule.check_frame(False, 0) is None
    assert rule.check_frame(False, 0) == "lost I/O frames: 3 cycles without a sensor frame"
    assert rule.check_frame(True, 2) is None
    assert rule.check_frame(True, 3) == "lost I/O frames: 3 consecutive frames missing"


def test_stall_lateness_on_own_deadlines_and_when_the_device_paces():
    rule = Stall(CFG, DT)
    assert rule.lateness(1.0, True, 10, 0, False, DT, 0.05) == (0.05, "")
    rule.reset()
    assert rule.lateness(1.0, True, 10, 0, True, DT, 0.0)[0] is None       # no previous frame
    late, detail = rule.lateness(1.05, True, 15, 0, True, DT, 0.0)
    assert late == pytest.approx(0.04) and detail.startswith("4 frames")
    assert "limit 20 ms, 2 control periods" in rule.describe(0.05, rule.limit(DT), "")
