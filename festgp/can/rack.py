"""Bicycle steering angle (rad) <-> steering rack travel (m) for the CAN layer.

Both directions are the functions of :class:`festgp.physics.steering.AckermannTable` (thesis
eq. 1-2 over the appendix-2 table), jit-compiled once so that a call in the control loop does not
trace or compile; angles beyond full lock map to full rack travel.
"""

from __future__ import annotations

import jax

from festgp.physics.steering import AckermannTable


class RackMap:
    """The nominal steering map of one car: ``rack_m(delta_rad)`` and ``delta_rad(rack_m)``."""

    def __init__(self, table: AckermannTable, track_width_m: float, wheelbase_m: float):
        self.table = table
        self.track_width_m = float(track_width_m)
        self.wheelbase_m = float(wheelbase_m)
        self.max_rack_m = table.max_rack_m
        self.max_delta_rad = table.max_bicycle_angle(self.track_width_m, self.wheelbase_m)
        self._inverse = jax.jit(table.rack_from_bicycle(self.track_width_m, self.wheelbase_m))
        self._forward = jax.jit(
            lambda r: table.bicycle_angle(r, self.track_width_m, self.wheelbase_m)
        )
        self.rack_m(0.1)  # compile now, not in the first control step
        self.delta_rad(0.01)

    @classmethod
    def from_car(cls, car) -> RackMap:
        """The map of a :class:`festgp.physics.params.Car` (its table, track width, wheelbase)."""
        ch = car.params.chassis
        return cls(car.ackermann, ch.track_width_m, ch.wheelbase_m)

    def rack_m(self, delta_rad: float) -> float:
        """Rack travel (m) for a bicycle angle (rad); clamped at full travel; NaN stays NaN."""
        return float(self._inverse(float(delta_rad)))

    def delta_rad(self, rack_m: float) -> float:
        """Bicycle angle (rad) for a rack travel (m); clamped at full travel."""
        return float(self._forward(float(rack_m)))
