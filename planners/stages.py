"""The stage-structured (multiple-shooting) transcription of the horizon problem,
``stage_problem(spec, cost)``, the sibling of ``planners.horizon_nlp.single_shooting_problem``
and like it a ``HorizonNLP``: the layout of its variables stage by stage, the problem in
CasADi symbols, the lift of a heading plan onto its states, the costates that warm start
it, and the shift of its multipliers by one step."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .horizon import HorizonSpec
from .horizon_nlp import HorizonNLP, clearance_covariance, clearance_ratio, keep_out_ratio, tracking_term

# the unique entries of a symmetric 4x4 covariance, in this order (row <= column)
COVARIANCE_ENTRIES = tuple((i, j) for i in range(4) for j in range(i, 4))


@dataclass(frozen=True)
class StageLayout:
    """The variables of the multiple-shooting problem, stage by stage:
    ``[s_0, u_0, s_1, u_1, ..., s_{H-1}, u_{H-1}, s_H]``.

    The state ``s_j`` (after the first j planned headings): platform positions p_{k+j}
    (2N, ``[x_1, y_1, ...]``), the last headings (N), and the ten unique entries
    (``COVARIANCE_ENTRIES``) of the predicted covariance ``P_{k+j+1|k+j}`` (``s_0``
    holds ``P_{k+1|k}``), in units of the parameter ``predicted_mse_m2`` (the predicted
    MSE, so that they are about 1 whatever the spread); the positions in units of
    ``position_unit_m`` (1 m unless a problem is built with another).  The control
    ``u_j``: the headings of step k+j+1 (N), the clearance slacks of the positions they
    reach (N), then the keep-out slacks of those
    positions (N per hard threat, threat-major).  Slices are into the whole vector.
    """

    horizon: int
    n_platforms: int
    n_threat_slacks: int = 0  # hard threats; 0 when threats are soft
    position_unit_m: float = 1.0  # the lifted positions' unit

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


class _StageVariables:
    """The variables ``x`` of a stage problem read by part and stage (``StageLayout``), the
    positions of a state in m, its covariance in m^2 (``unit``: the parameter ``predicted_mse_m2``)."""

    def __init__(self, x, layout: StageLayout, unit):
        self.x, self.layout, self.unit = x, layout, unit

    def at(self, part: str, j: int):
        return self.x[getattr(self.layout, part)(j)]

    def positions_m(self, j: int):  # p_{k+j}, [x_1, y_1, ...], m
        return self.at("positions", j) * self.layout.position_unit_m

    def covariance(self, j: int):  # P of state j, m^2
        return unvech(self.at("covariance", j)) * self.unit


class _StageConstraints:
    """The rows ``g`` of a stage problem with their bounds, added block by block in order;
    ``rows`` names each block's indices, ``ng`` counts each stage's path rows."""

    def __init__(self):
        self.g, self.lbg, self.ubg, self.ng, self.n = [], [], [], [], 0
        self.rows = {"gap": [], "initial": [], "turn": [], "clearance": [], "keep_out": []}

    def add(self, part: str, rows, lower: np.ndarray, upper: np.ndarray) -> None:
        self.rows[part].append(np.arange(self.n, self.n + len(lower)))
        self.g.append(rows)
        self.lbg.append(lower), self.ubg.append(upper)
        self.n += len(lower)


def _add_gap(cons: _StageConstraints, v: _StageVariables, cost, ops, j: int, target, step_m: float):
    """gap_j: ``s_{j+1} - step(s_j, u_j) = 0`` (the positions by eq. 13, the covariance by
    the shared cost model's ``next_covariance``); returns the positions reached and headings."""
    import casadi as ca

    layout = v.layout
    pos, psi = v.positions_m(j), v.at("headings", j)
    px = pos[0::2] + step_m * ca.cos(psi)  # eq. 13
    py = pos[1::2] + step_m * ca.sin(psi)
    P_next = cost.next_covariance(ops, v.covariance(j), (target[0], target[2]), px, py)
    gap = ca.vertcat(interleave(px, py) / layout.position_unit_m, psi, vech(P_next) / v.unit)
    cons.add("gap", v.x[layout.state(j + 1)] - gap, np.zeros(layout.n_state), np.zeros(layout.n_state))
    return px, py, psi


def _add_initial(cons: _StageConstraints, v: _StageVariables, cost, ops, P) -> None:
    """s_0 from the parameters ``P``: p_k, the last headings, P_{k+1|k} (eq. 8b)."""
    import casadi as ca

    from models.covariance import predict_covariance

    n_state = v.layout.n_state
    P_1 = predict_covariance(ops, P.target_covariance, cost.F, cost.Q)
    cons.add("initial", v.x[v.layout.state(0)] - ca.vertcat(P.positions_m / v.layout.position_unit_m,
                                                            P.last_headings_rad, vech(P_1) / v.unit),
             np.zeros(n_state), np.zeros(n_state))


def _add_path(cons: _StageConstraints, v: _StageVariables, spec: HorizonSpec, j: int, px, py, psi, target,
              covariance) -> None:
    """Stage j's path rows: the turn, the clearance (with its slack; ``covariance`` the
    chance model's, ``clearance_covariance``), the hard threats' keep-outs."""
    N, inf = spec.n_platforms, np.inf
    cons.add("turn", psi - v.at("last_headings", j), np.full(N, -spec.turn_limit_rad), np.full(N, spec.turn_limit_rad))
    cons.add("clearance", clearance_ratio(spec, j, px, py, target[0], target[2], covariance) - 1.0
             + v.at("clearance_slacks", j), np.zeros(N), np.full(N, inf))
    slacks = v.at("threat_slacks", j)
    for t, circle in enumerate(spec.keep_out_circles):
        cons.add("keep_out", keep_out_ratio(circle, px, py) - 1.0 + slacks[t * N:(t + 1) * N], np.zeros(N),
                 np.full(N, inf))


def _stage_value(ops, P_state, objective: str):
    """The tracking term of one state's covariance: its position MSE, or the log-determinant."""
    from models.covariance import position_mse

    if objective == "mse":
        return position_mse(ops, P_state)
    return ops.log(P_state[0, 0] * P_state[2, 2] - P_state[0, 2] ** 2)


def stage_problem(spec: HorizonSpec, cost, position_unit_m: float = 1.0) -> HorizonNLP:
    """The horizon problem of ``spec`` in multiple-shooting form: the same objective and
    rows as ``single_shooting_problem`` at any plan whose states follow its headings, with
    every term a function of one stage's variables, so the Lagrangian's Hessian is block
    diagonal (stage by stage) and its KKT system banded.  Variables: ``StageLayout``'s
    (``layout``), the lifted positions in units of ``position_unit_m``; rows, stage by
    stage, ``[gap_0, path_0, gap_1, path_1, ...]`` (gap_j: ``s_{j+1} - step(s_j, u_j) = 0``,
    the positions by eq. 13 and the covariance by the shared cost model's
    ``next_covariance``, eqs. 8b-8f; path_0 starts with ``s_0`` = its value from the
    parameters); ``path_rows`` counts each stage's path rows.  The predicted target mean
    ``F^j x_{k|k}`` is computed from the parameters."""
    import casadi as ca

    from models.ops import casadi_ops

    ops = casadi_ops()
    N, H = spec.n_platforms, spec.horizon
    layout = StageLayout(H, N, len(spec.keep_out_circles), position_unit_m)
    x = ca.SX.sym("w", layout.size)
    P = spec.parameters.symbols()

    v = _StageVariables(x, layout, P.predicted_mse_m2)
    cons = _StageConstraints()
    stages, reached = [], []
    target, covariance = P.target_mean, clearance_covariance(spec, cost, P)
    for j in range(H):
        target = ca.mtimes(cost.F, target)  # x_{k+j+1|k}
        px, py, psi = _add_gap(cons, v, cost, ops, j, target, spec.step_m)
        path_start = cons.n
        if j == 0:
            _add_initial(cons, v, cost, ops, P)
        _add_path(cons, v, spec, j, px, py, psi, target, covariance)
        cons.ng.append(cons.n - path_start)
        stages.append(_stage_value(ops, v.covariance(j + 1), spec.objective))  # P_{k+j+2|k+j+1}: step j+1's value
        reached.append(v.positions_m(j + 1))
    cons.ng.append(0)
    tracking = tracking_term(spec, stages)
    objective = tracking / P.tracking_scale
    threat = ca.SX(0)
    if spec.soft_threats:  # a sum of one term per state
        threat = cost.plan_threat_excess(ops, [(pos[0::2], pos[1::2]) for pos in reached]) / P.predicted_mse_m2
        objective += threat
    slack = ca.vertcat(*[x[layout.control(j)][N:] for j in range(H)])
    f = objective + spec.slack_weight * ca.sum1(slack)
    lbx = np.full(layout.size, -np.inf)
    slack_index = np.sort(np.concatenate([layout.index("clearance_slacks"), layout.index("threat_slacks")]))
    lbx[slack_index] = 0.0
    rows = {k: (np.concatenate(r) if r else np.zeros(0, dtype=int)) for k, r in cons.rows.items()}
    g = ca.vertcat(*cons.g)
    headings = ca.SX.sym("psi", H * N)
    problem = HorizonNLP(
        spec=spec, x=x, params=P, f=f, g=g, lbx=lbx, ubx=np.full(layout.size, np.inf), lbg=np.concatenate(cons.lbg),
        ubg=np.concatenate(cons.ubg), rows=rows, heading_index=layout.index("headings"), slack_index=slack_index,
        cost=objective, tracking=tracking, threat_term=threat, positions=ca.vertcat(*reached), headings=headings,
        completed=lift_function(spec, cost, position_unit_m)(headings, P.vector),
        shift_index=_shift_index(layout, rows, g.shape[0]), layout=layout, path_rows=tuple(cons.ng))
    return _with_costates(problem)


def _with_costates(problem: HorizonNLP) -> HorizonNLP:
    import dataclasses

    return dataclasses.replace(problem, costates_function=costate_function(problem))


def lift_function(spec: HorizonSpec, cost, position_unit_m: float = 1.0):
    """A CasADi Function ``(headings (H*N), p) -> x``: the multiple-shooting variables
    (positions in units of ``position_unit_m``) whose states follow ``headings`` from the
    parameters (the single-shooting rollout), with the least clearance and keep-out
    slacks their rows need there.  The warm start of every solve and the projection of a
    real-time iteration's step (``HorizonNLP.completed``)."""
    import casadi as ca

    from models.covariance import predict_covariance
    from models.ops import casadi_ops

    ops = casadi_ops()
    N, H = spec.n_platforms, spec.horizon
    psi_all = ca.SX.sym("headings", H * N)
    P = spec.parameters.symbols()
    unit = P.predicted_mse_m2
    cov = predict_covariance(ops, P.target_covariance, cost.F, cost.Q)
    pos, last, target, parts = P.positions_m, P.last_headings_rad, P.target_mean, []
    held = clearance_covariance(spec, cost, P)
    for j in range(H):
        target = ca.mtimes(cost.F, target)
        psi = psi_all[j * N:(j + 1) * N]
        parts.append(ca.vertcat(pos / position_unit_m, last, vech(cov) / unit))
        px, py = pos[0::2] + spec.step_m * ca.cos(psi), pos[1::2] + spec.step_m * ca.sin(psi)
        slacks = [ca.fmax(0, 1.0 - clearance_ratio(spec, j, px, py, target[0], target[2], held))]
        slacks += [ca.fmax(0, 1.0 - keep_out_ratio(circle, px, py)) for circle in spec.keep_out_circles]
        parts.append(ca.vertcat(psi, *slacks))
        cov = cost.next_covariance(ops, cov, (target[0], target[2]), px, py)
        pos, last = interleave(px, py), psi
    parts.append(ca.vertcat(pos / position_unit_m, last, vech(cov) / unit))
    return ca.Function("lift", [psi_all, P.vector], [ca.vertcat(*parts)])


def shift_stage_values(values: np.ndarray, index: np.ndarray, per_step: int) -> np.ndarray:
    """``values`` with the entries at ``index`` (step-major, ``per_step`` a step) moved one
    step earlier, the last step's repeated: a warm start's shifted multipliers."""
    out = values.copy()
    block = values[index].reshape(-1, per_step)
    out[index] = np.vstack([block[1:], block[-1:]]).ravel()
    return out


def _shift_index(layout: StageLayout, rows: dict, n_g: int) -> tuple[np.ndarray, np.ndarray]:
    """``(of x, of g)``: the indices with which ``values[index]`` is the multipliers of a
    stage problem shifted by one step (states, controls, gaps and path rows each by their
    own stage blocks, the initial rows kept: each block's ``shift_stage_values``)."""
    x_index = np.arange(layout.size)
    x_index = shift_stage_values(x_index, np.concatenate([x_index[layout.state(j)]
                                                          for j in range(layout.horizon + 1)]), layout.n_state)
    x_index = shift_stage_values(x_index, np.concatenate([np.arange(layout.size)[layout.control(j)]
                                                          for j in range(layout.horizon)]), layout.n_control)
    g_index = np.arange(n_g)
    for part in ("gap", "turn", "clearance", "keep_out"):
        index = rows[part]
        if index.size:
            g_index = shift_stage_values(g_index, index, index.size // layout.horizon)
    return x_index, g_index


def costate_function(problem: HorizonNLP):
    """A CasADi Function ``(x, p, lam_g) -> lam_g`` of a stage problem, with the multipliers
    of the rows that define the states (the initial rows for s_0, gap j-1 for s_j)
    replaced by the ones the other rows' multipliers imply at ``x``: the Lagrangian's
    stationarity in the states (which have no bounds), ``grad_{s_j} f + J_{gap_j}^T
    lam_{gap_j} + J_{path_j}^T lam_{path_j} + lam_{defining row of s_j} = 0``, solved
    backwards from s_H (the adjoint recursion).  At a point whose states follow its
    headings, these are the multipliers of the single-shooting problem's KKT point: the
    warm start of a stage-structured solve."""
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
