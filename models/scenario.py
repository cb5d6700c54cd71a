"""Scenarios: a frozen dataclass in SI units, validated on construction, and the
decisions every run takes from one (the threat model, the prior mean).

Every quantity inside a ``Scenario`` is SI (metres, seconds, radians, m^2).  Its file
form (the TOML loader, the unit suffixes, the plain-data form) is in
``models.scenario_files``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .clearance import CLEARANCE_MODELS, DEFAULT_CONFIDENCE, ESTIMATE, confidence_problem
from .errors import ScenarioError
from .limits import MAX_DISTANCE_M, MAX_PLATFORMS, MAX_STEPS, count_problem
from .motion import process_noise, transition_matrix
from .safety import PAPER_RULE, SAFETY_RULES
from .units import number_array_problem

MIN_START_RANGE_M = 1.0  # a platform closer than this to the target "starts on it"

# What a scenario's threats are (``Scenario.threat_model``): the paper's soft penalty of
# eq. 26 added to the cost, or keep-out circles of radius sqrt(kappa) no plan may enter.
PENALTY, KEEP_OUT = "penalty", "keep-out"
THREAT_MODELS = (PENALTY, KEEP_OUT)
# Where the filter's initial mean comes from (``Scenario.prior_mean``): the scenario's
# ``ekf_state0`` for every seed, or a draw per seed from N(target_state0, ekf_cov0).
FIXED, DRAWN = "fixed", "drawn"
PRIOR_MEANS = (FIXED, DRAWN)


def _numbers(value) -> np.ndarray:
    """``value`` as a float array; text or true/false inside it is a ``ValueError`` naming
    the element (NumPy would convert ``"2"`` and ``true``)."""
    problem = number_array_problem(value)
    if problem:
        raise ValueError(problem)
    return np.array(value, dtype=float)


def _frozen_array(value, shape=None) -> np.ndarray:
    arr = _numbers(value)
    if shape is not None and arr.shape != shape:
        raise ValueError(f"has shape {arr.shape}, expected {shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Threat:
    """A threat at ``center_m`` (2,) with risk parameter ``kappa_m2`` (eq. 26)."""

    center_m: np.ndarray
    kappa_m2: float

    def __post_init__(self):
        object.__setattr__(self, "center_m", _frozen_array(self.center_m))
        object.__setattr__(self, "kappa_m2", float(self.kappa_m2))


@dataclass(frozen=True, eq=False)
class Scenario:
    """One tracking problem, in SI units; validated on construction.

    Arrays: ``target_state0`` and ``ekf_state0`` are ``[x, xdot, y, ydot]``
    (m, m/s); ``ekf_cov0`` is 4x4 in the same units squared;
    ``target_accel_var`` and ``ekf_accel_var`` are ``(q^x, q^y)`` in m^2/s^4;
    ``platform_positions0`` is (N, 2) metres; ``platform_headings0`` is (N,)
    radians (default: each platform pointing at the initial estimate).
    ``target_turns`` (M, 3) rows ``[start_s, end_s, rate_rad_s]``: the true target
    turns at that rate in that interval (``models.motion.truth_transitions``);
    the filter keeps its nearly-constant-velocity model.
    ``safety_rule`` chooses what the safety layer does (``models.safety.apply_safety``):
    ``"paper"`` rotate for clearance, then clamp the turn; ``"recover"`` then mend a
    clearance the clamp broke where the turn limit allows; ``"viable"`` clamp, then fly
    only headings from which a full-rate backup turn keeps clearance.
    ``clearance_model`` says what the clearance is kept about: ``"estimate"`` d_min about
    the predicted target (the paper's), ``"chance"`` a radius grown by the predicted
    uncertainty along the platform-target line so that the true target is inside d_min
    with probability at most ``1 - clearance_confidence`` (``models.clearance``).
    ``threat_model`` says what the threats are: ``"penalty"`` the soft term of
    eq. 26 in the cost (the paper's), ``"keep-out"`` circles of radius sqrt(kappa)
    that a planner able to keep them does as constraints (``keep_out_threats``).
    ``prior_mean`` says where the filter starts: ``"fixed"`` at ``ekf_state0``
    for every seed (the paper's), ``"drawn"`` at a draw per seed from
    ``N(target_state0, ekf_cov0)`` (``draw_prior_mean``), the setting in which the
    posterior CRLB bounds the Monte Carlo MSE.
    """

    name: str
    dt_s: float
    steps: int
    target_state0: np.ndarray
    platform_positions0: np.ndarray
    speed_mps: float
    max_turn_rad: float
    d_min_m: float
    bearing_sigma_rad: float
    ekf_state0: np.ndarray
    ekf_cov0: np.ndarray
    target_accel_var: np.ndarray = field(default_factory=lambda: np.zeros(2))
    platform_headings0: np.ndarray | None = None
    threats: tuple[Threat, ...] = ()
    threat_weight_m2: float = 1e6
    noise_exponent: float = 0.0
    ekf_accel_var: np.ndarray = field(default_factory=lambda: np.zeros(2))
    fd_step_m: float = 1.0
    safety_rule: str = PAPER_RULE  # one of models.safety.SAFETY_RULES
    target_turns: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    threat_model: str = PENALTY  # one of THREAT_MODELS
    prior_mean: str = FIXED  # one of PRIOR_MEANS
    clearance_model: str = ESTIMATE  # one of models.clearance.CLEARANCE_MODELS
    clearance_confidence: float = DEFAULT_CONFIDENCE  # the chance model's c, a probability
    description: str = ""

    def __post_init__(self):
        _normalise(self)
        _validate(self)

    @property
    def n_platforms(self) -> int:
        return self.platform_positions0.shape[0]

    def replace(self, **changes) -> "Scenario":
        """``dataclasses.replace``, validated again."""
        return dataclasses.replace(self, **changes)


def _set(s, name, value):
    object.__setattr__(s, name, value)


def _normalise(s: Scenario) -> None:
    """Turn inputs into read-only float arrays of the documented shapes."""
    shapes = {
        "target_state0": (4,),
        "ekf_state0": (4,),
        "ekf_cov0": (4, 4),
    }
    for name, shape in shapes.items():
        _with_field(name, lambda n=name, sh=shape: _set(s, n, _frozen_array(getattr(s, n), sh)))
    for name in ("target_accel_var", "ekf_accel_var"):
        _with_field(name, lambda n=name: _set(s, n, _frozen_array(np.broadcast_to(_numbers(getattr(s, n)), (2,)))))
    _with_field("target_turns", lambda: _set(s, "target_turns", _turns(s.target_turns)))
    _with_field("platform_positions0", lambda: _set(s, "platform_positions0", _positions(s.platform_positions0)))
    n = s.platform_positions0.shape[0]
    if s.platform_headings0 is None:
        d = s.ekf_state0[[0, 2]] - s.platform_positions0
        _set(s, "platform_headings0", _frozen_array(np.arctan2(d[:, 1], d[:, 0])))
    else:
        _with_field("platform_headings0", lambda: _set(s, "platform_headings0", _frozen_array(s.platform_headings0, (n,))))
    for name in ("dt_s", "speed_mps", "max_turn_rad", "d_min_m", "bearing_sigma_rad",
                 "threat_weight_m2", "noise_exponent", "fd_step_m", "clearance_confidence"):
        _with_field(name, lambda n=name: _set(s, n, _scalar(getattr(s, n))))
    _with_field("steps", lambda: _set(s, "steps", _whole(s.steps)))
    _with_field("threats", lambda: _set(s, "threats", tuple(_threat(t) for t in s.threats)))


def _with_field(name, fn):
    try:
        fn()
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ScenarioError):
            raise
        raise ScenarioError(name, str(exc)) from None


def _positions(value) -> np.ndarray:
    arr = _frozen_array(value)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1:
        raise ValueError(f"has shape {arr.shape}, expected (N, 2) with N >= 1")
    return arr


def _turns(value) -> np.ndarray:
    arr = _numbers(value)
    if arr.size == 0:
        arr = arr.reshape(0, 3)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"has shape {arr.shape}, expected (M, 3) rows [start_s, end_s, rate_rad_s]")
    arr.setflags(write=False)
    return arr


def _scalar(value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"must be a number, got {value!r}")
    return float(value)


def _whole(value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"must be a whole number, got {value!r}")
    return int(value)


def _threat(value) -> Threat:
    if isinstance(value, Threat):
        return value
    if isinstance(value, dict):
        return Threat(**value)
    raise ValueError(f"each threat must be a table with center_m and kappa_m2, got {value!r}")


def _check(ok: bool, name: str, problem: str) -> None:
    if not ok:
        raise ScenarioError(name, problem)


def _validate(s: Scenario) -> None:
    """Reject what no tracking problem can mean; each failure names its field."""
    for name in ("target_state0", "ekf_state0", "ekf_cov0", "target_accel_var", "ekf_accel_var",
                 "platform_positions0", "platform_headings0", "dt_s", "speed_mps", "max_turn_rad",
                 "d_min_m", "bearing_sigma_rad", "threat_weight_m2", "noise_exponent", "fd_step_m"):
        _check(bool(np.all(np.isfinite(getattr(s, name)))), name, "is not finite (NaN or inf)")
    for name in ("dt_s", "speed_mps", "d_min_m", "bearing_sigma_rad", "fd_step_m"):
        _check(getattr(s, name) > 0, name, f"must be positive, got {getattr(s, name)}")
    _check(0 < s.max_turn_rad <= math.pi, "max_turn_rad",
           f"must lie in (0, pi] rad, got {s.max_turn_rad}")
    _check(count_problem(s.steps, MAX_STEPS) is None, "steps", str(count_problem(s.steps, MAX_STEPS)))
    _check(s.n_platforms <= MAX_PLATFORMS, "platform_positions0",
           f"at most {MAX_PLATFORMS} platforms, got {s.n_platforms}")
    _check(s.noise_exponent >= 0, "noise_exponent", f"must be >= 0, got {s.noise_exponent}")
    _check(s.threat_weight_m2 >= 0, "threat_weight_m2", f"must be >= 0, got {s.threat_weight_m2}")
    for name in ("target_accel_var", "ekf_accel_var"):
        v = getattr(s, name)
        _check(bool(np.all(v >= 0)), name, f"a variance cannot be negative, got {v.tolist()}")
    _check(confidence_problem(s.clearance_confidence) is None, "clearance_confidence",
           str(confidence_problem(s.clearance_confidence)))
    for name, allowed in (("safety_rule", SAFETY_RULES), ("threat_model", THREAT_MODELS),
                          ("prior_mean", PRIOR_MEANS), ("clearance_model", CLEARANCE_MODELS)):
        value = getattr(s, name)
        _check(isinstance(value, str) and value in allowed, name,
               f"must be one of {', '.join(repr(r) for r in allowed)}, got {value!r:.60}")
    _check_covariance(s.ekf_cov0)
    _check_turns(s.target_turns)
    for i, t in enumerate(s.threats):
        _check(t.center_m.shape == (2,), f"threats[{i}].center_m", f"has shape {t.center_m.shape}, expected (2,)")
        _check(bool(np.all(np.isfinite(t.center_m))), f"threats[{i}].center_m", "is not finite")
        _check(t.kappa_m2 > 0 and math.isfinite(t.kappa_m2), f"threats[{i}].kappa_m2",
               f"must be positive, got {t.kappa_m2}")
    _check_computable(s)
    _check_starts(s)


def _check_turns(turns: np.ndarray) -> None:
    """Each turn finite, ``0 <= start_s < end_s`` and at most pi rad/s; no two overlapping
    (a step inside both would have two rates, and the later row would silently win)."""
    for i, (start, end, rate) in enumerate(turns):
        _check(bool(np.all(np.isfinite([start, end, rate]))), f"target_turns[{i}]", "is not finite")
        _check(0 <= start < end, f"target_turns[{i}]", f"needs 0 <= start_s < end_s, got {start} and {end}")
        _check(abs(rate) <= math.pi, f"target_turns[{i}]", f"a turn rate above pi rad/s, got {rate}")
    order = np.argsort(turns[:, 0], kind="stable")
    for a, b in zip(order[:-1], order[1:]):
        _check(turns[b, 0] >= turns[a, 1], f"target_turns[{b}]",
               f"[{turns[b, 0]:g}, {turns[b, 1]:g}) s overlaps target_turns[{a}]'s [{turns[a, 0]:g}, "
               f"{turns[a, 1]:g}) s; give each step one turn rate")


def _check_starts(s: Scenario) -> None:
    """Every platform starts clear: at least ``MIN_START_RANGE_M`` from the target and the
    filter's initial mean (a bearing from there is undefined), outside ``d_min`` of the
    true target and of the prior mean ``ekf_state0`` when every run starts there
    (``prior_mean = "fixed"``; a drawn mean is centred on the truth), and outside every
    threat's keep-out radius sqrt(kappa) (eq. 26 divides by zero at its centre; a random
    geometry family redraws such a start)."""
    p = s.platform_positions0
    centres = [("target_state0", s.target_state0)] + ([("ekf_state0", s.ekf_state0)] if s.prior_mean == FIXED else [])
    for label, state in (("target_state0", s.target_state0), ("ekf_state0", s.ekf_state0)):
        r = np.hypot(*(p - state[[0, 2]]).T)
        i = int(np.argmin(r))
        _check(r[i] >= MIN_START_RANGE_M, "platform_positions0",
               f"platform {i} starts on the target ({r[i]:.3g} m from {label}; need >= {MIN_START_RANGE_M} m)")
    for label, state in centres:
        r = np.hypot(*(p - state[[0, 2]]).T)
        i = int(np.argmin(r))
        _check(r[i] >= s.d_min_m, "platform_positions0",
               f"platform {i} starts {r[i]:.4g} m from {label}, inside d_min = {s.d_min_m:g} m (the clearance "
               "would be broken before any planner acts)")
    for j, t in enumerate(s.threats):
        radius = max(math.sqrt(t.kappa_m2), MIN_START_RANGE_M)
        r = np.hypot(*(p - t.center_m).T)
        i = int(np.argmin(r))
        _check(r[i] >= radius, f"threats[{j}]", f"platform {i} starts {r[i]:.3g} m from the threat's centre, "
               f"inside its keep-out radius sqrt(kappa) = {radius:.3g} m")


def _check_computable(s: Scenario) -> None:
    """Refuse finite values the loop cannot compute with: every distance a run can reach
    stays within ``MAX_DISTANCE_M``, and the noise variance, the information a bearing
    carries, the predicted covariances and the threat penalty stay finite floats over
    the ranges a run can see (1 m up to twice that distance) for all its steps."""
    K = s.steps
    with np.errstate(all="ignore"):
        reach = _reach(s, np.float64(s.dt_s) * K)
    for name, metres in reach:
        _check(metres <= MAX_DISTANCE_M, name, f"reaches {metres:.3g} m in a run (with dt_s = {s.dt_s:g} s "
               f"and {K} steps); at most {MAX_DISTANCE_M:g} m")
    extent = 2.0 * max(metres for _, metres in reach)
    ranges = np.array([MIN_START_RANGE_M, extent])
    with np.errstate(all="ignore"):
        powers = np.power(ranges, s.noise_exponent)
        variances = np.float64(s.bearing_sigma_rad) ** 2 * powers
        information = 1.0 / (variances * ranges**2)
        F = transition_matrix(s.dt_s)
        spread = F @ s.ekf_cov0 @ F.T * float(K) ** 2 + process_noise(s.dt_s, s.ekf_accel_var) * float(K) ** 3
        penalty = np.float64(s.threat_weight_m2) * s.n_platforms * sum(max(t.kappa_m2, 1.0) for t in s.threats)
        inverse = np.linalg.inv(s.ekf_cov0)
    computable = [
        ("noise_exponent", np.isfinite(powers).all(), "range^noise_exponent"),
        ("bearing_sigma_rad", np.isfinite(variances).all() and (variances > 1e-300).all()
         and np.isfinite(information).all(), "the bearing noise variance or the information of a bearing"),
        ("ekf_cov0", np.isfinite(spread).all() and np.isfinite(inverse).all(),
         "the filter's covariance over the run (from ekf_cov0, ekf_accel_var, dt_s and steps)"),
        ("threat_weight_m2", np.isfinite(penalty), "the threat penalty"),
    ]
    for name, ok, what in computable:
        _check(bool(ok), name, f"{what} is not a finite number with these values (too large or too small)")


def _reach(s: Scenario, duration_s) -> list[tuple[str, float]]:
    """How far from the origin each field can take a run lasting ``duration_s`` (m), by
    field: start positions, distance flown, the target's travel (and six standard
    deviations of its random walk), the prior's spread, the clearance, the threats and
    the finite-difference step."""
    q = np.float64(s.target_accel_var.max())
    cov = np.diag(s.ekf_cov0)
    reach = [("platform_positions0", np.abs(s.platform_positions0).max()),
             ("speed_mps", s.speed_mps * duration_s), ("d_min_m", s.d_min_m), ("fd_step_m", s.fd_step_m),
             ("target_accel_var", 6.0 * np.sqrt(q * s.dt_s * duration_s**3)),
             ("ekf_cov0", np.sqrt(cov[[0, 2]].max()) + np.sqrt(cov[[1, 3]].max()) * duration_s)]
    for name in ("target_state0", "ekf_state0"):
        x = getattr(s, name)
        reach.append((name, np.abs(x[[0, 2]]).max() + np.abs(x[[1, 3]]).max() * duration_s))
    reach += [(f"threats[{i}]", np.abs(t.center_m).max() + np.sqrt(t.kappa_m2)) for i, t in enumerate(s.threats)]
    return [(name, float(metres)) for name, metres in reach]


def _check_covariance(P: np.ndarray) -> None:
    _check(bool(np.allclose(P, P.T, rtol=1e-9, atol=0.0)), "ekf_cov0", "is not symmetric")
    _check(bool(np.all(np.diag(P) >= 0)), "ekf_cov0",
           f"a variance cannot be negative, diagonal is {np.diag(P).tolist()}")
    _check(bool(np.linalg.eigvalsh(P).min() > 0), "ekf_cov0", "is not positive definite")


# ---------------------------------------------------------------- threats and prior


def keep_out_threats(scenario: Scenario, override: bool | None = None) -> bool:
    """Whether a planner keeps ``scenario``'s threats as keep-out circles of radius
    sqrt(kappa) (constraints) rather than as eq. 26's penalty: ``override`` when it is
    ``True`` or ``False`` (a planner's ``hard_threats`` option), else the scenario's
    ``threat_model``.  False for a scenario without threats.  The one decision every
    planner that can keep threats out makes."""
    if not scenario.threats:
        return False
    if override is None:
        return scenario.threat_model == KEEP_OUT
    return bool(override)


def draw_prior_mean(scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
    """The filter's initial mean ``x_{0|-1}`` (4,) of one run: ``ekf_state0`` under
    ``prior_mean = "fixed"`` (``rng`` untouched); under ``"drawn"``
    ``target_state0 + L n`` with ``L L' = ekf_cov0`` (Cholesky) and ``n`` four standard
    normals from ``rng``, so the initial error ``x_{0|-1} - x_0`` is N(0, ekf_cov0),
    as the prior says (eq. 12)."""
    if scenario.prior_mean == FIXED:
        return np.array(scenario.ekf_state0, dtype=float)
    L = np.linalg.cholesky(scenario.ekf_cov0)
    return np.asarray(scenario.target_state0, dtype=float) + L @ rng.standard_normal(4)
