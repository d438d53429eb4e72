"""Following a stream of poses where it is (docs/SPEC.md section 17, "Following a stream").

A stream of poses (motion cueing at 30-100 Hz) carries positions only. Planning each one to rest
follows the stream stop-and-go, a lag of the order of the controller's τ. :class:`TargetEstimator`
keeps the last ``window`` targets (t_k s, q_k cm/rad) and fits, per degree of freedom, a
least-squares parabola (a line with fewer than four targets, nothing but the position with one)
in time centred on the newest target. The times are the sender's: a sender samples at a steady
rate and the network adds the jitter (±5 ms), so the arrival times of the last arrivals are
fitted with a line over their sequence and the targets take their times on it (the arrival
times themselves while too few, or when the sender changed its rate).

:meth:`TargetEstimator.state` evaluates the fit at a time ``now`` after the newest target, with
the extrapolation bounded by one stream period: a late datagram is extrapolated at most one
period, never further. :class:`StreamFollower` turns that state into the reference of each
control cycle: directly (the stream's velocity and acceleration fed forward, no lag on a smooth
stream), with ruckig only to catch up (the start, a jump) given the stream's state, and a stop at
the jerk limits when a datagram is missing.

Pure: numpy only.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from .generator import MotionGenerator, MotionLimits, MotionStep

__all__ = ["TargetEstimator", "TargetState", "StreamFollower", "bounded_state", "DEFAULT_WINDOW", "STATE_MARGIN",
           "BANDWIDTH", "CATCH_UP_JERK"]

#: Targets kept (the newest last); the fit uses those of the last ``WINDOW_S``, ``MIN_FIT`` at least.
DEFAULT_WINDOW = 12
WINDOW_S = 0.2
MIN_FIT = 5
#: Arrivals the sender's clock is fitted over, and the fewest it is fitted with.
CLOCK_WINDOW = 32
CLOCK_FROM = 8
#: Spacings that, all off the median by more than a factor of two, show a new sending rate.
RATE_CHANGE = 4
#: A target state's velocity and acceleration stay within this fraction of the limits.
STATE_MARGIN = 0.95


@dataclass(frozen=True)
class TargetState:
    """Where the stream is at ``t`` (s): position (cm, rad), velocity (cm/s, rad/s), acceleration
    (cm/s², rad/s²); ``extrapolated_s``: how far past the newest target (s, at most one period);
    ``late_s``: how long past the newest target ``now`` is (s, not bounded)."""

    t: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    extrapolated_s: float
    late_s: float = 0.0


class TargetEstimator:
    """The last ``window`` streamed targets and the state they describe."""

    def __init__(self, window: int = DEFAULT_WINDOW, parabola_from: int = 4):
        if not isinstance(window, int) or window < 2:
            raise ValueError(f"window must be an integer >= 2 targets, got {window!r}")
        self.parabola_from = parabola_from
        self._t: deque[float] = deque(maxlen=window)
        self._q: deque[np.ndarray] = deque(maxlen=window)
        self._clock: deque[float] = deque(maxlen=max(window, CLOCK_WINDOW))   # arrivals, for the sender's clock
        self._fit: tuple | None = None

    def __len__(self) -> int:
        return len(self._t)

    def clear(self) -> None:
        self._t.clear()
        self._q.clear()
        self._clock.clear()
        self._fit = None

    @property
    def last_time(self) -> float | None:
        return self._t[-1] if self._t else None

    def add(self, t: float, pose: np.ndarray) -> None:
        """One target ``pose`` (6, cm/rad) that arrived at ``t`` (s). A time not after the newest
        one (a duplicate stamp, a clock step back) replaces the newest target's pose."""
        q = np.asarray(pose, float).copy()
        self._fit = None
        if self._t and not t > self._t[-1]:
            self._q[-1] = q
            return
        self._t.append(float(t))
        self._q.append(q)
        self._clock.append(float(t))

    def shift(self, offset: np.ndarray) -> None:
        """Move every kept target by ``offset`` (6, cm/rad): the stream's course, from a new place."""
        for q in self._q:
            q += offset
        self._fit = None

    def period(self) -> float | None:
        """The stream's period, s: the median spacing of the last arrivals (None with fewer than two)."""
        if self._fit is not None:
            return self._fit[1]
        if len(self._clock) >= 2:
            return _median(np.diff(np.asarray(self._clock)))
        if len(self._t) < 2:
            return None
        return _median(np.diff(np.asarray(self._t)))

    def state(self, now: float) -> TargetState | None:
        """The fitted state at ``now`` (s), extrapolated at most one period past the newest target."""
        if not self._t:
            return None
        q = np.asarray(self._q)
        if len(self._t) == 1:
            zero = np.zeros(q.shape[1])
            return TargetState(self._t[-1], q[-1].copy(), zero, zero.copy(), 0.0, max(0.0, now - self._t[-1]))
        if self._fit is None:       # fitted once per target; each cycle only evaluates it
            self._fit = self._fitted(q)
        newest, period, scale, degree, coef = self._fit
        ahead = min(max(0.0, now - newest), period)
        x = ahead / scale
        pos = coef[0] + coef[1] * x + (coef[2] * x * x if degree == 2 else 0.0)
        vel = (coef[1] + (2 * coef[2] * x if degree == 2 else 0.0)) / scale
        acc = (2 * coef[2] / scale ** 2) if degree == 2 else np.zeros(q.shape[1])
        return TargetState(newest + ahead, pos, vel, acc, ahead, max(0.0, now - newest))

    def _fitted(self, q: np.ndarray) -> tuple:
        """The fit of the kept targets ``q`` (n, 6): the newest target's time (s), the period (s),
        the time scale, the degree and the coefficients (degree + 1, 6)."""
        times = self.sender_times()
        t = times - times[-1]
        keep = max(MIN_FIT, int(np.count_nonzero(t >= -WINDOW_S)))      # the last WINDOW_S, MIN_FIT at least
        t, q = t[-keep:], q[-keep:]
        period = self.period()
        degree = 2 if len(t) >= self.parabola_from else 1
        # Scaled time (the newest target at 0, one period per unit) keeps the normal equations well
        # conditioned; solved as such (3 × 3 at most), a tenth of the cost of a general least squares.
        scale = period if period and period > 0 else 1.0
        basis = np.vander(t / scale, degree + 1, increasing=True)     # 1, s, s²
        coef = np.linalg.solve(basis.T @ basis, basis.T @ q)          # (degree + 1, 6)
        return float(times[-1]), period, scale, degree, coef

    def sender_times(self) -> np.ndarray:
        """The kept targets' times (s) on the sender's clock. A sender samples at a steady rate; the
        network and the host only ever delay a datagram (jitter, and bursts after a stalled
        receiver). So the arrival times of the last ``CLOCK_WINDOW`` targets are fitted with a line
        over their sequence, moved down to the least delayed arrival (no target sent after it
        arrived), and the kept targets take their times on that line. With fewer than
        ``CLOCK_FROM`` arrivals, or an arrival more than a period off the line (a sender whose own
        sending times wander, e.g. on a loaded host, or a receiver stalled that long), the arrival
        times themselves; when the last ``RATE_CHANGE``
        spacings are all more than twice or less than half the median (the sender changed its
        rate), the arrival times too, and the clock's fit restarts from the newest target."""
        n = len(self._t)
        arrivals = np.asarray(self._clock)
        if len(arrivals) < CLOCK_FROM:
            return np.asarray(self._t)
        gaps = np.diff(arrivals)
        period = _median(gaps)
        recent = gaps[-RATE_CHANGE:]
        if not period > 0 or np.all(recent > 2 * period) or np.all(recent < 0.5 * period):
            while len(self._clock) > 1:
                self._clock.popleft()
            return np.asarray(self._t)
        seq = np.arange(len(arrivals), dtype=float) - (len(arrivals) - 1)
        rel = arrivals - arrivals[-1]
        centred = seq - seq.mean()                      # the least-squares line, in closed form
        slope = float(centred @ rel) / float(centred @ centred)
        fitted = rel.mean() + slope * centred
        if np.max(np.abs(fitted - rel)) > period:       # not a steady sender (or a long stall): arrival times
            return np.asarray(self._t)
        fitted -= max(0.0, float(np.max(fitted - rel)))
        return fitted[-n:] + arrivals[-1]


def _median(x: np.ndarray) -> float:
    """The median of a short array (np.median's generality costs more than the sort)."""
    s = np.sort(x)
    n = s.shape[0]
    return float(0.5 * (s[(n - 1) // 2] + s[n // 2]))


def bounded_state(velocity: np.ndarray, acceleration: np.ndarray, v_max: np.ndarray, a_max: np.ndarray,
                  j_max: np.ndarray, margin: float = STATE_MARGIN) -> tuple[np.ndarray, np.ndarray]:
    """A target velocity and acceleration the jerk-limited generator can reach and keep within its
    limits: |v| <= margin·v_max, |a| <= margin·a_max, and no larger an acceleration than the jerk
    limit turns round within v_max on either side of the target (|v| + a²/(2 j) <= margin·v_max)."""
    v_lim = margin * np.asarray(v_max, float)
    v = np.clip(np.asarray(velocity, float), -v_lim, v_lim)
    a = np.clip(np.asarray(acceleration, float), -margin * np.asarray(a_max, float), margin * np.asarray(a_max, float))
    room = np.sqrt(np.maximum(0.0, 2 * np.asarray(j_max, float) * (v_lim - np.abs(v))))
    return v, np.clip(a, -room, room)


#: The direct follower's bandwidth, rad/s: the error to the stream's state (position, velocity,
#: acceleration) decays as a triple pole at this rate (with the stream's velocity and acceleration
#: fed forward, a smooth stream is followed without lag whatever the bandwidth).
BANDWIDTH = 12.0
#: A cycle whose direct step asks more than this many times the jerk limit in a DOF (a jump, a
#: start, a stream faster than the limits) goes to the catch-up; the direct steps in between are
#: held to the jerk limit. The catch-up hands back once a direct step is within the jerk limit.
CATCH_UP_JERK = 4.0
#: The catch-up has arrived at the stream's state when ruckig has at most this long left, s (a
#: stream's own jerk keeps re-planning it, so it may never finish exactly); the same time at every
#: control rate (a bound in periods would keep a 1 kHz loop catching up, and planning, for seconds).
CAUGHT_UP_S = 0.03


def _placement(dt: float, bandwidth: float) -> np.ndarray:
    """The gain row K (3,) of the per-DOF reference (q, q̇, q̈ as backward differences) driven by its
    jerk each period: the error to the target's state decays with the triple pole z = exp(−ω·dt)
    (Ackermann's formula), applied to the error predicted one period ahead without jerk."""
    a = np.array([[1.0, dt, dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    b = np.array([dt ** 3, dt * dt, dt])
    z = np.exp(-bandwidth * dt)
    phi = np.linalg.matrix_power(a - z * np.eye(3), 3)
    ctrb = np.column_stack([b, a @ b, a @ a @ b])
    k = np.linalg.solve(ctrb.T, np.array([0.0, 0.0, 1.0])) @ phi   # e3ᵀ·C⁻¹·φ(A)
    return k @ np.linalg.inv(a)


class StreamFollower:
    """A stream followed where it is (docs/SPEC.md section 17, "Following a stream").

    Each cycle (:meth:`step` at ``now``, s) the target's state comes from :class:`TargetEstimator`
    (the stream extrapolated to ``now``, at most one period past its newest target). The reference
    is a jerk-driven chain per DOF on the control period: position, velocity and acceleration as
    the backward differences of the references themselves, so the reference sequence is within
    the velocity, acceleration and jerk limits by construction. Directly, the jerk of each period
    is the pole-placed feedback on the error to the target's state (its velocity and acceleration
    fed forward: no lag on a smooth stream), limited to the jerk limit, with the acceleration and
    velocity checked against theirs (and the room to brake before the velocity limit). A step that
    is not within them, or that asks more than ``CATCH_UP_JERK`` times the jerk limit, hands the
    reference to the catch-up: ruckig, each DOF on its own, in the frame that moves with the
    target's state, from the reference's state to the target's, re-planned every cycle; once
    ruckig has arrived at the target's state and a direct step from there is within the jerk
    limit, direct following resumes (its chain rebuilt from ruckig's own position, velocity and
    acceleration). The generator always holds the reference's state, so a stop, a hold or a park
    continues from it.

    A datagram missing (none for two stream periods and a control period) stops the reference at
    the jerk limits (ruckig's velocity interface to zero velocity: each DOF on in its direction of
    travel until rest, never back) until the next target; the catch-up then takes it up again.

    A target further from the stream's extrapolation than the velocity limit covers in its spacing
    is a jump in the DOFs where it is: their kept targets move by the jump (the stream's course,
    its velocity and acceleration, continues from the new place: a DOF at rest jumps to rest, and
    the other DOFs' estimates are untouched), and the catch-up approaches it. A target after a gap
    of ``restart_s`` restarts the estimate (at rest)."""

    def __init__(self, generator: MotionGenerator, restart_s: float, window: int = DEFAULT_WINDOW,
                 bandwidth: float = BANDWIDTH):
        if not (np.isfinite(bandwidth) and 0 < bandwidth * generator.dt < 1):
            raise ValueError(f"bandwidth must be in (0, 1/dt) = (0, {1 / generator.dt:g}) rad/s, got {bandwidth!r}")
        self.gen = generator
        self.dt = generator.dt
        self.restart_s = float(restart_s)
        self.estimator = TargetEstimator(window)
        self._k = _placement(self.dt, float(bandwidth))
        self._relative = MotionGenerator(generator.limits, self.dt)     # the catch-up, relative to the target
        self._hist: list[np.ndarray] = []
        self.catching_up = True
        self._caught = False        # the last catch-up step arrived at the stream's state
        self.catch_ups = 0          # times the catch-up took over
        self.jumps = 0              # targets taken as a jump
        self.braking = False        # stopping while the next datagram is late
        self.brakes = 0             # times it was late

    def add(self, t: float, pose: np.ndarray) -> bool:
        """One streamed target (cm, rad) that arrived at ``t`` (s); True when it is a jump."""
        q = np.asarray(pose, float)
        est, jump = self.estimator, False
        last = est.last_time
        if last is not None and t - last > self.restart_s:
            est.clear()
        elif len(est) >= 2:
            gap = max(t - last, est.period())
            off = q - est.state(t).position
            jumped = np.abs(off) > self.gen.limits.velocity * gap
            if np.any(jumped):
                est.shift(np.where(jumped, off, 0.0))
                jump = True
                self.jumps += 1
        est.add(t, q)
        return jump


    def _history(self) -> list[np.ndarray]:
        """The last three references; rebuilt from the generator's state when it moved on its own
        (a stop, a hold, the envelope's refusal), and then the catch-up takes over."""
        g = self.gen.pose
        if len(self._hist) == 3 and np.array_equal(self._hist[-1], g):
            return self._hist
        self._hist = self._chain()
        self.catching_up, self._caught = True, False
        return self._hist

    def _chain(self) -> list[np.ndarray]:
        """Three references whose backward differences are the generator's state: velocity half a
        period earlier, acceleration now (q0 − 2·q1 + q2 = a·dt²)."""
        g, dt, v, a = self.gen.pose, self.dt, self.gen.velocity, self.gen.acceleration
        return [g - 2 * v * dt + 2 * a * dt * dt, g - v * dt + 0.5 * a * dt * dt, g]

    def step(self, now: float) -> MotionStep:
        """The reference for the cycle at ``now`` (s): pose (cm, rad) and velocity (cm/s, rad/s).
        Needs at least one target (:meth:`add`)."""
        lim, est = self.gen.limits, self.estimator
        state = est.state(now)
        period = est.period()
        if period is not None and state.late_s > 2 * period + self.dt:
            return self._brake()
        p = state.position
        if self.braking:                    # a target again: the generator aimed at it, off the stop
            self.gen.set_target(p)
            self.braking = False
        vt, at = bounded_state(state.velocity, state.acceleration, lim.velocity, lim.acceleration, lim.jerk)
        q2, q1, q0 = self._history()
        # Catching up, the direct following resumes only where ruckig arrived at the stream's state.
        direct = None if self.catching_up and not self._caught else \
            self._direct(p, vt, at, q2, q1, q0, CATCH_UP_JERK if not self.catching_up else 1.0)
        if direct is None:
            if not self.catching_up:
                self.catch_ups += 1
            self.catching_up = True
            pose, velocity, acceleration, self._caught = self._catch_up(p, vt, at)
        else:
            self.catching_up = False
            pose, velocity, acceleration = direct
        # A catch-up step is within the limits (checked) or ruckig's own (within them but for its rounding).
        self.gen.set_state(pose, velocity, acceleration, within_limits=not self.catching_up)
        # Caught up, the chain continues from ruckig's own state (its velocity and acceleration).
        self._hist = self._chain() if self.catching_up else [q1, q0, pose]
        return MotionStep(pose, velocity, self.gen.acceleration, False)

    def brake_now(self) -> None:
        """Stop at the jerk limits from the generator's state, as for a missing datagram, until
        the next target arrives (the stream ran into the envelope's edge)."""
        self.gen.stop()
        self.braking = True
        self.brakes += 1
        self._hist = []

    def _brake(self) -> MotionStep:
        """A datagram is missing (none for two periods and the control period that would have
        taken it; the state extrapolated one period at most): stop at the jerk limits from the reference's state
        (:meth:`MotionGenerator.stop`: each DOF on in its direction of travel until rest, never
        back), until a target arrives; the direct following then resumes from the generator's state."""
        if not self.braking:
            self.gen.stop()
            self.braking = True
            self.brakes += 1
        step = self.gen.step()
        self._hist = []
        return step

    def _catch_up(self, p, vt, at):
        """One period of ruckig in the frame that moves with the target's state: from the
        reference's state relative to the target's to rest relative to it, each DOF on its own,
        with what the target's own velocity and acceleration leave of the limits. Never away
        from a target it is behind (a target at rest is approached as any move). Returns the
        reference's pose, velocity and acceleration, and whether it arrived at the target's state."""
        dt, lim, gen = self.dt, self.gen.limits, self.gen
        rel = self._relative
        v_prev, a_prev = vt - at * dt, at                         # the target a period earlier
        p_prev = p - vt * dt + 0.5 * at * dt * dt
        room = MotionLimits(lim.velocity - np.abs(vt), lim.acceleration - np.abs(at), lim.jerk)
        rel.set_target(np.zeros(6), room)
        rel.set_target_state(np.zeros(6), np.zeros(6), np.zeros(6), independent=True)
        rel.set_state(gen.pose - p_prev, gen.velocity - v_prev, gen.acceleration - a_prev, within_limits=False)
        step = rel.step()
        pose, vel, acc = p + step.pose, vt + step.velocity, at + step.acceleration
        if self._within(vel, acc):
            return pose, vel, acc, step.finished or rel.duration() <= CAUGHT_UP_S
        # The target's own velocity changed under a relative state at the limit: this period from
        # the reference's own state in the fixed frame (within the limits by construction).
        gen.set_target_state(p, vt, at, independent=True)
        step = gen.step()
        return step.pose, step.velocity, step.acceleration, False

    def _direct(self, p, vt, at, q2, q1, q0, jerk_factor: float):
        """The direct step (pose, velocity, acceleration at the new reference) or None when it
        is not within the limits (or asks more than ``jerk_factor`` times the jerk limit)."""
        dt, lim = self.dt, self.gen.limits
        v = (q0 - q1) / dt
        a = (q0 - 2 * q1 + q2) / (dt * dt)
        v_free = v + a * dt                                   # the next period without jerk
        error = np.stack([p - (q0 + v_free * dt), (vt - 0.5 * at * dt) - v_free, at - a])
        jerk = self._k @ error
        if np.any(np.abs(jerk) > jerk_factor * lim.jerk):
            return None
        jerk = np.clip(jerk, -lim.jerk, lim.jerk)
        a_new = a + jerk * dt
        v_new = v + a_new * dt
        pose = q0 + v_new * dt
        acc = a_new + jerk * dt                              # at the new reference (a_new is a period earlier)
        vel = v_new + 0.5 * acc * dt                         # (v_new is half a period earlier)
        if np.any(np.abs(a_new) > lim.acceleration) or np.any(np.abs(v_new) > lim.velocity) or \
                not self._within(vel, acc):
            return None
        return pose, vel, acc

    def _within(self, vel: np.ndarray, acc: np.ndarray) -> bool:
        """Velocity and acceleration within their limits, and the velocity limit not passed while
        the acceleration is brought to zero at the jerk limit (|v| + a²/(2·j) when a pushes v on)."""
        lim = self.gen.limits
        braking = np.where(vel * acc > 0, np.abs(vel) + acc * acc / (2 * lim.jerk), np.abs(vel))
        return bool(np.all(np.abs(acc) <= lim.acceleration) and np.all(braking <= lim.velocity))



