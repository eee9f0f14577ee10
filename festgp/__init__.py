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

# XLA's persistent compilation cache: a spawned sweep worker, the next phase of an ablation and
# the next command load what an earlier process compiled instead of compiling it again.
# JAX_COMPILATION_CACHE_DIR chooses the folder (the tests keep theirs in the checkout);
# FESTGP_COMPILE_CACHE=0 switches it off.
if os.environ.get("FESTGP_COMPILE_CACHE", "1") != "0":
    _cache = os.environ.get("JAX_COMPILATION_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "festgp", "jax"
    )
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_compilation_cache_max_size", 2 << 30)  # least recently used go first
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.3)

__version__ = "0.1.0"
