"""The choices of the MPC settings (:mod:`festgp.mpc.config`) as ``Literal`` types.

:mod:`festgp.yamlconfig` checks a loaded or replaced value against them; the command line takes
its option choices from here too, so the names are written once. This module imports nothing
heavy, for the command line's start-up.
"""

from __future__ import annotations

from typing import Literal

Model = Literal["dynamic", "linear"]
"""``dynamic``: the Pacejka bicycle model; ``linear``: linear tyres (thesis 5.2.2)."""
CostKind = Literal["tracking", "contouring"]
LateralLimit = Literal["vy", "slip"]
"""``vy``: |v_y| (m/s); ``slip``: the rear slip angle (rad)."""
ReferencePath = Literal["centre", "racing-line"]
GGEllipse = Literal["off", "brake", "brake-drive"]
"""The target-speed profile's g-g ellipse (:data:`festgp.track.qss.GG_ELLIPSE`)."""
QPSolver = Literal["piqp", "osqp"]
Feedback = Literal["qp", "advanced-step"]
DelayMode = Literal["predict", "nth-command", "none"]
CalibrationMode = Literal["off", "fixed", "online"]
