"""The convexified planner's conic subproblem and the contract of its backends: what the
subproblem is made of (``Layout``, with the one list of its values' names and shapes,
``Layout.value_shapes``), what a backend is (``Backend``: built on a layout, compiled
once, then ``solve(values) -> Result`` with the status in the toolkit's own words), the
solver settings and the objective's scaling that every backend shares.  The backends
write the subproblem from this one description: as Clarabel's own data
(``planners.clarabel_direct``, the ``clarabel`` backend) and in CVXPY
(``planners.conic_cvxpy``, the ``cvxpy`` backend, any installed conic solver); a test
holds the two to each other.  ``planners.convex.BACKENDS`` registers them."""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

# Clarabel's settings, for both backends.  With presolve, equilibration and chordal
# decomposition off, a solver re-used through ``update()`` gives the bits of a fresh
# solver on the same data (``update`` keeps the first data's equilibration, and refuses
# presolved or decomposed problems).  The objective is scaled instead on each
# subproblem's own data (``scale_objective``), the same for both backends.
CLARABEL_SETTINGS = {"presolve_enable": False, "equilibrate_enable": False, "chordal_decomposition_enable": False}
SCALE_RANGE = (1e-4, 1e4)  # Clarabel's own bounds on a scaling factor (equilibrate_min/max_scaling)


class Result(NamedTuple):
    """One subproblem's answer: ``status`` in the toolkit's words (``planners.base``:
    ``OK``, ``INACCURATE`` for an "almost solved" answer, which is used and counted, or
    ``FAILED``), ``detail`` the solver's own word for it (or "error: ..."), the heading
    increments ``d`` and the model's optimal ``value`` (None and NaN unless the status is
    ``OK`` or ``INACCURATE``), and the seconds spent in the modelling layer and in the
    solver: for the ``clarabel`` backend the solver's ``solve`` call alone (building or
    updating the solver counts as modelling), for the ``cvxpy`` backend CVXPY's
    ``solve_via_data`` (the solver's setup included)."""

    status: str
    detail: str
    d: np.ndarray | None
    value: float
    modelling_s: float
    solver_s: float


@runtime_checkable
class Backend(Protocol):
    """A backend of the convexified planner: ``Backend(layout, options)`` (a ``Layout`` and
    the ``ConvexOptions``) builds it, ``compile()`` prepares what every solve re-uses, once
    per (scenario, options), and says how many seconds that took; then ``solve(values)``
    solves one subproblem, ``values`` named and shaped as ``layout.value_shapes()`` says,
    its objective unscaled (the backend scales it: ``objective_scale``).  An answer depends
    on its own values only (a backend that keeps a solver between calls answers as a
    fresh one would), and a solver's failure is a ``Result``, never an exception."""

    def compile(self) -> float: ...

    def solve(self, values: dict) -> Result: ...


def objective_scale(layout, values: dict) -> float:
    """Clarabel's cost scaling computed on this subproblem's own values: ``c = 1 /
    max(mean column norm of P, |q|_inf)``, clipped to ``SCALE_RANGE``.  Without it the
    subproblems, whose slack weight dwarfs the model's terms, end "almost solved" far
    more often; Clarabel's own equilibration would do this (and more), but ``update()``
    keeps the first data's."""
    q_inf, column_norms = max(layout.slack_weight, 1.0 if layout.model == "sdp" else 0.0), 0.0
    if layout.quadratic:  # the ufuncs' reductions called directly (ndarray.max and .sum wrap them in Python)
        q_inf = max(q_inf, float(np.maximum.reduce(np.abs(values["grad"]), axis=None)))
        column_norms = layout.hessian_column_norms(values["hess"]) / layout.n_x
    low, high = SCALE_RANGE
    return min(max(1.0 / max(q_inf, column_norms, 1e-300), low), high)  # a NaN stays NaN


def scale_objective(layout, values: dict):
    """The subproblem's values with its objective times ``c = objective_scale(...)``, and
    ``c``: ``grad``, ``hess`` times c, ``R`` times sqrt c, and the weights of the slacks
    (``slack_weight``) and of the traces, or for ``logdet`` of the ``-t`` (``trace_weight``:
    c, or c times ``values["stage_weight"]``, the tracking term's ``1 / scale``)."""
    c = objective_scale(layout, values)
    scaled = {**values, "slack_weight": c * layout.slack_weight, "trace_weight": c * values.get("stage_weight", 1.0)}
    if layout.quadratic:
        scaled.update(grad=c * values["grad"], hess=c * values["hess"], R=np.sqrt(c) * values["R"])
    return scaled, c


class Layout:
    """What the subproblem of one horizon problem (``spec``) and ``model`` is made of, for
    every backend.

    The condensed form (``form``): every variable but the increments is eliminated, the
    positions are linear in the increments through their Jacobian, the Hessian is dense
    in them.  Variables, in this order: the heading increments ``d`` (H*N, row-major (step,
    platform)), the clearance slacks (H*N), the hard-threat slacks (H*N*K), ``u`` (H*N)
    with ``u_i >= d_i^2``, and for the ``sdp`` model with ``objective="mse"`` the entries
    ``(t11, t12, t22)`` of each ``T_j`` of the objective's stages, with ``"logdet"``
    (``logdet`` true) for each such stage the entries ``(z11, z12, z22)`` of ``Z_j``,
    ``(l11, l21, l22)`` of the lower triangular ``L_j`` and the two ``t`` with
    ``t_i <= log (L_j)_ii``.  ``stages``: the stages in the objective (all H for
    ``stage="sum"``, the last for ``"terminal"``).  The limits are the spec's: ``phi`` the
    turn bound, ``clearance_m`` each clearance row's radius (rows (step, platform)),
    ``rho`` the keep-out radii.  Under the scenario's chance clearance (``chance``) a row's
    radius depends on the platform's direction from the predicted target, so it is a value
    of each subproblem (``bend_clear``, the tightening's coefficient ``(v T / 2) / r``,
    ``r`` the radius at the nominal point), and ``clearance_m`` is d_min's, the least.
    """

    form = "condensed"

    def __init__(self, spec, model: str):
        H, N = spec.horizon, spec.n_platforms
        self.H, self.N = H, N
        self.K = len(spec.keep_out_circles)
        self.n = n = H * N
        self.model = model
        self.stages = spec.objective_stages
        self.soft_threats = spec.soft_threats
        self.quadratic = model == "qp" or self.soft_threats  # a P in the objective
        self.logdet = model == "sdp" and spec.objective == "logdet"
        m = len(self.stages) if model == "sdp" else 0
        sizes = {"d": n, "slack": n, "threat_slack": n * self.K, "u": n,
                 "T": 0 if self.logdet else 3 * m,
                 "Z": 3 * m if self.logdet else 0, "L": 3 * m if self.logdet else 0,
                 "t": 2 * m if self.logdet else 0}
        ends = np.cumsum(list(sizes.values()))
        self.columns = {name: slice(end - size, end) for (name, size), end in zip(sizes.items(), ends)}
        self.n_x = int(ends[-1])
        self.slack_weight = spec.slack_weight
        # position j of platform n depends on its headings i <= j only
        self.cumulative = np.kron(np.tril(np.ones((H, H))), np.eye(N))  # (j, n) <- (i <= j, n)
        self.turn_of = np.eye(n) - np.eye(n, k=-N)  # (turn_of @ d)_j = d_j - d_{j-1}
        self.phi = spec.turn_limit_rad
        # |p_j(psi0 + d) - (p_j0 + Jp d)| <= (v T / 2) sum_{i<=j} d_i^2: the half-plane
        # tightened by that bound keeps the exact positions outside the circle too
        self.half_step_m = 0.5 * spec.step_m
        self.clearance_m = np.repeat(spec.clearance_radii_m(), N)
        self.chance = spec.chance
        self.rho = np.array([circle.radius_m for circle in spec.keep_out_circles])
        # rows ordered (step, platform, threat)
        self.threat_rows = np.repeat(self.cumulative, self.K, axis=0)
        self.sparsity = {"A_clear": np.nonzero(self.cumulative), "A_threat": np.nonzero(self.threat_rows)}
        if model == "sdp":  # stage j's information depends on the headings of steps i <= j only
            rows = np.kron(np.tril(np.ones((H, H))), np.ones((16, N)))
            self.sparsity["B"] = np.nonzero(rows.reshape(H, 16, n)[self.stages].reshape(-1, n))

    def value_shapes(self) -> dict:
        """The names and shapes of a subproblem's values, the one list of them: what
        ``convex_model`` computes at a nominal plan, what the CVXPY model's parameters
        and the Clarabel data are made from.  ``turn0``: the nominal plan's turns;
        ``radius``: the trust region; ``A_clear``, ``b_clear`` (and ``A_threat``,
        ``b_threat`` with hard threats): the half-planes ``A d + b >= 1``; the ``sdp``
        model's ``S``, ``C``, ``B`` (``Y_j = C_j + B_j d``), with ``logdet`` ``C``, ``B``
        and ``stage_weight`` (the tracking term's ``1 / scale``); a quadratic model's
        ``grad``, ``hess`` and ``R`` (``R' R = hess``, the clipped Hessian)."""
        n, K = self.n, self.K
        m = len(self.stages)
        shapes = {"turn0": (n,), "radius": (), "A_clear": (n, n), "b_clear": (n,)}
        if self.chance:
            shapes["bend_clear"] = (n,)
        if K:
            shapes.update(A_threat=(n * K, n), b_threat=(n * K,))
        if self.logdet:
            shapes.update(C=(4 * m, 4), B=(16 * m, n), stage_weight=())
        elif self.model == "sdp":
            shapes.update(S=(2 * m, 4), C=(4 * m, 4), B=(16 * m, n))
        if self.quadratic:
            shapes.update(grad=(n,), hess=(n, n), R=(n, n))
        return shapes

    def hessian_column_norms(self, hess: np.ndarray) -> float:
        """The sum over P's columns of their largest entry (``objective_scale``)."""
        return float(np.add.reduce(np.maximum.reduce(np.abs(hess), axis=0)))

    def bend_clear(self) -> np.ndarray:
        """The coefficients of ``u`` in the clearance rows: ``(v T / 2) / r`` cumulative,
        ``r`` each row's clearance radius (under ``chance``, d_min's: the rows take
        ``values["bend_clear"]`` instead)."""
        return self.cumulative * (self.half_step_m / self.clearance_m)[:, None]

    def bend_threat(self) -> np.ndarray:
        """The coefficients of ``u`` in the hard-threat rows: ``(v T / 2) / rho`` cumulative."""
        return self.threat_rows * np.tile(self.half_step_m / self.rho, self.n)[:, None]




class LiftedLayout:
    """The subproblem of the ``qp`` model in lifted, stage-structured form, for every
    backend: the stage states kept as variables, tied to the increments by the
    linearised dynamics, so that each row and each curvature block reads one stage
    (a KKT system banded in the stages, its factorisation linear in H).

    Variables, in this order: the heading increments ``d`` (H*N, as ``Layout``'s), the
    increments ``z`` of the curved entries of the states s_1..s_H (``n_curved`` each,
    the platform positions first, in units of ``position_unit_m``, then the covariance
    entries; s_0 is fixed by the request), the clearance slacks (H*N), the hard-threat
    slacks (H*N*K), ``u`` (H*N, ``u_i >= d_i^2``), ``e`` (H*N, ``e_j = e_{j-1} + u_j``
    platform by platform: the sums the half-planes' tightening reads) and ``y`` (H*N,
    ``y_j = R_j [z_j; d_j]``).  Rows: the gaps ``z_{j+1} = A_j z_j + B_j d_j``, the sums
    ``e`` and the ``y`` (equalities), the turn rate, the trust region, the slacks' signs
    and the tangent half-planes on the positions of each stage (nonnegative), and one
    second-order cone per increment.  The objective ``sum_j 1/2 |y_j|^2 + grad' [d; z]``
    (``R_j' R_j = W_j``, stage j's convexified curvature block, of rank N; z_0 = 0) plus
    the slacks' weight: the curvature by its factor, whose rows read one stage each, for
    a sparse factorisation several times cheaper than with the dense blocks in P.  ``gap_pattern`` (n_curved,
    n_curved + N): the entries of ``[A_j B_j]`` any stage can hold."""

    form = "lifted"
    model = "qp"
    quadratic = True
    logdet = False

    def __init__(self, spec, gap_pattern: np.ndarray, position_unit_m: float):
        H, N = spec.horizon, spec.n_platforms
        self.H, self.N, self.K = H, N, len(spec.keep_out_circles)
        self.n = n = H * N
        self.n_curved = c = gap_pattern.shape[0]
        self.block = c + N  # a stage's curvature block: (z_j, d_j)
        self.stages = spec.objective_stages
        self.soft_threats = spec.soft_threats
        sizes = {"d": n, "z": H * c, "slack": n, "threat_slack": n * self.K, "u": n, "e": n, "y": n}
        ends = np.cumsum(list(sizes.values()))
        self.columns = {name: slice(end - size, end) for (name, size), end in zip(sizes.items(), ends)}
        self.n_x = int(ends[-1])
        self.slack_weight = spec.slack_weight
        self.turn_of = np.eye(n) - np.eye(n, k=-N)  # (turn_of @ d)_j = d_j - d_{j-1}
        self.phi = spec.turn_limit_rad
        self.half_step_m = 0.5 * spec.step_m
        self.position_unit_m = position_unit_m
        self.clearance_m = np.repeat(spec.clearance_radii_m(), N)
        self.chance = spec.chance
        self.rho = np.array([circle.radius_m for circle in spec.keep_out_circles])
        self.sparsity = {"gap": np.nonzero(gap_pattern)}

    def value_shapes(self) -> dict:
        """The names and shapes of a subproblem's values: ``turn0``, ``radius`` as
        ``Layout``'s; ``a_clear``, ``b_clear`` (and ``a_threat``, ``b_threat``): the
        half-planes ``a . z_pos + b >= 1`` on each row's position increments (rows (step,
        platform[, threat])), and under ``chance`` ``bend_clear`` as ``Layout``'s; ``gap``: ``[A_j B_j]`` of each stage (H, n_curved,
        n_curved + N); ``grad`` on ``[d; z]``; ``hess``: each stage's block W_j (H, block,
        block), and ``R`` its factor (``R_j' R_j = W_j``, (H, N, block))."""
        n, K, H, c, m = self.n, self.K, self.H, self.n_curved, self.block
        shapes = {"turn0": (n,), "radius": (), "a_clear": (n, 2), "b_clear": (n,)}
        if self.chance:
            shapes["bend_clear"] = (n,)
        if K:
            shapes.update(a_threat=(n * K, 2), b_threat=(n * K,))
        shapes.update(gap=(H, c, m), grad=(n + H * c,), hess=(H, m, m), R=(H, self.N, m))  # hess: for the scale
        return shapes

    def hessian_column_norms(self, hess: np.ndarray) -> float:
        """The sum over P's columns of their largest entry: each column is in one stage's
        block (stage 0's ``z`` columns are not variables)."""
        norms = np.maximum.reduce(np.abs(hess), axis=1)  # (H, block)
        return float(np.add.reduce(norms, axis=None) - np.add.reduce(norms[0, :self.n_curved]))

    def stage_columns(self, j: int) -> np.ndarray:
        """The columns of stage j's block ``(z_j, d_j)`` (z_0 has none: -1)."""
        z, d, c, N = self.columns["z"].start, self.columns["d"].start, self.n_curved, self.N
        zc = np.arange(z + (j - 1) * c, z + j * c) if j else np.full(c, -1)
        return np.concatenate([zc, np.arange(d + j * N, d + (j + 1) * N)])

    def position_columns(self) -> np.ndarray:
        """The columns of the position increments (x, y) each half-plane row (step j,
        platform i) reads: those of s_{j+1}, (n, 2)."""
        j, i = np.divmod(np.arange(self.n), self.N)
        start = self.columns["z"].start + j * self.n_curved + 2 * i
        return np.stack([start, start + 1], axis=1)

    def bend_clear(self) -> np.ndarray:
        """The coefficient of ``e`` in each clearance row: ``(v T / 2) / r``, (n,) (under
        ``chance`` the rows take ``values["bend_clear"]``)."""
        return self.half_step_m / self.clearance_m

    def bend_threat(self) -> np.ndarray:
        """The coefficient of ``e`` in each hard-threat row: ``(v T / 2) / rho``, (n K,)."""
        return np.tile(self.half_step_m / self.rho, self.n)
