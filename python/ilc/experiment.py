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


def paper_experiment(trials: int = 50, disturbance: bool = True, seed: int = 0, keep_history: bool = True) -> ExperimentConfig:
    """The reproduction's configuration. ``disturbance=False`` sets all bounds to 0."""
    dist = replace(DEFAULT_DISTURBANCE, seed=seed) if disturbance else Disturbance(seed=seed)
    return ExperimentConfig(disturbance=dist, run=RunConfig(trials=trials, keep_history=keep_history))
