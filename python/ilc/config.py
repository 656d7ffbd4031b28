"""Configuration of an experiment as frozen dataclasses, loadable from TOML.

A TOML file has up to seven tables; every key is optional and defaults to the paper's
experiment as this project reproduces it (see :func:`ilc.experiment.paper_experiment`)::

    [plant]                # model = "single_link" (default) | "two_link_arm" | "linear_time_varying" | "expression"
    model = "single_link"
    n = 10.0               # any field of the plant class, e.g. Jm, Jl, Bm, Bl, M, g, l, dt
    [reference]
    horizon = 60           # n: time runs k = 0..n
    final_angle_deg = 90.0 # single_link only: the end of eq. (28)
    # values = [[...], ...]  a given y_d of shape (m, n+1), with x0 = [...] (p values)
    [law]                  # type = "p" (default, law 3) | "pd" | "filtered" | "inverse" | "gradient"
                           #        | "norm_optimal" | "optimization" | "model_free" | "constrained"
    learning_gain = [[2.0, 2.0]]   # (r, m), or (n, r, m) for a time-varying L(k)
    [model]                # optional, in [plant]'s schema: the model of a model-based law
    [disturbance]
    b_w = 1e-3             # bounds of w, v and the initial-state error (Euclidean norm)
    b_v = 1e-4
    b_x0 = 1e-3
    seed = 0
    [run]
    trials = 50
    alpha = 1.0            # alpha of the per-trial alpha-norm metric
    keep_history = true
    [theory]               # the analysis printed by ilc reproduce / run / analyze
    # alpha = 2.5          # alpha of the bounds (default: the best one)
    # region_lower = [...], region_upper = [...]   # box of states, for x-dependent B
    lifted_power = 30

Keys a table leaves out take the defaults above (docs/configuration.md lists them all),
except that the disturbance bounds above are the single link's: an experiment on any
other plant has no disturbance unless ``[disturbance]`` gives one;
unknown tables or keys are refused, so a misspelt key cannot pass silently.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from .disturbance import Disturbance
from . import _validate
from .errors import ConfigError, IlcError
from .law import LAWS, Law, LearningLaw
from .plants import PLANTS, Plant, Saturated, SingleLink
from .run import LearningRun

#: The disturbance bounds of the reproduction: w in motor units (rad, rad/s), v in link
#: units (rad, rad/s), initial-state error in motor units. The default of an experiment
#: on the paper's single-link plant (``model = "single_link"``, with or without input
#: limits, whatever its constants); an experiment on any other plant has no disturbance
#: unless it gives one (these bounds are in the single link's units).
DEFAULT_DISTURBANCE = Disturbance(b_w=1e-3, b_v=1e-4, b_x0=1e-3, seed=0)


def default_disturbance(plant: Plant) -> Disturbance:
    """The disturbance an experiment on ``plant`` has unless it gives one: the paper's
    bounds for the single link, none for any other plant."""
    link = plant.plant if isinstance(plant, Saturated) else plant
    return DEFAULT_DISTURBANCE if isinstance(link, SingleLink) else Disturbance()


@dataclass(frozen=True, eq=False)
class ReferenceConfig:
    """``horizon`` n (time k = 0..n) and, for the single-link plant, the final angle of
    eq. (28) in degrees; or a given reference ``values`` (m, n+1) with its start state
    ``x0`` (p,). A given reference must be one the plant can produce (A1), or the error
    keeps a floor."""

    horizon: int = 60
    final_angle_deg: float = 90.0
    values: Any = None
    x0: Any = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "horizon", _validate.integer("horizon", self.horizon, minimum=1))
        object.__setattr__(self, "final_angle_deg", _validate.real("final_angle_deg", self.final_angle_deg))


@dataclass(frozen=True)
class RunConfig:
    """``trials`` T, the ``alpha`` of the alpha-norm metric, and whether to keep every
    trial's signals."""

    trials: int = 50
    alpha: float = 1.0
    keep_history: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "trials", _validate.integer("trials", self.trials, minimum=1))
        object.__setattr__(self, "alpha", _validate.real("alpha", self.alpha, minimum=1.0))
        _validate.instance("keep_history", self.keep_history, bool, "true or false")


@dataclass(frozen=True, eq=False)
class TheoryConfig:
    """Settings of the analysis (:func:`ilc.theory.analyze`): the ``alpha`` of the bounds
    (None: the alpha that minimises the sup-norm form of bound (20)); the box of states
    ``region_lower`` .. ``region_upper`` over which the constants and condition (4) are
    estimated for plants whose B depends on x (None: around x_d); and ``lifted_power``,
    the largest power j of I - L P whose norm the lifted view estimates (0: skip it)."""

    alpha: float | None = None
    region_lower: Any = None
    region_upper: Any = None
    lifted_power: int = 30

    def __post_init__(self) -> None:
        if self.alpha is not None:
            object.__setattr__(self, "alpha", _validate.real("alpha", self.alpha, minimum=1.0))
        object.__setattr__(self, "lifted_power", _validate.integer("lifted_power", self.lifted_power))

    @property
    def region(self) -> tuple[Any, Any] | None:
        if (self.region_lower is None) != (self.region_upper is None):
            raise ConfigError("theory.region_lower, theory.region_upper: give both corners of the box, or neither")
        return None if self.region_lower is None else (self.region_lower, self.region_upper)


@dataclass(frozen=True, eq=False)
class ExperimentConfig:
    """A whole experiment: plant, reference, law (3), disturbances and run options.
    The defaults are the paper's experiment with this project's constants; the
    ``disturbance`` left out (None) is :func:`default_disturbance` of the plant: the
    paper's bounds for the single link, none for any other plant."""

    plant: Plant = field(default_factory=SingleLink)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    law: Law = field(default_factory=lambda: LearningLaw([[2.0, 2.0]]))
    disturbance: Disturbance = None  # type: ignore[assignment]  # None: the plant's default, set in __post_init__
    run: RunConfig = field(default_factory=RunConfig)
    theory: TheoryConfig = field(default_factory=TheoryConfig)

    def __post_init__(self) -> None:
        if self.disturbance is None and isinstance(self.plant, Plant):
            object.__setattr__(self, "disturbance", default_disturbance(self.plant))
        for name, cls in (("plant", Plant), ("reference", ReferenceConfig), ("law", Law),
                          ("disturbance", Disturbance), ("run", RunConfig), ("theory", TheoryConfig)):
            what = {Plant: "an ilc plant", Law: "an ilc law"}.get(cls, f"an ilc.{cls.__name__}")
            _validate.instance(name, getattr(self, name), cls, what)

    def reference_and_x0(self) -> tuple[np.ndarray, np.ndarray]:
        """y_d (m, n+1) and x_d(0) (p,)."""
        ref = self.reference
        if ref.values is not None:
            if ref.x0 is None:
                raise ConfigError("reference.x0: a given reference needs its start state x0")
            return _validate.array("reference.values", ref.values), _validate.array("reference.x0", ref.x0)
        link = self.plant.plant if isinstance(self.plant, Saturated) else self.plant
        if not isinstance(link, SingleLink):
            raise ConfigError(
                f"reference.values: the built-in reference (28) is for single_link; give values and x0 for {link.model}"
            )
        return link.reference(ref.horizon, math.radians(_validate.real("reference.final_angle_deg", ref.final_angle_deg)))

    def learning_run(self) -> LearningRun:
        reference, x0 = self.reference_and_x0()
        return LearningRun(
            plant=self.plant,
            law=self.law,
            reference=reference,
            x0=x0,
            trials=self.run.trials,
            disturbance=self.disturbance,
            keep_history=self.run.keep_history,
            alpha=self.run.alpha,
        )


def _field_names(cls: type) -> set[str]:
    """The fields of a dataclass of the configuration (a law, a plant, a table's)."""
    return {f.name for f in fields(cls)}


def _take(table: dict[str, Any], cls: type, where: str, defaults: Any = None) -> Any:
    """``cls`` from a TOML table; keys it does not give come from ``defaults`` (an
    instance) or, without one, from the class."""
    if not isinstance(table, dict):
        raise ConfigError(f"[{where}]: expected a table of keys, got {type(table).__name__}")
    known = _field_names(cls)
    unknown = sorted(map(str, set(table) - known))
    if unknown:
        raise ConfigError(f"[{where}]: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    try:
        return cls(**table) if defaults is None else replace(defaults, **table)
    except (IlcError, TypeError) as exc:  # a value of the wrong type or out of range: name its table
        raise ConfigError(f"[{where}] {exc}") from None


def _named(table: Any, where: str, key: str, default: str, known: dict[str, type], what: str) -> tuple[dict[str, Any], str]:
    """A table's keys without ``key``, and the name ``key`` gives (one of ``known``)."""
    if not isinstance(table, dict):
        raise ConfigError(f"[{where}]: expected a table of keys, got {type(table).__name__}")
    rest = dict(table)
    name = rest.pop(key, default)
    if not isinstance(name, str) or name not in known:
        raise ConfigError(f"[{where}] {key}: unknown {what} {name!r}; known: {', '.join(known)}")
    return rest, name


def _plant(table: Any, where: str) -> Plant:
    """A plant from a ``[plant]``-schema table (``model`` names the class)."""
    plant, model = _named(table, where, "model", "single_link", PLANTS, "model")
    limits = {name: plant.pop(name) for name in ("u_min", "u_max") if name in plant}
    built = _take(plant, PLANTS[model], where)
    if not limits:
        return built
    if where != "plant":
        raise ConfigError(f"[{where}] {', '.join(limits)}: input limits belong to [plant] (the model is linearised within them)")
    try:
        return Saturated(built, **limits)
    except IlcError as exc:
        raise ConfigError(f"[{where}] {exc}") from None


def _law(table: Any, model: Plant | None) -> Law:
    """A law from the ``[law]`` table (``type`` names it, default "p": law (3)), with the
    ``[model]`` table's plant as its model."""
    law, kind = _named(table, "law", "type", "p", LAWS, "law")
    cls = LAWS[kind]
    if "model" in law:
        raise ConfigError("[law] model: give the model as a [model] table (in [plant]'s schema)")
    if model is not None:
        if "model" not in _field_names(cls):
            raise ConfigError(f"[model]: the {kind!r} law uses no model")
        law["model"] = model
    return _take(law, cls, "law")


def config_from_dict(data: dict[str, Any]) -> ExperimentConfig:
    """An :class:`ExperimentConfig` from a parsed TOML document."""
    tables = ("plant", "reference", "law", "model", "disturbance", "run", "theory")
    if not isinstance(data, dict):
        raise ConfigError(f"config: expected a dict of tables, got {type(data).__name__}")
    unknown = sorted(map(str, set(data) - set(tables)))
    if unknown:
        raise ConfigError(f"unknown table(s) {', '.join(unknown)}; known: {', '.join(tables)}")
    try:
        kwargs: dict[str, Any] = {}
        if "plant" in data:
            kwargs["plant"] = _plant(data["plant"], "plant")
        if "reference" in data:
            kwargs["reference"] = _take(data["reference"], ReferenceConfig, "reference")
        model = _plant(data["model"], "model") if "model" in data else None
        if "law" in data or model is not None:
            kwargs["law"] = _law(data.get("law", {}), model)
        if "disturbance" in data:
            # Keys left out take the plant's defaults: the paper's bounds for the single
            # link, 0 for any other plant.
            base = default_disturbance(kwargs.get("plant", SingleLink()))
            kwargs["disturbance"] = _take(data["disturbance"], Disturbance, "disturbance", base)
        if "run" in data:
            kwargs["run"] = _take(data["run"], RunConfig, "run")
        if "theory" in data:
            kwargs["theory"] = _take(data["theory"], TheoryConfig, "theory")
        return ExperimentConfig(**kwargs)
    except ConfigError:
        raise
    except IlcError as exc:
        raise ConfigError(f"invalid configuration: {exc}") from None
    except TypeError as exc:
        raise ConfigError(f"invalid configuration: {exc}") from None


def load_config(path: str | Path) -> ExperimentConfig:
    """Reads a TOML experiment file (see the module docstring for its keys)."""
    _validate.path("path", path)
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"config: cannot read {str(p)!r}: {exc.strerror or exc}") from None
    except ValueError as exc:  # a NUL in the path, or bytes that are not UTF-8
        raise ConfigError(f"config: cannot read {str(p)!r}: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config: {str(p)!r} is not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"config: {str(p)!r} is not valid TOML: arrays or tables nested too deeply") from None
    return config_from_dict(data)
