"""The closed loop of DESIGN.md: truth, bearings, EKF, planner, safety layer, motion."""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass

import numpy as np

from models import CostModel
from models.estimators import DEFAULT_ESTIMATOR, make_estimator
from models.limits import MAX_HEADING_RAD, MAX_NOISE_SCALE, MAX_STEPS, count_problem
from models.bearings import bearing_variance, bearings
from models.bounds import geometry_bound, posterior_crlb
from models.motion import propagate, sample_process_noise, truth_transitions
from models.ops import NUMPY
from models.safety import INTERVENTIONS, apply_safety, step_positions
from models.scenario import DRAWN, draw_prior_mean
from models.streams import BEARINGS, PRIOR_MEAN, TRUTH, stream_seed
from planners import FAILED, STATUSES, plan_request

from .record import Run


def _noise_streams(seed: int):
    """Separate streams for the truth, the bearings and the filter's initial mean
    (``models.streams``): every planner sees the same target truth, the same standard
    normals and the same initial mean for a seed.  The estimator's own stream (a particle
    filter's) is another child, so a drawn initial mean and the particles never share
    seed material."""
    return tuple(np.random.default_rng(stream_seed(seed, child)) for child in (TRUTH, BEARINGS, PRIOR_MEAN))


def _draws(scenario, seeds, K: int):
    """Every random number of the runs, drawn up front per seed: the truth's process
    noise (S, K, 4), the bearings' standard normals (S, K+1, N) and the filter's
    initial means (S, 4), or None under ``prior_mean = "fixed"`` (the filter starts at
    ``ekf_state0``).  A stream drawn in one block gives the same numbers as drawn
    step by step."""
    drawn = scenario.prior_mean == DRAWN
    process, normals, means = [], [], []
    for seed in seeds:
        truth_rng, meas_rng, prior_rng = _noise_streams(seed)
        process.append(sample_process_noise(truth_rng, scenario.dt_s, scenario.target_accel_var, steps=K))
        normals.append(meas_rng.standard_normal((K + 1, scenario.n_platforms)))
        if drawn:
            means.append(draw_prior_mean(scenario, prior_rng))
    return np.stack(process), np.stack(normals), (np.stack(means) if drawn else None)


def _measure(scenario, target_xy, positions, normals, noise_scale):
    """Eq. 5: bearings (S, N) with the range-dependent noise of eq. 7 at the true range."""
    r_var = bearing_variance(NUMPY, target_xy[:, :1], target_xy[:, 1:], positions[..., 0], positions[..., 1],
                             scenario.bearing_sigma_rad, scenario.noise_exponent)
    return bearings(target_xy, positions) + noise_scale * (normals * np.sqrt(r_var))


BATCH = 50  # runs of a cell simulated together in lockstep, at most (the results do not depend on it)
LOCKSTEP_BYTES = 256 * 2**20  # the arrays of one lockstep batch, at most (see lockstep_limit)


def lockstep_limit(n_platforms: int, steps: int) -> int:
    """How many runs of ``steps`` steps with ``n_platforms`` platforms one ``simulate_batch``
    may hold within ``LOCKSTEP_BYTES`` of state arrays (at least one)."""
    per_run = (steps + 1) * (3 * n_platforms + 28) * 8 + steps * n_platforms * 4
    return max(1, LOCKSTEP_BYTES // per_run)


def noise_scale_problem(value) -> str | None:
    """Why ``value`` cannot scale the bearing noise (a number in [0, ``MAX_NOISE_SCALE``]),
    or None: the one check of ``simulate --noise-scale``, a suite's ``noise_scale`` and
    ``simulate_batch``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return f"must be a number, got {value!r}"
    if not (0 <= value <= MAX_NOISE_SCALE):  # NaN fails this too
        return f"must be a number in [0, {MAX_NOISE_SCALE:g}], got {value!r}"
    return None


@dataclass
class RunFailure:
    """A run of a batch whose planner raised: the error and its traceback."""

    seed: int
    error: BaseException
    traceback: str


def simulate(scenario, planner, seed: int = 0, steps: int | None = None,
             noise_scale: float = 1.0, estimator: str = DEFAULT_ESTIMATOR,
             estimator_options: dict | None = None) -> Run:
    """Run ``planner`` in closed loop on ``scenario`` for ``steps`` (default
    ``scenario.steps``) steps; a seed fixes the run exactly.

    ``noise_scale`` multiplies the bearing noise (0 gives noise-free bearings);
    the truth's process noise is that of the scenario.  ``estimator`` names the
    filter (``models.estimators``; the paper's EKF by default).  What the planner
    raises is raised here.
    """
    (result,) = simulate_batch(scenario, [planner], [seed], steps, noise_scale, estimator, estimator_options)
    if isinstance(result, RunFailure):
        raise result.error
    return result


class _Lockstep:
    """The state of S runs of one scenario advanced together, one array per quantity
    with the runs on the first axis (the loop's arithmetic is done once for all)."""

    def __init__(self, scenario, seeds, K: int):
        n, S = scenario.n_platforms, len(seeds)
        self.seeds = seeds
        self.out = {name: np.zeros((S,) + shape) for name, shape in [
            ("positions", (K + 1, n, 2)), ("headings", (K + 1, n)), ("truth", (K + 1, 4)),
            ("estimate", (K + 1, 4)), ("covariance", (K + 1, 4, 4)), ("prior_mean", (K + 1, 4)),
        ]}
        self.flags = {name: np.zeros((S, K, n), dtype=bool)
                      for name in (*INTERVENTIONS, "violated")}
        # per run, a list per step: what the plan said (status, objective, diagnostics) and how
        # long it took (wall time, and CPU time of the thread that planned); and the steps whose
        # plan was unusable
        self.plan_time_s, self.plans = [[] for _ in range(S)], [[] for _ in range(S)]
        self.plan_cpu_s = [[] for _ in range(S)]
        self.failed_steps = [set() for _ in range(S)]

    def record(self, k, x, positions, headings, prior, posterior):
        out = self.out
        out["truth"][:, k], out["positions"][:, k], out["headings"][:, k] = x, positions, headings
        out["prior_mean"][:, k] = prior.x
        out["estimate"][:, k], out["covariance"][:, k] = posterior.x, posterior.P

    def record_safety(self, k, safety):
        for name, flag in self.flags.items():
            flag[:, k] = getattr(safety, name)

    def runs(self, scenario, planners, seeds, failures) -> list:
        out = self.out
        crlb = posterior_crlb(scenario, out["truth"], out["positions"])
        bound = geometry_bound(scenario, out["truth"])
        results = []
        for i, (planner, seed) in enumerate(zip(planners, seeds)):
            if i in failures:
                results.append(failures[i])
                continue
            plans, failed = self.plans[i], self.failed_steps[i]
            results.append(Run(
                scenario.name, getattr(planner, "name", type(planner).__name__), seed,
                statuses=[FAILED if j in failed else status for j, (status, _, _) in enumerate(plans)],
                diagnostics=[diagnostics for _, _, diagnostics in plans],
                plan_time_s=np.array(self.plan_time_s[i], dtype=float),
                plan_cpu_s=np.array(self.plan_cpu_s[i], dtype=float),
                objective=np.array([objective for _, objective, _ in plans], dtype=float),
                **{name: a[i] for name, a in out.items()}, **{name: f[i] for name, f in self.flags.items()},
                scenario=scenario, crlb=crlb[i], bound=bound[i]))
        return results


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)  # its rows go to the planners without a copy
    return a


class PlanError(TypeError):
    """A planner returned a plan the loop cannot record (its status or objective)."""


def _checked_plan(plan) -> tuple:
    """What ``plan`` says besides its headings, checked: ``(status, objective, diagnostics)``
    with a status of the vocabulary and the objective a float (NaN for none).  Raises
    ``PlanError`` otherwise, inside the planner's own guard, so only its run fails."""
    status, objective = plan.status, plan.objective
    if not isinstance(status, str) or status not in STATUSES:
        raise PlanError(f"Plan.status {status!r:.60} is not one of {', '.join(STATUSES)}")
    try:
        value = np.asarray(objective)
        ok = value.shape == () and value.dtype.kind in "fiu"
        objective = float(value) if ok else None
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise PlanError(f"Plan.objective {plan.objective!r:.60} is not a real number (NaN for none)")
    return status, objective, plan.diagnostics


def _plan_all(k, planners, beliefs, positions, headings, scenario, costs, state, failures):
    """Ask each live run's planner for its headings at step k; (S, N) wanted headings.

    Arrays handed to the planners are read-only views of the batch, and each
    run has a cost model of its own (with read-only arrays), so no planner can
    change another run.  A plan whose headings are unusable (wrong shape, not
    numbers, not finite or beyond ``MAX_HEADING_RAD``) keeps the previous headings,
    with status FAILED.  A
    planner that raises (``SystemExit`` included), returns something that is
    not a plan, or a plan whose status or objective is not one (``_checked_plan``),
    fails its run (recorded in ``failures``); the run's platforms then hold
    their headings and its results are dropped.
    """
    shape = headings.shape[1:]
    # wall time, and the CPU time of this thread alone: a threaded worker's other planners,
    # and other processes on a busy machine, do not count in it
    clock, cpu_clock = time.perf_counter, time.thread_time
    wanted = np.array(headings)
    unusable = []
    prior, posterior, predicted = beliefs
    views = zip(planners, prior.x, prior.P, posterior.x, posterior.P, predicted.x, predicted.P, positions, headings,
                costs)
    for i, (planner, x0, P0, x1, P1, x2, P2, p, h, cost) in enumerate(views):
        if i in failures:
            continue
        # read-only views of the batch, taken as they are (copies would cost more than a greedy step)
        request = plan_request(k, (x0, P0), (x1, P1), (x2, P2), p, h, scenario, cost)
        try:
            start, cpu = clock(), cpu_clock()
            plan = planner.plan(request)
            state.plan_cpu_s[i].append(cpu_clock() - cpu)
            state.plan_time_s[i].append(clock() - start)
            said = _checked_plan(plan)  # as they are now
            answer = plan.headings_rad
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - the run fails (also if no Plan came back)
            failures[i] = RunFailure(state.seeds[i], exc, traceback.format_exc())
            continue
        state.plans[i].append(said)
        if not _take(wanted, i, answer, shape):  # copied now: the planner may reuse its array
            unusable.append(i)
    unusable.extend(np.flatnonzero(~(np.abs(wanted) <= MAX_HEADING_RAD).all(axis=-1)))  # NaN fails too
    for i in set(unusable):
        if i not in failures:
            wanted[i] = headings[i]
            state.failed_steps[i].add(k)
    return wanted


def _shape(value):
    try:
        return np.shape(value)
    except ValueError:  # a ragged sequence
        return None


def _take(wanted, i, headings, shape) -> bool:
    """``wanted[i] = headings`` if they are N real numbers (not text, booleans or complex
    numbers, which NumPy would convert); whether they were."""
    if getattr(headings, "shape", None) != shape and _shape(headings) != shape:
        return False
    try:
        if np.asarray(headings).dtype.kind not in "fiu":
            return False
        wanted[i] = headings
    except (TypeError, ValueError, OverflowError):
        return False
    return True


def simulate_batch(scenario, planners, seeds, steps: int | None = None,
                   noise_scale: float = 1.0, estimator: str = DEFAULT_ESTIMATOR,
                   estimator_options: dict | None = None) -> list:
    """Runs of ``planners[i]`` with ``seeds[i]`` on ``scenario``, advanced in lockstep:
    the filter, the safety layer, the truth and the bounds are computed once per
    step for all of them, the planners are asked one by one.

    Each run is exactly ``simulate(scenario, planners[i], seeds[i])``, to the bit,
    whatever else is in the batch.  Returns a ``Run`` per seed, or a
    ``RunFailure`` where the planner raised (the other runs go on).
    """
    planners, seeds = list(planners), [int(s) for s in seeds]
    if len(planners) != len(seeds):
        raise ValueError("simulate_batch: one planner per seed")
    if not seeds:
        return []
    K = scenario.steps if steps is None else int(steps)
    if count_problem(K, MAX_STEPS) or noise_scale_problem(noise_scale):
        raise ValueError(f"simulate_batch: steps {count_problem(K, MAX_STEPS) or 'ok'}; "
                         f"noise_scale {noise_scale_problem(noise_scale) or 'ok'}")
    if K > scenario.steps:
        scenario.replace(steps=K)  # its distances are checked for that many steps (ScenarioError)
    S = len(seeds)
    filt = make_estimator(estimator, scenario, **(estimator_options or {}))
    costs = [CostModel(scenario) for _ in planners]  # each run its own: a planner may keep state on it
    F_true = truth_transitions(scenario, K)
    process, normals, prior_means = _draws(scenario, seeds, K)
    state = _Lockstep(scenario, seeds, K)
    failures = {}
    for i, (planner, seed) in enumerate(zip(planners, seeds)):
        try:
            planner.reset(scenario, seed=seed)
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - its run fails, the batch goes on
            failures[i] = RunFailure(seed, exc, traceback.format_exc())

    x = np.repeat(np.asarray(scenario.target_state0, dtype=float)[None], S, axis=0)
    positions = _frozen(np.repeat(np.asarray(scenario.platform_positions0, dtype=float)[None], S, axis=0))
    headings = _frozen(np.repeat(np.asarray(scenario.platform_headings0, dtype=float)[None], S, axis=0))
    belief_state = filt.start(seeds) if prior_means is None else filt.start(seeds, prior_means)
    for k in range(K + 1):
        z = _measure(scenario, x[:, [0, 2]], positions, normals[:, k], noise_scale)
        prior = filt.belief(belief_state)
        belief_state = filt.update(belief_state, z, positions)
        posterior = filt.belief(belief_state)
        state.record(k, x, positions, headings, prior, posterior)
        if k == K:
            break
        belief_state = filt.predict(belief_state)
        predicted = filt.belief(belief_state)
        wanted = _plan_all(k, planners, (prior, posterior, predicted), positions, headings, scenario, costs, state,
                           failures)
        safety = apply_safety(positions, headings, wanted, predicted.position, scenario, predicted)
        state.record_safety(k, safety)
        positions = _frozen(step_positions(positions, safety.headings, scenario.speed_mps, scenario.dt_s))
        headings = _frozen(safety.headings)
        x = propagate(F_true[k], x) + process[:, k]
    return state.runs(scenario, planners, seeds, failures)


def measured_bearings(run, noise_scale: float = 1.0) -> np.ndarray:
    """The bearings (K+1, N) a run's filter was given, drawn again from its seed: the
    run keeps its truth and positions but not its measurements.  ``noise_scale`` must
    be the run's."""
    scenario = run.scenario
    _, normals, _ = _draws(scenario, [run.seed], run.steps)
    return _measure(scenario, run.truth[:, [0, 2]], run.positions, normals[0], noise_scale)
