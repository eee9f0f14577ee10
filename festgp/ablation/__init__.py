"""The ablation study: from a clean start, record training laps, fit the physics, train
the GP, and race physics-only MPC, GP-mean MPC and GP-MPC with tightening on tracks and plant
variants not used for training. ``festgp ablation --out DIR`` and ``experiments/ablation.py``."""

from festgp.ablation.config import AblationConfig, load_ablation_config
from festgp.ablation.pipeline import run_ablation

__all__ = ["AblationConfig", "load_ablation_config", "run_ablation"]
