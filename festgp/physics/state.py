"""State and input layout of the vehicle models, defined once.

The dynamic bicycle (:mod:`festgp.physics.dynamic`, thesis eqs. 9-14) has the state
``(X, Y, psi, v_x, v_y, r, delta)`` and the input ``(a, ddelta)``; its first ``NBODY`` entries
are the rigid-body state that the simulator's plant integrates, and the MPC appends its
progress ``s`` after ``NX`` (:mod:`festgp.mpc.problem`).
"""

from __future__ import annotations

STATE_NAMES = ("X", "Y", "psi", "vx", "vy", "r", "delta")
INPUT_NAMES = ("a", "ddelta")
NX, NU = len(STATE_NAMES), len(INPUT_NAMES)
IX, IY, IPSI, IVX, IVY, IR, IDELTA = range(NX)
IA, IDDELTA = range(NU)
NBODY = IDELTA  # X, Y, psi, v_x, v_y, r: the rigid body without the steering angle
