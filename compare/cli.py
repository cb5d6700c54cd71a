"""The ``aoa-compare`` command line (also ``python -m compare``): the parser, the
listings and the readers of a results folder; the commands that run simulations
and benchmarks are ``compare.commands``."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from models import InputError, load_scenario, shipped_scenarios
from models.clearance import CLEARANCE_MODELS
from models.estimators import DEFAULT_ESTIMATOR, ESTIMATORS, estimator_class, stonesoup_estimator_names
from models.safety import SAFETY_RULES
from planners import planner_class, planner_names

from .arguments import Parser, check_last, parse_list
from .commands import cmd_bench, cmd_reproduce, cmd_run, cmd_simulate
from .results import WriteError
from .run.blas import single_threaded_blas
from .simulate import BATCH


def cmd_scenarios(args) -> int:
    names = shipped_scenarios()
    width = max(len(n) for n in names)
    for name in names:
        s = load_scenario(name)
        print(f"{name:{width}s}  N={s.n_platforms} steps={s.steps:<4d} {s.description}")
    return 0


def _print_options(options_class) -> None:
    """The options of a planner or estimator with their defaults, then what each means
    and, for a number, the bounds ``make_options`` holds it to (``option_docs``)."""
    from models.options import option_defaults, option_docs

    opts = ", ".join(f"{name}={default}" for name, default in option_defaults(options_class).items())
    print(f"{'':10s} options: {opts or 'none'}")
    for option, doc in option_docs(options_class).items():
        print(f"{'':12s} {option}: {doc}")


def cmd_planners(args) -> int:
    """Each planner: name, provider, one-line description, then its options and defaults.
    A plugin that cannot be loaded is one line saying why; the others are listed."""
    from planners.registry import planner_source

    for name in planner_names():
        source = planner_source(name)
        try:
            cls = planner_class(name)
        except InputError as exc:
            print(f"{name:10s} [{source}] unavailable: {exc}")
            continue
        description = (cls.description or (cls.__doc__ or "").strip()).splitlines()
        print(f"{name:10s} [{source}] {description[0] if description else ''}")
        _print_options(cls.Options)
    return 0


def cmd_estimators(args) -> int:
    """Each estimator (``simulate --estimator``, a suite's ``estimators``): name,
    one-line description, then its options and defaults."""
    for name in [*ESTIMATORS, *stonesoup_estimator_names()]:  # Stone Soup's where the extra is installed
        cls = estimator_class(name)
        print(f"{name:13s} {cls.description}{'  (the default)' if name == DEFAULT_ESTIMATOR else ''}")
        _print_options(cls.Options)
    return 0


def cmd_table(args) -> int:
    from .report import family_tables
    from .report.reading import read_results
    from .report.render import FORMATS
    from .report.steps import choose_steps
    from .report.tables import build_tables, estimator_tables
    from .report.tidy import csv_table

    results = read_results(args.dir)
    asked = parse_list(args.steps, "--steps", int)
    families = family_tables.families_of(results.suite)
    if args.families and not families:
        raise InputError(f"--families: the suite of {args.dir} has no [[families]]")
    check_last(args, asked)
    steps = choose_steps(results.runs, asked, args.last)  # the one choice of steps, handed down
    if args.format == "csv":  # one tidy table, every estimator in it
        text = csv_table(results, steps, args.metric)  # checks the metric
        for scenario, note in steps.notes.items():
            print(f"aoa-compare: table: {scenario}: {note}", file=sys.stderr)
    else:
        build = estimator_tables if args.by_estimator else build_tables
        text = FORMATS[args.format](build(results, steps, args.metric), args.metric)
    if not args.families:
        print(text, end="")
    if families and (args.families or args.format != "csv"):
        print(family_tables.family_table_text(results, steps, args.format), end="")
    return 0


def cmd_plot(args) -> int:
    from .report.figures import suite_figures
    from .report.reading import read_results

    results = read_results(args.dir)
    results.trust_planners = args.trust_planners
    steps = parse_list(args.steps, "--steps", int)
    check_last(args, steps)
    written = suite_figures(results, args.dir, steps=steps, pdf=args.pdf, trajectories=not args.no_trajectories,
                            last=args.last)
    print(f"wrote {len(written)} figures to {Path(args.dir) / 'figures'}")
    return 0


def cmd_report(args) -> int:
    from .report.page import write_report

    steps = parse_list(args.steps, "--steps", int)
    check_last(args, steps)
    path, results = write_report(args.dir, out=args.out, steps=steps, trajectories=not args.no_trajectories,
                                 trust_planners=args.trust_planners, last=args.last)
    note = "" if results.finished_runs >= results.expected_runs else " (incomplete)"
    print(f"wrote {path}: {results.finished_runs} of {results.expected_runs} runs finished{note}")
    return 0


STEPS_HELP = ("steps, comma-separated (default: those of 50,100,200 below each scenario's final step, then "
              "that step); a step a scenario does not have is left out for it, and said")
LAST_HELP = "each scenario at its own final step only"
TRUST_HELP = ("import the store's planners that are neither built in nor installed plugins (module:Class) "
              "to draw their trajectories; without it they are skipped: a store must not make this command run code")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="aoa-compare", description="The ``aoa-compare`` command line (also ``python -m compare``).")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    sim = sub.add_parser("simulate", help="closed-loop runs of one planner on one scenario")
    sim.add_argument("scenario", help="a scenario file or the name of a shipped one")
    sim.add_argument("--planner", default="greedy", help="a registered name or module:Class")
    sim.add_argument("--option", "-o", action="append", default=[], metavar="KEY=VALUE",
                     help="a planner option (repeatable)")
    sim.add_argument("--seeds", default="0:1", help="0:50 (half-open range), 7, or 1,3,5")
    sim.add_argument("--steps", type=int, default=None, help="steps to run (default: the scenario's)")
    sim.add_argument("--noise-scale", type=float, default=1.0, help="bearing noise multiplier (0: noise-free)")
    sim.add_argument("--safety-rule", choices=SAFETY_RULES, default=None,
                     help="replace the scenario's safety rule (paper: rotate, then clamp; recover: "
                          "then mend what the clamp broke; viable: keep a backup turn clear)")
    sim.add_argument("--clearance-model", choices=CLEARANCE_MODELS, default=None,
                     help="replace the scenario's clearance model (estimate: d_min about the estimate; "
                          "chance: grown by the estimate's uncertainty, at the scenario's clearance_confidence)")
    sim.add_argument("--estimator", default=DEFAULT_ESTIMATOR, metavar="{" + ",".join(sorted(ESTIMATORS)) + ",stonesoup-*}",
                     help=f"the filter (default {DEFAULT_ESTIMATOR}, the paper's)")
    sim.add_argument("--estimator-option", action="append", default=[], metavar="KEY=VALUE",
                     help="an estimator option (repeatable), e.g. components=16 for rp-ekf")
    sim.add_argument("--out", default=None, help="folder for runs.csv and the figures")
    sim.set_defaults(func=cmd_simulate)
    sub.add_parser("scenarios", help="list the shipped scenarios").set_defaults(func=cmd_scenarios)
    sub.add_parser("planners", help="list the registered planners").set_defaults(func=cmd_planners)
    sub.add_parser("estimators", help="list the estimators").set_defaults(func=cmd_estimators)
    bench = sub.add_parser("bench", help="time one planning step")
    bench.add_argument("planner", help="a registered planner name, or 'frameworks' (every horizon backend side by side)")
    bench.add_argument("--platforms", default=None, help="platform counts, comma-separated (default 1,3,10; nlp and convex 1,3)")
    bench.add_argument("--horizons", default=None, help="frameworks: horizons, comma-separated (default 1,5,10,20,40)")
    bench.add_argument("--steps", type=int, default=30, help="frameworks: replayed requests per configuration (default 30)")
    bench.add_argument("--jit", action="store_true", help="frameworks: IPOPT with JIT too (a C compiler; minutes)")
    bench.add_argument("--fatrop", action="store_true",
                       help="frameworks: FATROP too (it can hang on single-platform requests, an upstream bug)")
    bench.add_argument("--only", default=None, help="frameworks: backends whose label contains one of these words")
    bench.add_argument("--budget", type=float, default=2.0,
                       help="frameworks: seconds of warm planning per backend and configuration, after its cold "
                            "first step, before it stops early")
    bench.add_argument("--replay", default="greedy",
                       help="frameworks: whose closed loop's requests to replay: greedy (default; one run shared by "
                            "every backend and horizon) or nlp (the default nlp planner's own, at each horizon)")
    bench.add_argument("--out", default="bench-frameworks", help="frameworks: folder of frameworks.md and .csv")
    bench.set_defaults(func=cmd_bench)
    run = sub.add_parser("run", help="run a comparison suite into a resumable results folder")
    run.add_argument("suite", help="a suite file or the name of a shipped one (quick, paper, horizon)")
    run.add_argument("--out", default=None, help="results folder (rerun the same command to resume)")
    run.add_argument("--dry-run", action="store_true",
                     help="print the runs, tasks, estimated CPU and projected wall time; run nothing")
    run.add_argument("--workers", type=int, default=None,
                     help="with --dry-run: the workers to project on (default --jobs)")
    run.add_argument("--jobs", type=int, default=1, help="local worker processes (default 1: serial)")
    run.add_argument("--scheduler", default=None, metavar="ADDRESS",
                     help="a Dask scheduler (tcp://host:port), or 'local' for a LocalCluster of --jobs workers")
    run.add_argument("--planners", default=None, help="run only these planners of the suite (comma-separated)")
    run.add_argument("--seeds", default=None, help="replace the suite's seeds (0:50, or 1,3,5 in the file)")
    run.add_argument("--steps", type=int, default=None, help="replace the suite's steps")
    run.add_argument("--safety-rule", choices=SAFETY_RULES, default=None,
                     help="replace every scenario's safety rule (paper, recover or viable)")
    run.add_argument("--clearance-model", choices=CLEARANCE_MODELS, default=None,
                     help="replace every scenario's clearance model (estimate or chance)")
    run.add_argument("--batch", type=int, default=BATCH,
                     help=f"runs of a cell simulated together in lockstep (default {BATCH}; the results do not depend on it)")
    run.add_argument("--retry-failed", action="store_true", help="run again the runs recorded as failed")
    run.set_defaults(func=cmd_run)
    rep = sub.add_parser("reproduce", help="the paper's Figs 1-4 and a summary of their numbers")
    rep.add_argument("--out", required=True, help="folder for fig1..fig4.png and summary.md")
    rep.add_argument("--seeds", default="0:50", help="Monte Carlo seeds (default 0:50; the first is drawn)")
    rep.add_argument("--steps", type=int, default=None, help="steps to run (default: each scenario's, 200)")
    rep.set_defaults(func=cmd_reproduce)
    table = sub.add_parser("table", help="MSE-versus-horizon tables of a results folder")
    table.add_argument("dir", help="a folder written by aoa-compare run")
    table.add_argument("--steps", default=None, help=STEPS_HELP)
    table.add_argument("--metric", default="mse", choices=["mse", "rmse", "median", "diff", "filter", "nees",
                                                           "divergence"], help="the number in each cell")
    table.add_argument("--format", default="md", choices=["md", "csv", "latex", "html"],
                       help="md, latex or html: a section of tables per scenario; csv: one tidy table")
    table.add_argument("--last", action="store_true", help=LAST_HELP)
    table.add_argument("--by-estimator", action="store_true",
                       help="a column per estimator, a row per planner (the suite's estimators side by side)")
    table.add_argument("--families", action="store_true",
                       help="only the tables over each family's geometries (md, latex and html show them anyway)")
    table.set_defaults(func=cmd_table)
    plot = sub.add_parser("plot", help="figures of a results folder (into DIR/figures)")
    plot.add_argument("dir", help="a folder written by aoa-compare run")
    plot.add_argument("--steps", default=None, help=STEPS_HELP)
    plot.add_argument("--last", action="store_true", help=LAST_HELP)
    plot.add_argument("--pdf", action="store_true", help="write PDF as well as PNG")
    plot.add_argument("--no-trajectories", action="store_true",
                      help="skip the trajectory figures (they re-run the suite's first seed of each planner)")
    plot.add_argument("--trust-planners", action="store_true", help=TRUST_HELP)
    plot.set_defaults(func=cmd_plot)
    report = sub.add_parser("report", help="one self-contained HTML page of a results folder (DIR/report.html)")
    report.add_argument("dir", help="a folder written by aoa-compare run (finished or not)")
    report.add_argument("--steps", default=None, help=STEPS_HELP)
    report.add_argument("--last", action="store_true", help=LAST_HELP)
    report.add_argument("--out", default=None, help="where to write the page (default DIR/report.html)")
    report.add_argument("--no-trajectories", action="store_true",
                        help="skip the trajectory figures (they re-run the first seed of each planner)")
    report.add_argument("--trust-planners", action="store_true", help=TRUST_HELP)
    report.set_defaults(func=cmd_report)
    return parser


def main(argv: list[str] | None = None) -> int:
    # the working folder is not put on the path: planners.registry searches it for a
    # module:Class alone, so a pandas.py there (or in a store) is never imported
    try:
        args = build_parser().parse_args(argv)
        single_threaded_blas()
        return args.func(args)
    except InputError as exc:
        print(f"aoa-compare: error: {exc}", file=sys.stderr)
        return 2
    except WriteError as exc:  # a full disk, a file size limit: nothing half-written, one line
        print(f"aoa-compare: error: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # the reader of stdout went away (`| head`): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit flush cannot fail
        return 141


if __name__ == "__main__":
    sys.exit(main())
