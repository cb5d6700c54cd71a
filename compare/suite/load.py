"""Comparison suites: a TOML file naming scenarios, planners, horizons and seeds,
resolved once into the list of runs it asks for.

A suite file (or the name of one shipped in ``compare/suite/shipped``)::

    name = "quick"
    seeds = "0:8"                  # a half-open range, or a list [0, 3, 7]
    steps = 40                     # default: each scenario's own
    horizons = [1, 2, 5]           # for every planner whose Options has `horizon`
    baseline = "greedy"            # the planner of the paired differences
    divergence_m = 1000.0          # a run has diverged at k when |x^_{k|k} - x_k| > this
    scenarios = ["paper-a", "my-scenario.toml",
                 { name = "paper-a-slow", base = "paper-a", speed_mps = 20.0 }]
    safety_rule = "recover"        # optional: every scenario's safety rule replaced
    clearance_model = "chance"     # optional: every scenario's clearance model replaced
    clearance_confidence = 0.99    # optional: and its confidence

    [[planners]]
    name = "greedy"

    [[planners]]
    name = "nlp"
    label = "nlp-ipopt"            # optional, for two configurations of one planner
    options = { solver = "ipopt" }

    [[planners]]
    name = "lattice"
    horizons = [1, 2]              # its own horizons instead of the suite's

    [[families]]                   # a scenario drawn per geometry seed (models.family)
    name = "approach"              # its scenarios are approach-g0, approach-g1, ...
    base = "emitter-approach"
    geometries = "0:50"
    target_range_km = [7.0, 13.0]
    target_bearing_deg = [-30.0, 30.0]
    platform_spacing_km = [1.0, 3.0]
    platform_heading_deg = [-30.0, 30.0]
    threat_along = [0.3, 0.7]
    threat_across_km = [-2.0, 2.0]

The suite it resolves into, and each run's ``RunSpec``, are ``compare.suite.model``'s.
"""

from __future__ import annotations

import dataclasses
import json
import math
from importlib import resources
from pathlib import Path

from models import InputError
from models.clearance import CLEARANCE_MODELS, confidence_problem
from models.estimators import DEFAULT_ESTIMATOR, ESTIMATORS, make_estimator
from models.limits import MAX_ROWS, MAX_STEPS, count_problem
from models.safety import SAFETY_RULES
from models.tomlfile import TomlError, is_file, read_toml
from planners import planner_class, planner_names

from ..simulate import noise_scale_problem
from .model import (LABEL_RULE, EstimatorEntry, PlannerEntry, Suite, SuiteError, horizon_problem, label_ok,
                          seed_list, threat_models_problem)
from .scenarios import family_entries, scenario_entry

SUITE_KEYS = {"name", "description", "seeds", "steps", "horizons", "baseline", "divergence_m",
              "divergence_km", "noise_scale", "safety_rule", "clearance_model", "clearance_confidence",
              "scenarios", "families", "planners", "estimators"}
# the scenario fields a suite (or run's --safety-rule, --clearance-model) may replace in every
# scenario, with the check of a value: why it is not one, or None
OVERRIDES = {
    "safety_rule": lambda v: _choice_problem(v, SAFETY_RULES),
    "clearance_model": lambda v: _choice_problem(v, CLEARANCE_MODELS),
    "clearance_confidence": confidence_problem,
}
PLANNER_KEYS = {"name", "label", "options", "horizons"}


# ---------------------------------------------------------------- planners


def _planner_entry(entry, i: int, source: str, horizons: tuple) -> PlannerEntry:
    where = f"planners[{i}]"
    if isinstance(entry, str):
        entry = {"name": entry}
    if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
        raise SuiteError(source, where, f"must be a table with name = \"<planner>\", got {entry!r}")
    unknown = sorted(set(entry) - PLANNER_KEYS)
    if unknown:
        raise SuiteError(source, where, f"unknown key {unknown[0]!r} (keys: {', '.join(sorted(PLANNER_KEYS))})")
    name = entry["name"]
    options = entry.get("options", {})
    if not isinstance(options, dict):
        raise SuiteError(source, f"{where} ({name}).options", f"must be a table, got {options!r}")
    try:
        cls = planner_class(name)
    except InputError as exc:
        registered = ", ".join(planner_names())
        if name in str(exc) and "unknown planner" in str(exc):
            raise SuiteError(source, where, f"planner {name!r} is not registered here "
                             f"(registered: {registered}; or give module:Class)") from None
        raise SuiteError(source, where, str(exc)) from None
    label = entry.get("label", cls.name or name.rpartition(":")[2])
    if not label_ok(label):
        raise SuiteError(source, f"{where} ({name}).label",
                         f"must be {LABEL_RULE}, got {label!r:.80}")
    takes = "horizon" in {f.name for f in dataclasses.fields(cls.Options)}
    if "horizons" in entry:  # this planner's own horizons instead of the suite's
        if not takes:
            raise SuiteError(source, f"{where} ({label}).horizons", f"planner {name!r} takes no horizon")
        if "horizon" in options:
            raise SuiteError(source, f"{where} ({label}).horizons", "give horizons or options.horizon, not both")
        horizons = _horizon_list(entry["horizons"], source, f"{where} ({label}).horizons")
    if "horizon" in options:
        if not takes:
            raise SuiteError(source, f"{where} ({label}).options", f"planner {name!r} takes no horizon")
        _check_horizon(options["horizon"], source, f"{where} ({label}).options.horizon")
        plan_horizons = (options["horizon"],)
        options = {k: v for k, v in options.items() if k != "horizon"}
    elif takes and horizons:
        plan_horizons = horizons
    elif takes:  # no horizons in the suite: the planner's default, recorded as such
        default = next(f for f in dataclasses.fields(cls.Options) if f.name == "horizon").default
        plan_horizons = (default,)
    else:
        plan_horizons = (None,)
    for h in plan_horizons:  # the planner validates its own options, once, here
        try:
            planner = cls(**options) if h is None else cls(**options, horizon=h)
        except InputError as exc:
            raise SuiteError(source, f"{where} ({label})", str(exc)) from None
        except (TypeError, ValueError) as exc:
            raise SuiteError(source, f"{where} ({label})", f"bad options {options}: {exc}") from None
    # the defaults too: a changed default makes a different suite, and a store refuses it
    defaults = {k: v for k, v in dataclasses.asdict(planner.options).items() if k != "horizon"}
    defaults = json.loads(json.dumps(defaults, default=repr))
    honours = getattr(cls, "threat_models", None)
    if threat_models_problem(honours):
        raise SuiteError(source, f"{where} ({label})", f"the planner's threat_models {threat_models_problem(honours)}")
    return PlannerEntry(label, name, dict(options), tuple(plan_horizons), defaults, tuple(honours))


def _horizon_list(horizons, source: str, field: str) -> tuple:
    if not isinstance(horizons, list):
        raise SuiteError(source, field, f"must be a list of whole numbers, got {horizons!r}")
    for i, h in enumerate(horizons):
        _check_horizon(h, source, f"{field}[{i}]")
    if len(set(horizons)) != len(horizons):
        raise SuiteError(source, field, f"a horizon is given twice in {horizons}")
    return tuple(horizons)


def _check_horizon(h, source: str, field: str) -> None:
    if horizon_problem(h):
        raise SuiteError(source, field, horizon_problem(h))


# ---------------------------------------------------------------- the suite


def _seeds(value, source: str) -> tuple:
    try:
        return seed_list(value)
    except ValueError as exc:
        raise SuiteError(source, "seeds", str(exc)) from None


def shipped_suites() -> list[str]:
    """Names of the suites shipped in ``compare/suite/shipped``."""
    folder = resources.files("compare.suite") / "shipped"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def _read_suite(path_or_name) -> tuple[dict, str, Path | None]:
    path = Path(path_or_name)
    if is_file(path):
        source, base = str(path), path.parent
    else:
        shipped = resources.files("compare.suite") / "shipped" / f"{path_or_name}.toml"
        if not is_file(shipped):
            raise SuiteError(str(path_or_name), "suite",
                             f"not a file and not a shipped suite (shipped: {', '.join(shipped_suites())})")
        source, base = f"{path_or_name} (shipped)", None
    try:
        return read_toml(path if is_file(path) else shipped), source, base
    except TomlError as exc:
        raise SuiteError(source, exc.field, exc.problem) from None


def load_suite(path_or_name, planners: list[str] | None = None, seeds: str | None = None,
               steps: int | None = None, safety_rule: str | None = None,
               clearance_model: str | None = None) -> Suite:
    """Load and check a suite; ``planners`` (labels), ``seeds``, ``steps``,
    ``safety_rule`` and ``clearance_model`` restrict or replace the file's own, and the
    result is the suite that is run and recorded.

    Every problem is a ``SuiteError`` (an ``InputError``) of one line, raised
    before anything runs: unknown keys, scenarios or planners (a planner that is
    not registered here, such as one still being written, included), bad options,
    a horizon below 1, an empty seed range, a baseline that is not in the suite.
    """
    data, source, base = _read_suite(path_or_name)
    unknown = sorted(set(data) - SUITE_KEYS)
    if unknown:
        raise SuiteError(source, unknown[0], f"unknown key (keys: {', '.join(sorted(SUITE_KEYS))})")
    name = data.get("name", Path(str(path_or_name)).stem)
    seeds_value = seeds if seeds is not None else data.get("seeds")
    if seeds_value is None:
        raise SuiteError(source, "seeds", "is required (e.g. seeds = \"0:50\")")
    suite_seeds = _seeds(seeds_value, source)
    suite_steps = steps if steps is not None else data.get("steps")
    if suite_steps is not None and count_problem(suite_steps, MAX_STEPS):
        raise SuiteError(source, "steps", count_problem(suite_steps, MAX_STEPS))
    horizons = _horizon_list(data.get("horizons", []), source, "horizons")
    divergence = _divergence(data, source)
    noise_scale = data.get("noise_scale", 1.0)
    if noise_scale_problem(noise_scale):
        raise SuiteError(source, "noise_scale", noise_scale_problem(noise_scale))

    given = {"safety_rule": safety_rule, "clearance_model": clearance_model}
    scenarios = _suite_scenarios(data, source, base, given)
    entries = _suite_planners(data, source, planners, horizons)

    estimators = _estimator_entries(data.get("estimators", [DEFAULT_ESTIMATOR]), scenarios, source)
    _check_work(scenarios, entries, len(suite_seeds) * len(estimators), suite_steps, source)

    labels = [p.label for p in entries]
    baseline = data.get("baseline", "greedy" if "greedy" in labels else labels[0])
    if baseline not in labels:
        hint = " (keep it in --planners)" if planners is not None else ""
        raise SuiteError(source, "baseline", f"{baseline!r} is not among the suite's planners "
                         f"({', '.join(labels)}){hint}")
    return Suite(str(name), str(data.get("description", "")), source, scenarios, entries, suite_seeds,
                 suite_steps, horizons, baseline, divergence, float(noise_scale), estimators)


def _suite_scenarios(data: dict, source: str, base, given: dict) -> tuple:
    """The suite's scenario entries: its ``scenarios`` and ``[[families]]``, with the
    ``OVERRIDES`` fields the command line gives (``given``: ``--safety-rule``,
    ``--clearance-model``) or else the file, labels checked."""
    scenario_list, family_list = data.get("scenarios", []), data.get("families", [])
    if not isinstance(family_list, list):
        raise SuiteError(source, "families", f"must be a list of [[families]] tables, got {family_list!r:.80}")
    if not isinstance(scenario_list, list) or not (scenario_list or family_list):
        raise SuiteError(source, "scenarios", "must be a non-empty list of names, files or tables "
                         "(or give [[families]])")
    scenarios = tuple(scenario_entry(e, i, source, base) for i, e in enumerate(scenario_list))
    scenarios += tuple(e for i, f in enumerate(family_list) for e in family_entries(f, i, source, base))
    for name in OVERRIDES:
        value = given.get(name) if given.get(name) is not None else data.get(name)
        if value is not None:
            scenarios = _with_override(scenarios, name, value, source)
    _unique([e.label for e in scenarios], source, "scenarios", "scenario")
    for e in scenarios:
        if not label_ok(e.label):
            raise SuiteError(source, "scenarios", f"scenario name {e.label!r:.80} must be {LABEL_RULE} "
                             "(give name = \"...\")")
    return scenarios


def _suite_planners(data: dict, source: str, planners, horizons: tuple) -> tuple:
    """The suite's planner entries, restricted to ``planners`` (``--planners``) if given."""
    planner_list = data.get("planners")
    if not isinstance(planner_list, list) or not planner_list:
        raise SuiteError(source, "planners", "must be a non-empty list ([[planners]] tables)")
    if planners is not None:  # restrict by name or label before anything is imported
        wanted = set(planners)
        known = [_names_of(e) for e in planner_list]
        missing = sorted(w for w in wanted if not any(w in k for k in known))
        if missing:
            raise SuiteError(source, "--planners", f"{missing[0]!r} is not in the suite "
                             f"(its planners: {', '.join(sorted({n for k in known for n in k}))})")
        planner_list = [e for e, k in zip(planner_list, known) if wanted & k]
    entries = tuple(_planner_entry(e, i, source, horizons) for i, e in enumerate(planner_list))
    _unique([p.label for p in entries], source, "planners", "planner label")
    return entries


def _estimator_entries(value, scenarios, source: str) -> tuple:
    """A suite's ``estimators``: names, or tables ``{ name, label, options }``; each built
    once for every scenario, so that a bad name or option is refused before anything runs."""
    if not isinstance(value, list) or not value:
        raise SuiteError(source, "estimators", f"must be a non-empty list of estimator names or tables, got {value!r}")
    entries = []
    for i, item in enumerate(value):
        where = f"estimators[{i}]"
        table = {"name": item} if isinstance(item, str) else item
        if not isinstance(table, dict) or not isinstance(table.get("name"), str):
            raise SuiteError(source, where, f"must be an estimator name ({', '.join(ESTIMATORS)}) or a table "
                             f"with name = ..., got {item!r:.80}")
        unknown = sorted(set(table) - {"name", "label", "options"})
        if unknown:
            raise SuiteError(source, where, f"unknown key {unknown[0]!r} (keys: label, name, options)")
        label, options = table.get("label", table["name"]), table.get("options", {})
        if not label_ok(label):
            raise SuiteError(source, f"{where}.label", f"must be {LABEL_RULE}, got {label!r:.80}")
        if not isinstance(options, dict):
            raise SuiteError(source, f"{where}.options", f"must be a table, got {options!r:.80}")
        for e in scenarios:
            try:
                make_estimator(table["name"], e.scenario, **options)
            except InputError as exc:
                raise SuiteError(source, where, str(exc)) from None
        entries.append(EstimatorEntry(label, table["name"], dict(options)))
    _unique([e.label for e in entries], source, "estimators", "estimator label")
    return tuple(entries)


def _choice_problem(value, allowed) -> str | None:
    if isinstance(value, str) and value in allowed:
        return None
    return f"must be one of {', '.join(repr(r) for r in allowed)}, got {value!r:.60}"


def _with_override(scenarios: tuple, name: str, value, source: str) -> tuple:
    """Every scenario entry with its field ``name`` (one of ``OVERRIDES``) replaced by the suite's ``value``."""
    problem = OVERRIDES[name](value)
    if problem:
        raise SuiteError(source, name, problem)
    return tuple(dataclasses.replace(e, scenario=e.scenario.replace(**{name: value}),
                                     source=f"{e.source}, {name} = {value!r}") for e in scenarios)


def _check_work(scenarios, planners, runs_per_cell: int, steps, source: str) -> None:
    """Refuse a suite whose runs.csv would exceed ``MAX_ROWS`` rows, or whose ``steps``
    take a scenario where it cannot compute (its distances are checked for that many steps)."""
    for e in scenarios:
        if steps is not None and steps > e.scenario.steps:
            try:
                e.scenario.replace(steps=steps)
            except InputError as exc:
                raise SuiteError(source, "steps", f"{steps} steps of {e.label}: {exc}") from None
    rows = runs_per_cell * sum(len(p.horizons) for p in planners) * sum(
        (steps or e.scenario.steps) + 1 for e in scenarios)
    if rows > MAX_ROWS:
        raise SuiteError(source, "seeds", f"the suite's runs.csv would have {rows:,} rows (runs x (steps + 1)); "
                         f"at most {MAX_ROWS:,}: use fewer seeds, steps, scenarios or planners")


def _names_of(entry) -> set:
    """What ``--planners`` may call a suite's planner entry: its name, its label, and the
    name its class gives itself (found only if it loads; an entry that does not is
    left for ``_planner_entry`` to report, should it be kept)."""
    if not isinstance(entry, dict):
        return {str(entry)}
    names = {str(entry.get("name")), str(entry.get("label", entry.get("name")))}
    if "label" not in entry and ":" in str(entry.get("name")):
        try:
            names.add(planner_class(entry["name"]).name)
        except InputError:
            pass
    return names


def _divergence(data: dict, source: str) -> float:
    if "divergence_m" in data and "divergence_km" in data:
        raise SuiteError(source, "divergence_km", "gives divergence_m a second time")
    key = "divergence_km" if "divergence_km" in data else "divergence_m"
    value = data.get(key, 1000.0 if key == "divergence_m" else 1.0)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise SuiteError(source, key, f"must be a positive number, got {value!r}")
    return float(value) * (1e3 if key == "divergence_km" else 1.0)


def _unique(labels: list, source: str, field: str, what: str) -> None:
    seen = set()
    for label in labels:
        if label in seen:
            raise SuiteError(source, field, f"{what} {label!r} appears twice (give one a different "
                             f"{'label' if field == 'planners' else 'name'})")
        seen.add(label)
