"""What every receding-horizon planner stands on: the shared options, the rollout of the
shared cost model's kinematics over the horizon, the parameter vector, the plan's
anchoring, shifting and turn clamping, the constraint margins, the fallback and the
one problem cache.  ``planners.nlp`` and ``planners.convex`` both import this module,
never each other."""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass

import numpy as np

from models import InputError
from models.bearings import wrap_angle
from models.scenario import keep_out_threats
from models.options import option

from .base import FALLBACK, Plan, Planner, PlanRequest
from .greedy import GreedyPlanner

# The problem's turn and clearance limits sit this far (relative) inside the shared
# safety layer's, so that a solution to the solver's tolerance never needs its help.
CONSTRAINT_MARGIN = 1e-6
# A real-time iteration meets the clearance only to first order (one linearisation per step):
# its clearance radius sits this much further out, so the second-order error stays outside d_min.
RTI_CLEARANCE_MARGIN = 1e-3
SLACK_USED = 1e-6  # a clearance slack above this (relative to d_min^2) counts as used
FIRST_GUESS = "greedy heading held"  # HorizonPlanner.first_guess, by its name in the diagnostics
SHIFTED_PLAN = "shifted previous plan"  # the warm start of every later step


@dataclass(frozen=True)
class HorizonOptions:
    """The options every receding-horizon planner has; a planner's own ``Options``
    extend these and call ``check`` with their own conditions."""

    horizon: int = option(5, "headings planned ahead, H")
    hard_threats: bool | None = option(None, "keep-out circles of radius sqrt(kappa) (true) or eq. 26 (false) "
                                       "instead of the scenario's threat_model (left out)")
    slack_weight: float = option(100.0, "exact (L1) penalty on the clearance slack, in scaled objective units")

    def keep_out(self, scenario) -> bool:
        """Whether this planner keeps the scenario's threats out as constraints (the
        scenario's ``threat_model``, unless ``hard_threats`` overrides it)."""
        return keep_out_threats(scenario, self.hard_threats)

    def check(self, planner: str, own: list) -> None:
        """``InputError`` naming ``planner`` for the first failed ``(ok, message)``."""
        shared = [
            (isinstance(self.horizon, int) and not isinstance(self.horizon, bool) and self.horizon >= 1,
             f"horizon must be an integer >= 1, got {self.horizon!r}"),
            (self.hard_threats is None or isinstance(self.hard_threats, bool),
             f"hard_threats must be true or false (or left out for the scenario's threat_model), "
             f"got {self.hard_threats!r}"),
            (self.slack_weight > 0, f"slack_weight must be positive, got {self.slack_weight!r}"),
        ]
        for ok, message in shared + own:
            if not ok:
                raise InputError(f"planner {planner}: {message}")


# ------------------------------------------------------------------ the symbolic problem


def symbolic_parameters(ca, n_platforms: int):
    """The parameters of every horizon problem, as CasADi symbols: platform positions
    p_k (2N), last headings (N), x_{k|k} (4), P_{k|k} (4x4), objective scale, threat
    scale; returns them and their stacked vector (the layout of ``parameter_vector``)."""
    p0 = ca.SX.sym("p0", 2 * n_platforms)
    psi_prev = ca.SX.sym("psi_prev", n_platforms)
    x_post = ca.SX.sym("x_post", 4)
    P_post = ca.SX.sym("P_post", 4, 4)
    scale = ca.SX.sym("scale")
    threat_scale = ca.SX.sym("threat_scale")
    params = ca.vertcat(p0, psi_prev, x_post, ca.vec(P_post), scale, threat_scale)
    return (p0, psi_prev, x_post, P_post, scale, threat_scale), params


def rollout(p0, psi, step_m: float, horizon: int, n_platforms: int) -> list:
    """The positions ``(px, py)`` of steps k+1..k+H from headings ``psi`` (H*N, row j =
    step k+j): ``p_{j+1} = p_j + v T [cos psi_j, sin psi_j]`` (eq. 13, speed exact)."""
    import casadi as ca

    px, py = p0[0::2], p0[1::2]
    steps = []
    for j in range(horizon):
        heading = psi[j * n_platforms:(j + 1) * n_platforms]
        px, py = px + step_m * ca.cos(heading), py + step_m * ca.sin(heading)
        steps.append((px, py))
    return steps


def parameter_vector(request: PlanRequest, horizon: int, objective: str = "mse", stage: str = "sum") -> np.ndarray:
    """The numeric values of ``symbolic_parameters``; the scales make the objective about 1
    whatever the MSE (the tracking term is divided by the stages times the MSE now)."""
    mse_scale = request.cost.predicted_mse(request.predicted)
    stages = horizon if stage == "sum" else 1
    scale = stages * (mse_scale if objective == "mse" else 1.0)
    return np.concatenate([request.positions_m.ravel(), request.headings_rad, request.posterior.x,
                           request.posterior.P.ravel(order="F"), [scale, mse_scale]])


def clearance_centres(request: PlanRequest, horizon: int) -> np.ndarray:
    """The predicted target positions ``F^j x_{k|k}``, j = 1..H (H, 2): the clearance centres."""
    x, out = request.predicted.x, [request.predicted.position]
    for _ in range(horizon - 1):
        x = request.cost.F @ x
        out.append(x[[0, 2]])
    return np.array(out)


# ------------------------------------------------------------------ plans of headings


def anchor(psi: np.ndarray, last: np.ndarray) -> np.ndarray:
    """Unwrap a heading plan (H, N) so it starts within pi of ``last`` and moves
    by wrapped increments (the turn bounds are linear in these values)."""
    steps = wrap_angle(np.diff(np.vstack([last, psi]), axis=0))
    return last + np.cumsum(steps, axis=0)


def shift_plan(psi: np.ndarray) -> np.ndarray:
    """A plan (H, N) one step on: rows 1..H-1, then the last row again."""
    return np.vstack([psi[1:], psi[-1:]])


def shift_blocks(values: np.ndarray, horizon: int, n_platforms: int) -> np.ndarray:
    """Each (H x N)-block of a vector (multipliers of headings, slacks, constraints)
    shifted by one step, its last step repeated."""
    n = n_platforms
    return np.concatenate([np.concatenate([b[n:], b[-n:]]) for b in values.reshape(-1, horizon * n)])


def turn_limited(heading: np.ndarray, last: np.ndarray, limit_rad: float) -> np.ndarray:
    """One step of headings (N,) turned from ``last`` by at most ``limit_rad``."""
    return last + np.clip(wrap_angle(heading - last), -limit_rad, limit_rad)


def clamp_plan(psi: np.ndarray, last: np.ndarray, limit_rad: float) -> np.ndarray:
    """A plan (H, N) unwrapped from ``last``, each turn clipped to ``limit_rad``."""
    psi = anchor(np.asarray(psi, dtype=float), last)
    out, previous = np.empty_like(psi), last
    for j, heading in enumerate(psi):
        previous = out[j] = previous + np.clip(heading - previous, -limit_rad, limit_rad)
    return out


# ------------------------------------------------------------------ the problem cache


def scenario_fingerprint(value) -> tuple | str | bytes | float | int | None:
    """A hashable image of a scenario, field by field (recursively through dataclasses,
    tuples and arrays): every field is in it, so a field added to ``Scenario`` can never
    make a problem built for one scenario serve another."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return (type(value).__name__,) + tuple(
            (f.name, scenario_fingerprint(getattr(value, f.name))) for f in dataclasses.fields(value))
    if isinstance(value, np.ndarray):
        return ("array", value.dtype.str, value.shape, np.ascontiguousarray(value).tobytes())
    if isinstance(value, (tuple, list)):
        return tuple(scenario_fingerprint(v) for v in value)
    if isinstance(value, dict):
        return tuple(sorted((k, scenario_fingerprint(v)) for k, v in value.items()))
    hash(value)  # anything else must be hashable as it is
    return value


class ProblemCache:
    """Built problems by (scenario, options), one set per thread.

    A built problem carries mutable state (solver workspaces, CasADi buffers evaluated
    in place, CVXPY parameter values), so no two threads ever share one: each thread
    builds its own, and keeps the last one it built (one at a time is enough for a
    sweep).  Instances on one thread share it, one ``plan`` call at a time; an instance
    plans on the thread that reset it (as every executor of ``compare`` does).
    """

    def __init__(self, build):
        self._build, self._local = build, threading.local()

    def get(self, scenario, options):
        """The calling thread's problem for ``(scenario, options)``, built on first use."""
        key = (scenario_fingerprint(scenario), options)
        cache = self._local.__dict__.setdefault("problems", {})
        if key not in cache:
            cache.clear()
            cache[key] = self._build(scenario, options)
        return cache[key]


# ------------------------------------------------------------------ the planner base


class HorizonPlanner(Planner):
    """Base of the receding-horizon planners: ``reset`` fetches the built problem from
    the class's ``cache`` (a ``ProblemCache``) and starts a fresh greedy planner (the
    first step's guess and the fallback); subclasses implement ``plan``."""

    Options = HorizonOptions
    cache: ProblemCache

    def reset(self, scenario, seed: int = 0) -> None:
        self._problem = self.cache.get(scenario, self.options)
        self._previous = None  # what the last successful plan leaves for the next step
        self._greedy = GreedyPlanner()
        self._greedy.reset(scenario, seed)

    def _greedy_heading(self, request: PlanRequest) -> np.ndarray:
        return self._greedy.plan(request).headings_rad

    def first_guess(self, request: PlanRequest) -> tuple[np.ndarray, str]:
        """The plan (H, N) every horizon planner starts from when it has no previous plan,
        and its name for the diagnostics: the greedy heading, turn-clamped, held over the
        horizon, anchored at the last headings.  (A greedy rollout, the greedy step
        repeated along its own predicted path, can start a loop that warm starts then
        keep; holding the first heading does not; docs/planners.md.)"""
        limit_rad = request.scenario.max_turn_rad * (1.0 - CONSTRAINT_MARGIN)  # the problems' turn bound
        heading = turn_limited(self._greedy_heading(request), request.headings_rad, limit_rad)
        psi = np.tile(heading, (self.options.horizon, 1))
        return anchor(psi, request.headings_rad), FIRST_GUESS

    def _fallback_plan(self, heading: np.ndarray, source: str, start: float, iterations: int = 0,
                       **diagnostics) -> Plan:
        """The ``fallback`` answer: ``heading`` flown, no objective, ``source`` said."""
        return Plan(heading, FALLBACK, float("nan"), None, iterations, time.perf_counter() - start,
                    {"fallback": source, **diagnostics})


# ------------------------------------------------------------------ the stage-structured problem


@dataclass(frozen=True)
class ParameterLayout:
    """Which entries of ``parameter_vector`` are what (``symbolic_parameters``'s order)."""

    n_platforms: int

    def _cut(self, i: int) -> slice:
        n = self.n_platforms
        ends = np.cumsum([0, 2 * n, n, 4, 16, 1, 1])
        return slice(int(ends[i]), int(ends[i + 1]))

    @property
    def positions(self) -> slice:  # p_k, [x_1, y_1, x_2, ...], m
        return self._cut(0)

    @property
    def headings(self) -> slice:  # the last headings, rad
        return self._cut(1)

    @property
    def target_mean(self) -> slice:  # x_{k|k}
        return self._cut(2)

    @property
    def target_covariance(self) -> slice:  # P_{k|k}, column-major
        return self._cut(3)

    @property
    def scale(self) -> slice:  # the tracking term's divisor
        return self._cut(4)

    @property
    def threat_scale(self) -> slice:  # the threat term's divisor: the predicted MSE, m^2
        return self._cut(5)

    @property
    def covariance_unit(self) -> slice:  # the lifted covariance's unit (m^2): the predicted MSE again
        return self._cut(5)

    @property
    def size(self) -> int:
        return self._cut(5).stop


# the unique entries of a symmetric 4x4 covariance, in this order (row <= column)
COVARIANCE_ENTRIES = tuple((i, j) for i in range(4) for j in range(i, 4))


@dataclass(frozen=True)
class StageLayout:
    """The variables of the multiple-shooting problem, stage by stage:
    ``[s_0, u_0, s_1, u_1, ..., s_{H-1}, u_{H-1}, s_H]``.

    The state ``s_j`` (after the first j planned headings): platform positions p_{k+j}
    (2N, ``[x_1, y_1, ...]``), the last headings (N), and the ten unique entries
    (``COVARIANCE_ENTRIES``) of the predicted covariance ``P_{k+j+1|k+j}`` (``s_0``
    holds ``P_{k+1|k}``), in units of ``ParameterLayout.covariance_unit`` (the predicted
    MSE, so that they are about 1 whatever the spread).  The control ``u_j``: the headings of step k+j+1 (N), the
    clearance slacks of the positions they reach (N), then the keep-out slacks of those
    positions (N per hard threat, threat-major).  Slices are into the whole vector.
    """

    horizon: int
    n_platforms: int
    n_threat_slacks: int = 0  # hard threats; 0 when threats are soft

    @property
    def n_state(self) -> int:
        return 3 * self.n_platforms + len(COVARIANCE_ENTRIES)

    @property
    def n_control(self) -> int:
        return self.n_platforms * (2 + self.n_threat_slacks)

    @property
    def size(self) -> int:
        return self.horizon * (self.n_state + self.n_control) + self.n_state

    def state(self, j: int) -> slice:
        start = j * (self.n_state + self.n_control)
        return slice(start, start + self.n_state)

    def control(self, j: int) -> slice:
        start = self.state(j).stop
        return slice(start, start + self.n_control)

    def _in_state(self, j: int, offset: int, length: int) -> slice:
        start = self.state(j).start + offset
        return slice(start, start + length)

    def positions(self, j: int) -> slice:
        return self._in_state(j, 0, 2 * self.n_platforms)

    def last_headings(self, j: int) -> slice:
        return self._in_state(j, 2 * self.n_platforms, self.n_platforms)

    def covariance(self, j: int) -> slice:
        return self._in_state(j, 3 * self.n_platforms, len(COVARIANCE_ENTRIES))

    def headings(self, j: int) -> slice:
        start = self.control(j).start
        return slice(start, start + self.n_platforms)

    def clearance_slacks(self, j: int) -> slice:
        start = self.headings(j).stop
        return slice(start, start + self.n_platforms)

    def threat_slacks(self, j: int) -> slice:
        start = self.clearance_slacks(j).stop
        return slice(start, start + self.n_platforms * self.n_threat_slacks)

    def index(self, part: str) -> np.ndarray:
        """The indices of one named part (``"headings"``, ``"clearance_slacks"``,
        ``"threat_slacks"``) over the horizon, step by step; states' parts over j = 0..H."""
        in_state = part in ("positions", "last_headings", "covariance")
        stages = range(self.horizon + 1) if in_state else range(self.horizon)
        return np.concatenate([np.arange(self.size)[getattr(self, part)(j)] for j in stages])

    def stage_sizes(self) -> tuple[list, list]:
        """``(nx, nu)`` per stage j = 0..H, as FATROP's and HPIPM's structure options want."""
        return [self.n_state] * (self.horizon + 1), [self.n_control] * self.horizon + [0]


def interleave(px, py):
    """``[x_1, y_1, x_2, y_2, ...]`` from the coordinate vectors (the layout of positions)."""
    import casadi as ca

    return ca.vertcat(*[v for pair in zip(ca.vertsplit(px, 1), ca.vertsplit(py, 1)) for v in pair])


def vech(P):
    """The ``COVARIANCE_ENTRIES`` of a symmetric 4x4 CasADi matrix, stacked."""
    import casadi as ca

    return ca.vertcat(*[P[i, j] for i, j in COVARIANCE_ENTRIES])


def unvech(v):
    """The symmetric 4x4 CasADi matrix whose ``COVARIANCE_ENTRIES`` are ``v``."""
    import casadi as ca

    rows = [[None] * 4 for _ in range(4)]
    for n, (i, j) in enumerate(COVARIANCE_ENTRIES):
        rows[i][j] = rows[j][i] = v[n]
    return ca.vertcat(*[ca.horzcat(*row) for row in rows])


@dataclass
class StageProblem:
    """The multiple-shooting problem in CasADi symbols (``stage_problem``): variables
    ``x`` (``layout``), parameters ``p`` (``ParameterLayout``), objective ``f``, and the
    constraints ``g`` ordered stage by stage (``[gap_0, path_0, gap_1, path_1, ...]``,
    gap_j: ``s_{j+1} - step(s_j, u_j) = 0``; path_0 starts with ``s_0`` = its value from
    the parameters) with their bounds; ``ng`` the path rows per stage j = 0..H.
    ``rows`` names the rows: for each of ``"gap"``, ``"initial"``, ``"turn"``,
    ``"clearance"``, ``"keep_out"``, their indices into ``g``, step by step (the last
    three as single shooting orders its constraints)."""

    layout: StageLayout
    x: object
    p: object
    f: object
    g: object
    lbg: np.ndarray
    ubg: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    ng: list
    rows: dict
    tracking: object  # the tracking term alone, unscaled (m^2, or the log-determinant)


def stage_problem(cost, scenario, horizon: int, objective: str, stage: str, hard_threats: bool,
                  d_min_m: float, threat_margin: float, turn_limit_rad: float, slack_weight: float) -> StageProblem:
    """The receding-horizon problem of ``planners.nlp`` in multiple-shooting form: the same
    objective and constraints as the single-shooting rollout at any plan whose states
    follow its headings, with every term a function of one stage's variables, so the
    Lagrangian's Hessian is block diagonal (stage by stage) and its KKT system banded.
    The covariance step is the shared cost model's ``next_covariance`` (eqs. 8b-8f);
    the predicted target mean ``F^j x_{k|k}`` is computed from the parameters."""
    import casadi as ca

    from models.covariance import position_mse, predict_covariance
    from models.ops import casadi_ops

    ops = casadi_ops()
    N, H = scenario.n_platforms, horizon
    K = len(scenario.threats) if hard_threats else 0
    layout = StageLayout(H, N, K)
    step_m = scenario.speed_mps * scenario.dt_s
    x = ca.SX.sym("w", layout.size)
    (p0, psi_prev, x_post, P_post, scale, threat_scale), params = symbolic_parameters(ca, N)

    unit = threat_scale  # ParameterLayout.covariance_unit

    def at(part, j):
        return x[getattr(layout, part)(j)]

    def covariance(j):  # P of state j, m^2
        return unvech(at("covariance", j)) * unit

    stages, reached, g, lbg, ubg, ng = [], [], [], [], [], []
    rows = {"gap": [], "initial": [], "turn": [], "clearance": [], "keep_out": []}
    inf = np.inf
    target = x_post
    for j in range(H):
        target = ca.mtimes(cost.F, target)  # x_{k+j+1|k}
        pos, psi = at("positions", j), at("headings", j)
        px = pos[0::2] + step_m * ca.cos(psi)  # eq. 13
        py = pos[1::2] + step_m * ca.sin(psi)
        P_next = cost.next_covariance(ops, covariance(j), (target[0], target[2]), px, py)
        gap = ca.vertcat(interleave(px, py), psi, vech(P_next) / unit)
        row = sum(len(v) for v in lbg)
        rows["gap"].append(np.arange(row, row + layout.n_state))
        g.append(x[layout.state(j + 1)] - gap)
        lbg.append(np.zeros(layout.n_state)), ubg.append(np.zeros(layout.n_state))
        path, lo, hi = [], [], []
        if j == 0:  # s_0 from the parameters: p_k, the last headings, P_{k+1|k} (eq. 8b)
            P_1 = predict_covariance(ops, P_post, cost.F, cost.Q)
            path.append(x[layout.state(0)] - ca.vertcat(p0, psi_prev, vech(P_1) / unit))
            lo.append(np.zeros(layout.n_state)), hi.append(np.zeros(layout.n_state))
            rows["initial"].append(np.arange(row + layout.n_state, row + 2 * layout.n_state))
        start = sum(len(v) for v in lbg) + sum(len(v) for v in lo)
        rows["turn"].append(np.arange(start, start + N))
        path.append(psi - at("last_headings", j))
        lo.append(np.full(N, -turn_limit_rad)), hi.append(np.full(N, turn_limit_rad))
        d2 = (px - target[0]) ** 2 + (py - target[2]) ** 2
        rows["clearance"].append(np.arange(start + N, start + 2 * N))
        path.append(d2 / d_min_m**2 - 1.0 + at("clearance_slacks", j))
        lo.append(np.zeros(N)), hi.append(np.full(N, inf))
        slacks = at("threat_slacks", j)
        for t, threat in enumerate(scenario.threats if K else ()):
            c = threat.center_m
            t2 = ((px - c[0]) ** 2 + (py - c[1]) ** 2) / (threat.kappa_m2 * (1.0 + threat_margin) ** 2)
            first = start + 2 * N + t * N
            rows["keep_out"].append(np.arange(first, first + N))
            path.append(t2 - 1.0 + slacks[t * N:(t + 1) * N])
            lo.append(np.zeros(N)), hi.append(np.full(N, inf))
        g += path
        lbg += lo
        ubg += hi
        ng.append(sum(len(v) for v in lo))
        P_state = covariance(j + 1)  # P_{k+j+2|k+j+1}: the stage value of step j+1
        if objective == "mse":
            stages.append(position_mse(ops, P_state))
        else:
            stages.append(ops.log(P_state[0, 0] * P_state[2, 2] - P_state[0, 2] ** 2))
        pos_next = at("positions", j + 1)
        reached.append((pos_next[0::2], pos_next[1::2]))
    ng.append(0)
    tracking = ca.sum1(ca.vertcat(*stages)) if stage == "sum" else stages[-1]
    f = tracking / scale
    if scenario.threats and not hard_threats:  # a sum of one term per state
        f += cost.plan_threat_excess(ops, reached) / threat_scale
    slack = ca.vertcat(*[x[layout.control(j)][N:] for j in range(H)])
    f += slack_weight * ca.sum1(slack)
    lbx = np.full(layout.size, -inf)
    lbx[np.concatenate([layout.index("clearance_slacks"), layout.index("threat_slacks")])] = 0.0
    rows = {k: (np.concatenate(v) if v else np.zeros(0, dtype=int)) for k, v in rows.items()}
    return StageProblem(layout, x, params, f, ca.vertcat(*g), np.concatenate(lbg), np.concatenate(ubg), lbx,
                        np.full(layout.size, inf), ng, rows, tracking)


def lift_function(cost, scenario, horizon: int, hard_threats: bool, d_min_m: float, threat_margin: float):
    """A CasADi Function ``(headings (H*N), p) -> x``: the multiple-shooting variables
    whose states follow ``headings`` from the parameters (the single-shooting rollout),
    with the least clearance and keep-out slacks their constraints need there.  The
    warm start of every solve and the projection of a real-time iteration's step."""
    import casadi as ca

    from models.covariance import predict_covariance
    from models.ops import casadi_ops

    ops = casadi_ops()
    N, H = scenario.n_platforms, horizon
    K = len(scenario.threats) if hard_threats else 0
    step_m = scenario.speed_mps * scenario.dt_s
    psi_all = ca.SX.sym("headings", H * N)
    (p0, psi_prev, x_post, P_post, _, unit), params = symbolic_parameters(ca, N)
    P = predict_covariance(ops, P_post, cost.F, cost.Q)
    pos, last, target, parts = p0, psi_prev, x_post, []
    for j in range(H):
        target = ca.mtimes(cost.F, target)
        psi = psi_all[j * N:(j + 1) * N]
        parts.append(ca.vertcat(pos, last, vech(P) / unit))
        px, py = pos[0::2] + step_m * ca.cos(psi), pos[1::2] + step_m * ca.sin(psi)
        d2 = (px - target[0]) ** 2 + (py - target[2]) ** 2
        slacks = [ca.fmax(0, 1.0 - d2 / d_min_m**2)]
        for threat in (scenario.threats if K else ()):
            c = threat.center_m
            t2 = ((px - c[0]) ** 2 + (py - c[1]) ** 2) / (threat.kappa_m2 * (1.0 + threat_margin) ** 2)
            slacks.append(ca.fmax(0, 1.0 - t2))
        parts.append(ca.vertcat(psi, *slacks))
        P = cost.next_covariance(ops, P, (target[0], target[2]), px, py)
        pos, last = interleave(px, py), psi
    parts.append(ca.vertcat(pos, last, vech(P) / unit))
    return ca.Function("lift", [psi_all, params], [ca.vertcat(*parts)])


def shift_stage_values(values: np.ndarray, index: np.ndarray, per_step: int) -> np.ndarray:
    """``values`` with the entries at ``index`` (step-major, ``per_step`` a step) moved one
    step earlier, the last step's repeated: a warm start's shifted multipliers."""
    out = values.copy()
    block = values[index].reshape(-1, per_step)
    out[index] = np.vstack([block[1:], block[-1:]]).ravel()
    return out


def shift_stage_multipliers(problem: StageProblem, lam_x: np.ndarray, lam_g: np.ndarray):
    """The multipliers of a multiple-shooting solve shifted by one step (states, controls,
    gaps and path rows each by their own stage blocks; the initial rows kept)."""
    layout = problem.layout
    lam_x = shift_stage_values(lam_x, np.concatenate([np.arange(layout.size)[layout.state(j)]
                                                      for j in range(layout.horizon + 1)]), layout.n_state)
    lam_x = shift_stage_values(lam_x, np.concatenate([np.arange(layout.size)[layout.control(j)]
                                                      for j in range(layout.horizon)]), layout.n_control)
    for part in ("gap", "turn", "clearance", "keep_out"):
        index = problem.rows[part]
        if index.size:
            lam_g = shift_stage_values(lam_g, index, index.size // layout.horizon)
    return lam_x, lam_g


def costate_function(problem: StageProblem):
    """A CasADi Function ``(x, p, lam_g) -> lam_g`` with the multipliers of the rows that
    define the states (the initial rows for s_0, gap j-1 for s_j) replaced by the ones the
    other rows' multipliers imply at ``x``: the Lagrangian's stationarity in the states
    (which have no bounds), ``grad_{s_j} f + J_{gap_j}^T lam_{gap_j} + J_{path_j}^T lam_{path_j}
    + lam_{defining row of s_j} = 0``, solved backwards from s_H (the adjoint recursion).
    At a point whose states follow its headings, these are the multipliers of the
    single-shooting problem's KKT point: the warm start of a stage-structured solve."""
    import casadi as ca

    layout, x, g = problem.layout, problem.x, problem.g
    H = layout.horizon
    lam = ca.SX.sym("lam_g", g.shape[0])
    grad = ca.gradient(problem.f, x)
    rows = problem.rows
    gap = rows["gap"].reshape(H, layout.n_state) if H else np.zeros((0, layout.n_state), dtype=int)
    path = [np.concatenate([rows[part].reshape(H, -1)[j] for part in ("turn", "clearance", "keep_out")
                            if rows[part].size]) for j in range(H)]
    out = [lam[i] for i in range(g.shape[0])]
    following = None  # the costate of s_{j+1}: the multipliers of gap j
    for j in range(H, -1, -1):
        s = x[layout.state(j)]
        term = grad[layout.state(j)]
        if j < H:
            term = term + ca.jtimes(g[gap[j].tolist()], s, following, True)
            term = term + ca.jtimes(g[path[j].tolist()], s, lam[path[j].tolist()], True)
        costate = -term
        for i, r in enumerate(gap[j - 1] if j > 0 else rows["initial"]):
            out[r] = costate[i]
        following = costate
    return ca.Function("costates", [x, problem.p, lam], [ca.vertcat(*out)])
