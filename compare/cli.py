"""The ``aoa-compare`` command line (also ``python -m compare``)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from tqdm import tqdm

from models import InputError, load_scenario, shipped_scenarios
from models.limits import MAX_HORIZON, MAX_PLATFORMS, MAX_ROWS, MAX_STEPS, count_problem
from models.estimators import DEFAULT_ESTIMATOR, ESTIMATORS, estimator_class, make_estimator, stonesoup_estimator_names
from models.safety import SAFETY_RULES
from models.tomlfile import TomlError, parse_toml
from planners import make_planner, planner_class, planner_names

from .results import WriteError, check_output, runs_csv_text, write_output
from .simulate import BATCH, RunFailure, lockstep_limit, noise_scale_problem, simulate_batch
from .store import create_folder, refuse_suite_folder
from .suite import horizon_problem, seed_list


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and status 2."""

    def error(self, message):
        raise InputError(f"{message} (see {self.prog} --help)")


def parse_seeds(text: str) -> list[int]:
    """``"0:50"`` (a half-open range), ``"7"`` or ``"1,3,5"`` -> a list of seeds."""
    try:
        return list(seed_list(text))
    except ValueError as exc:
        raise InputError(f"--seeds: {exc}") from None


def check_steps(steps: int | None) -> None:
    """``--steps``: a whole number in [1, MAX_STEPS] (or not given)."""
    if steps is not None and count_problem(steps, MAX_STEPS):
        raise InputError(f"--steps: {count_problem(steps, MAX_STEPS)}")


def parse_options(pairs: list[str]) -> dict:
    """``["horizon=5", "solver=ipopt"]`` -> options; values are read as TOML when they can be."""
    options = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise InputError(f"--option: expected key=value, got {pair!r}")
        try:
            options[key] = parse_toml(f"v = {value}")["v"]
        except TomlError as exc:
            if "nested" in exc.problem:
                raise InputError(f"--option {key}: {exc.problem}") from None
            options[key] = value
    return options


SIMULATE_FILES = ("runs.csv", "trajectory.png", "mse.png")  # what simulate --out writes


def cmd_simulate(args) -> int:
    scenario = load_scenario(args.scenario)
    if args.safety_rule is not None:
        scenario = scenario.replace(safety_rule=args.safety_rule)
    check_steps(args.steps)
    if args.steps is not None and args.steps > scenario.steps:
        try:
            scenario.replace(steps=args.steps)  # its distances are checked for that many steps
        except InputError as exc:
            raise InputError(f"--steps {args.steps}: {exc}") from None
    if noise_scale_problem(args.noise_scale):
        raise InputError(f"--noise-scale: {noise_scale_problem(args.noise_scale)}")
    seeds = parse_seeds(args.seeds)
    steps = args.steps or scenario.steps
    if len(seeds) * (steps + 1) > MAX_ROWS:
        raise InputError(f"--seeds: {len(seeds):,} runs of {steps:,} steps would be "
                         f"{len(seeds) * (steps + 1):,} rows; at most {MAX_ROWS:,}")
    options = parse_options(args.option)
    if "horizon" in options and horizon_problem(options["horizon"]):
        raise InputError(f"--option horizon: {horizon_problem(options['horizon'])}")
    planner = make_planner(args.planner, **options)  # fail on a bad name before running
    planner.reset(scenario)  # and on options the scenario cannot take (before --out exists)
    estimator_options = parse_options(args.estimator_option)
    make_estimator(args.estimator, scenario, **estimator_options)  # a bad name or option: one line, now
    if args.out is not None:
        refuse_suite_folder(args.out)
    out, created = (None, False) if args.out is None else create_folder(args.out)
    for name in SIMULATE_FILES if out is not None else ():  # each a regular file to write, before the runs
        try:
            check_output(out / name)
        except InputError:
            if created:
                out.rmdir()
            raise
    chunk_size = min(BATCH, lockstep_limit(scenario.n_platforms, steps))
    runs = []
    with tqdm(total=len(seeds), desc=f"{scenario.name}/{planner.name}", unit="run",
              disable=not sys.stderr.isatty()) as bar:
        for first in range(0, len(seeds), chunk_size):  # in lockstep, up to BATCH seeds at a time
            chunk = seeds[first:first + chunk_size]
            results = simulate_batch(scenario, [make_planner(args.planner, **options) for _ in chunk], chunk,
                                     steps=args.steps, noise_scale=args.noise_scale, estimator=args.estimator,
                                     estimator_options=estimator_options)
            failed = [r for r in results if isinstance(r, RunFailure)]
            if failed:  # a planner's bug: say which run, write nothing
                bar.close()
                error = failed[0].error
                print(f"aoa-compare: error: {args.planner} raised on seed {failed[0].seed}: "
                      f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}", file=sys.stderr)
                if created:
                    out.rmdir()
                return 1
            runs.extend(results)
            bar.update(len(chunk))
    if out is not None:
        from .report import plots

        write_output(out / "runs.csv", runs_csv_text(runs, options.get("horizon"), args.estimator))
        write_output(out / "trajectory.png", plots.trajectory_png(runs[0], scenario))
        write_output(out / "mse.png", plots.mse_png(runs, scenario.name, planner.name))
    _print_summary(runs, out)
    return 0


def _print_summary(runs, out) -> None:
    import numpy as np

    sq = np.array([r.sq_err for r in runs])
    K = sq.shape[1] - 1
    marks = sorted({k for k in (0, 50, 100, 200, K) if k <= K})
    print(f"{runs[0].scenario_name} / {runs[0].planner_name}: {len(runs)} seeds, {K} steps")
    print("step  empirical MSE (m^2)  median sq. err  filter trace  posterior CRLB  geometry bound")
    for k in marks:
        print(f"{k:4d}  {sq[:, k].mean():19.6g}  {np.median(sq[:, k]):14.6g}"
              f"  {np.mean([r.mse_filter[k] for r in runs]):12.6g}"
              f"  {np.mean([r.crlb[k] for r in runs]):14.6g}  {np.mean([r.bound[k] for r in runs]):14.6g}")
    violations = sum(int(r.violated.sum()) for r in runs)
    times = np.concatenate([r.plan_time_s for r in runs]) * 1e6
    print(f"plan time median {np.median(times):.1f} us; clearance violations after the turn clamp: {violations}")
    if out is not None:
        print(f"wrote {out / 'runs.csv'}, {out / 'trajectory.png'}, {out / 'mse.png'}")


def cmd_scenarios(args) -> int:
    names = shipped_scenarios()
    width = max(len(n) for n in names)
    for name in names:
        s = load_scenario(name)
        print(f"{name:{width}s}  N={s.n_platforms} steps={s.steps:<4d} {s.description}")
    return 0


def _print_options(options_class) -> None:
    """The options of a planner or estimator with their defaults, then what each means."""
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


def cmd_bench(args) -> int:
    from .bench.planners import bench_nlp, bench_planner

    default = "1,3" if args.planner in ("nlp", "convex", "frameworks") else "1,3,10"
    counts = _parse_list(args.platforms or default, "--platforms", int)
    if any(n < 1 or n > MAX_PLATFORMS for n in counts):
        raise InputError(f"--platforms: each count must be in [1, {MAX_PLATFORMS}], got {args.platforms!r}")
    if args.planner == "frameworks":
        from .bench.frameworks import FILES, bench_frameworks

        horizons = _parse_list(args.horizons or "1,5,10,20", "--horizons", int)
        _check_bench_frameworks(args, horizons)
        out, created = create_folder(args.out)
        try:
            for name in FILES:  # regular files to write, checked before the benchmark
                check_output(out / name)
            bench_frameworks(counts=counts, horizons=horizons, steps=args.steps, jit=args.jit, out=out,
                             only=_parse_list(args.only, "--only"), budget_s=args.budget)
        except BaseException:
            if created and not any(out.iterdir()):  # nothing half-written, not even the folder
                out.rmdir()
            raise
        print(f"wrote {out / 'frameworks.md'} and {out / 'frameworks.csv'}")
    elif args.planner == "nlp":
        bench_nlp(counts=counts)
    elif args.planner == "convex":
        from .bench.planners import bench_convex

        bench_convex(counts=counts)
    else:
        bench_planner(args.planner, counts=counts)
    return 0


def _check_bench_frameworks(args, horizons: list) -> None:
    """``bench frameworks``: --steps and --horizons within ``models.limits``, a positive
    finite --budget and an --out that is a folder (or none yet), before any work."""
    import math

    check_steps(args.steps)
    for h in horizons:
        if count_problem(h, MAX_HORIZON):
            raise InputError(f"--horizons: {count_problem(h, MAX_HORIZON)}")
    if not (math.isfinite(args.budget) and args.budget > 0):
        raise InputError(f"--budget: must be a positive number of seconds, got {args.budget!r}")
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise InputError(f"--out {args.out}: not a folder")


def _parse_list(text: str | None, flag: str, convert=str) -> list | None:
    if text is None:
        return None
    try:
        values = [convert(v.strip()) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"{flag}: cannot read {text!r} (a comma-separated list)") from None
    if not values:
        raise InputError(f"{flag}: empty list {text!r}")
    return values


def cmd_run(args) -> int:
    from .run.runner import run_suite
    from .store import FolderBusy, create_folder
    from .suite import load_suite

    if args.jobs < 1:
        raise InputError(f"--jobs: must be at least 1, got {args.jobs}")
    if args.batch < 1:
        raise InputError(f"--batch: must be at least 1, got {args.batch}")
    check_steps(args.steps)
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers: must be at least 1, got {args.workers}")
    if args.out is None and not args.dry_run:
        raise InputError("--out: a results folder is required (or give --dry-run)")
    suite = load_suite(args.suite, planners=_parse_list(args.planners, "--planners"),
                       seeds=args.seeds, steps=args.steps,
                       safety_rule=args.safety_rule)  # every check before DIR is touched
    if args.dry_run:
        from .run.taskcost import dry_run

        print(*dry_run(suite, args.workers or args.jobs, args.batch, args.out), sep="\n")
        return 0
    if args.scheduler is not None:
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise InputError("--scheduler needs Dask: pip install 'aoa-pathopt[dask]'") from None
    out, created = create_folder(args.out)  # race-free: of two runs on a new folder one made it
    try:
        counts = run_suite(suite, out, jobs=args.jobs, scheduler=args.scheduler,
                           retry_failed=args.retry_failed, batch=args.batch)
    except BaseException as exc:
        if isinstance(exc, FolderBusy):  # the folder and its lock are the other run's
            raise
        if created and not any(p.name != ".lock" for p in out.iterdir()):  # nothing half-written
            (out / ".lock").unlink(missing_ok=True)
            out.rmdir()
        if isinstance(exc, KeyboardInterrupt):
            print(f"aoa-compare: interrupted; finished runs are kept in {out}: run the same command "
                  "again to resume", file=sys.stderr)
            return 130
        if isinstance(exc, OSError) and not isinstance(exc, InputError):  # a full disk, a file size limit
            print(f"aoa-compare: error: --out {out}: cannot write ({exc.strerror or exc}); finished runs are "
                  "kept: run the same command again to resume", file=sys.stderr)
            return 1
        raise
    print(f"{suite.name}: {counts.total} runs ({counts.written} new, {counts.skipped} already in {out}, "
          f"{counts.failed_total} failed) in {counts.seconds:.1f} s; wrote {out / 'runs.csv'}, "
          f"{out / 'metrics.csv'}")
    if counts.failed_total:
        print(f"aoa-compare: {counts.failed_total} runs failed: see {out / 'failures.csv'}", file=sys.stderr)
        return 1
    return 0


def _check_last(args, steps) -> None:
    if args.last and steps is not None:
        raise InputError("--last: give --steps or --last, not both")


def cmd_table(args) -> int:
    from .report import family_tables
    from .report.reading import read_results
    from .report.render import FORMATS
    from .report.tables import build_tables, csv_table, estimator_tables, steps_notes

    results = read_results(args.dir)
    steps = _parse_list(args.steps, "--steps", int)
    families = family_tables.families_of(results.suite)
    if args.families and not families:
        raise InputError(f"--families: the suite of {args.dir} has no [[families]]")
    _check_last(args, steps)
    if args.format == "csv":  # one tidy table, every estimator in it
        text = csv_table(results, steps, args.metric, last=args.last)  # checks the metric and the steps
        for scenario, note in steps_notes(results.runs, steps).items():
            print(f"aoa-compare: table: {scenario}: {note}", file=sys.stderr)
    else:
        build = estimator_tables if args.by_estimator else build_tables
        text = FORMATS[args.format](build(results, steps, args.metric, last=args.last), args.metric)
    if not args.families:
        print(text, end="")
    if families and (args.families or args.format != "csv"):
        print(family_tables.family_table_text(results, steps, args.last, args.format), end="")
    return 0


def cmd_plot(args) -> int:
    from .report.plots import suite_figures
    from .report.reading import read_results

    results = read_results(args.dir)
    results.trust_planners = args.trust_planners
    steps = _parse_list(args.steps, "--steps", int)
    _check_last(args, steps)
    written = suite_figures(results, args.dir, steps=steps, pdf=args.pdf, trajectories=not args.no_trajectories,
                            last=args.last)
    print(f"wrote {len(written)} figures to {Path(args.dir) / 'figures'}")
    return 0


def cmd_report(args) -> int:
    from .report.page import write_report

    steps = _parse_list(args.steps, "--steps", int)
    _check_last(args, steps)
    path, results = write_report(args.dir, out=args.out, steps=steps, trajectories=not args.no_trajectories,
                                 trust_planners=args.trust_planners, last=args.last)
    note = "" if results.finished_runs >= results.expected_runs else " (incomplete)"
    print(f"wrote {path}: {results.finished_runs} of {results.expected_runs} runs finished{note}")
    return 0


def cmd_reproduce(args) -> int:
    from .report.reproduce import FIGURES, reproduce

    check_steps(args.steps)
    seeds = parse_seeds(args.seeds)
    if len(seeds) < 2:
        raise InputError(f"--seeds: the Monte Carlo interval needs at least 2 seeds, got {args.seeds!r}")
    rows = 2 * len(seeds) * sum((args.steps or load_scenario(f.scenario).steps) + 1 for f in FIGURES)
    if rows > MAX_ROWS:  # each scenario is run twice (its own safety rule and recover), all kept in memory
        raise InputError(f"--seeds: {len(seeds):,} seeds would be {rows:,} rows of runs; at most {MAX_ROWS:,}")
    out, created = create_folder(args.out)
    try:
        for name in [f"{spec.stem}.png" for spec in FIGURES] + ["summary.md"]:  # before the work
            check_output(out / name)
    except InputError:
        if created:
            out.rmdir()
        raise
    written = reproduce(out, seeds, args.steps, progress=lambda line: print(line, file=sys.stderr))
    print(f"wrote {', '.join(str(p) for p in written)}")
    return 0


STEPS_HELP = ("steps, comma-separated (default: those of 50,100,200 below each scenario's final step, then "
              "that step); a step a scenario does not have is left out for it, and said")
LAST_HELP = "each scenario at its own final step only"
TRUST_HELP = ("import the store's planners that are neither built in nor installed plugins (module:Class) "
              "to draw their trajectories; without it they are skipped: a store must not make this command run code")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="aoa-compare", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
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
                          "then mend what the clamp broke)")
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
    bench.add_argument("--horizons", default=None, help="frameworks: horizons, comma-separated (default 1,5,10,20)")
    bench.add_argument("--steps", type=int, default=30, help="frameworks: replayed requests per configuration (default 30)")
    bench.add_argument("--jit", action="store_true", help="frameworks: IPOPT with JIT too (a C compiler; minutes)")
    bench.add_argument("--only", default=None, help="frameworks: backends whose label contains one of these words")
    bench.add_argument("--budget", type=float, default=10.0,
                       help="frameworks: seconds of planning per backend and configuration before it stops early")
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
                     help="replace every scenario's safety rule (paper or recover)")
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
