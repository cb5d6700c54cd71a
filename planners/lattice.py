"""The ``lattice`` planner: exhaustive search of a joint heading lattice within the turn
limit on the shared cost model (horizons 1 and 2), an optimality reference for small
problems, registered like any other planner."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from models import Belief, InputError
from models.ops import NUMPY
from models.safety import apply_safety, step_positions
from models.scenario import KEEP_OUT, PENALTY, keep_out_threats

from .base import FALLBACK, OK, Plan, Planner, PlanRequest, option


CHUNK = 1 << 16  # joint candidates per call of the cost model (bounds the memory)


def heading_offsets(max_turn_rad: float, grid_rad: float) -> np.ndarray:
    """Heading changes of the lattice: ``[-phi, phi]`` in equal steps of at most
    ``grid_rad``, both turn limits included (the full circle once if phi = pi)."""
    if max_turn_rad >= math.pi * (1.0 - 1e-12):
        m = max(int(math.ceil(2.0 * math.pi / grid_rad - 1e-9)), 1)
        return -math.pi + 2.0 * math.pi * np.arange(m) / m
    m = int(math.ceil(2.0 * max_turn_rad / grid_rad - 1e-9)) + 1
    return np.linspace(-max_turn_rad, max_turn_rad, max(m, 2))


def safe_candidates(positions_m, previous_rad, offsets, center_m, scenario, predicted=None):
    """Each platform's lattice headings ``previous + offsets`` passed through the
    shared safety layer around ``center_m`` (with the ``predicted`` belief, as
    ``apply_safety`` takes it): from positions (..., N, 2) and headings (..., N),
    headings (..., N, M) and next positions (..., N, M, 2).

    A lattice heading that would enter the d_min circle becomes the heading the
    safety layer would fly instead, so the search scores what is really flown.  Each
    offset is laid out as a batch of all N platforms, so the safety layer sees the
    platforms together, as in the closed loop.
    """
    positions_m = np.asarray(positions_m, dtype=float)
    m = len(offsets)
    previous = np.broadcast_to(np.asarray(previous_rad, dtype=float), (m,) + positions_m.shape[:-1])
    wanted = previous + np.reshape(offsets, (m,) + (1,) * (previous.ndim - 1))
    where = np.broadcast_to(positions_m, (m,) + positions_m.shape)
    flown = apply_safety(where, previous, wanted, center_m, scenario, predicted).headings
    nxt = step_positions(where, flown, scenario.speed_mps, scenario.dt_s)
    return np.moveaxis(flown, 0, -1), np.moveaxis(nxt, 0, -2)


def _digits(index, m: int, n: int) -> np.ndarray:
    """The candidate of each platform in joint row ``index`` (base M, platform 0 most significant)."""
    return (np.asarray(index)[..., None] // (m ** np.arange(n - 1, -1, -1))) % m


def _joint_blocks(candidates: np.ndarray):
    """The joint lattice of ``candidates`` (N, M, 2) in blocks of at most ``CHUNK``
    rows: yields ``(first row, positions (B, N, 2))``, rows ordered as ``_digits``.

    The trailing platforms' combinations are laid out once by broadcasting; a
    block only rewrites the leading platforms (the buffer is reused: use each
    block before asking for the next).
    """
    n, m = candidates.shape[:2]
    lead = 0
    while m ** (n - lead) > CHUNK:
        lead += 1
    tail = n - lead
    out = np.empty((m,) * tail + (n, 2))
    for i in range(tail):
        shape = [1] * tail + [2]
        shape[i] = m
        out[..., lead + i, :] = candidates[lead + i].reshape(shape)
    flat = out.reshape(-1, n, 2)
    for block in range(m**lead):
        for i, digit in enumerate(_digits(block, m, lead) if lead else ()):
            flat[:, i, :] = candidates[i, digit]
        yield block * m**tail, flat


def _best(costs: np.ndarray) -> int:
    costs = np.where(np.isnan(costs), np.inf, costs)
    return int(np.argmin(costs))


def one_step_objective(request: PlanRequest, headings_rad) -> float:
    """The lattice's horizon-1 objective at ``headings_rad`` (N,): the headings
    through the safety layer, then ``J_c`` of the bearings taken at the next
    positions ``p_{k+1}``, from the predicted belief ``(x_{k+1|k}, P_{k+1|k})``:
    ``tr_pos P_{k+2|k+1}`` plus the threat penalty at ``p_{k+1}``, m^2.

    The same quantity as the NLP planner's horizon-1 objective (unscaled), so
    any planner's heading can be scored the same way.
    """
    s = request.scenario
    predicted = request.predicted
    flown = apply_safety(request.positions_m, request.headings_rad, np.asarray(headings_rad, dtype=float),
                         predicted.position, s, predicted).headings
    nxt = step_positions(request.positions_m, flown, s.speed_mps, s.dt_s)
    return float(request.cost.greedy_costs(predicted, nxt))


class LatticePlanner(Planner):
    """Exhaustive search over a lattice of headings on the shared cost model.

    Each platform's next heading is one of ``previous + offsets``, the offsets
    spanning ``[-phi, phi]`` in steps of at most ``grid_deg`` (both turn limits
    included); a heading that would enter the d_min circle around ``x_{k+1|k}``
    is replaced by the one the safety layer would fly.  Every joint combination
    (M^N of them) is scored and the best is flown.

    Objective (horizon 1): the planner chooses the next positions ``p_{k+1}``,
    which take the next bearings, so it scores ``J_c`` (eq. 26 with eq. 15) of
    bearings at ``p_{k+1}`` from the predicted belief ``(x_{k+1|k}, P_{k+1|k})`` of the request
    (``request.predicted``), i.e. ``tr_pos P_{k+2|k+1}`` plus the
    threat penalty at ``p_{k+1}`` (``one_step_objective``).  This is the
    NLP planner's horizon-1 objective.  (The greedy planner instead evaluates J
    at ``pi_k`` from the prior, the paper's eq. 15.)  The MSE part is not
    separable across platforms, so the joint lattice is scored in batches of
    ``CHUNK`` through ``request.cost.greedy_costs``.

    Horizon 2: two-step sequences.  The first step uses the ``grid_deg``
    lattice, the second a coarser one (``grid2_deg``, relative to each first
    heading, clearance kept around ``x_{k+2|k}``); for every joint first step
    the whole joint second-step lattice is scored from the covariance that the
    first step's bearings leave (``P_{k+2|k+1}``, H at ``x_{k+1|k}``; the second
    step's H at ``x_{k+2|k}``), as the NLP planner rolls it.  ``stage="sum"``
    adds the two steps' ``tr_pos``, ``"terminal"`` keeps the second only; the
    threat penalty of both positions is always added.  That is ``M1^N`` first
    evaluations plus ``M1^N M2^N`` second ones: 0.6 M for N = 3 at the defaults
    (``grid_deg=10``: 92 k).

    Threats: under a scenario's ``threat_model = "keep-out"`` (or ``hard_threats =
    true``) they are constraints, not eq. 26's penalty: a candidate sequence with a
    platform strictly inside a threat's circle of radius sqrt(kappa) at any of its
    steps is infeasible (``CostModel.keep_out_costs``), and the objective is the
    tracking term alone, as the NLP planner's with hard threats.  Where every candidate
    is infeasible (at horizon 1 a platform can be cornered: every heading within the turn
    limit enters) the plan falls back (status ``fallback``): each platform flies its
    first-step candidate least deep inside a circle.  ``hard_threats = false`` keeps eq. 26 whatever the
    scenario says; left out, the scenario decides (``models.scenario.keep_out_threats``).

    Cost: horizon 1 at the default 5 degrees is 17^3 = 4913 evaluations for N = 3;
    1 degree is 81^3 = 531441 (docs/performance.md has the time a step).  A lattice larger than ``max_evaluations`` is refused.
    ``Plan.objective`` is the best objective (m^2), ``planned_positions_m`` the
    best sequence, ``diagnostics["evaluations"]`` the number of cost
    evaluations and ``diagnostics["grid_size"]`` the number of joint sequences
    (equal for horizon 1; ``grid_points`` gives M1 and M2).
    """

    name = "lattice"
    description = "exhaustive search of a heading lattice on the shared cost model (horizon 1 or 2)"
    threat_models = (PENALTY, KEEP_OUT)  # keep-out as infinite cost (keep_out_costs)

    @dataclass(frozen=True)
    class Options:
        # finer than 1e-3 degrees a heading moves the next waypoint by millimetres, which no cost
        # resolves; more than 1e9 evaluations take minutes a step (docs/planners.md)
        grid_deg: float = option(5.0, "lattice step of the (first) heading, degrees", at_least=1e-3, at_most=360.0)
        horizon: int = option(1, "steps searched, 1 or 2", at_least=1, at_most=2)
        grid2_deg: float = option(20.0, "lattice step of the second heading (horizon 2), degrees", at_least=1e-3,
                                  at_most=360.0)
        stage: str = option("sum", 'horizon 2: "sum" of both steps\' tr_pos, or "terminal" (the second only)')
        max_evaluations: int = option(2_000_000, "refuse a lattice larger than this", at_least=1,
                                      at_most=1_000_000_000)
        hard_threats: bool | None = option(None, "keep-out circles (true), eq. 26 (false), or the scenario's threat_model (left out)")

        def __post_init__(self):  # the numbers' bounds are checked by make_options
            if self.stage not in ("sum", "terminal"):
                raise InputError(f"planner lattice: stage must be 'sum' or 'terminal', got {self.stage!r}")
            if self.hard_threats is not None and not isinstance(self.hard_threats, bool):
                raise InputError(f"planner lattice: hard_threats must be true or false (or left out for the "
                                 f"scenario's threat_model), got {self.hard_threats!r}")

    def reset(self, scenario, seed: int = 0) -> None:
        self._check_size(scenario)

    def lattice(self, scenario):
        """The heading offsets of the first and (horizon 2) second step, and the
        number of cost evaluations one plan takes."""
        first = heading_offsets(scenario.max_turn_rad, math.radians(self.options.grid_deg))
        second = heading_offsets(scenario.max_turn_rad, math.radians(self.options.grid2_deg))
        n = scenario.n_platforms
        evaluations = len(first) ** n
        if self.options.horizon == 2:
            evaluations += len(first) ** n * len(second) ** n
        return first, (second if self.options.horizon == 2 else None), evaluations

    def _check_size(self, scenario) -> None:
        first, second, evaluations = self.lattice(scenario)
        if evaluations > self.options.max_evaluations:
            sizes = f"{len(first)}^{scenario.n_platforms}" + (
                f" x (1 + {len(second)}^{scenario.n_platforms})" if second is not None else "")
            raise InputError(f"planner lattice: {sizes} = {evaluations:.3g} evaluations per step for "
                             f"{scenario.n_platforms} platforms exceeds max_evaluations="
                             f"{self.options.max_evaluations} (use a coarser grid_deg or grid2_deg)")

    def plan(self, request: PlanRequest) -> Plan:
        start = time.perf_counter()
        s = request.scenario
        self._check_size(s)
        first, second, _ = self.lattice(s)
        predicted = request.predicted  # (x_{k+1|k}, P_{k+1|k})
        headings1, next1 = safe_candidates(request.positions_m, request.headings_rad, first,
                                           predicted.position, s, predicted)
        keep_out = keep_out_threats(s, self.options.hard_threats)
        if second is None:
            objective, evaluations, grid_size, headings, planned = self._search_one(
                request.cost, predicted, headings1, next1, keep_out)
        else:
            objective, evaluations, grid_size, headings, planned = self._search_two(
                request, predicted, headings1, next1, second, keep_out)
        status = OK if np.isfinite(objective) else FALLBACK
        if status == FALLBACK and keep_out:  # every candidate enters a circle: the least deep, platform by platform
            best = np.argmax(request.cost.keep_out_margin(next1[..., 0], next1[..., 1]), axis=1)
            headings, planned = headings1[np.arange(len(best)), best], None
        elif status == FALLBACK:  # no finite cost anywhere: fly what the safety layer makes of the last heading
            headings, planned = headings1[:, int(np.argmin(np.abs(first)))], None
        diagnostics = {"evaluations": int(evaluations), "grid_size": int(grid_size),
                       "grid_points": [len(first)] + ([len(second)] if second is not None else []),
                       "grid_step_deg": float(np.degrees(first[1] - first[0]))}
        if keep_out:
            diagnostics["keep_out"] = True
        return Plan(headings, status, float(objective), planned, iterations=1,
                    solve_time_s=time.perf_counter() - start, diagnostics=diagnostics)

    @staticmethod
    def _search_one(cost, belief, headings1, next1, keep_out=False):
        """The best joint row of the lattice (next positions ``next1``, N x M x 2)
        under ``greedy_costs`` (``keep_out_costs`` when ``keep_out``) from ``belief``:
        (objective, evaluations, grid size, headings, planned positions)."""
        n, m = headings1.shape
        score = cost.keep_out_costs if keep_out else cost.greedy_costs
        best, best_cost = 0, np.inf
        for lo, batch in _joint_blocks(next1):
            J = score(belief, batch)
            i = _best(J)
            if J[i] < best_cost:
                best, best_cost = lo + i, float(J[i])
        a, platforms = _digits(best, m, n), np.arange(n)
        return best_cost, m**n, m**n, headings1[platforms, a], next1[platforms, a][None]

    def _search_two(self, request, predicted, headings1, next1, second, keep_out=False):
        """The best two-step sequence; returns what ``_search_one`` does."""
        s, cost = request.scenario, request.cost
        score = cost.keep_out_costs if keep_out else cost.greedy_costs
        n, m1 = headings1.shape
        m2 = len(second)
        # second-step candidates of every platform after each of its first-step candidates
        center2 = (cost.F @ predicted.x)[[0, 2]]  # x_{k+2|k}
        headings2, next2 = safe_candidates(next1.swapaxes(0, 1), headings1.T, second, center2, s,
                                           predicted)  # its velocity and covariance held
        headings2, next2 = headings2.swapaxes(0, 1), next2.swapaxes(0, 1)  # (N, M1, M2), (N, M1, M2, 2)
        x2 = cost.F @ predicted.x
        total1, total2 = m1**n, m2**n
        digits2 = _digits(np.arange(total2), m2, n)  # (M2^N, N)
        platforms = np.arange(n)
        best = (np.inf, 0, 0)
        for lo, p1 in _joint_blocks(next1):  # p1: (B, N, 2) joint first steps
            P1 = cost.next_covariance(NUMPY, predicted.P, predicted.position, p1[..., 0], p1[..., 1])  # P_{k+2|k+1}
            if self.options.stage == "sum":
                J1 = score(predicted, p1)
            elif keep_out:
                J1 = np.where(cost.inside_keep_out(p1[..., 0], p1[..., 1]), np.inf, 0.0)
            else:
                J1 = np.broadcast_to(cost.threat_term(NUMPY, p1[..., 0], p1[..., 1]), p1.shape[:1])
            digits1 = _digits(lo + np.arange(len(p1)), m1, n)
            for b in range(len(p1)):
                p2 = next2[platforms, digits1[b]][platforms, digits2]  # (M2^N, N, 2)
                J2 = score(Belief(x2, P1[b]), p2)
                j = _best(J2)
                if J1[b] + J2[j] < best[0]:
                    best = (float(J1[b] + J2[j]), lo + b, j)
        objective, i1, i2 = best
        a = _digits(i1, m1, n)
        c = digits2[i2]
        headings = headings1[platforms, a]
        planned = np.stack([next1[platforms, a], next2[platforms, a, c]])
        return objective, total1 + total1 * total2, total1 * total2, headings, planned
