"""The ``ilc`` command.

    ilc --version | ilc (the help and the list of commands)
    ilc reproduce [--trials N] [--no-disturbance] [--seed S] [--batch B] [--json PATH] [--plot PATH | --no-plot] [--quiet]
                  [--every-trial] [--progress] [--log DIR [--resume]] [--plant builtin|expression|python] [--law TYPE]
    ilc run CONFIG.toml [--trials N] [--json PATH] [--plot PATH | --no-plot] [--quiet] [--every-trial] [--progress]
                        [--log DIR [--resume]]
    ilc analyze CONFIG.toml [--json PATH]
    ilc design CONFIG.toml [--max-transient F] [--margin M] [--rate R] [--json PATH] [--plot PATH | --no-plot]
    ilc compare [--trials N] [--batch B] [--seed S] [--benchmark paper|two_mass] [--json PATH] [--plot PATH | --no-plot]

Errors are one line on stderr and exit code 2; Ctrl-C exits with code 130 (a run with
--log keeps every completed trial). A run of more than 20 trials prints a summary table
(trials 1-5, then 10, 20, .., 90, 100, 200, .. and the last; --every-trial prints all),
and on a terminal a progress bar when it is long (at least 10^7 plant-steps, 10^5 for a
plant of Python functions; --progress draws it anyway, on any stderr; needs tqdm).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from dataclasses import fields, replace
from pathlib import Path
from typing import Any, NoReturn, Sequence, TextIO

import numpy as np

from . import __version__, _progress
from .checks import check_law
from .condition import condition_rho
from .config import ExperimentConfig, load_config
from .errors import ConfigError, IlcError
from .experiment import PAPER_LAWS, paper_experiment
from .batch import BatchRun
from . import _validate
from .law import FilteredLaw, GradientLaw, LearningLaw, NormOptimalLaw, relative_degree_of
from .plants import CallablePlant, ExpressionPlant, Plant, Saturated, SingleLink, single_link_as
from .condition import verdict
from .theory import ConditionWarning, RegionCondition, RegionWarning, analyze, measured_alpha_norms


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit code 2
        self.exit(2, f"ilc: error: {message}\n")


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer in 0..2**64-1, got {text!r}") from None
    if not 0 <= v < 2**64:
        raise argparse.ArgumentTypeError(f"expected an integer in 0..2**64-1, got {v}")
    return v


def _outputs(p: argparse.ArgumentParser, plot_default: str) -> None:
    p.add_argument("--json", metavar="PATH", help="write the results as JSON to PATH")
    p.add_argument("--plot", metavar="PATH", default=plot_default, help=f"PNG figure path (default {plot_default})")
    p.add_argument("--no-plot", action="store_true", help="do not draw the figure")
    p.add_argument("--quiet", action="store_true", help="print no per-trial table and no progress bar")
    p.add_argument("--every-trial", action="store_true",
                   help="print every trial in the table (default: all of up to 20 trials; of more, 1-5, 10, 20, .., 100, 200, .. "
                        "and the last)")
    p.add_argument("--progress", action="store_true",
                   help="draw a progress bar on stderr even when it is no terminal or the run is short (needs tqdm)")
    p.add_argument("--log", metavar="DIR", help="record every completed trial in the trial log DIR (see ilc.log)")
    p.add_argument("--resume", action="store_true", help="continue the run logged in --log DIR from its last complete trial "
                                                         "(with more --trials than it holds: extend it)")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ilc", description="Iterative learning control after Wang (Automatica 1998).")
    parser.add_argument("--version", action="version", version=f"ilc {__version__}")
    sub = parser.add_subparsers(dest="command", title="commands", metavar="COMMAND", parser_class=_Parser)
    rep = sub.add_parser("reproduce", help="run the paper's single-link experiment on built-in defaults")
    rep.add_argument("--trials", type=_positive_int, default=50, help="number of trials (default 50)")
    rep.add_argument("--no-disturbance", action="store_true", help="set all disturbance bounds to 0")
    rep.add_argument("--seed", type=_seed, default=0, help="seed of the disturbance draws (default 0)")
    rep.add_argument("--batch", type=_positive_int, default=None, metavar="B",
                     help="run B independent realizations in parallel, each its own disturbance draw")
    rep.add_argument("--plant", choices=("builtin", "expression", "python"), default="builtin",
                     help="define the single link as the built-in plant (default), as expressions compiled in Rust, "
                          "or as Python functions: the same numbers, at different costs")
    rep.add_argument("--law", choices=tuple(PAPER_LAWS), default="p",
                     help="the learning law: p (the paper's law 3, default) or another with the parameters of docs/laws.md")
    _outputs(rep, "ilc-reproduce.png")
    run = sub.add_parser("run", help="run an experiment configured in a TOML file")
    run.add_argument("config", help="the TOML configuration file")
    run.add_argument("--trials", type=_positive_int, default=None,
                     help="number of trials (default: the file's [run] trials); with --resume, extends a logged run")
    _outputs(run, "ilc-run.png")
    ana = sub.add_parser("analyze", help="condition (4), the constants and the bounds of a configured experiment, without running it")
    ana.add_argument("config", help="the TOML configuration file")
    ana.add_argument("--json", metavar="PATH", help="write the analysis as JSON to PATH")
    ana.add_argument("--quiet", action="store_true", help="(no effect; accepted for symmetry)")
    dsg = sub.add_parser("design", help="design law (3)'s gain (or, for a filtered law on an LTI plant, its Q cutoff) "
                                        "for a configured experiment, and check the design by running it")
    dsg.add_argument("config", help="the TOML configuration file")
    dsg.add_argument("--max-transient", type=float, default=None, metavar="F",
                     help="scale the gain down until the predicted learning transient is at most F times the first input error")
    dsg.add_argument("--margin", type=float, default=0.05, help="Q design: the criterion must stay below 1 - margin (default 0.05)")
    dsg.add_argument("--rate", type=float, default=None,
                     help="gradient or norm-optimal law: the target ||e_1|| / ||e_0|| of the first trial "
                          "(gradient default: the step 1/||T||^2; norm-optimal default 0.5)")
    dsg.add_argument("--json", metavar="PATH", help="write the design and its check as JSON to PATH")
    dsg.add_argument("--plot", metavar="PATH", default="ilc-design.png", help="Q design: the frequency plot's path (default ilc-design.png)")
    dsg.add_argument("--no-plot", action="store_true", help="do not draw the figure")
    dsg.add_argument("--quiet", action="store_true", help="(no effect; accepted for symmetry)")
    cmp = sub.add_parser("compare", help="run every learning law on the paper's experiment and on a two-mass PID loop, law beside law")
    cmp.add_argument("--trials", type=_positive_int, default=10, help="trials per law and case (default 10)")
    cmp.add_argument("--batch", type=_positive_int, default=1, metavar="B",
                     help="run the noisy cases as batches of B realizations (the table then holds the largest error over the batch)")
    cmp.add_argument("--seed", type=_seed, default=0, help="seed of the disturbance draws (default 0)")
    cmp.add_argument("--benchmark", choices=("paper", "two_mass"), action="append",
                     help="run only this benchmark (repeatable; default both)")
    cmp.add_argument("--json", metavar="PATH", help="write every error per trial as JSON to PATH")
    cmp.add_argument("--plot", metavar="PATH", default="ilc-compare.png", help="PNG figure path (default ilc-compare.png)")
    cmp.add_argument("--no-plot", action="store_true", help="do not draw the figure")
    cmp.add_argument("--quiet", action="store_true", help="(no effect; accepted for symmetry)")
    return parser


def _comparison(args: argparse.Namespace, out: TextIO = sys.stdout) -> dict[str, Any]:
    """`ilc compare`: the tables, the figure and the JSON report."""
    from .compare import compare, plot, table

    cases = compare(trials=args.trials, batch=args.batch, seed=args.seed, benchmarks=tuple(args.benchmark or ("paper", "two_mass")))
    columns = tuple(sorted({c for c in (1, 2, 3, 5, 10, 20, 50, args.trials) if c <= args.trials}))
    for case in cases:
        for line in table(case, columns):
            print(line, file=out)
        print(file=out)
    if not args.no_plot:
        try:
            import matplotlib.pyplot as plt

            plt.close(plot(cases, path=args.plot))
            print(f"figure: {args.plot}", file=out)
        except ImportError as exc:
            print(f"ilc: no figure ({exc})", file=sys.stderr)
    return {"trials": args.trials, "batch": args.batch, "seed": args.seed,
            "cases": [{"benchmark": c.benchmark, "case": c.name,
                       "error_norm": {k: v.tolist() for k, v in c.error_norm.items()},
                       "max_abs_error": {k: v.tolist() for k, v in c.max_abs_error.items()},
                       "failed": c.failed} for c in cases]}


def _design(config: Any, args: argparse.Namespace) -> dict[str, Any]:
    """`ilc design`: a Q cutoff for a filtered law with a gain on an LTI plant, the step
    or R for a gradient or norm-optimal law, else law (3)'s gain over [theory]'s box of
    states; each printed with its measured check."""
    from . import design
    from .checks import _lti

    out = sys.stdout

    reference, x0 = config.reference_and_x0()
    law, plant = config.law, config.plant
    if isinstance(law, FilteredLaw) and law.learning_gain is not None and _lti(plant) is not None:
        filt = design.q_cutoff(plant, law.learning_gain, reference, x0, lead=law.lead, margin=args.margin,
                               q_order=law.q_order, dt=law.dt)
        measured = filt.check(config.run.trials)
        for line in filt.lines() + measured.lines():
            print(line, file=out)
        if not args.no_plot:
            try:
                import matplotlib.pyplot as plt

                plt.close(filt.plot(path=args.plot))
                print(f"figure: {args.plot}", file=out)
            except ImportError as exc:
                print(f"ilc: no figure ({exc})", file=sys.stderr)
        return {"design": "q_cutoff", "cutoff_hz": filt.cutoff, "criterion": filt.criterion, "margin": filt.margin,
                "error_above_cutoff": filt.error_above_cutoff, "measured_contraction": measured.measured_contraction,
                "error_norm": measured.error_norm.tolist()}
    if isinstance(law, (GradientLaw, NormOptimalLaw)):
        if isinstance(law, GradientLaw):
            chosen = design.gradient_step(plant, reference, x0, rate=args.rate, trials=config.run.trials)
        else:
            chosen = design.norm_optimal_weights(plant, reference, x0, rate=0.5 if args.rate is None else args.rate,
                                                 trials=config.run.trials)
        curves = chosen.check()
        for line in chosen.lines() + curves.lines():
            print(line, file=out)
        return {"design": chosen.law.kind, "beta": getattr(chosen.law, "beta", None), "r_weight": getattr(chosen.law, "r_weight", None),
                "rate": chosen.rate, "floor": chosen.floor, "predicted": curves.predicted.tolist(), "measured": curves.measured.tolist()}
    theory = config.theory
    gain = design.p_gain(plant, reference, x0, lower=theory.region_lower, upper=theory.region_upper,
                         max_transient=args.max_transient)
    check = gain.check()
    for line in gain.lines() + check.lines():
        print(line, file=out)

    def listed(a: Any) -> Any:
        return None if a is None else np.asarray(a).tolist()

    return {"design": "p_gain", "learning_gain": listed(gain.law.learning_gain), "rho": gain.rho, "worst_step": gain.worst_step,
            "exact": gain.exact, "scale": gain.scale, "peak_transient": gain.peak, "measured_rho": check.measured_rho,
            "predicted_input_error": listed(check.predicted_input_error), "measured_input_error": listed(check.measured_input_error),
            "diverged": check.diverged}


def _plant_dict(plant: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"model": plant.model}
    for f in fields(plant):
        v = getattr(plant, f.name)
        out[f.name] = np.asarray(v).tolist() if isinstance(v, np.ndarray) else _plant_dict(v) if isinstance(v, Plant) else v
    return out


def _paper_law(config: ExperimentConfig) -> LearningLaw | None:
    """The experiment's law when the paper's theory is the experiment's: law (3) on a
    plant of relative degree 1 (the theorem's A3); else None."""
    law = config.law
    if not isinstance(law, LearningLaw):
        return None
    if law.relative_degree is not None:
        return law if law.relative_degree == 1 else None
    reference, x0 = config.reference_and_x0()
    _, r, _ = config.plant.dims
    d = relative_degree_of(config.plant, _validate.array("reference.x0", x0), np.zeros((r, reference.shape[1] - 1)))
    return law if d == 1 else None


def _theory(config: ExperimentConfig, out: TextIO) -> tuple[Any, Any]:
    """The theory report of an experiment (the paper's, for law (3) of relative degree
    1), or None with the reason printed; otherwise the law's convergence check."""
    reference, x0 = config.reference_and_x0()
    law = _paper_law(config)
    if law is None:
        try:
            check = check_law(config.plant, config.law, reference, x0)
        except IlcError as exc:
            print(f"law check: not available ({exc})", file=out)
            return None, str(exc)
        print(f"convergence check of the {config.law.kind} law:", file=out)
        for line in check.lines():
            print("  " + line, file=out)
        return check, None
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConditionWarning)
            t = config.theory
            report = analyze(config.plant, law, reference, x0, config.disturbance, region=t.region,
                             alpha=t.alpha, lifted_power=t.lifted_power)
        for w in caught:
            print(f"warning: {w.message}", file=out)
        return report, None
    except IlcError as exc:
        print(f"theory: not available ({exc})", file=out)
        return None, str(exc)


def _print_header(config: ExperimentConfig, out: TextIO) -> None:
    plant, law, d = config.plant, config.law, config.disturbance
    print(f"plant: {plant!r}", file=out)
    if isinstance(law, LearningLaw):
        print(f"law (3): L = {np.array2string(law.learning_gain, precision=6)} (columns in the order of y)", file=out)
    else:
        print(f"law: {_law_text(law)}", file=out)
    print(f"disturbance: b_w = {d.b_w:g}, b_v = {d.b_v:g}, b_x0 = {d.b_x0:g}, seed = {d.seed}", file=out)


def _law_text(law: Any) -> str:
    """The law's type and parameters on one line."""
    params = law.parameters()
    kind = params.pop("type")
    text = ", ".join(f"{k} = {np.array2string(np.asarray(v), precision=6) if isinstance(v, list) else v}"
                     for k, v in params.items() if v is not None and v is not False)
    return f"{kind} ({text})"


def _law_json(law: Any) -> dict[str, Any]:
    """The law's type and parameters, JSON-able."""
    return {k: (v if isinstance(v, (bool, int, float, str, list, type(None))) else repr(v)) for k, v in law.parameters().items()}


def _print_condition(config: ExperimentConfig, cond: Any, where: str, out: TextIO) -> None:
    plant, law = config.plant, config.law
    if not isinstance(law, LearningLaw):
        return
    if isinstance(cond, RegionCondition):
        print(f"condition (4): rho = {cond.rho:.6g} (estimate over a box of states, worst at k = {cond.worst_step}); "
              f"{verdict(cond.rho)}", file=out)
    else:
        print(f"{cond.describe()}, evaluated along {where}", file=out)
    if isinstance(plant, SingleLink) and not law.time_varying:
        l_rate = law.gain_at(0)[0, 1]
        print(
            f"  single link: rho = |1 - l_rate dt / (n J)| = |1 - {l_rate:g} * {plant.dt:g} / ({plant.n:g} * {plant.inertia:g})|"
            f" = {abs(1 - l_rate * plant.dt / (plant.n * plant.inertia)):.6g}",
            file=out,
        )


def _table_trials(trials: int, every: bool) -> list[int]:
    """The trials (from 1) of the per-trial table: every one of up to 20 trials (or with
    ``every``); of more, 1-5, then 10, 20, .., 90, 100, 200, .., 900, 1000, .. (the
    multiples of each decade's power of ten) and the last: 28 rows for 5000 trials."""
    if every or trials <= 20:
        return list(range(1, trials + 1))
    shown = set(range(1, 6)) | {trials}
    power = 10
    while power <= trials:
        shown.update(range(power, min(10 * power, trials + 1), power))
        power *= 10
    return sorted(shown)


def _table_note(rows: list[int], trials: int) -> str | None:
    return None if len(rows) == trials else f"({len(rows)} of {trials} trials shown; --every-trial prints all)"


def _paper_link(plant: Plant) -> bool:
    """Whether ``plant`` is the paper's single link (its outputs the link angle and rate)."""
    return isinstance(plant.plant if isinstance(plant, Saturated) else plant, SingleLink)


def _signal_names(plant: Plant) -> dict[str, list[str]]:
    """Names (with units where known) of the states, inputs and outputs of ``plant``:
    the plant's labels; for an expression plant, its names of the states and inputs, and
    an output that is one state (its row of A a single 1) takes that state's name."""
    p, r, m = plant.dims
    inner = plant.plant if isinstance(plant, Saturated) else plant
    names = {"x": [f"x{i + 1}" for i in range(p)], "u": [plant.input_label(j) for j in range(r)],
             "y": [plant.output_label(j) for j in range(m)]}
    if isinstance(inner, SingleLink):
        names["x"] = ["motor angle (rad)", "motor rate (rad/s)"]
    elif isinstance(inner, ExpressionPlant):
        names["x"], names["u"] = list(inner.states), list(inner.inputs)
        for j, row in enumerate(inner.A):
            nonzero = [i for i, a in enumerate(row) if a.strip() not in ("0", "0.0")]
            if len(nonzero) == 1 and row[nonzero[0]].strip() in ("1", "1.0") and names["y"][j] == f"y{j + 1}":
                names["y"][j] = inner.states[nonzero[0]]
    return names


def _error_columns(described: Plant) -> tuple[list[str], float, str]:
    """The table's output names, the factor from the run's units to the table's, and the
    unit of the error norms: the plant's display units where it has them (the single
    link's degrees, as in the paper's Fig. 2; ``Plant.norm_units``), as the figure and
    the theory print-out."""
    factor, unit = described.norm_units()
    if factor != 1.0:
        return [described.displayed_output(j)[0] for j in range(described.dims[2])], factor, f"({unit})"
    return _signal_names(described)["y"], 1.0, ""


def _units(described: Plant) -> str:
    if _paper_link(described):
        return ("SI: y, e, reference and the errors in link rad, rad/s (the printed table is in degrees); x and x0 in "
                "motor rad, rad/s; u, u0 and next_input in N m of motor torque")
    return "the plant's own units (labels name the signals)"


def _show_progress(run: Any, args: argparse.Namespace) -> bool:
    """A progress bar: with --progress; else on a terminal, for a run of at least 10^7
    plant-steps (10^5 for a plant of Python functions, a hundred times slower), when
    tqdm is installed."""
    if getattr(args, "progress", False):
        return True
    if getattr(args, "quiet", False) or not sys.stderr.isatty():
        return False
    steps = getattr(run, "realizations", 1) * run.trials * (run.reference.shape[1] - 1)
    plants = getattr(run, "plants", (run.plant,))
    python = any(isinstance(p.plant if isinstance(getattr(p, "plant", None), Plant) else p, CallablePlant) for p in plants)
    return steps >= (10**5 if python else 10**7) and _progress.available()  # (importing tqdm takes 0.1 s: only to draw)


def summary(theory: Any) -> list[str]:
    """A plain-language summary of a :class:`~ilc.theory.TheoryReport` (law (3)), before
    any trial: whether the learning converges in the limit (condition (4)), whether it
    is monotone and its predicted transient (the lifted view), the error floor that
    reachability leaves (A1), and the floor the disturbances leave (bound (20)); the
    floors in the plant's display units (``theory.output_units``: the single link's in
    deg, deg/s, as the trial table)."""
    c = theory.constants
    out = []
    # (rho is exact where B does not depend on x, even when other constants are estimates)
    where = ("estimated over the box of states below" if isinstance(theory.condition, RegionCondition)
             else "for every state" if theory.condition.exact else "estimated along x_d")
    if c.rho < 1.0:
        out.append(f"convergence: rho = {c.rho:.4g} < 1 in condition (4) ({where}): converges in the limit "
                   "(to the reference, if it is reachable, up to the disturbance floor)")
    else:
        out.append(f"convergence: rho = {c.rho:.4g} >= 1 in condition (4) ({where}): convergence in the limit is NOT "
                   "guaranteed (the learning may still converge, or diverge)")
    lf = theory.lifted
    if lf is None:
        out.append("transient: not computed ([theory] lifted_power = 0)")
    elif lf.sigma_max < 1.0:
        out.append(f"transient: monotone, ||I - L P|| = {lf.sigma_max:.4g} < 1 (linearised along x_d): the input error "
                   "falls at every trial")
    else:
        grows = (f"predicted peak: the input error can grow to {lf.peak_norm:.4g} times its first value, after "
                 f"{lf.peak_power} trial{'' if lf.peak_power == 1 else 's'}, before it falls" if lf.peak_norm > 1.0 else
                 f"predicted peak: none within {len(lf.power_norms) - 1} trials (||(I - L P)^j|| <= 1)")
        out.append(f"transient: not monotone, ||I - L P|| = {lf.sigma_max:.4g} >= 1 (linearised along x_d); {grows}")
    inv = theory.inversion
    factor, unit = theory.output_units
    unit = " " + unit if unit else ""
    if inv.reachable() and not inv.unstable:
        out.append(f"error floor (reachability, A1): none, the reference is reachable (inversion residual "
                   f"{factor * inv.max_residual:.3g}{unit})")
    elif inv.unstable:
        out.append(f"error floor (reachability, A1): undecided, the inversion is unstable (it magnifies a deviation "
                   f"{inv.amplification:.3g}-fold)")
    elif theory.rest_point is not None:
        out.append(f"error floor (reachability, A1): the reference is NOT reachable; law (3) comes to rest with "
                   f"max_k ||e(k)|| = {factor * theory.rest_point.max_residual:.4g}{unit}, which no number of trials removes")
    else:
        out.append(f"error floor (reachability, A1): the reference is NOT reachable (inversion residual "
                   f"{factor * inv.max_residual:.3g}{unit})")
    b = theory.bounds
    if b is None:
        out.append("disturbance floor: no bound (rho >= 1: the theorem does not apply)")
    elif b.eps == 0:
        out.append("disturbance floor: none (no disturbance)")
    else:
        try:
            scale = b.alpha ** c.n
        except OverflowError:
            scale = math.inf
        loose = (f"; it carries alpha^n = {scale:.3g}, so it is very loose" if c.n * math.log10(b.alpha) > 3 else "")
        out.append(f"disturbance floor (bound (20)): in the limit sup_k ||y_d(k) - y_i(k)|| <= {factor * b.bound_dy_sup:.4g}{unit} "
                   f"(alpha-norm {factor * b.bound_dy_alpha:.4g} at alpha = {b.alpha:.4g}{loose})")
    return out


def _print_summary(theory: Any, out: TextIO) -> None:
    print("summary:", file=out)
    for line in summary(theory):
        print("  " + line, file=out)


def _theory_json(theory: Any, measured: dict[str, np.ndarray] | None) -> dict[str, Any]:
    c = theory.constants
    out: dict[str, Any] = {
        "rho": c.rho,
        "exact": c.exact,
        "constants": {k: getattr(c, k) for k in ("b_L", "b_A", "b_B", "c_f", "c_B", "b_ud", "b_w", "b_v", "b_x0", "n")},
        "reference_residual": theory.inversion.max_residual,
        "u_d": theory.inversion.u.tolist(),
        "x_d": theory.inversion.x.tolist(),
        "region": None if theory.region is None else [a.tolist() for a in theory.region],
    }
    b = theory.bounds
    if b is not None:
        out |= {k: getattr(b, k) for k in ("alpha", "alpha_min", "h1", "h2", "b1", "s", "rho_hat", "eps",
                                           "bound_du_alpha", "bound_dx_alpha", "bound_dy_alpha",
                                           "bound_du_sup", "bound_dx_sup", "bound_dy_sup")}
    if theory.lifted is not None:
        lf = theory.lifted
        out["lifted"] = {"spectral_radius": lf.spectral_radius, "sigma_max": lf.sigma_max,
                         "peak_norm": lf.peak_norm, "peak_power": lf.peak_power}
    if measured is not None:
        out["measured"] = {k: v.tolist() for k, v in measured.items()}
    return out


def _experiment(config: ExperimentConfig, args: argparse.Namespace, out: TextIO = sys.stdout,
                theory_config: ExperimentConfig | None = None) -> dict[str, Any]:
    run = config.learning_run()
    plant, law = config.plant, config.law
    m = plant.dims[2]
    _print_header(config, out)
    theory, _ = _theory(theory_config or config, out)
    described = (theory_config or config).plant
    paper_law = _paper_law(config)
    if theory is not None and paper_law:
        _print_summary(theory, out)
    region = getattr(theory, "region", None) if theory_config is None else None
    if region is not None:
        # The run watches the box its theory was estimated over (the law's condition
        # warning, if any, was issued when the run was first built).
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConditionWarning)
            run = replace(run, region=region)
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as left:
        warnings.simplefilter("always", RegionWarning)
        result, interrupted = _run(run, args)
    seconds = time.perf_counter() - start
    for w in left:
        if issubclass(w.category, RegionWarning):
            print(f"warning: {w.message}", file=out)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    if described is not plant:
        steps = result.trials * run.horizon
        print(f"plant defined as {getattr(args, 'plant', plant.model)}: {steps} plant-steps in {seconds:.3g} s "
              f"({seconds / steps * 1e9:.0f} ns per step)", file=out)
    cond, where = None, ""
    if paper_law and theory is not None:
        cond, where = theory.condition, "the reference states x_d"
    elif paper_law is not None:
        states = result.x[-1] if result.x is not None else np.repeat(run.x0[:, None], run.horizon + 1, axis=1)
        cond, where = condition_rho(plant, paper_law, states), "the last trial's states"
    if cond is not None:
        _print_condition(config, cond, where, out)

    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=out))
    # The single link's table is in degrees, as in the paper's Fig. 2: every column.
    names, scale, norm_unit = _error_columns(described)
    heads = [f"max|e| {name}" for name in names] + [f"sup_k ||e(k)|| {norm_unit}".strip(), f"||e|| (all k) {norm_unit}".strip()]
    widths = [max(16, len(h)) for h in heads]
    say(f"{'trial':>6}  " + "  ".join(h.rjust(w) for h, w in zip(heads, widths)))
    rows = _table_trials(result.trials, args.every_trial)
    for t in rows:
        values = [*result.max_abs_error[t - 1], result.sup_norm_error[t - 1], result.error_norm[t - 1]]
        say(f"{t:6d}  " + "  ".join(f"{v * scale:{w}.6e}" for v, w in zip(values, widths)))
    note = _table_note(rows, result.trials)
    if note:
        say(note)
    first, last = result.max_abs_error[0] * scale, result.max_abs_error[-1] * scale
    print(
        f"max |e| per output, trial 1: {np.array2string(first, precision=4)}; trial {result.trials}:"
        f" {np.array2string(last, precision=4)}{' ' + norm_unit if norm_unit else ''}",
        file=out,
    )
    if isinstance(plant, Saturated):
        active = int(np.count_nonzero(result.saturated))
        print(f"input limits {plant.u_min.tolist()} .. {plant.u_max.tolist()}: active in {active} of {result.trials} trials "
              f"(at most {int(result.saturated.max())} of {run.horizon * plant.dims[1]} "
              f"input samples at a limit; in the last trial {int(result.saturated[-1])})", file=out)
    measured = None
    if theory is not None and paper_law:
        if theory.bounds is not None and result.u is not None:
            measured = measured_alpha_norms(result, theory.inversion, theory.bounds.alpha)
        print("theory (Wang 1998, proof of the theorem), measured values from the last trial:", file=out)
        for line in theory.lines(measured):
            print("  " + line, file=out)
    if not args.no_plot:
        try:
            fig = result.plot(path=args.plot)
            import matplotlib.pyplot as plt

            plt.close(fig)
            print(f"figure: {args.plot}", file=out)
        except ImportError as exc:
            print(f"ilc: no figure ({exc})", file=sys.stderr)
    dist = config.disturbance
    report = {
        "plant": _plant_dict(described) | ({"definition": getattr(args, "plant", "builtin")} if described is not plant else {}),
        "law": _law_json(law),
        **({"learning_gain": law.learning_gain.tolist()} if isinstance(law, LearningLaw) else {}),
        "x0": run.x0.tolist(),
        "reference": run.reference.tolist(),
        "u0": run.u0.tolist(),
        "disturbance": {"b_w": dist.b_w, "b_v": dist.b_v, "b_x0": dist.b_x0, "seed": dist.seed},
        "trials": result.trials,
        "experiments": result.experiments,
        "horizon": run.horizon,
        "units": _units(described),
        "labels": _signal_names(described),
        "max_abs_error": result.max_abs_error.tolist(),
        "sup_norm_error": result.sup_norm_error.tolist(),
        "error_norm": result.error_norm.tolist(),
        "saturated": result.saturated.tolist(),
        # The learned input u_T (r, n), and the last trial's signals (None without the history).
        "next_input": result.next_input.tolist(),
        "last_trial": None if result.u is None else {
            "trial": result.trials, "u": result.u[-1].tolist(), "x": result.x[-1].tolist(), "y": result.y[-1].tolist(),
            "e": result.e[-1].tolist()},
    }
    if region is not None:
        report["left_region"] = None if result.left_region is None else vars(result.left_region)
    if cond is not None:
        report["rho"] = cond.rho
        report["condition"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in vars(cond).items()} | {"evaluated_along": where}
    if theory is not None:
        report["theory" if paper_law else "law_check"] = _theory_json(theory, measured) if paper_law else theory.as_dict()
    return _finished(report, interrupted)


def _batch_experiment(config: ExperimentConfig, args: argparse.Namespace, batch: int, out: TextIO = sys.stdout,
                      theory_config: ExperimentConfig | None = None) -> dict[str, Any]:
    """`ilc reproduce --batch B`: B realizations; the table and the JSON hold, for each
    trial, the largest max_k |e(k)| over the batch."""
    single = config.learning_run()
    plant, law = config.plant, config.law
    run = BatchRun(plant, law, single.reference, single.x0, realizations=batch, trials=single.trials,
                   u0=single.u0, disturbance=config.disturbance, per_realization=False)
    _print_header(config, out)
    # The plant the experiment describes (the single link, however it is defined).
    described = (theory_config or config).plant
    cond = None
    if isinstance(described, SingleLink) and isinstance(law, LearningLaw):
        cond = condition_rho(described, law, described.n * single.reference)
        _print_condition(theory_config or config, cond, "the reference states x_d", out)
    result, interrupted = _run(run, args)
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=out))
    names, scale, norm_unit = _error_columns(described)
    m = result.batch_max_abs_error.shape[1]
    heads = [f"max over batch |e| {name}" for name in names]
    widths = [max(30, len(h)) for h in heads]
    say(f"{'trial':>6}  " + "  ".join(h.rjust(w) for h, w in zip(heads, widths)))
    rows = _table_trials(result.trials, args.every_trial)
    for t in rows:
        say(f"{t:6d}  " + "  ".join(f"{v * scale:{w}.6e}" for v, w in zip(result.batch_max_abs_error[t - 1], widths)))
    note = _table_note(rows, result.trials)
    if note:
        say(note)
    last = result.batch_max_abs_error[-1] * scale
    print(f"{batch} realizations ({'vectorised kernel' if result.vectorized else 'generic kernel'}); largest max |e| per output"
          f" in trial {result.trials}: {np.array2string(last, precision=4)}{' ' + norm_unit if norm_unit else ''}", file=out)
    if not args.no_plot:
        try:
            import matplotlib.pyplot as plt

            fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
            for j in range(m):
                ax.semilogy(np.arange(1, result.trials + 1), np.maximum(result.batch_max_abs_error[:, j], 1e-300),
                            marker=".", label=_signal_names(described)["y"][j])
            ax.set_xlabel("trial")
            ax.set_ylabel("max over the batch of max_k |e_i(k)|")
            ax.set_title(f"{batch} realizations (cf. Fig. 2)")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend()
            fig.savefig(args.plot, dpi=110)
            plt.close(fig)
            print(f"figure: {args.plot}", file=out)
        except ImportError as exc:
            print(f"ilc: no figure ({exc})", file=sys.stderr)
    dist = config.disturbance
    report = {
        "plant": _plant_dict(plant),
        "law": _law_json(law),
        **({"learning_gain": law.learning_gain.tolist()} if isinstance(law, LearningLaw) else {}),
        "x0": single.x0.tolist(),
        "reference": single.reference.tolist(),
        "u0": single.u0.tolist(),
        "disturbance": {"b_w": dist.b_w, "b_v": dist.b_v, "b_x0": dist.b_x0, "seed": dist.seed},
        "rho": None if cond is None else cond.rho,
        "batch": batch,
        "trials": result.trials,
        "horizon": single.horizon,
        "units": _units(described),
        "labels": _signal_names(described),
        "max_abs_error": result.batch_max_abs_error.tolist(),
        "max_abs_error_is": "for each trial, the largest over the batch of max_k |e(k)| per output",
        "next_input": result.next_input.tolist(),  # (B, r, n): each realization's learned input
    }
    return _finished(report, interrupted)


class _Interrupted(Exception):
    """Ctrl-C after some trials: the report of the completed ones."""

    def __init__(self, report: dict[str, Any], cause: KeyboardInterrupt):
        super().__init__("interrupted")
        self.report, self.cause = report, cause


def _run(run: Any, args: argparse.Namespace) -> tuple[Any, KeyboardInterrupt | None]:
    """The run's result; on Ctrl-C, that of the trials completed (if any) and the
    interrupt, so that the report of what was done can still be written."""
    try:
        return run.run(log=args.log, resume=args.resume, progress=_show_progress(run, args)), None
    except KeyboardInterrupt as exc:
        done = getattr(exc, "result", None)
        if done is None or done.trials == 0:
            raise
        return done, exc


def _finished(report: dict[str, Any], interrupted: KeyboardInterrupt | None) -> dict[str, Any]:
    if interrupted is None:
        return report
    report["interrupted"] = True
    raise _Interrupted(report, interrupted)


def _analysis(config: ExperimentConfig, out: TextIO = sys.stdout) -> dict[str, Any]:
    """`ilc analyze`: the theory of a configured experiment, without running it."""
    _print_header(config, out)
    theory, reason = _theory(config, out)
    if theory is None:
        raise ConfigError(f"cannot analyze this experiment: {reason}")
    law = _paper_law(config)
    if law is None:
        return {"plant": _plant_dict(config.plant), "law": _law_json(config.law), "law_check": theory.as_dict()}
    _print_summary(theory, out)
    _print_condition(config, theory.condition, "the reference states x_d", out)
    print("the proof's constants and bounds (Wang 1998):", file=out)
    for line in theory.lines():
        print("  " + line, file=out)
    return {"plant": _plant_dict(config.plant), "law": _law_json(config.law), "learning_gain": law.learning_gain.tolist(),
            "rho": theory.constants.rho, "theory": _theory_json(theory, None)}


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:  # bare `ilc`: what it can do
        parser.print_help()
        return 0
    if getattr(args, "resume", False) and not args.log:
        print("ilc: error: --resume: needs --log DIR, the log of the run to continue", file=sys.stderr)
        return 2
    # Warnings (a condition that fails, a record dropped on resume) as one line each.
    warnings.formatwarning = lambda message, category, *rest, **kw: f"ilc: {category.__name__}: {message}\n"
    try:
        theory_config = None
        if args.command == "compare":
            _write_json(args, _comparison(args))
            return 0
        if args.command == "reproduce":
            config = paper_experiment(trials=args.trials, disturbance=not args.no_disturbance, seed=args.seed)
            config = replace(config, law=PAPER_LAWS[args.law])
            if args.plant != "builtin":
                # The theory is the single link's (closed forms); the run uses the plant
                # defined the chosen way.
                theory_config = config
                values, x0 = config.reference_and_x0()
                # A batch of Python functions needs them vectorised over the batch.
                definition = "vectorized" if args.plant == "python" and args.batch else args.plant
                config = replace(config, plant=single_link_as(config.plant, definition),
                                 reference=replace(config.reference, values=values, x0=x0))
        else:
            config = load_config(args.config)
            if getattr(args, "trials", None) is not None:
                config = replace(config, run=replace(config.run, trials=args.trials))
        if args.command == "analyze":
            report = _analysis(config)
        elif args.command == "design":
            report = _design(config, args)
        elif getattr(args, "batch", None):
            report = _batch_experiment(config, args, args.batch, theory_config=theory_config)
            if theory_config is not None:
                report["plant"] = _plant_dict(theory_config.plant) | {"definition": args.plant}
        else:
            report = _experiment(config, args, theory_config=theory_config)
        _write_json(args, report)
    except IlcError as exc:
        print(f"ilc: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"ilc: error: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, _Interrupted) as exc:
        cause = exc.cause if isinstance(exc, _Interrupted) else exc
        done = getattr(cause, "log_completed", None)
        where = ""
        if done is not None and getattr(args, "log", None):
            where = f"; {done} trials are complete in the log {args.log} (continue with --resume)"
        if isinstance(exc, _Interrupted):
            trials = exc.report["trials"]
            where = where or f"; {trials} trials complete"
            try:
                _write_json(args, exc.report)
                where += f", written to {args.json}" if args.json else ""
            except OSError as err:
                where += f" (not written: {err})"
        print(f"ilc: interrupted{where}", file=sys.stderr)
        return 130
    return 0


def _write_json(args: argparse.Namespace, report: dict[str, Any]) -> None:
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1), encoding="utf-8")
        if not args.quiet:
            print(f"json: {args.json}")


if __name__ == "__main__":
    sys.exit(main())
