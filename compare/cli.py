"""The ``aoa-compare`` command line (also ``python -m compare``)."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from tqdm import tqdm

from models import InputError, load_scenario, shipped_scenarios
from models.limits import MAX_PLATFORMS, MAX_ROWS, MAX_STEPS, count_problem
from models.estimators import DEFAULT_ESTIMATOR, ESTIMATORS, make_estimator
from models.safety import SAFETY_RULES
from models.tomlfile import TomlError, parse_toml
from planners import make_planner, planner_class, planner_names

from .executors import BATCH
from .results import runs_csv_text, write_atomic
from .simulate import RunFailure, lockstep_limit, noise_scale_problem, simulate_batch
from .store import ensure_folder, refuse_suite_folder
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
    created = args.out is not None and not Path(args.out).exists()
    out = None if args.out is None else ensure_folder(args.out)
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
        from . import plots

        write_atomic(out / "runs.csv", runs_csv_text(runs, options.get("horizon"), args.estimator))
        write_atomic(out / "trajectory.png", plots.trajectory_png(runs[0], scenario))
        write_atomic(out / "mse.png", plots.mse_png(runs, scenario.name, planner.name))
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


def cmd_planners(args) -> int:
    """Each planner: name, provider, one-line description, then its options and defaults.
    A plugin that cannot be loaded is one line saying why; the others are listed."""
    import dataclasses

    from planners.base import option_docs
    from planners.registry import planner_source

    def default(f):
        if f.default is not dataclasses.MISSING:
            return repr(f.default)
        if f.default_factory is not dataclasses.MISSING:
            return repr(f.default_factory())
        return "(required)"

    for name in planner_names():
        source = planner_source(name)
        try:
            cls = planner_class(name)
        except InputError as exc:
            print(f"{name:10s} [{source}] unavailable: {exc}")
            continue
        description = (cls.description or (cls.__doc__ or "").strip()).splitlines()
        print(f"{name:10s} [{source}] {description[0] if description else ''}")
        opts = ", ".join(f"{f.name}={default(f)}" for f in dataclasses.fields(cls.Options))
        print(f"{'':10s} options: {opts or 'none'}")
        for option, doc in option_docs(cls.Options).items():
            print(f"{'':12s} {option}: {doc}")
    return 0


def cmd_bench(args) -> int:
    from .bench import bench_nlp, bench_planner

    default = "1,3" if args.planner in ("nlp", "convex", "frameworks") else "1,3,10"
    counts = _parse_list(args.platforms or default, "--platforms", int)
    if any(n < 1 or n > MAX_PLATFORMS for n in counts):
        raise InputError(f"--platforms: each count must be in [1, {MAX_PLATFORMS}], got {args.platforms!r}")
    if args.planner == "frameworks":
        from .frameworks import bench_frameworks

        bench_frameworks(counts=counts, horizons=_parse_list(args.horizons or "1,5,10,20", "--horizons", int),
                         steps=args.steps, jit=args.jit, out=args.out,
                         only=_parse_list(args.only, "--only"), budget_s=args.budget)
        print(f"wrote {Path(args.out) / 'frameworks.md'} and {Path(args.out) / 'frameworks.csv'}")
    elif args.planner == "nlp":
        bench_nlp(counts=counts)
    elif args.planner == "convex":
        from .bench import bench_convex

        bench_convex(counts=counts)
    else:
        bench_planner(args.planner, counts=counts)
    return 0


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
    from .runner import run_suite
    from .store import ensure_folder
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
        return _dry_run(suite, args)
    if args.scheduler is not None:
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise InputError("--scheduler needs Dask: pip install 'aoa-pathopt[dask]'") from None
    created = not Path(args.out).exists()
    out = ensure_folder(args.out)
    try:
        report = run_suite(suite, out, jobs=args.jobs, scheduler=args.scheduler,
                           retry_failed=args.retry_failed, batch=args.batch)
    except BaseException as exc:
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
    print(f"{suite.name}: {report.total} runs ({report.written} new, {report.skipped} already in {out}, "
          f"{report.failed_total} failed) in {report.seconds:.1f} s; wrote {out / 'runs.csv'}, "
          f"{out / 'metrics.csv'}")
    if report.failed_total:
        print(f"aoa-compare: {report.failed_total} runs failed: see {out / 'failures.csv'}", file=sys.stderr)
        return 1
    return 0


def _dry_run(suite, args) -> int:
    """What ``run`` would do, from the cost model (``compare.costs``), without running:
    runs, tasks, estimated CPU time and the projected wall time on the workers."""
    from . import costs, executors

    workers = args.workers or args.jobs
    specs = suite.runs()
    recorded = {}
    if args.out is not None and (Path(args.out) / "suite.json").is_file():  # a store: time from its runs
        from .store import Store, read_manifest, run_text_problem

        read_manifest(args.out)  # one line if it is damaged or of another format
        store = Store(args.out)
        done = [s for s in specs if store.run_path(s.key).is_file()
                and run_text_problem(store.run_path(s.key).read_bytes(), s) is None]  # damaged ones left out
        recorded = costs.recorded_from_store(store, done, specs)
    scenarios = {e.label: e.scenario for e in suite.scenarios}
    start = time.perf_counter()
    model = costs.TaskCosts(suite, specs, min(args.batch, len(suite.seeds)), recorded)
    probe_s = time.perf_counter() - start
    cut = model.task if workers > 1 else None  # as run cuts them
    batches = executors.batches(specs, args.batch, workers, scenarios, cut, suite.baseline)
    tasks = [model.task(b) for b in batches]
    total = sum(tasks)
    cells = model.cells
    measured = sum(c.measured for c in cells.values())
    source = f"{measured} timed from the runs in {args.out}, " if measured else ""
    print(f"{suite.name}: {len(specs)} runs in {len(tasks)} tasks; estimated CPU {total:.1f} s "
          f"({len(cells)} cells: {source}{len(cells) - measured} probed, in {probe_s:.1f} s)")
    startup = costs.probe_startup() + (probe_s if workers > 1 else 0.0)  # run probes too, to cut the tasks
    print(f"projected wall on {workers} workers: {startup + costs.project(tasks, workers):.1f} s "
          f"({startup:.1f} s start-up and probes; longest task {max(tasks):.1f} s; "
          f"CPU / workers {total / workers:.1f} s)")
    return 0


def cmd_table(args) -> int:
    from . import family_tables
    from .reading import read_results
    from .tables import FORMATS, build_tables, choose_steps, csv_table, estimator_tables

    results = read_results(args.dir)
    steps = _parse_list(args.steps, "--steps", int)
    families = family_tables.families_of(results.suite)
    if args.families and not families:
        raise InputError(f"--families: the suite of {args.dir} has no [[families]]")
    if args.families and args.format not in ("md", "csv"):
        raise InputError("--families: family tables come as --format md or csv")
    if args.last and steps is not None:
        raise InputError("--last: give --steps or --last, not both")
    if args.format in ("latex", "html") and all(e.family is not None for e in results.suite.scenarios):
        raise InputError(f"--format {args.format}: every scenario of {args.dir} is a family's geometry, and family "
                         "tables come as --format md or --families --format csv")
    if args.format == "csv":  # one tidy table, every estimator in it
        text = csv_table(results, steps, args.metric, last=args.last)  # checks the metric and the steps
    else:
        build = estimator_tables if args.by_estimator else build_tables
        text = FORMATS[args.format](build(results, steps, args.metric, last=args.last), args.metric)
    if not args.families:
        print(text, end="")
    if families and (args.families or args.format == "md"):
        runs = results.runs
        members = runs["scenario"].isin([label for labels in families.values() for label in labels])
        fm = family_tables.family_metrics(results, [int(runs["step"][members].max())] if args.last
                                          else choose_steps(runs, steps))
        print(family_tables.format_csv(fm) if args.format == "csv"
              else family_tables.format_markdown(fm, results.suite), end="")
    return 0


def cmd_plot(args) -> int:
    from .plots import suite_figures
    from .reading import read_results

    results = read_results(args.dir)
    steps = _parse_list(args.steps, "--steps", int)
    written = suite_figures(results, args.dir, steps=steps, pdf=args.pdf, trajectories=not args.no_trajectories)
    print(f"wrote {len(written)} figures to {Path(args.dir) / 'figures'}")
    return 0


def cmd_report(args) -> int:
    from .report import write_report

    path, results = write_report(args.dir, out=args.out, steps=_parse_list(args.steps, "--steps", int),
                                 trajectories=not args.no_trajectories)
    note = "" if results.finished_runs >= results.expected_runs else " (incomplete)"
    print(f"wrote {path}: {results.finished_runs} of {results.expected_runs} runs finished{note}")
    return 0


def cmd_reproduce(args) -> int:
    from .reproduce import reproduce

    if args.steps is not None and args.steps < 1:
        raise InputError(f"--steps: must be at least 1, got {args.steps}")
    seeds = parse_seeds(args.seeds)
    if len(seeds) < 2:
        raise InputError(f"--seeds: the Monte Carlo interval needs at least 2 seeds, got {args.seeds!r}")
    out = ensure_folder(args.out)
    written = reproduce(out, seeds, args.steps, progress=lambda line: print(line, file=sys.stderr))
    print(f"wrote {', '.join(str(p) for p in written)}")
    return 0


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
    table.add_argument("--steps", default=None, help="steps to tabulate (default 50,100,200 where they exist)")
    table.add_argument("--metric", default="mse", choices=["mse", "rmse", "median", "diff", "filter", "nees",
                                                           "divergence"], help="the number in each cell")
    table.add_argument("--format", default="md", choices=["md", "csv", "latex", "html"],
                       help="md, latex or html: a section of tables per scenario; csv: one tidy table")
    table.add_argument("--last", action="store_true", help="each scenario at its own final step")
    table.add_argument("--by-estimator", action="store_true",
                       help="a column per estimator, a row per planner (the suite's estimators side by side)")
    table.add_argument("--families", action="store_true",
                       help="only the tables over each family's geometries (md or csv; md shows them anyway)")
    table.set_defaults(func=cmd_table)
    plot = sub.add_parser("plot", help="figures of a results folder (into DIR/figures)")
    plot.add_argument("dir", help="a folder written by aoa-compare run")
    plot.add_argument("--steps", default=None, help="steps of the MSE-versus-horizon figure (default 50,100,200)")
    plot.add_argument("--pdf", action="store_true", help="write PDF as well as PNG")
    plot.add_argument("--no-trajectories", action="store_true",
                      help="skip the trajectory figures (they re-run the suite's first seed of each planner)")
    plot.set_defaults(func=cmd_plot)
    report = sub.add_parser("report", help="one self-contained HTML page of a results folder (DIR/report.html)")
    report.add_argument("dir", help="a folder written by aoa-compare run (finished or not)")
    report.add_argument("--steps", default=None, help="steps of the tables (default 50,100,200 where they exist)")
    report.add_argument("--out", default=None, help="where to write the page (default DIR/report.html)")
    report.add_argument("--no-trajectories", action="store_true",
                        help="skip the trajectory figures (they re-run the first seed of each planner)")
    report.set_defaults(func=cmd_report)
    return parser


def main(argv: list[str] | None = None) -> int:
    if "" not in sys.path and os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())  # module:Class from the working folder, as `python -m` finds it
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except InputError as exc:
        print(f"aoa-compare: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader of stdout went away (`| head`): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit flush cannot fail
        return 141


if __name__ == "__main__":
    sys.exit(main())
