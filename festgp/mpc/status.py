"""What the MPC controller reports: its event counters, fallbacks and fault reasons.

String-valued enums (:class:`enum.StrEnum`), so ``summary.json``, the diagnostics and the
command's ``info`` carry the same text a reader compares with.
"""

from __future__ import annotations

import enum


class Event(enum.StrEnum):
    """Keys of the controller's event counter (:meth:`MPCController.statistics`)."""

    STEPS = "steps"
    REJECTED_INPUT = "rejected_input"
    PREPARED_STEPS = "prepared_steps"
    PLAN_RESET = "plan_reset"
    FALLBACK_SHIFT = "fallback_shift"
    FALLBACK_BRAKE = "fallback_brake"
    ADVANCED_STEP_REJECTED = "advanced step rejected (QP solved)"

    @staticmethod
    def solved(status: str) -> str:
        """Counter key of a solve that succeeded with the solver's ``status``."""
        return f"status: {status}"

    @staticmethod
    def failed(status: str) -> str:
        """Counter key of a solve that failed with the solver's ``status``."""
        return f"failed: {status}"


class Fallback(enum.StrEnum):
    """The command that replaces a failed solve, by the event it counts under."""

    SHIFT = Event.FALLBACK_SHIFT.value  # the shifted previous plan's first command
    BRAKE = Event.FALLBACK_BRAKE.value  # controlled braking in lane

    @property
    def level(self) -> float:
        """``info["fallback"]``: 1 for the shifted plan, 2 for braking (0: no fallback)."""
        return 1.0 if self is Fallback.SHIFT else 2.0


class Fault(enum.StrEnum):
    """Why an estimate was refused (``info["fault"]``; a failed solve gives the solver's
    status there instead)."""

    NONFINITE_ESTIMATE = "non-finite state estimate"
    STALE_POSE = "stale pose"

    def detail(self, text: str) -> str:
        """The reason with its numbers, e.g. ``stale pose (412 ms old)``."""
        return f"{self.value} ({text})"
