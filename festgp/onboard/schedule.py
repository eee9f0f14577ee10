"""When the control loop ticks: on the measurement that brings new information, with a timer as
the fallback.

A tick on a fixed timer waits for the timer's phase: a pose that arrives just after a tick is
used one period later. :class:`TickScheduler` ticks when a pose arrives instead (``trigger:
pose``; ``fresher``: also on an IMU sample once a period has passed since the last tick), and in
between, or when the poses stop, on a deadline one period after the last tick. When the next
pose is expected shortly after that deadline (within ``grace`` periods, from the interval between
the last poses) the deadline waits for it, so that at a control rate that is a multiple of the
pose rate the ticks lock onto the poses instead of ticking just before each one; a fallback
that runs late, with a pose expected within ``min_gap`` periods, waits for that pose (at most
``grace`` beyond it). A pose within ``min_gap`` periods of the last tick does not tick (a pose
stream faster than the rate).
``trigger: timer`` is the plain fixed-rate timer. Times are seconds on one clock.
"""

from __future__ import annotations

import enum
import math

_TOL_S = 1e-4  # a deadline this close counts as reached (timer granularity)


class Trigger(enum.StrEnum):
    """What starts a tick besides the fallback deadline."""

    TIMER = "timer"  # a fixed-rate timer only
    POSE = "pose"  # each pose, the deadline in between
    FRESHER = "fresher"  # each pose, and an IMU sample in place of the deadline


class TickScheduler:
    """See the module docstring. ``period_s`` is the control period; ``grace`` and
    ``min_gap`` are fractions of it."""

    def __init__(self, period_s: float, trigger: str = "pose", grace: float = 0.25, min_gap=0.5):
        if not (period_s > 0 and 0.0 <= grace < 1.0 and 0.0 <= min_gap <= 1.0):
            raise ValueError("tick schedule: period > 0, 0 <= grace < 1, 0 <= min_gap <= 1")
        self.period_s = float(period_s)
        self.trigger = Trigger(trigger)
        self.grace_s = grace * self.period_s
        self.min_gap_s = min_gap * self.period_s
        self.reset()

    def reset(self) -> None:
        self.last_tick_s: float | None = None
        self.last_pose_s: float | None = None
        self.pose_interval_s: float | None = None

    @property
    def event_driven(self) -> bool:
        return self.trigger is not Trigger.TIMER

    def _expected_pose_s(self) -> float | None:
        if self.last_pose_s is None or self.pose_interval_s is None:
            return None
        return self.last_pose_s + self.pose_interval_s

    def deadline_s(self, now_s: float | None = None) -> float | None:
        """When the fallback tick is due (None before the first tick). At ``now_s`` past the
        deadline with a pose expected within ``min_gap`` (a late timer callback), the deadline
        moves to that pose's expected arrival plus ``grace``: the pose ticks, not the timer."""
        if self.last_tick_s is None:
            return None
        due = self.last_tick_s + self.period_s
        expected = self._expected_pose_s()
        if not self.event_driven or expected is None:
            return due
        if abs(expected - due) <= self.grace_s:
            due += self.grace_s
        late = now_s is not None and now_s >= due - _TOL_S
        if late and now_s < expected + self.grace_s and expected - now_s <= self.min_gap_s:
            due = expected + self.grace_s
        return due

    def due(self, now_s: float) -> bool:
        """The fallback (timer, or in ``fresher`` mode an IMU sample) ticks now."""
        deadline = self.deadline_s(now_s)
        return deadline is None or now_s >= deadline - _TOL_S

    def on_pose(self, now_s: float) -> bool:
        """A pose arrived at ``now_s``: tick now?"""
        if self.last_pose_s is not None:
            gap = now_s - self.last_pose_s
            if gap > 0:  # the pose interval, smoothed (jitter), restarted after an outage
                old = self.pose_interval_s
                fresh = old is None or gap > 3.0 * old
                self.pose_interval_s = gap if fresh else 0.8 * old + 0.2 * gap
        self.last_pose_s = now_s
        if not self.event_driven:
            return False
        return self.last_tick_s is None or now_s - self.last_tick_s >= self.min_gap_s

    def on_imu(self, now_s: float) -> bool:
        """An IMU sample arrived at ``now_s``: tick now (``fresher`` mode, when due)?"""
        return self.trigger is Trigger.FRESHER and self.due(now_s)

    def ticked(self, now_s: float) -> None:
        """A tick ran at ``now_s``."""
        self.last_tick_s = now_s

    def wait_s(self, now_s: float) -> float:
        """Seconds from ``now_s`` to the fallback deadline (at least 1 ms; one period before
        the first tick)."""
        deadline = self.deadline_s(now_s)
        if deadline is None or not math.isfinite(deadline):
            return self.period_s
        return max(deadline - now_s, 1e-3)
