"""festgp: learning-based model predictive control for a Formula Student driverless car.

Importing festgp switches JAX to 64-bit floats: system identification, the GP's Cholesky
factorisations and the MPC's QPs all need double precision.
"""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
