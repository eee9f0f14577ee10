"""Steering geometry: rack travel <-> left/right wheel angles <-> the bicycle model's angle.

Sign convention: positive rack travel, wheel angles and bicycle angle all steer LEFT
(counter-clockwise seen from above). The design table (thesis appendix 2) lists a left turn only;
a right turn mirrors it (the right wheel becomes the inner one). Angles in rad, travel in m.
All functions are JAX-differentiable (piecewise linear in the table, as the thesis interpolates).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from festgp.errors import ParameterFileError


@dataclass(frozen=True)
class AckermannTable:
    """Rack travel (m) vs inner and outer wheel angle (rad) for a left turn, from 0 upwards.

    ``inner_rad`` is the left wheel, ``outer_rad`` the right wheel in the table's left turn.
    """

    rack_m: np.ndarray
    inner_rad: np.ndarray
    outer_rad: np.ndarray
    source: str = ""

    @property
    def max_rack_m(self) -> float:
        return float(self.rack_m[-1])

    def mirrored(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rack, left, right) over the full travel, right turns mirrored from the table."""
        rack = np.concatenate([-self.rack_m[:0:-1], self.rack_m])
        left = np.concatenate([-self.outer_rad[:0:-1], self.inner_rad])
        right = np.concatenate([-self.inner_rad[:0:-1], self.outer_rad])
        return rack, left, right

    def wheel_angles(self, rack_m):
        """(left, right) wheel angles (rad) for a rack travel (m); clamped at full travel.

        Piecewise linear over the mirrored table, so differentiable everywhere but at the nodes.
        """
        rack, left, right = self.mirrored()
        return jnp.interp(rack_m, rack, left), jnp.interp(rack_m, rack, right)

    def bicycle_angle(self, rack_m, track_width_m: float, wheelbase_m: float):
        """Ideal bicycle angle (rad) for a rack travel (m), by the cot formula (thesis eq. 1-2)."""
        left, right = self.wheel_angles(rack_m)
        return bicycle_angle(left, right, track_width_m, wheelbase_m)

    def _bicycle_grid(self, track_width_m: float, wheelbase_m: float, n: int = 601):
        rack = np.linspace(0.0, self.max_rack_m, n)
        inner = np.interp(rack, self.rack_m, self.inner_rad)
        outer = np.interp(rack, self.rack_m, self.outer_rad)
        delta = np.asarray(bicycle_angle(inner, outer, track_width_m, wheelbase_m))
        return rack, delta

    def max_bicycle_angle(self, track_width_m: float, wheelbase_m: float) -> float:
        """The bicycle angle (rad) at full rack travel: the steering range of the models."""
        return float(self._bicycle_grid(track_width_m, wheelbase_m)[1][-1])

    def inverse_nodes(self, track_width_m: float, wheelbase_m: float):
        """(bicycle angle rad, rack travel m) nodes of :meth:`rack_from_bicycle` over the full
        travel, right turns mirrored: interpolate in them for the inverse map."""
        rack, delta = self._bicycle_grid(track_width_m, wheelbase_m)
        return np.concatenate([-delta[:0:-1], delta]), np.concatenate([-rack[:0:-1], rack])

    def rack_from_bicycle(self, track_width_m: float, wheelbase_m: float):
        """The inverse map bicycle angle (rad) -> rack travel (m) for command output.

        Returns a jittable function; the forward map is sampled on a fine grid (its error against
        the piecewise-linear table is below 1e-6 m) and inverted by interpolation, mirrored for
        negative angles and clamped at full travel; piecewise linear, differentiable at zero.
        """
        delta_j, rack_j = (jnp.asarray(a) for a in self.inverse_nodes(track_width_m, wheelbase_m))

        def inverse(delta_rad):
            return jnp.interp(delta_rad, delta_j, rack_j)

        return inverse


def bicycle_angle_from_inner(inner_rad, track_width_m, wheelbase_m):
    """cot(delta) = cot(delta_inner) + D / (2 L)  (thesis eq. 1), written with tan (finite at 0)."""
    t = jnp.tan(inner_rad)
    return jnp.arctan(t / (1.0 + t * track_width_m / (2.0 * wheelbase_m)))


def bicycle_angle_from_outer(outer_rad, track_width_m, wheelbase_m):
    """cot(delta) = cot(delta_outer) - D / (2 L)  (thesis eq. 2), written with tan."""
    t = jnp.tan(outer_rad)
    return jnp.arctan(t / (1.0 - t * track_width_m / (2.0 * wheelbase_m)))


def bicycle_angle(left_rad, right_rad, track_width_m, wheelbase_m):
    """Bicycle angle from both wheel angles: the mean of the two cot estimates (eq. 1-2).

    The inner wheel is the one on the side of the turn (left for positive angles). For a table
    with exact Ackermann geometry both estimates coincide; for a real table this splits the
    difference. cot(d) = (cot(d_in) + D/2L + cot(d_out) - D/2L) / 2 = (cot(l) + cot(r)) / 2.
    """
    tl, tr = jnp.tan(left_rad), jnp.tan(right_rad)
    s = tl + tr
    prod = 2.0 * tl * tr
    safe = jnp.where(jnp.abs(s) > 1e-12, s, 1.0)
    # harmonic mean of tangents == mean of cotangents; at zero steer both are zero.
    return jnp.arctan(jnp.where(jnp.abs(s) > 1e-12, prod / safe, 0.5 * s))


def load_ackermann_table(path: str | Path) -> AckermannTable:
    """Read the design table CSV: columns left_wheel_deg, right_wheel_deg, rack_travel_mm.

    Lines starting with '#' are comments; the first other line is the header.
    """
    path = Path(path)
    try:
        lines = [ln for ln in path.read_text().splitlines() if ln.strip() and ln[0] != "#"]
    except OSError as exc:
        raise ParameterFileError(path, f"cannot read Ackermann table ({exc.strerror})") from None
    need = ["left_wheel_deg", "right_wheel_deg", "rack_travel_mm"]
    header = [h.strip() for h in lines[0].split(",")] if lines else []
    for col in need:
        if col not in header:
            raise ParameterFileError(path, "missing column", field=col)
    rows = []
    for i, ln in enumerate(lines[1:], start=2):
        cells = [c.strip() for c in ln.split(",")]
        try:
            rows.append([float(cells[header.index(c)]) for c in need])
        except (ValueError, IndexError):
            raise ParameterFileError(path, f"non-numeric or short data row {i}: {ln!r}") from None
    data = np.asarray(rows, dtype=float)
    if data.shape[0] < 2:
        raise ParameterFileError(path, "needs at least two rows")
    left, right, rack = np.deg2rad(data[:, 0]), np.deg2rad(data[:, 1]), data[:, 2] * 1e-3
    if not np.all(np.diff(rack) > 0):
        raise ParameterFileError(path, "rack travel must increase strictly", field="rack_travel_mm")
    if rack[0] != 0.0 or left[0] != 0.0 or right[0] != 0.0:
        raise ParameterFileError(
            path, "the first row must be the straight-ahead position (0, 0, 0)"
        )
    if not (np.all(np.diff(left) > 0) and np.all(np.diff(right) > 0)):
        raise ParameterFileError(path, "wheel angles must increase with rack travel")
    if np.any(left < right):
        raise ParameterFileError(
            path, "in the table's left turn the left wheel must be the inner one"
        )
    return AckermannTable(rack_m=rack, inner_rad=left, outer_rad=right, source=str(path))
