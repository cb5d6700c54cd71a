"""The receding-horizon problem as one value, whatever its transcription: ``HorizonNLP``
(variables, parameters, objective, constraints, bounds, named rows, where the headings and
slacks are, and how a solver's stacked input and output are laid out), the rows every
transcription shares (``clearance_ratio`` with ``clearance_covariance``, ``keep_out_ratio``), and the single-shooting
transcription ``single_shooting_problem(spec, cost)``.  Its sibling, the stage-structured
(multiple-shooting) transcription, is ``planners.stages.stage_problem``."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from models.ops import casadi_ops

from .casadi_util import InPlace
from .horizon import Circle, HorizonSpec, Parameters, held_covariance


@dataclass(frozen=True, eq=False)
class Solution:
    """A solve's output (``HorizonNLP.unpack``): the variables, the objective, the
    multipliers of the bounds and of the rows, and the plan's headings (H, N) and
    slacks read from the variables."""

    x: np.ndarray
    objective: float
    lam_x: np.ndarray
    lam_g: np.ndarray
    headings: np.ndarray
    slacks: np.ndarray


@dataclass(frozen=True, eq=False)
class HorizonNLP:
    """The horizon problem of one ``spec`` in CasADi symbols, the one value every solver
    of it consumes (``single_shooting_problem``, ``planners.stages.stage_problem``):

    - ``x`` the variables, ``params`` the parameters (``spec.parameters``'s named
      symbols; ``p`` their vector), ``f`` the objective, ``g`` the rows, with the
      bounds ``lbx <= x <= ubx`` and ``lbg <= g <= ubg``;
    - ``rows``: the indices into ``g`` of each named part, step by step: ``"turn"``,
      ``"clearance"``, ``"keep_out"`` (both transcriptions, in this order of theirs),
      and in multiple shooting ``"gap"`` and ``"initial"``;
    - ``heading_index`` (H N, step-major) and ``slack_index`` (the clearance and
      keep-out slacks): where the plan is in ``x``;
    - ``cost``: ``f`` without the slacks' penalty (the tracking term over
      ``tracking_scale``, plus ``threat_term``, the soft threats' eq. 26 excess over the
      predicted MSE, zero when threats are hard); ``tracking`` the tracking term alone,
      unscaled (m^2, or the log-determinant); ``positions`` the planned positions
      p_{k+1..k+H} as functions of ``x``, ``(step, platform, x|y)`` stacked, m
      (``positions_at(j)`` one step's);
    - ``headings`` a symbol (H N; in single shooting the headings of ``x`` themselves,
      so ``cost`` and ``positions`` are functions of it there) and ``completed`` the
      variables that follow it from the parameters (the states rolled out, the least
      slacks the rows need): the warm start of a lifted solve and a real-time
      iteration's line search (``complete_function``, ``complete``);
    - ``shift_index``: the indices that move the multipliers one step on
      (``shifted_multipliers``);
    - multiple shooting only: ``layout`` (``planners.stages.StageLayout``),
      ``path_rows`` (the path rows of each stage j = 0..H, FATROP's and HPIPM's ``ng``)
      and ``costates_function`` (``planners.stages.costate_function``).

    A solver's stacked input is ``input_vector(x0, p, lam_x0, lam_g0)``
    (``split_input`` cuts it) and its output ``output_vector(x, f, lam_x, lam_g)``,
    read by ``unpack``.
    """

    spec: HorizonSpec
    x: object
    params: Parameters
    f: object
    g: object
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    rows: dict
    heading_index: np.ndarray
    slack_index: np.ndarray
    cost: object
    tracking: object
    threat_term: object
    positions: object
    headings: object
    completed: object
    shift_index: tuple
    layout: object = None
    path_rows: tuple | None = None
    costates_function: object = None

    @property
    def p(self):
        return self.params.vector

    @property
    def n_x(self) -> int:
        return self.x.shape[0]

    @property
    def n_g(self) -> int:
        return self.g.shape[0]

    @property
    def n_p(self) -> int:
        return self.p.shape[0]

    def positions_at(self, j: int) -> tuple:
        """``(px, py)`` (N each) of ``positions`` at stage j: p_{k+j+1}, m."""
        n = 2 * self.spec.n_platforms
        step = self.positions[n * j:n * (j + 1)]
        return step[0::2], step[1::2]

    # ------------------------------------------------------------ a solver's input and output

    def input_vector(self, x0, p, lam_x0, lam_g0) -> np.ndarray:
        """A solve's stacked input ``[x0, p, lam_x0, lam_g0]``."""
        return np.concatenate([x0, p, lam_x0, lam_g0])

    @functools.cached_property
    def _input_parts(self) -> tuple:  # the slices of a stacked input
        cut = np.cumsum([0, self.n_x, self.n_p, self.n_x, self.n_g]).tolist()
        return tuple(slice(a, b) for a, b in zip(cut[:-1], cut[1:]))

    def split_input(self, stacked) -> tuple:
        """``(x0, p, lam_x0, lam_g0)`` of a stacked input (NumPy or CasADi)."""
        return tuple(stacked[part] for part in self._input_parts)

    def output_vector(self, x, f, lam_x, lam_g):
        """A solve's stacked output ``[x, f, lam_x, lam_g]`` (NumPy arrays, or CasADi
        expressions)."""
        if isinstance(x, np.ndarray):
            return np.concatenate([x, [f], lam_x, lam_g])
        import casadi as ca

        return ca.vertcat(x, f, lam_x, lam_g)

    def unpack(self, out: np.ndarray) -> Solution:
        """The ``Solution`` of a solve's stacked output."""
        n_x = self.n_x
        x = out[:n_x]
        spec = self.spec
        return Solution(x, out[n_x], out[n_x + 1:2 * n_x + 1], out[2 * n_x + 1:],
                        x[self.heading_index].reshape(spec.horizon, spec.n_platforms), x[self.slack_index])

    # ------------------------------------------------------------ warm starts

    @functools.cached_property
    def complete_function(self):
        """``(headings (H N), p) -> x`` as a CasADi Function (``completed``)."""
        import casadi as ca

        return ca.Function("complete", [self.headings, self.p], [self.completed])

    @functools.cached_property
    def merit_function(self):
        """``(headings (H N), p) -> (f, x)``: the objective at ``completed``, the variables
        that follow the headings (the states rolled out, the least slacks), and those
        variables.  ``f`` there is the exact L1 merit of a heading plan: the slacks' penalty
        at the least slacks the rows need.  In one expression (``f`` with ``x`` replaced by
        ``completed``), for the real-time iteration's line search and the start search."""
        import casadi as ca

        return ca.Function("merit", [self.headings, self.p],
                           [ca.substitute(self.f, self.x, self.completed), self.completed])

    @functools.cached_property
    def _complete_in_place(self) -> InPlace:
        import casadi as ca

        f = self.complete_function
        stacked = ca.SX.sym("stacked", f.nnz_in(0) + f.nnz_in(1))
        return InPlace(ca.Function("complete_stacked", [stacked], [f(stacked[:f.nnz_in(0)], stacked[f.nnz_in(0):])]))

    def complete(self, psi: np.ndarray, params: np.ndarray) -> np.ndarray:
        """The variables that follow the headings ``psi`` (H, N) from ``params``,
        evaluated in place on a buffer of this problem's (one thread's)."""
        return self._complete_in_place(np.concatenate([np.ravel(psi), params]))

    def shifted_multipliers(self, lam_x: np.ndarray, lam_g: np.ndarray) -> tuple:
        """The multipliers of a solve moved one step on (each stage's block by its own
        stage's; the last step's repeated), the warm start of the next."""
        x_index, g_index = self.shift_index
        return lam_x[x_index], lam_g[g_index]

    @functools.cached_property
    def _costates_in_place(self) -> InPlace:
        import casadi as ca

        costates = self.costates_function
        n_x, n_p = costates.nnz_in(0), costates.nnz_in(1)
        stacked = ca.SX.sym("stacked", n_x + n_p + costates.nnz_in(2))
        return InPlace(ca.Function("costates_stacked", [stacked], [costates(
            stacked[:n_x], stacked[n_x:n_x + n_p], stacked[n_x + n_p:])]))

    def costates(self, x: np.ndarray, params: np.ndarray, lam_g: np.ndarray) -> np.ndarray:
        """``lam_g`` with the multipliers of the rows that define the states those the
        other rows' imply at ``x`` (``costates_function``; multiple shooting only)."""
        return self._costates_in_place(np.concatenate([x, params, lam_g]))

    # ------------------------------------------------------------ structure

    def curvature_blocks(self) -> list:
        """The variables the Lagrangian is curved in, as the index sets of its diagonal
        blocks: all headings in single shooting; in multiple, each stage's state and
        headings, and s_H (the last headings enter every row linearly, so their rows of
        the Hessian are zero; the slacks enter linearly everywhere)."""
        if self.layout is None:
            return [self.heading_index]
        layout = self.layout
        index = np.arange(layout.size)
        return [np.concatenate([index[layout.state(j)], index[layout.headings(j)]]) for j in range(layout.horizon)] \
            + [index[layout.state(layout.horizon)]]

    def structure(self) -> dict:
        """The stage structure FATROP and HPIPM take (``N``, ``nx``, ``nu``, ``ng``), or
        ``{}`` in single shooting."""
        if self.layout is None:
            return {}
        nx, nu = self.layout.stage_sizes()
        return {"N": self.layout.horizon, "nx": nx, "nu": nu, "ng": list(self.path_rows)}


# ------------------------------------------------------------------ the shared rows


def clearance_ratio(spec: HorizonSpec, j: int, px, py, target_x, target_y, covariance=None):
    """``|p - c|^2 / r_j^2`` of positions ``(px, py)`` at stage j, ``c`` the predicted
    target, ``r_j`` the spec's clearance radius there (``spec.clearance_radius_m``; under
    the chance model it needs ``covariance``, ``clearance_covariance``'s): the clearance row
    is this minus 1, plus its slack, at least 0."""
    radius = spec.clearance_radius_m(j, (px - target_x, py - target_y), covariance, casadi_ops())
    return ((px - target_x) ** 2 + (py - target_y) ** 2) / radius ** 2


def clearance_covariance(spec: HorizonSpec, cost, params: Parameters):
    """The predicted position covariance the clearance rows take under the chance model,
    ``(var_xx, cov_xy, var_yy)`` of ``P_{k+1|k} = F P_{k|k} F' + Q`` (eq. 8b) from the
    parameters, held over the horizon (CasADi symbols); None under ``"estimate"``."""
    if not spec.chance:
        return None
    from models.covariance import predict_covariance

    return held_covariance(predict_covariance(casadi_ops(), params.target_covariance, cost.F, cost.Q))


def keep_out_ratio(circle: Circle, px, py):
    """``|p - c|^2 / r^2`` of positions ``(px, py)`` for one hard threat's circle."""
    c = circle.centre_m
    return ((px - c[0]) ** 2 + (py - c[1]) ** 2) / circle.radius_m2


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


def tracking_term(spec: HorizonSpec, stages: list):
    """The tracking term of the stage values: their sum, or the last one's."""
    import casadi as ca

    return ca.sum1(ca.vertcat(*stages)) if spec.stage == "sum" else stages[-1]


def _shift_blocks_index(size: int, horizon: int, n_platforms: int) -> np.ndarray:
    """The indices that shift each (H x N)-block of a vector of ``size`` by one step,
    its last step repeated (single shooting's multipliers: headings, slacks, rows)."""
    n = n_platforms
    return np.concatenate([np.concatenate([b[n:], b[-n:]]) for b in np.arange(size).reshape(-1, horizon * n)])


# ------------------------------------------------------------------ single shooting


def single_shooting_problem(spec: HorizonSpec, cost) -> HorizonNLP:
    """The horizon problem of ``spec`` in single shooting: the headings psi (H N, row j =
    step k+j+1, unwrapped), then the clearance slacks (H N), then the keep-out slacks
    (H N K, step, threat, platform) are the only variables; the covariance is rolled
    over the horizon inside one expression (``cost``'s model, ``CostModel``).  Rows: the
    turns (linear, within ``spec.turn_limit_rad``), the clearances, the keep-outs."""
    import casadi as ca

    ops = casadi_ops()
    H, N, K = spec.horizon, spec.n_platforms, len(spec.keep_out_circles)
    psi = ca.SX.sym("psi", H * N)
    slack = ca.SX.sym("slack", H * N)
    threat_slack = ca.SX.sym("threat_slack", H * N * K)
    P = spec.parameters.symbols()
    steps = rollout(P.positions_m, psi, spec.step_m, H, N)  # eq. 13

    # --- objective: the shared cost model rolled over the horizon
    tracking = tracking_term(spec, cost.horizon_stages(ops, P.target_covariance, P.target_mean, steps,
                                                       spec.objective))
    objective = tracking / P.tracking_scale
    threat = ca.SX(0)
    if spec.soft_threats:
        threat = cost.plan_threat_excess(ops, steps) / P.predicted_mse_m2
        objective += threat
    f = objective + spec.slack_weight * (ca.sum1(slack) + ca.sum1(threat_slack))

    # --- rows: turn rate (linear), clearance and hard threats (with slack)
    previous = ca.vertcat(P.last_headings_rad, psi[:-N]) if H > 1 else P.last_headings_rad
    clearance, keep_out = [], []  # each row's value without its slack
    x, covariance = P.target_mean, clearance_covariance(spec, cost, P)
    for j, (sx, sy) in enumerate(steps):
        x = ca.mtimes(cost.F, x)  # predicted target at step k+j+1
        clearance.append(clearance_ratio(spec, j, sx, sy, x[0], x[2], covariance) - 1.0)
        keep_out += [keep_out_ratio(circle, sx, sy) - 1.0 for circle in spec.keep_out_circles]
    g = ca.vertcat(psi - previous, *[e + slack[j * N:(j + 1) * N] for j, e in enumerate(clearance)],
                   *[e + threat_slack[i * N:(i + 1) * N] for i, e in enumerate(keep_out)])
    n, n_slack = H * N, H * N * (1 + K)
    return HorizonNLP(
        spec=spec, x=ca.vertcat(psi, slack, threat_slack), params=P, f=f, g=g,
        lbx=np.concatenate([np.full(n, -np.inf), np.zeros(n_slack)]), ubx=np.full(n + n_slack, np.inf),
        lbg=np.concatenate([np.full(n, -spec.turn_limit_rad), np.zeros(n_slack)]),
        ubg=np.concatenate([np.full(n, spec.turn_limit_rad), np.full(n_slack, np.inf)]),
        rows={"turn": np.arange(n), "clearance": n + np.arange(n), "keep_out": 2 * n + np.arange(n * K)},
        heading_index=np.arange(n), slack_index=np.arange(n, n + n_slack), cost=objective, tracking=tracking,
        threat_term=threat, positions=ca.vertcat(*[ca.vec(ca.horzcat(sx, sy).T) for sx, sy in steps]),
        headings=psi, completed=ca.vertcat(psi, ca.fmax(0, -ca.vertcat(*clearance, *keep_out))),
        shift_index=(_shift_blocks_index(n + n_slack, H, N), _shift_blocks_index(n + n_slack, H, N)))
