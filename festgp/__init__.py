"""festgp: learning-based model predictive control for a Formula Student driverless car.

Importing festgp switches JAX to 64-bit floats: system identification, the GP's Cholesky
factorisations and the MPC's QPs all need double precision.
"""

import os

# One OpenBLAS thread: the control loop is single-threaded, and OpenBLAS's worker threads cost
# more in hand-off than the small triangular solves they would share (festgp.gp.linalg).
# Effective when festgp is imported before numpy; the Makefile and CI set it too.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
