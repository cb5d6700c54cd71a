"""The commands that run simulations and benchmarks: ``simulate``, ``run``, ``bench``
and ``reproduce`` (``compare.cli`` parses their arguments and calls them)."""

from __future__ import annotations

import sys
from pathlib import Path

from tqdm import tqdm

from models import InputError, load_scenario
from models.estimators import make_estimator
from models.limits import MAX_HORIZON, MAX_JOBS, MAX_PLATFORMS, MAX_ROWS, count_problem
from planners import make_planner

from .arguments import check_steps, parse_list, parse_options, parse_seeds
from .results import check_name, check_output, runs_csv_text, write_output
from .simulate import BATCH, RunFailure, lockstep_limit, noise_scale_problem, simulate_batch
from .store.folder import create_folder, refuse_suite_folder
from .suite.load import horizon_problem


SIMULATE_FILES = ("runs.csv", "trajectory.png", "mse.png")  # what simulate --out writes


def cmd_simulate(args) -> int:
    scenario = _simulate_scenario(args)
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
    estimator_options = parse_options(args.estimator_option, "--estimator-option")
    make_estimator(args.estimator, scenario, **estimator_options)  # a bad name or option: one line, now
    if args.out is not None:
        check_name(args.out)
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


def _simulate_scenario(args):
    """``simulate``'s scenario with its ``--safety-rule`` and ``--clearance-model``, after
    the checks of ``--steps`` (within the limits, and distances the scenario can take that
    many steps) and ``--noise-scale``."""
    scenario = load_scenario(args.scenario)
    if args.safety_rule is not None:
        scenario = scenario.replace(safety_rule=args.safety_rule)
    if args.clearance_model is not None:
        scenario = scenario.replace(clearance_model=args.clearance_model)
    check_steps(args.steps)
    if args.steps is not None and args.steps > scenario.steps:
        try:
            scenario.replace(steps=args.steps)  # its distances are checked for that many steps
        except InputError as exc:
            raise InputError(f"--steps {args.steps}: {exc}") from None
    if noise_scale_problem(args.noise_scale):
        raise InputError(f"--noise-scale: {noise_scale_problem(args.noise_scale)}")
    return scenario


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
    cpu, wall = (np.concatenate([getattr(r, name) for r in runs]) * 1e6 for name in ("plan_cpu_s", "plan_time_s"))
    print(f"plan time median {np.median(cpu):.1f} us thread CPU ({np.median(wall):.1f} us wall); "
          f"clearance violations the safety layer left: {violations}")
    if out is not None:
        print(f"wrote {out / 'runs.csv'}, {out / 'trajectory.png'}, {out / 'mse.png'}")


def cmd_bench(args) -> int:
    from .bench.planners import bench_nlp, bench_planner

    default = "1,3" if args.planner in ("nlp", "convex") else "1,3,10"
    counts = parse_list(default if args.platforms is None else args.platforms, "--platforms", int)
    if any(n < 1 or n > MAX_PLATFORMS for n in counts):
        raise InputError(f"--platforms: each count must be in [1, {MAX_PLATFORMS}], got {args.platforms!r}")
    if args.planner == "frameworks":
        from .bench.frameworks import FILES, bench_frameworks

        horizons = parse_list("1,5,10,20,40" if args.horizons is None else args.horizons, "--horizons", int)
        _check_bench_frameworks(args, horizons)
        out, created = create_folder(args.out)
        try:
            for name in FILES:  # regular files to write, checked before the benchmark
                check_output(out / name)
            bench_frameworks(counts=counts, horizons=horizons, steps=args.steps, jit=args.jit, fatrop=args.fatrop,
                             out=out, only=parse_list(args.only, "--only"), budget_s=args.budget, replay=args.replay)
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
    from .bench.frameworks import REPLAYS

    if args.replay not in REPLAYS:
        raise InputError(f"--replay: must be one of {', '.join(REPLAYS)}, got {args.replay!r}")
    if not (math.isfinite(args.budget) and args.budget > 0):
        raise InputError(f"--budget: must be a positive number of seconds, got {args.budget!r}")
    check_name(args.out)
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise InputError(f"--out {args.out}: not a folder")


def cmd_run(args) -> int:
    from .run.runner import run_suite
    from .store.folder import FolderBusy, create_folder
    from .suite.load import load_suite

    if count_problem(args.jobs, MAX_JOBS):
        raise InputError(f"--jobs: {count_problem(args.jobs, MAX_JOBS)}")
    if args.batch < 1:
        raise InputError(f"--batch: must be at least 1, got {args.batch}")
    check_steps(args.steps)
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers: must be at least 1, got {args.workers}")
    if args.out is None and not args.dry_run:
        raise InputError("--out: a results folder is required (or give --dry-run)")
    if args.out is not None:
        check_name(args.out)
    suite = load_suite(args.suite, planners=parse_list(args.planners, "--planners"),
                       seeds=args.seeds, steps=args.steps,
                       safety_rule=args.safety_rule,
                       clearance_model=args.clearance_model)  # every check before DIR is touched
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
        removed = created and not any(p.name != ".lock" for p in out.iterdir())  # nothing half-written
        if removed:
            (out / ".lock").unlink(missing_ok=True)
            out.rmdir()
        kept = ("nothing was written (the new folder is removed)" if removed else
                f"finished runs are kept in {out}: run the same command again to resume")
        if isinstance(exc, KeyboardInterrupt):
            print(f"aoa-compare: interrupted; {kept}", file=sys.stderr)
            return 130
        if isinstance(exc, OSError) and not isinstance(exc, InputError):  # a full disk, a file size limit
            print(f"aoa-compare: error: --out {out}: cannot write ({exc.strerror or exc}); {kept}", file=sys.stderr)
            return 1
        raise
    print(f"{suite.name}: {counts.total} runs ({counts.written} new, {counts.skipped} already in {out}, "
          f"{counts.failed_total} failed) in {counts.seconds:.1f} s; wrote {out / 'runs.csv'}, "
          f"{out / 'metrics.csv'}")
    if counts.failed_total:
        print(f"aoa-compare: {counts.failed_total} runs failed: see {out / 'failures.csv'}", file=sys.stderr)
        return 1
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

