"""Comparison suites: a TOML file naming scenarios, planners, horizons and seeds,
resolved once into the list of runs it asks for.

A suite file (or the name of one shipped in ``compare/suites``)::

    name = "quick"
    seeds = "0:8"                  # a half-open range, or a list [0, 3, 7]
    steps = 40                     # default: each scenario's own
    horizons = [1, 2, 5]           # for every planner whose Options has `horizon`
    baseline = "greedy"            # the planner of the paired differences
    divergence_m = 1000.0          # a run has diverged at k when |x^_{k|k} - x_k| > this
    scenarios = ["paper-a", "my-scenario.toml",
                 { name = "paper-a-slow", base = "paper-a", speed_mps = 20.0 }]
    safety_rule = "recover"        # optional: every scenario's safety rule replaced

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

The suite it resolves into, and each run's ``RunSpec``, are ``compare.suite_model``'s.
"""

from __future__ import annotations

import dataclasses
import json
import math
from importlib import resources
from pathlib import Path

from models import InputError, ScenarioError, load_scenario, shipped_scenarios
from models.estimators import DEFAULT_ESTIMATOR, ESTIMATORS, make_estimator
from models.family import MAX_GEOMETRIES, family_from_dict
from models.limits import MAX_HORIZON, MAX_ROWS, MAX_SEED, MAX_SEEDS, MAX_STEPS, count_problem
from models.safety import SAFETY_RULES
from models.scenario import UNIT_FIELDS, scenario_from_dict
from models.tomlfile import TomlError, read_toml
from planners import planner_class, planner_names

from .simulate import noise_scale_problem
from .suite_model import LABEL_RULE, EstimatorEntry, PlannerEntry, ScenarioEntry, Suite, label_ok

SUITE_KEYS = {"name", "description", "seeds", "steps", "horizons", "baseline", "divergence_m",
              "divergence_km", "noise_scale", "safety_rule", "scenarios", "families", "planners",
              "estimators"}
PLANNER_KEYS = {"name", "label", "options", "horizons"}
FAMILY_KEYS = {"name", "base", "geometries"}  # and the ranges of models.family.RANGE_FIELDS
class SuiteError(InputError):
    """A suite that cannot be run: ``suite <source>: <field>: <problem>``."""

    def __init__(self, source: str, field: str, problem: str):
        super().__init__(f"suite {source}: {field}: {problem}")



def _raw_scenario_table(ref: str, base: Path | None) -> tuple[dict, str]:
    """The TOML table of a scenario file or shipped name, and where it came from."""
    path = _relative(ref, base)
    if path.is_file():
        return read_toml(path), str(path)
    shipped = resources.files("models") / "scenarios" / f"{ref}.toml"
    if shipped.is_file():
        return read_toml(shipped), f"{ref} (shipped)"
    raise ScenarioError("scenario", f"not a file and not a shipped scenario "
                        f"(shipped: {', '.join(shipped_scenarios())})", source=ref)


def _canonical(key: str) -> str:
    """The Scenario field a file key sets (``d_min_km`` -> ``d_min_m``)."""
    for canon, (base, _dim) in UNIT_FIELDS.items():
        if key == canon or key.startswith(base + "_"):
            return canon
    return key


def _relative(ref: str, base: Path | None) -> Path:
    path = Path(ref)
    if not path.is_absolute() and base is not None and (base / path).is_file():
        return base / path
    return path


def _scenario_entry(entry, i: int, source: str, base: Path | None) -> ScenarioEntry:
    where = f"scenarios[{i}]"
    if isinstance(entry, str):
        try:
            path = _relative(entry, base)
            scenario = load_scenario(path if path.is_file() else entry)
        except InputError as exc:
            raise SuiteError(source, where, str(exc)) from None
        return ScenarioEntry(scenario.name, str(path) if path.is_file() else f"{entry} (shipped)", scenario)
    if not isinstance(entry, dict):
        raise SuiteError(source, where, f"must be a scenario name, a file, or a table with base = ..., got {entry!r}")
    table = dict(entry)
    ref = table.pop("base", None)
    label = table.pop("name", None)
    if not isinstance(ref, str):
        raise SuiteError(source, where, "a scenario table needs base = \"<shipped name or file>\"")
    if table and not isinstance(label, str):
        raise SuiteError(source, where, f"a scenario with overrides needs its own name = \"...\" (base {ref!r})")
    try:
        raw, origin = _raw_scenario_table(ref, base)
        overridden = {_canonical(k) for k in table}
        merged = {k: v for k, v in raw.items() if _canonical(k) not in overridden}
        merged.update(table)
        merged["name"] = label or raw.get("name", Path(ref).stem)
        scenario = scenario_from_dict(merged, default_name=Path(ref).stem)
    except InputError as exc:
        raise SuiteError(source, f"{where} ({label or ref})", str(exc)) from None
    except TomlError as exc:
        raise SuiteError(source, f"{where} ({ref})", str(exc)) from None
    changed = ", ".join(f"{k} = {v!r}" for k, v in table.items())
    return ScenarioEntry(scenario.name, f"{origin} with {changed}" if changed else origin, scenario)


def _family_entries(table, i: int, source: str, base: Path | None) -> list:
    """The scenarios of one ``[[families]]`` table, one per geometry seed."""
    where = f"families[{i}]"
    if not isinstance(table, dict):
        raise SuiteError(source, where, f"must be a table with name, base, geometries and ranges, got {table!r}")
    name, ref, geometries = table.get("name"), table.get("base"), table.get("geometries")
    if not label_ok(name):
        raise SuiteError(source, f"{where}.name", f"must be {LABEL_RULE}, got {name!r:.80}")
    where = f"{where} ({name})"
    if not isinstance(ref, str):
        raise SuiteError(source, f"{where}.base", "needs base = \"<shipped scenario or file>\"")
    seeds = _geometry_seeds(geometries, source, f"{where}.geometries")
    try:
        path = _relative(ref, base)
        family = family_from_dict({k: v for k, v in table.items() if k not in FAMILY_KEYS},
                                  load_scenario(path if path.is_file() else ref))
        drawn = [(g, family.draw(g, f"{name}-g{g}")) for g in seeds]
    except InputError as exc:
        raise SuiteError(source, where, str(exc)) from None
    origin = f"family {name} (base {ref})"
    return [ScenarioEntry(s.name, f"{origin}, geometry {g}", s, name, g) for g, s in drawn]


def _geometry_seeds(value, source: str, field: str) -> tuple:
    """A family's geometry seeds, read as a suite's seeds are (``seed_list``)."""
    try:
        seeds = seed_list(value)
    except ValueError as exc:
        raise SuiteError(source, field, str(exc)) from None
    if len(seeds) > MAX_GEOMETRIES:
        raise SuiteError(source, field, f"at most {MAX_GEOMETRIES} geometries, got {len(seeds)}")
    return seeds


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
    return PlannerEntry(label, name, dict(options), tuple(plan_horizons), defaults)


def _horizon_list(horizons, source: str, field: str) -> tuple:
    if not isinstance(horizons, list):
        raise SuiteError(source, field, f"must be a list of whole numbers, got {horizons!r}")
    for i, h in enumerate(horizons):
        _check_horizon(h, source, f"{field}[{i}]")
    if len(set(horizons)) != len(horizons):
        raise SuiteError(source, field, f"a horizon is given twice in {horizons}")
    return tuple(horizons)


def horizon_problem(h) -> str | None:
    """Why ``h`` is not a planner's horizon (a whole number in [1, ``MAX_HORIZON``]), or None:
    the one check of a suite's horizons and of ``simulate -o horizon=H``."""
    if isinstance(h, bool) or not isinstance(h, int) or h < 1:
        return f"a horizon must be a whole number >= 1, got {h!r}"
    if h > MAX_HORIZON:
        return f"a horizon must be at most {MAX_HORIZON}, got {h:,}"
    return None


def _check_horizon(h, source: str, field: str) -> None:
    if horizon_problem(h):
        raise SuiteError(source, field, horizon_problem(h))


# ---------------------------------------------------------------- the suite


def seed_list(value) -> tuple:
    """``"0:50"`` (a half-open range), ``"7"``, ``"1,3,5"``, a list of whole numbers or one
    whole number -> the seeds, checked: ``ValueError`` saying what is wrong.  The one reading
    of seeds, for ``--seeds`` and a suite's ``seeds`` alike: at most ``MAX_SEEDS`` of them,
    each in [0, ``MAX_SEED``], none twice (a range is sized before it is built)."""
    if isinstance(value, str):
        seeds = _seed_text(value)
    elif isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        seeds = list(value)
    elif isinstance(value, int) and not isinstance(value, bool):
        seeds = [value]
    else:
        raise ValueError(f"must be \"lo:hi\" or a list of whole numbers, got {value!r}")
    if not seeds:
        raise ValueError(f"{value!r} is an empty seed range")
    if len(seeds) > MAX_SEEDS:
        raise ValueError(f"{len(seeds):,} seeds; at most {MAX_SEEDS:,}")
    if min(seeds) < 0 or max(seeds) > MAX_SEED:
        raise ValueError(f"seeds must be >= 0 and <= {MAX_SEED}, got {value!r}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"a seed is given twice in {value!r}")
    return tuple(seeds)


def _seed_text(text: str) -> list[int]:
    """The seeds ``"0:50"``, ``"7"`` or ``"1,3,5"`` say; a range is sized before it is built."""
    try:
        if ":" not in text:
            return [int(v) for v in text.split(",")]
        lo, hi = (int(v) for v in text.split(":"))
    except ValueError:
        raise ValueError(f"cannot read {text!r} (use 0:50, 7 or 1,3,5)") from None
    if hi - lo > MAX_SEEDS:
        raise ValueError(f"{text!r} holds {hi - lo:,} seeds; at most {MAX_SEEDS:,}")
    return list(range(lo, hi))


def _seeds(value, source: str) -> tuple:
    try:
        return seed_list(value)
    except ValueError as exc:
        raise SuiteError(source, "seeds", str(exc)) from None


def shipped_suites() -> list[str]:
    """Names of the suites shipped in ``compare/suites``."""
    folder = resources.files("compare") / "suites"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def _read_suite(path_or_name) -> tuple[dict, str, Path | None]:
    path = Path(path_or_name)
    if path.is_file():
        source, base = str(path), path.parent
    else:
        shipped = resources.files("compare") / "suites" / f"{path_or_name}.toml"
        if not shipped.is_file():
            raise SuiteError(str(path_or_name), "suite",
                             f"not a file and not a shipped suite (shipped: {', '.join(shipped_suites())})")
        source, base = f"{path_or_name} (shipped)", None
    try:
        return read_toml(path if path.is_file() else shipped), source, base
    except TomlError as exc:
        raise SuiteError(source, exc.field, exc.problem) from None


def load_suite(path_or_name, planners: list[str] | None = None, seeds: str | None = None,
               steps: int | None = None, safety_rule: str | None = None) -> Suite:
    """Load and check a suite; ``planners`` (labels), ``seeds``, ``steps`` and
    ``safety_rule`` restrict or replace the file's own, and the result is the suite
    that is run and recorded.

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

    scenario_list, family_list = data.get("scenarios", []), data.get("families", [])
    if not isinstance(scenario_list, list) or not isinstance(family_list, list) or not (
            scenario_list or family_list):
        raise SuiteError(source, "scenarios", "must be a non-empty list of names, files or tables "
                         "(or give [[families]])")
    scenarios = tuple(_scenario_entry(e, i, source, base) for i, e in enumerate(scenario_list))
    scenarios += tuple(e for i, f in enumerate(family_list) for e in _family_entries(f, i, source, base))
    rule = safety_rule if safety_rule is not None else data.get("safety_rule")
    if rule is not None:
        scenarios = _with_safety_rule(scenarios, rule, source)
    _unique([e.label for e in scenarios], source, "scenarios", "scenario")
    for e in scenarios:
        if not label_ok(e.label):
            raise SuiteError(source, "scenarios", f"scenario name {e.label!r:.80} must be {LABEL_RULE} "
                             "(give name = \"...\")")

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


def _with_safety_rule(scenarios: tuple, rule, source: str) -> tuple:
    """Every scenario entry with its safety rule replaced by the suite's."""
    if not isinstance(rule, str) or rule not in SAFETY_RULES:
        raise SuiteError(source, "safety_rule", f"must be one of {', '.join(repr(r) for r in SAFETY_RULES)}, "
                         f"got {rule!r}")
    return tuple(dataclasses.replace(e, scenario=e.scenario.replace(safety_rule=rule),
                                     source=f"{e.source}, safety_rule = {rule!r}") for e in scenarios)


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
