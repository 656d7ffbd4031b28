"""The paper's experiment (Section 3) with this project's constants.

The paper gives the gains l1 = l2 = 2, dt = 50 ms, k = 0..60, u_0 = 0 and the reference
(28) from 0 to 90 degrees, but not its physical constants. :class:`ilc.SingleLink`'s
defaults are chosen so that condition (4) holds with these gains,
rho = |1 - l1 dt / (n J)| = 7/17 ~ 0.41, and the learning transient stays small (the
largest error over all trials is within 1% of the first trial's). docs/experiment.md
gives the reasoning.
"""

from __future__ import annotations

from dataclasses import replace

from .config import DEFAULT_DISTURBANCE, ExperimentConfig, RunConfig
from .disturbance import Disturbance
from .law import FilteredLaw, GradientLaw, InverseModelLaw, Law, LearningLaw, NormOptimalLaw, OptimizationLaw, PDLaw

#: The laws ``ilc reproduce --law`` runs on the paper's experiment, with their parameters
#: for the single link (docs/laws.md): the paper's law (3); PD with the rate-error gain
#: of condition (4)'s analogue raised to rho = 0.12; the filtered law with a second-order
#: 2 Hz Q (the reference has no content above 1 Hz); the inverse of the plant itself
#: (gamma = 1: the model is exact); the gradient law with its step-size rule; the
#: norm-optimal law with r = 1e-3 (T^T T is of order 1 here) and Norrlöf's law with the
#: defaults of IterativeLearningControl2.jl. (The model-free law needs as many inputs as
#: outputs, which the single link has not.)
PAPER_LAWS: dict[str, Law] = {
    "p": LearningLaw([[2.0, 2.0]]),
    "pd": PDLaw([[2.0, 2.0]], [[1.0, 1.0]]),
    "filtered": FilteredLaw(learning_gain=[[2.0, 2.0]], q_cutoff=2.0, q_order=2),
    "inverse": InverseModelLaw(gamma=1.0),
    "gradient": GradientLaw(),
    "norm_optimal": NormOptimalLaw(q_weight=1.0, r_weight=1e-3),
    "optimization": OptimizationLaw(rho=1e-3, lam=1e-3),
}


def paper_experiment(trials: int = 50, disturbance: bool = True, seed: int = 0, keep_history: bool = True) -> ExperimentConfig:
    """The reproduction's configuration. ``disturbance=False`` sets all bounds to 0."""
    dist = replace(DEFAULT_DISTURBANCE, seed=seed) if disturbance else Disturbance(seed=seed)
    return ExperimentConfig(disturbance=dist, run=RunConfig(trials=trials, keep_history=keep_history))
