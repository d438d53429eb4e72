"""On-line safety rules of the control loop: one small class per rule, each with ``check`` and ``reset``.

The loop fills one :class:`CycleData` per cycle and runs the rules of each stage in order; the
first rule that returns a reason halts the console with it (a warning goes into
``CycleData.warnings`` instead). Stages:

- sensor rules (:data:`SENSOR_RULES`), on the volts of a valid frame: their shape and finiteness,
  motion the console did not command (:class:`Standstill`), the link-length range, gyro saturation, a reading that jumped, an LVDT stuck while driven;
- statics rules (:data:`STATICS_RULES`), on the estimated pose's statics: cond(D) above the halt
  threshold, cond(D) rising fast (a warning), a load margin <= 0;
- :class:`LostFrames` and :class:`Stall`, on the frame and the schedule.

Rules counted in cycles at run time are configured in seconds (``safety.*_s``) and converted
with the control rate here, so they keep their meaning at any rate. Where a rule tests a limit
that the off-line check (control_core.safety.offline) tests too, both take it from there.

Adding a rule: a class here with ``check(c) -> str | None`` and ``reset()``, listed in its stage.
"""
from __future__ import annotations

import math
from collections import deque


from ..config import Config
from .offline import length_range, margin_violation

__all__ = ["CycleData", "SensorValues", "Standstill", "LinkRange", "GyroSaturation", "Jump", "StuckSensor", "CondHalt",
           "CondRate", "LoadMargin", "LostFrames", "Stall", "SENSOR_RULES", "STATICS_RULES", "build_rules", "cycles_for"]

GYRO_AXES = "PQR"


def cycles_for(seconds: float, dt: float) -> int:
    """The whole number of control periods `dt` in `seconds` (0 stays 0; otherwise at least 1)."""
    if seconds <= 0:
        return 0
    return max(1, int(math.floor(seconds / dt + 1e-6)))


class CycleData:
    """What the rules of one cycle look at; one object reused every cycle (no allocation).

    lv, gv : LVDT and gyro volts (arrays), lv_list, gv_list the same as floats. xi : link
    extensions, cm. u_last : the valve command of the previous cycle, V. state : the console
    state. cond, margins : cond(D) and the (6, 2) push/pull load margins, kgf. warnings : this
    cycle's warnings.
    """

    __slots__ = ("cycle", "state", "lv", "gv", "lv_list", "gv_list", "xi", "xi_list", "u_last", "cond",
                 "margins", "warnings")

    def __init__(self):
        self.cycle = 0
        self.state = "idle"
        self.lv = self.gv = self.xi = self.u_last = self.margins = None
        self.lv_list: list[float] = []
        self.gv_list: list[float] = []
        self.xi_list: list[float] = []
        self.cond = 0.0
        self.warnings: list[str] = []


class Rule:
    """A rule's interface: ``check`` returns the fault (or None); ``reset`` forgets its history."""

    def __init__(self, cfg: Config, dt: float):
        pass

    def check(self, c: CycleData) -> str | None:
        raise NotImplementedError

    def reset(self) -> None:
        pass


class SensorValues(Rule):
    """A frame of 6 LVDT and 3 gyro values, every one finite."""

    def check(self, c: CycleData) -> str | None:
        lv, gv = c.lv, c.gv
        if lv.shape != (6,) or gv.shape != (3,):
            return f"malformed sensor frame (lvdt {lv.shape}, gyro {gv.shape})"
        # One sum each: finite unless a value is not (or they overflow, then looked at one by one).
        lvl, gvl = c.lv_list, c.gv_list
        if not math.isfinite(sum(lvl)):
            for i, v in enumerate(lvl):
                if not math.isfinite(v):
                    return f"LVDT {i + 1} reads a non-finite value ({v})"
        if not math.isfinite(sum(gvl)):
            for i, v in enumerate(gvl):
                if not math.isfinite(v):
                    return f"gyro {GYRO_AXES[i]} reads a non-finite value ({v})"
        return None


class LinkRange(Rule):
    """A measured link length within its range, ± the tolerance and the sensor margin
    (``safety.sensor_range_margin_cm``): the off-line length rule with that margin."""

    def __init__(self, cfg: Config, dt: float):
        links = cfg.links
        lo, hi = length_range(links, cfg.safety.sensor_range_margin_cm)
        self.retracted = links.retracted_length_cm
        self.lo, self.hi = lo - self.retracted, hi - self.retracted      # as extensions ξ, cm
        self.links = links

    def check(self, c: CycleData) -> str | None:
        xs = c.xi_list
        if min(xs) >= self.lo and max(xs) <= self.hi:
            return None
        lo, hi = self.lo, self.hi
        for i, x in enumerate(xs):
            if x < lo or x > hi:
                return (f"link {i + 1} length {x + self.retracted:.3f} cm out of range "
                        f"[{self.links.min_length_cm}, {self.links.max_length_cm}] cm (LVDT {c.lv_list[i]:.3f} V)")
        return None


class GyroSaturation(Rule):
    """A gyro reading at or beyond its full scale is saturated: the rate is unknown."""

    def __init__(self, cfg: Config, dt: float):
        self.fs = cfg.sensors.gyro_full_scale_v

    def check(self, c: CycleData) -> str | None:
        fs = self.fs
        for i, v in enumerate(c.gv_list):
            if abs(v) >= fs:
                return f"gyro {GYRO_AXES[i]} saturated ({v:.3f} V, range ±{fs} V)"
        return None


class Jump(Rule):
    """A reading that changed more in one cycle than the platform can move: an LVDT jump (beyond
    the fastest valve-driven link speed), or, while the valves are driven on a run, a gyro step
    beyond ``safety.gyro_step_dps`` (a bias jump)."""

    def __init__(self, cfg: Config, dt: float):
        act, s = cfg.actuator, cfg.safety
        # The fastest link speed any valve opening gives at any load the links can carry
        # (eqs. (43)/(44) with p_s a_1 + f and p_s a_2 - f both positive), cm/s.
        self.v_link_max = act.c_w * math.sqrt(act.push_capacity + act.pull_capacity) / act.area_factor * act.u_max_v
        self.per_cycle_cm = s.lvdt_jump_factor * self.v_link_max * dt
        self.margin_cm = s.sensor_range_margin_cm
        self.v_per_cm = cfg.sensors.lvdt_v_per_cm
        self.dps_per_v = cfg.sensors.gyro_full_scale_dps / cfg.sensors.gyro_full_scale_v
        self.step_dps = s.gyro_step_dps
        self.reset()

    def reset(self) -> None:
        self.last_lv: list[float] | None = None
        self.last_lv_cycle = 0
        self.last_gv: list[float] | None = None
        self.last_gv_cycle = 0

    def check(self, c: CycleData) -> str | None:
        out = self._lvdt(c)
        last_gv = self.last_gv
        if out is None and last_gv is not None and c.state in ("homing", "running") and c.cycle - self.last_gv_cycle == 1:
            out = self._gyro(c.gv_list, last_gv)
        self.last_gv, self.last_gv_cycle = c.gv_list, c.cycle
        if out is None:
            self.last_lv, self.last_lv_cycle = c.lv_list, c.cycle
        return out

    def _lvdt(self, c: CycleData) -> str | None:
        last = self.last_lv
        if last is None:
            return None
        periods = max(1, c.cycle - self.last_lv_cycle)
        limit_cm = self.per_cycle_cm * periods + self.margin_cm
        limit_v = limit_cm * self.v_per_cm
        for i, (v, w) in enumerate(zip(c.lv_list, last)):
            if abs(v - w) > limit_v:
                return (f"LVDT {i + 1} jumped by {abs(v - w) / self.v_per_cm:.3f} cm in {periods} cycle(s) "
                        f"({w:.3f} V → {v:.3f} V; the links can move at most {limit_cm:.3f} cm): "
                        f"dropout or sensor fault")
        return None

    def _gyro(self, gv: list[float], last: list[float]) -> str | None:
        for i, (v, w) in enumerate(zip(gv, last)):
            step = abs(v - w) * self.dps_per_v
            if step > self.step_dps:
                return (f"gyro {GYRO_AXES[i]} jumped by {step:.1f} °/s in one cycle "
                        f"({w:.4f} V → {v:.4f} V; limit {self.step_dps:g} °/s): bias jump or sensor fault")
        return None


class StuckSensor(Rule):
    """An LVDT reading bit-identical for ``safety.stuck_sensor_s`` while its valve is driven above
    ``safety.stuck_sensor_min_v``: a sensor that no longer follows its link."""

    def __init__(self, cfg: Config, dt: float):
        self.n = cycles_for(cfg.safety.stuck_sensor_s, dt)
        self.min_v = cfg.safety.stuck_sensor_min_v
        self.reset()

    def reset(self) -> None:
        self.count = [0] * 6
        self.last: list[float] | None = None

    def check(self, c: CycleData) -> str | None:
        last, self.last = self.last, c.lv_list
        if not self.n or last is None or c.u_last is None:
            return None
        count, n, min_v = self.count, self.n, self.min_v
        for i, (v, w, u) in enumerate(zip(c.lv_list, last, c.u_last.tolist())):
            count[i] = count[i] + 1 if (v == w and abs(u) > min_v) else 0
        for i in range(6):
            if count[i] >= n:
                return f"LVDT {i + 1} stuck at {c.lv_list[i]:.4f} V for {count[i]} cycles while driven"
        return None


#: States in which the console commands zero valves, and the state in which it holds a pose.
ZERO_COMMAND_STATES = ("idle", "initial_test", "done", "parked", "halted")
HOLD_STATES = ("holding",)
QUIET_STATES = ZERO_COMMAND_STATES + HOLD_STATES


class Standstill(Rule):
    """Motion the console did not command: while it commands zero valves (idle, the initial test,
    done, parked, halted) or holds a pose, a link that moves more than
    ``safety.standstill_tolerance_cm`` within ``safety.standstill_window_s``, or further than
    ``safety.standstill_drift_cm`` from where it stood still, is driven by something else: a
    foreign master on the I/O unit, a valve stuck open or an amplifier offset. A halt naming the
    link, the distance and the limit; while already halted, a warning every time it moves by the
    tolerance again, and :attr:`alarm` (the loop adds it to the halt reason once).

    The reference is where the links stand ``safety.standstill_settle_s`` after the console
    stopped commanding motion (entering a quiet state from a moving one, or a reset); moving
    between quiet states (parked → halted, holding → halted, halted → idle) keeps it. Every
    ``standstill_window_s`` the window's reference moves to where the links are, so a link may
    creep (a leak) slower than tolerance / window until it reaches the drift limit.
    """

    def __init__(self, cfg: Config, dt: float):
        s = cfg.safety
        self.tol = s.standstill_tolerance_cm
        self.drift = s.standstill_drift_cm
        self.window = cycles_for(s.standstill_window_s, dt)
        self.window_s = s.standstill_window_s
        self.settle = cycles_for(s.standstill_settle_s, dt)
        self.reset()

    def reset(self) -> None:
        self.quiet_since: int | None = None   # first cycle of the quiet period
        self.home: list[float] | None = None  # where the links stood still, cm (the drift reference)
        self.ref: list[float] | None = None   # the window's reference, cm
        self.ref_cycle = 0
        self.alarm: str | None = None

    def check(self, c: CycleData) -> str | None:
        state = c.state
        if state not in QUIET_STATES:
            self.quiet_since = self.home = self.ref = None
            return None
        xs = c.xi_list
        if self.quiet_since is None:
            self.quiet_since = c.cycle
        if self.home is None:
            if c.cycle - self.quiet_since < self.settle:
                return None
            self.home, self.ref, self.ref_cycle = xs, xs, c.cycle
            return None
        ref, home, tol = self.ref, self.home, self.tol
        worst, link, what = 0.0, -1, ""
        for i in range(6):
            d = abs(xs[i] - ref[i])
            if d > tol and d - tol > worst:
                worst, link, what = d - tol, i, f"moved {d:.2f} cm within {self.window_s:g} s (limit {tol:g} cm)"
            dd = abs(xs[i] - home[i])
            if dd > self.drift and dd - self.drift > worst:
                worst, link, what = dd - self.drift, i, (f"is {dd:.2f} cm from where it stood still "
                                                         f"(limit {self.drift:g} cm)")
        if link >= 0:
            reason = (f"platform moving while {state} — external command or valve fault: link {link + 1} "
                      f"{what}; the console commands {'zero' if state in ZERO_COMMAND_STATES else 'a hold'}")
            if state != "halted":
                return reason
            # Already halted: say so, and look again from here (a warning each time it moves on).
            c.warnings.append(reason)
            if self.alarm is None:
                self.alarm = reason
            self.ref, self.ref_cycle = xs, c.cycle
            if abs(xs[link] - home[link]) > self.drift:
                self.home = xs
            return None
        if c.cycle - self.ref_cycle >= self.window:
            self.ref, self.ref_cycle = xs, c.cycle
        return None

    def take_alarm(self) -> str | None:
        """The first motion seen while halted since the last call (None: none)."""
        alarm, self.alarm = self.alarm, None
        return alarm


class CondHalt(Rule):
    """cond(D) above the halt threshold (settable at run time): the off-line ``cond`` rule's limit."""

    def __init__(self, cfg: Config, dt: float):
        self.halt = float(cfg.safety.cond_halt)

    def check(self, c: CycleData) -> str | None:
        if c.cond > self.halt:
            return f"cond(D) = {c.cond:.1f} above the halt threshold {self.halt:g}"
        return None


class CondRate(Rule):
    """A warning while cond(D) rises faster than ``cond_rate_warn`` (1/s) over the last 0.1 s."""

    def __init__(self, cfg: Config, dt: float):
        self.warn = float(cfg.safety.cond_rate_warn)
        self.dt = dt
        self.hist: deque = deque(maxlen=max(2, int(round(0.1 / dt)) + 1))

    def reset(self) -> None:
        self.hist.clear()

    def check(self, c: CycleData) -> str | None:
        hist = self.hist
        hist.append(c.cond)
        if len(hist) >= 2:
            rate = (hist[-1] - hist[0]) / ((len(hist) - 1) * self.dt)
            if rate > self.warn:
                c.warnings.append(f"cond(D) rising at {rate:.0f}/s (warning above {self.warn:g}/s)")
        return None


class LoadMargin(Rule):
    """A push or pull load margin <= 0 kgf: the link cannot carry its static load (the off-line
    ``load_margin`` rule)."""

    def check(self, c: CycleData) -> str | None:
        m = c.margins
        if m.min() > 0:
            return None
        i, j = margin_violation(m)
        return f"link {i + 1} load margin {'push' if j == 0 else 'pull'} {m[i, j]:.2f} kgf <= 0"


class LostFrames(Rule):
    """I/O frames lost in a row for ``safety.lost_frames_s`` (at least one frame): the link to the
    I/O unit is gone. Fewer are held over (the last values kept)."""

    def __init__(self, cfg: Config, dt: float):
        self.n = max(1, cycles_for(cfg.safety.lost_frames_s, dt))
        self.in_row = 0

    def reset(self) -> None:
        self.in_row = 0

    def check_frame(self, valid: bool, lost: int) -> str | None:
        """A missing frame counts one; a valid frame reports the whole gap since the previous one."""
        if not valid:
            self.in_row += 1
            if self.in_row >= self.n:
                return f"lost I/O frames: {self.in_row} cycles without a sensor frame"
            return None
        self.in_row = lost
        if lost >= self.n:
            return f"lost I/O frames: {lost} consecutive frames missing"
        return None


class Stall(Rule):
    """A cycle that starts more than ``safety.stall_s`` late (only under the real-time schedule).

    On deadlines of its own, the lateness is the cycle's start after its deadline. When the
    device paces the cycle (one frame per period, the newest returned), the loop was late by the
    frames that arrived while it was not reading (the sequence numbers skipped since the previous
    frame, less those the driver reports lost on the way), and at most by the time since the
    previous frame's arrival. A device that is late, silent or sends a burst is not a stall of
    the loop (the lost-frame rule judges it).
    """

    def __init__(self, cfg: Config, dt: float):
        self.stall_s = cfg.safety.stall_s
        self.dt = dt
        self.reset()

    def reset(self) -> None:
        self.prev_t: float | None = None
        self.prev_seq: int | None = None

    def lateness(self, t_frame: float, valid: bool, seq, lost: int, paced: bool, wall_period: float,
                 late_s: float) -> tuple[float | None, str]:
        """How late this cycle started (s; None when it cannot be told) and how it was judged."""
        prev, self.prev_t = self.prev_t, t_frame
        prev_seq = self.prev_seq
        if valid:
            self.prev_seq = seq
        if not paced:
            return late_s, ""
        if prev is None or prev_seq is None or not valid:
            return None, ""
        skipped = int(seq) - int(prev_seq) - 1 - max(0, int(lost))
        late = min(skipped * wall_period, t_frame - prev - wall_period)
        return late, f"{skipped} frames of the I/O unit arrived meanwhile; "

    def limit(self, wall_period: float) -> float:
        """The lateness above which a cycle is a stall, s of wall time (the configured seconds
        scaled like the schedule: a simulator run faster than real time has no stall)."""
        return self.stall_s * wall_period / self.dt

    def describe(self, late: float, limit: float, detail: str) -> str:
        return (f"control loop stalled: cycle started {late * 1e3:.0f} ms late "
                f"({detail}limit {limit * 1e3:.0f} ms, {self.stall_s / self.dt:g} control periods)")


#: The sensor stage, in the order the rules run (the first fault wins).
SENSOR_RULES = (SensorValues, Standstill, LinkRange, GyroSaturation, Jump, StuckSensor)
#: The statics stage.
STATICS_RULES = (CondHalt, CondRate, LoadMargin)


def build_rules(kinds, cfg: Config, dt: float) -> list[Rule]:
    """One instance of each rule class, for the configuration `cfg` at the control period `dt` (s)."""
    return [kind(cfg, dt) for kind in kinds]
