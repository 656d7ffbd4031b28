"""ilc: iterative learning control of discrete-time nonlinear systems, after
D. Wang, "Convergence and robustness of discrete time nonlinear systems with iterative
learning control", Automatica 34(11), 1998, with the field's other learning laws. The
plant, rollout and laws run in Rust (``ilc._core``); this package adds configuration,
results, plots and the CLI.

Convention: signals are arrays with one row per signal and one column per time step
(as in python-control); histories add a leading trial axis.
"""

from ._core import __version__
from .condition import ConditionReport, condition_rho
from . import theory
from . import checks
from . import design
from .batch import BatchResult, BatchRun
from .config import ExperimentConfig, ReferenceConfig, RunConfig, TheoryConfig, config_from_dict, load_config
from .disturbance import Disturbance
from .errors import (
    ArgumentTypeError,
    ConfigError,
    DimensionError,
    DivergenceError,
    IlcError,
    InfeasibleError,
    LogError,
    ParameterError,
    SolverError,
)
from .experiment import paper_experiment
from .hardware import TrialByTrial
from .law import (
    ConstrainedLaw,
    FilteredLaw,
    GradientLaw,
    InverseModelLaw,
    Law,
    LearningLaw,
    ModelFreeLaw,
    NormOptimalLaw,
    OptimizationLaw,
    PDLaw,
    filter_coefficients,
)
from .log import TrialLog
from .norms import alpha_norm, sup_norm
from .plants import (
    CallablePlant,
    VectorizedPlant,
    ControlPlant,
    ExpressionPlant,
    KnownInputs,
    LinearTimeVarying,
    Plant,
    Saturated,
    SingleLink,
    TwoLinkArm,
    from_control,
    parallel,
    serial,
)
from .loading import load_result
from .run import LearningResult, LearningRun, RegionExit

__all__ = [
    "__version__",
    "ArgumentTypeError",
    "BatchResult",
    "BatchRun",
    "CallablePlant",
    "VectorizedPlant",
    "ConditionReport",
    "ConfigError",
    "ConstrainedLaw",
    "ControlPlant",
    "DimensionError",
    "Disturbance",
    "DivergenceError",
    "ExperimentConfig",
    "ExpressionPlant",
    "IlcError",
    "InfeasibleError",
    "FilteredLaw",
    "GradientLaw",
    "InverseModelLaw",
    "Law",
    "LearningLaw",
    "ModelFreeLaw",
    "NormOptimalLaw",
    "OptimizationLaw",
    "PDLaw",
    "LearningResult",
    "RegionExit",
    "LearningRun",
    "KnownInputs",
    "Saturated",
    "LinearTimeVarying",
    "LogError",
    "ParameterError",
    "Plant",
    "ReferenceConfig",
    "RunConfig",
    "SingleLink",
    "SolverError",
    "TheoryConfig",
    "TrialByTrial",
    "TrialLog",
    "TwoLinkArm",
    "alpha_norm",
    "condition_rho",
    "config_from_dict",
    "filter_coefficients",
    "from_control",
    "load_config",
    "load_result",
    "paper_experiment",
    "parallel",
    "serial",
    "sup_norm",
    "theory",
    "checks",
    "design",
]
