"""The ``ilc`` command.

    ilc reproduce [--trials N] [--no-disturbance] [--seed S] [--json PATH] [--plot PATH | --no-plot] [--quiet]
    ilc run CONFIG.toml [--json PATH] [--plot PATH | --no-plot] [--quiet]

Errors are one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .condition import condition_rho
from .config import ExperimentConfig, load_config
from .errors import IlcError
from .experiment import paper_experiment
from .plants import SingleLink


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit code 2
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
    p.add_argument("--quiet", action="store_true", help="print no per-trial table")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ilc", description="Iterative learning control after Wang (Automatica 1998).")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    rep = sub.add_parser("reproduce", help="run the paper's single-link experiment on built-in defaults")
    rep.add_argument("--trials", type=_positive_int, default=50, help="number of trials (default 50)")
    rep.add_argument("--no-disturbance", action="store_true", help="set all disturbance bounds to 0")
    rep.add_argument("--seed", type=_seed, default=0, help="seed of the disturbance draws (default 0)")
    _outputs(rep, "ilc-reproduce.png")
    run = sub.add_parser("run", help="run an experiment configured in a TOML file")
    run.add_argument("config", help="the TOML configuration file")
    _outputs(run, "ilc-run.png")
    return parser


def _plant_dict(plant: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"model": plant.model}
    for f in fields(plant):
        v = getattr(plant, f.name)
        out[f.name] = np.asarray(v).tolist() if isinstance(v, np.ndarray) else v
    return out


def _experiment(config: ExperimentConfig, args: argparse.Namespace, out=sys.stdout) -> dict[str, Any]:
    run = config.learning_run()
    plant, law = config.plant, config.law
    p, r, m = plant.dims
    if isinstance(plant, SingleLink):
        # x_d = n y_d: the reference's own states, where condition (4) is exact anyway.
        states, where = plant.n * run.reference, "the reference states"
    else:
        states, where = None, "the last trial's states"
    result = run.run()
    if states is None:
        if result.x is None:
            states = run.x0[:, None] + np.zeros((p, run.horizon + 1))
            where = "the initial state"
        else:
            states = result.x[-1]
    cond = condition_rho(plant, law, states)

    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=out))
    print(f"plant: {plant!r}", file=out)
    print(f"law (3): L = {np.array2string(law.learning_gain, precision=6)} (columns in the order of y)", file=out)
    d = config.disturbance
    print(f"disturbance: b_w = {d.b_w:g}, b_v = {d.b_v:g}, b_x0 = {d.b_x0:g}, seed = {d.seed}", file=out)
    print(f"{cond.describe()}, evaluated along {where}", file=out)
    if isinstance(plant, SingleLink):
        l_rate = law.gain_at(0)[0, 1]
        print(
            f"  single link: rho = |1 - l_rate dt / (n J)| = |1 - {l_rate:g} * {plant.dt:g} / ({plant.n:g} * {plant.inertia:g})|"
            f" = {abs(1 - l_rate * plant.dt / (plant.n * plant.inertia)):.6g}",
            file=out,
        )
    # The single link's table is in degrees, as in the paper's Fig. 2.
    angle = isinstance(plant, SingleLink)
    scale = 180.0 / math.pi if angle else 1.0
    names = ("angle (deg)", "rate (deg/s)") if angle else tuple(plant.output_label(j) for j in range(m))
    header = "  ".join(f"max|e| {name}".rjust(20) for name in names)
    say(f"{'trial':>6}  {header}  {'sup_k ||e(k)||':>16}")
    for i in range(result.trials):
        row = "  ".join(f"{v * scale:20.6e}" for v in result.max_abs_error[i])
        say(f"{i + 1:6d}  {row}  {result.sup_norm_error[i]:16.6e}")
    first, last = result.max_abs_error[0] * scale, result.max_abs_error[-1] * scale
    print(
        f"max |e| per output, trial 1: {np.array2string(first, precision=4)}; trial {result.trials}:"
        f" {np.array2string(last, precision=4)}{' (deg, deg/s)' if angle else ''}",
        file=out,
    )
    if not args.no_plot:
        try:
            fig = result.plot(path=args.plot)
            import matplotlib.pyplot as plt

            plt.close(fig)
            print(f"figure: {args.plot}", file=out)
        except ImportError as exc:
            print(f"ilc: no figure ({exc})", file=sys.stderr)
    dist = config.disturbance
    return {
        "plant": _plant_dict(plant),
        "learning_gain": law.learning_gain.tolist(),
        "x0": run.x0.tolist(),
        "reference": run.reference.tolist(),
        "u0": run.u0.tolist(),
        "disturbance": {"b_w": dist.b_w, "b_v": dist.b_v, "b_x0": dist.b_x0, "seed": dist.seed},
        "rho": cond.rho,
        "condition": asdict(cond) | {"evaluated_along": where},
        "trials": result.trials,
        "horizon": run.horizon,
        "units": "SI: radians, rad/s; x0 in the plant's state units (motor side for single_link)",
        "max_abs_error": result.max_abs_error.tolist(),
        "sup_norm_error": result.sup_norm_error.tolist(),
    }


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "reproduce":
            config = paper_experiment(trials=args.trials, disturbance=not args.no_disturbance, seed=args.seed)
        else:
            config = load_config(args.config)
        report = _experiment(config, args)
        if args.json:
            Path(args.json).write_text(json.dumps(report, indent=1), encoding="utf-8")
            if not args.quiet:
                print(f"json: {args.json}")
    except IlcError as exc:
        print(f"ilc: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"ilc: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
