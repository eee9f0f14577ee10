"""Sparse Gaussian-process residual model of the dynamic bicycle.

Independent sparse GPs (SGPR, Titsias 2009; or FITC, Snelson & Ghahramani 2006) with ARD
squared-exponential kernels learn the residual of d(v_y)/dt and d(r)/dt (and of d(v_x)/dt with the
``dvx`` output) from features such as (v_x, v_y, r, delta, a). Modules:

==============  ===========================================================================
``kernel``      ARD SE kernel (log hyperparameters), kernel vector for any ``ops``, safe Cholesky
``features``    :class:`FeatureSet`, :class:`Normalization`, features and residual targets from logs
``sgpr``        collapsed VFE bound / FITC likelihood and the optimal posterior (alpha, W)
``inducing``    k-means and greedy-variance inducing-point initialisation
``train``       :func:`train_gp`: Adam on hyperparameters and Z, early stopping, progress callback
``predictor``   :class:`Predictor`: jitted mean/variance and Jacobians in physical units
``io``          :func:`save_gp` / :func:`load_gp`: one ``.npz`` with JSON metadata
``online``      bounded online dictionary (add / forget / reject outliers) and :func:`update`
``bench``       timings (run by hand)
==============  ===========================================================================
"""

from festgp.gp.errors import GPError
from festgp.gp.features import DEFAULT_FEATURES, FeatureSet, Normalization, residual_targets
from festgp.gp.io import load_gp, read_metadata, save_gp
from festgp.gp.kernel import SEKernel
from festgp.gp.predictor import (
    Predictor,
    build_predictor,
    mean_and_jacobian,
    mean_var_and_jacobians,
    predict,
    predict_one,
    residual_from_state,
)
from festgp.gp.sgpr import SGPRParams
from festgp.gp.train import TrainConfig, TrainResult, train_gp

__all__ = [
    "DEFAULT_FEATURES",
    "FeatureSet",
    "GPError",
    "Normalization",
    "Predictor",
    "SEKernel",
    "SGPRParams",
    "TrainConfig",
    "TrainResult",
    "build_predictor",
    "load_gp",
    "mean_and_jacobian",
    "mean_var_and_jacobians",
    "predict",
    "predict_one",
    "read_metadata",
    "residual_from_state",
    "residual_targets",
    "save_gp",
    "train_gp",
]
