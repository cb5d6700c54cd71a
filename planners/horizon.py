"""The receding-horizon problem, defined once: the options every horizon planner shares,
``HorizonSpec`` (one value per scenario and options: the tightened limits, every margin
applied here and nowhere else, the objective, the stages, the threats and the parameter
vector's layout) and ``HorizonPlanner``, the planners' base.

The problem itself, in CasADi symbols, is ``planners.horizon_nlp.single_shooting_problem``
and ``planners.stages.stage_problem``: sibling transcriptions of one spec, each returning
a ``HorizonNLP``.  ``planners.nlp`` and ``planners.convex`` stand on these modules, never
on each other."""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from models import InputError
from models.clearance import clearance_quantile, clearance_radius
from models.limits import MAX_HORIZON
from models.ops import NUMPY
from models.options import option
from models.scenario import keep_out_threats

from .base import FALLBACK, Plan, Planner, PlanRequest
from .greedy import GreedyPlanner
from .heading_plans import anchor, turn_limited
from .problem_cache import ProblemCache

# The problem's turn and clearance limits sit this far (relative) inside the shared
# safety layer's, so that a solution to the solver's tolerance never needs its help.
CONSTRAINT_MARGIN = 1e-6
# A real-time iteration meets the clearance only to first order (one linearisation per step):
# its clearance radius sits this much further out, so the second-order error stays outside d_min.
RTI_CLEARANCE_MARGIN = 1e-3
SLACK_USED = 1e-6  # a clearance slack above this (relative to d_min^2) counts as used
FIRST_GUESS = "greedy heading held"  # HorizonPlanner.first_guess, by its name in the diagnostics
SHIFTED_PLAN = "shifted previous plan"  # the warm start of every later step
OBJECTIVES = ("mse", "logdet")
STAGES = ("sum", "terminal")


@dataclass(frozen=True)
class HorizonOptions:
    """The options every receding-horizon planner has; a planner's own ``Options``
    extend these and call ``check`` with their own conditions.  ``spec(scenario)`` is
    the problem they ask for."""

    horizon: int = option(5, "headings planned ahead, H", at_least=1, at_most=MAX_HORIZON)
    hard_threats: bool | None = option(None, "keep-out circles of radius sqrt(kappa) (true) or eq. 26 (false) "
                                       "instead of the scenario's threat_model (left out)")
    slack_weight: float = option(100.0, "exact (L1) penalty on the clearance slack, in scaled objective units",
                                 above=0.0, at_most=1e6)  # docs/planners.md says why
    objective: str = option("mse", '"mse" (trace of the position block, eq. 15) or "logdet" (D-optimal)')
    stage: str = option("sum", '"sum" over the horizon or "terminal" (last step only)')

    def spec(self, scenario) -> HorizonSpec:
        """The horizon problem these options ask for on ``scenario``; a planner whose
        solver meets the constraints to first order only, or that inflates the
        clearance, overrides this to say so (``horizon_spec``'s keywords)."""
        return horizon_spec(scenario, self)

    def check(self, planner: str, own: list) -> None:
        """``InputError`` naming ``planner`` for the first failed ``(ok, message)``."""
        shared = [
            (isinstance(self.horizon, int) and not isinstance(self.horizon, bool) and self.horizon >= 1,
             f"horizon must be an integer >= 1, got {self.horizon!r}"),
            (self.hard_threats is None or isinstance(self.hard_threats, bool),
             f"hard_threats must be true or false (or left out for the scenario's threat_model), "
             f"got {self.hard_threats!r}"),
            (self.slack_weight > 0, f"slack_weight must be positive, got {self.slack_weight!r}"),
            (self.objective in OBJECTIVES, f"objective must be 'mse' or 'logdet', got {self.objective!r}"),
            (self.stage in STAGES, f"stage must be 'sum' or 'terminal', got {self.stage!r}"),
        ]
        for ok, message in shared + own:
            if not ok:
                raise InputError(f"planner {planner}: {message}")


# ------------------------------------------------------------------ the parameters


def parameter_slots(n_platforms: int) -> tuple:
    """The horizon problems' parameters, in the order of their vector: ``(name, shape,
    what it is)``; a matrix enters the vector column-major (CasADi's ``vec``)."""
    n = n_platforms
    return (("positions_m", (2 * n,), "p_k, [x_1, y_1, x_2, ...], m"),
            ("last_headings_rad", (n,), "the headings flown into p_k (the turn rate's reference)"),
            ("target_mean", (4,), "x_{k|k}"),
            ("target_covariance", (4, 4), "P_{k|k}"),
            ("tracking_scale", (), "the tracking term's divisor: the objective's stages times the predicted "
                                   "MSE (mse), or the stages (logdet)"),
            ("predicted_mse_m2", (), "tr_pos P_{k+1|k}, m^2: the soft threats' divisor and the lifted "
                                     "covariance's unit"))


class Parameters:
    """A horizon problem's parameters as CasADi symbols (``ParameterLayout.symbols``):
    one attribute per slot, shaped as the slot, and ``vector``, all of them stacked."""

    def __init__(self, vector, symbols: dict):
        self.vector = vector
        self.__dict__.update(symbols)


@dataclass(frozen=True)
class ParameterLayout:
    """The one definition of the horizon problems' parameter vector (``parameter_slots``):
    ``symbols()`` builds it in CasADi, ``pack(values)`` fills it from named values,
    ``read(vector, name)`` reads one slot back, ``slice(name)`` says where it is."""

    n_platforms: int

    @functools.cached_property
    def slots(self) -> tuple:
        return parameter_slots(self.n_platforms)

    @functools.cached_property
    def _orders(self) -> tuple:  # (name, the order a slot's value is flattened in)
        return tuple((name, "F" if len(shape) == 2 else "C") for name, shape, _ in self.slots)

    def slice(self, name: str) -> slice:
        start = 0
        for slot, shape, _ in self.slots:
            size = int(np.prod(shape, dtype=int))
            if slot == name:
                return slice(start, start + size)
            start += size
        raise KeyError(f"no parameter slot {name!r}")

    @property
    def size(self) -> int:
        return sum(int(np.prod(shape, dtype=int)) for _, shape, _ in self.slots)

    def symbols(self) -> Parameters:
        import casadi as ca

        symbols = {name: ca.SX.sym(name, *shape) if shape else ca.SX.sym(name) for name, shape, _ in self.slots}
        return Parameters(ca.vertcat(*[ca.vec(s) for s in symbols.values()]), symbols)

    def pack(self, values: dict) -> np.ndarray:
        """The vector of ``values`` (name -> an array of the slot's shape, or of its size; a
        number for a scalar slot)."""
        parts = []
        for name, order in self._orders:
            value = values[name]
            parts.append(value.ravel(order) if isinstance(value, np.ndarray) else (value,))
        return np.concatenate(parts)

    def read(self, vector: np.ndarray, name: str) -> np.ndarray:
        """Slot ``name`` of a parameter vector, in its shape."""
        shape = dict((slot, shape) for slot, shape, _ in self.slots)[name]
        return np.reshape(vector[self.slice(name)], shape, order="F")


# ------------------------------------------------------------------ the spec


class Circle(NamedTuple):
    """A keep-out circle of the horizon problem: its centre, its tightened radius, and
    that radius squared as the NLP's rows divide by it (``kappa (1 + margin)^2``, the
    same circle to rounding)."""

    centre_m: np.ndarray
    radius_m: float
    radius_m2: float


@dataclass(frozen=True, eq=False)
class HorizonSpec:
    """The receding-horizon problem of one scenario and options (``horizon_spec``), what
    every transcription and every horizon planner reads, so that each limit and margin
    is computed once.

    ``turn_limit_rad`` is the turn bound of the problem's rows, ``keep_out_circles`` the
    hard threats' circles (none when threats are soft: ``soft_threats`` says whether
    eq. 26's penalty is in the objective), ``slack_used`` the clearance slack above which
    a plan counts as having used it (relative to the radius squared), ``parameters`` the
    parameter vector's layout.  The clearance radius is read through
    ``clearance_radius_m`` alone (``clearance_radii_m`` its NumPy values over a plan): the
    one place every clearance row, lift and half-plane of every horizon problem takes it
    from.  Under the scenario's ``clearance_model = "chance"`` (``clearance_z > 0``) it is
    the chance radius of ``models.clearance`` about each stage's predicted target, with the
    predicted position covariance ``P_{k+1|k}`` held over the horizon (docs/planners.md
    says why held); under ``"estimate"``, d_min.  ``clearance_base_m`` is d_min (inflated
    with ``inflate_clearance``) and ``clearance_margin`` the relative margin both get."""

    horizon: int
    n_platforms: int
    step_m: float  # v T, the distance of one step
    objective: str
    stage: str
    slack_weight: float
    turn_limit_rad: float
    tightened_d_min_m: float  # clearance_base_m (1 + clearance_margin); read through clearance_radius_m
    hard_threats: bool
    keep_out_circles: tuple
    soft_threats: bool
    slack_used: float
    parameters: ParameterLayout
    clearance_base_m: float = 0.0
    clearance_margin: float = 0.0
    clearance_z: float = 0.0  # the chance model's z = Phi^-1(c); 0 under "estimate"

    @property
    def chance(self) -> bool:
        """Whether the clearance radius is the chance model's (``clearance_z > 0``)."""
        return self.clearance_z > 0.0

    @property
    def n_headings(self) -> int:
        """H N: the headings of a plan."""
        return self.horizon * self.n_platforms

    @property
    def objective_stages(self) -> list:
        """The stages j (steps k+j+1) whose values enter the objective."""
        return list(range(self.horizon)) if self.stage == "sum" else [self.horizon - 1]

    def clearance_radius_m(self, j: int, offset_m=None, covariance_m2=None, ops=NUMPY):
        """The radius of stage j's clearance circle about the predicted target
        ``F^(j+1) x_{k|k}`` (the positions of step k+j+1), m, with the margin.  Under
        ``"estimate"``: d_min (inflated when asked), the same number at every stage
        (``offset_m`` and ``covariance_m2`` unused).  Under ``"chance"``: ``(d_min + z
        sigma_n) (1 + margin)`` (``models.clearance.clearance_radius``) for positions at
        ``offset_m = (dx, dy)`` from the centre, ``sigma_n`` the standard deviation of the
        predicted position covariance ``covariance_m2 = (var_xx, cov_xy, var_yy)`` (m^2; the
        same ``P_{k+1|k}`` at every stage, held) along that line; elementwise in ``ops``,
        NumPy arrays or CasADi symbols."""
        if not self.chance:
            return self.tightened_d_min_m
        (dx, dy), (var_xx, cov_xy, var_yy) = offset_m, covariance_m2
        radius = clearance_radius(ops, dx, dy, var_xx, cov_xy, var_yy, self.clearance_base_m, self.clearance_z)
        return radius * (1.0 + self.clearance_margin)

    def clearance_radii_m(self, request: PlanRequest | None = None, positions_m=None) -> np.ndarray:
        """``clearance_radius_m(j)`` for j = 0..H-1 on NumPy values: (H,) under
        ``"estimate"``; under ``"chance"``, with ``request`` and planned ``positions_m``
        (H, N, 2), the radius of each (H, N) about ``clearance_centres(request)`` with the
        request's predicted covariance.  Without them under ``"chance"``: (H,) of d_min's
        tightened radius, the least the chance radius can be."""
        if not self.chance or request is None:
            return np.full(self.horizon, self.tightened_d_min_m)
        offset = np.asarray(positions_m, dtype=float) - self.clearance_centres(request)[:, None, :]
        return self.clearance_radius_m(0, (offset[..., 0], offset[..., 1]), held_covariance(request.predicted.P))

    def parameter_vector(self, request: PlanRequest) -> np.ndarray:
        """The parameter values of ``request`` (``parameters``'s layout); the scales make
        the objective about 1 whatever the MSE."""
        mse_m2 = request.cost.predicted_mse(request.predicted)
        stages = self.horizon if self.stage == "sum" else 1
        return self.parameters.pack({
            "positions_m": request.positions_m, "last_headings_rad": request.headings_rad,
            "target_mean": request.posterior.x, "target_covariance": request.posterior.P,
            "tracking_scale": stages * (mse_m2 if self.objective == "mse" else 1.0), "predicted_mse_m2": mse_m2})

    def clearance_centres(self, request: PlanRequest) -> np.ndarray:
        """The predicted target positions ``F^j x_{k|k}``, j = 1..H (H, 2): the clearance centres."""
        x, out = request.predicted.x, [request.predicted.position]
        for _ in range(self.horizon - 1):
            x = request.cost.F @ x
            out.append(x[[0, 2]])
        return np.array(out)


def held_covariance(P_m2) -> tuple:
    """``(var_xx, cov_xy, var_yy)`` of a 4x4 state covariance in the (x, vx, y, vy) order
    (NumPy or CasADi): its position block, as ``clearance_radius_m`` takes it."""
    return P_m2[0, 0], P_m2[0, 2], P_m2[2, 2]


def inflated_clearance(d_min_m: float, step_m: float) -> float:
    """Radius whose waypoints keep the straight legs between them outside ``d_min_m``.

    Two consecutive waypoints on a circle of radius ``d`` joined by a leg of
    length ``L`` bring the leg's midpoint to ``sqrt(d^2 - L^2/4)`` from the
    centre; ``d = sqrt(d_min^2 + L^2/4)`` keeps it at ``d_min``.  (Our own
    chord-sagitta derivation, standing in for Dogancay 2012, eqs. 48-50.)
    """
    return float(np.sqrt(d_min_m**2 + step_m**2 / 4.0))


def horizon_spec(scenario, options: HorizonOptions, *, first_order: bool = False,
                 inflate_clearance: bool = False) -> HorizonSpec:
    """The spec of ``scenario`` under ``options``.  The turn bound sits
    ``CONSTRAINT_MARGIN`` inside the scenario's; the clearance and keep-out radii
    ``CONSTRAINT_MARGIN`` outside (``RTI_CLEARANCE_MARGIN`` with ``first_order``, for a
    solver that meets them to first order only, whose ``slack_used`` then means entering
    the true circle); ``inflate_clearance``: the clearance radius keeps the legs between
    waypoints outside d_min (``inflated_clearance``).  The scenario's clearance model
    sets ``clearance_z`` (``models.clearance.clearance_quantile``: 0 under ``"estimate"``)."""
    margin = RTI_CLEARANCE_MARGIN if first_order else CONSTRAINT_MARGIN
    step_m = scenario.speed_mps * scenario.dt_s
    d_min = inflated_clearance(scenario.d_min_m, step_m) if inflate_clearance else scenario.d_min_m
    hard = keep_out_threats(scenario, options.hard_threats)
    circles = tuple(Circle(t.center_m, np.sqrt(t.kappa_m2) * (1.0 + margin), t.kappa_m2 * (1.0 + margin) ** 2)
                    for t in (scenario.threats if hard else ()))
    return HorizonSpec(
        horizon=options.horizon, n_platforms=scenario.n_platforms, step_m=step_m, objective=options.objective,
        stage=options.stage, slack_weight=options.slack_weight,
        turn_limit_rad=scenario.max_turn_rad * (1.0 - CONSTRAINT_MARGIN), tightened_d_min_m=d_min * (1.0 + margin),
        hard_threats=hard, keep_out_circles=circles, soft_threats=bool(scenario.threats) and not hard,
        slack_used=(1.0 + margin) ** 2 - 1.0 + SLACK_USED if first_order else SLACK_USED,
        parameters=ParameterLayout(scenario.n_platforms), clearance_base_m=d_min, clearance_margin=margin,
        clearance_z=clearance_quantile(scenario))


# ------------------------------------------------------------------ the planner base


class HorizonPlanner(Planner, abstract=True):
    """Base of the receding-horizon planners: ``reset`` fetches the built problem from
    the class's ``cache`` (a ``ProblemCache`` whose problems carry their ``spec``) as
    ``problem``, its spec as ``spec``, and starts a fresh greedy planner (the first
    step's guess and the fallback); subclasses implement ``plan``."""

    Options = HorizonOptions
    cache: ProblemCache

    def reset(self, scenario, seed: int = 0) -> None:
        self.problem = self.cache.get(scenario, self.options)  # this thread's, shared with its other instances
        self.spec: HorizonSpec = self.problem.spec
        self._previous = None  # what the last successful plan leaves for the next step
        self._greedy = GreedyPlanner()
        self._greedy.reset(scenario, seed)

    def greedy_heading(self, request: PlanRequest) -> np.ndarray:
        """The greedy planner's heading for ``request`` (the first guess's, and a fallback)."""
        return self._greedy.plan(request).headings_rad

    def first_guess(self, request: PlanRequest) -> tuple[np.ndarray, str]:
        """The plan (H, N) every horizon planner starts from when it has no previous plan,
        and its name for the diagnostics: the greedy heading, turn-clamped to the
        problem's bound, held over the horizon, anchored at the last headings.  (A
        greedy rollout, the greedy step repeated along its own predicted path, can start a
        loop that warm starts then keep; holding the first heading does not;
        docs/planners.md.)"""
        heading = turn_limited(self.greedy_heading(request), request.headings_rad, self.spec.turn_limit_rad)
        psi = np.tile(heading, (self.options.horizon, 1))
        return anchor(psi, request.headings_rad), FIRST_GUESS

    def fallback_plan(self, heading: np.ndarray, source: str, start: float, iterations: int = 0,
                       **diagnostics) -> Plan:
        """The ``fallback`` answer: ``heading`` flown, no objective, ``source`` said (the
        diagnostics' ``fallback``), ``start`` the ``time.perf_counter()`` of the plan's start."""
        return Plan(heading, FALLBACK, float("nan"), None, iterations, time.perf_counter() - start,
                    {"fallback": source, **diagnostics})
