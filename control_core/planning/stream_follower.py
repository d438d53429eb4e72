"""The state of a streamed target: position, velocity and acceleration estimated from the last
few targets and their arrival times (docs/SPEC.md section 17, "Streamed targets").

A stream of poses (motion cueing at 30-100 Hz) carries positions only. Planning each one to rest
follows the stream stop-and-go; the generator (:class:`~control_core.planning.generator.MotionGenerator`)
is given the target's state instead. :class:`TargetEstimator` keeps the last ``window`` targets
(t_k s, q_k cm/rad) and fits, per degree of freedom, a least-squares parabola (a line with fewer
than four targets, nothing but the position with one) in time centred on the newest target: the
fit is robust to the arrival jitter of a loaded sender (±5 ms) and follows any rate, since it uses
the arrival times themselves, not a nominal period.

:meth:`TargetEstimator.state` evaluates the fit at a time ``now`` after the newest target, with
the extrapolation bounded by one stream period (the median spacing of the targets): a late
datagram is extrapolated at most one period, never further. The velocity and acceleration are
bounded to what the generator can reach as a target state (:func:`bounded_state`).

Not yet what the stream controller follows: given as a target state each cycle (ruckig's
position interface, re-planned every cycle, time-synchronised or not), the six-DOF stream lagged
more than with each target reached at rest, and a generator behind a moving target may first move
away from it to arrive with the target's velocity. The stream controller keeps the target at rest
until a follower that beats it is measured; :meth:`MotionGenerator.set_target_state` and this
estimator are its parts.

Pure: numpy only.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["TargetEstimator", "TargetState", "bounded_state", "DEFAULT_WINDOW", "STATE_MARGIN"]

#: Targets the fit uses (the newest last).
DEFAULT_WINDOW = 5
#: A target state's velocity and acceleration stay within this fraction of the limits.
STATE_MARGIN = 0.95


@dataclass(frozen=True)
class TargetState:
    """Where the stream is at ``t`` (s): position (cm, rad), velocity (cm/s, rad/s), acceleration
    (cm/s², rad/s²); ``extrapolated_s``: how far past the newest target (s, at most one period)."""

    t: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    extrapolated_s: float


class TargetEstimator:
    """The last ``window`` streamed targets and the state they describe."""

    def __init__(self, window: int = DEFAULT_WINDOW, parabola_from: int = 4):
        if not isinstance(window, int) or window < 2:
            raise ValueError(f"window must be an integer >= 2 targets, got {window!r}")
        self.parabola_from = parabola_from
        self._t: deque[float] = deque(maxlen=window)
        self._q: deque[np.ndarray] = deque(maxlen=window)

    def __len__(self) -> int:
        return len(self._t)

    def clear(self) -> None:
        self._t.clear()
        self._q.clear()

    @property
    def last_time(self) -> float | None:
        return self._t[-1] if self._t else None

    def add(self, t: float, pose: np.ndarray) -> None:
        """One target ``pose`` (6, cm/rad) that arrived at ``t`` (s). A time not after the newest
        one (a duplicate stamp, a clock step back) replaces the newest target's pose."""
        q = np.asarray(pose, float).copy()
        if self._t and not t > self._t[-1]:
            self._q[-1] = q
            return
        self._t.append(float(t))
        self._q.append(q)

    def period(self) -> float | None:
        """The stream's period, s: the median spacing of the targets kept (None with fewer than two)."""
        if len(self._t) < 2:
            return None
        return float(np.median(np.diff(np.asarray(self._t))))

    def state(self, now: float) -> TargetState | None:
        """The fitted state at ``now`` (s), extrapolated at most one period past the newest target."""
        if not self._t:
            return None
        t = np.asarray(self._t) - self._t[-1]
        q = np.asarray(self._q)
        period = self.period()
        ahead = 0.0 if period is None else min(max(0.0, now - self._t[-1]), period)
        if len(t) == 1:
            zero = np.zeros(q.shape[1])
            return TargetState(self._t[-1], q[-1].copy(), zero, zero.copy(), 0.0)
        degree = 2 if len(t) >= self.parabola_from else 1
        # Scaled time (the newest target at 0, one period per unit) keeps the normal equations well conditioned.
        scale = period if period and period > 0 else 1.0
        s = t / scale
        basis = np.vander(s, degree + 1, increasing=True)             # 1, s, s²
        coef, *_ = np.linalg.lstsq(basis, q, rcond=None)              # (degree + 1, 6)
        x = ahead / scale
        pos = coef[0] + coef[1] * x + (coef[2] * x * x if degree == 2 else 0.0)
        vel = (coef[1] + (2 * coef[2] * x if degree == 2 else 0.0)) / scale
        acc = (2 * coef[2] / scale ** 2) if degree == 2 else np.zeros(q.shape[1])
        return TargetState(self._t[-1] + ahead, pos, vel, acc, ahead)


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
