"""A comparison suite as data: its scenarios, planners, estimators and seeds, and the
runs it asks for (``Suite.runs()``, each a ``RunSpec``).  ``compare.suite.load`` reads one
from a TOML file; ``suite_from_resolved`` rebuilds one from the plain data a store
keeps (``Suite.resolved()``).

Each run is ``simulate(scenario, make_planner(name, **options, horizon=H), seed, steps)``,
a pure function of its ``RunSpec``; nothing else decides its result.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass

from models import InputError, Scenario
from models.estimators import DEFAULT_ESTIMATOR, estimator_problem
from models.limits import MAX_HORIZON, MAX_ROWS, MAX_SEED, MAX_SEEDS, MAX_STEPS, count_problem
from models.scenario import THREAT_MODELS
from models.scenario_files import scenario_to_dict
from planners import planner_class, planner_names

from ..simulate import noise_scale_problem

# scenario and planner labels are columns of runs.csv, table headings and parts of figure
# names; "__" joins them in a run's key and in figure names, so no label holds it
LABEL = re.compile(r"(?!.*__)[A-Za-z0-9][A-Za-z0-9._-]*")
MAX_LABEL = 64  # characters
LABEL_RULE = (f"at most {MAX_LABEL} letters, digits, '.', '_' or '-', starting with a letter or digit, "
              "without '__'")


def label_ok(label) -> bool:
    """Whether ``label`` may name a scenario or a planner of a suite (``LABEL_RULE``): the
    whole string is checked, so a final newline or any other character is refused."""
    return isinstance(label, str) and len(label) <= MAX_LABEL and LABEL.fullmatch(label) is not None


# of the resolved suite kept in the store (2: run files named by a digest of their key;
# 3: run files and runs.csv with the threat exposure columns; 4: with each plan's CPU time
# and slack use, each planner entry with the threat models it honours, and checksums of
# the run files and runs.csv, compare.store.files)
FORMAT = 4


@dataclass(frozen=True)
class ScenarioEntry:
    label: str  # the `scenario` column; the scenario's own name unless overridden
    source: str  # where it came from (a shipped name or a file), for people only
    scenario: Scenario
    family: str | None = None  # the family it was drawn from, if any
    geometry: int | None = None  # and its geometry seed

    def resolved(self) -> dict:
        out = {"label": self.label, "source": self.source, "scenario": scenario_to_dict(self.scenario)}
        if self.family is not None:
            out.update(family=self.family, geometry=self.geometry)
        return out


@dataclass(frozen=True)
class PlannerEntry:
    label: str  # the `planner` column
    name: str  # a registered name or module:Class
    options: dict  # without `horizon` unless the entry fixes it
    horizons: tuple  # (None,) for a planner that takes no horizon
    defaults: dict = dataclasses.field(default_factory=dict)  # every option as resolved, `horizon` aside
    # the threat models its class honours (``Planner.threat_models``), recorded when the suite is
    # read so that the tables never import a planner; None in a store of format 3 or older
    threat_models: tuple | None = None

    @property
    def takes_horizon(self) -> bool:
        return self.horizons != (None,)


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run; its result depends on these fields and nothing else."""

    scenario_label: str
    planner_label: str
    planner_name: str
    options: tuple  # sorted (key, value) pairs, `horizon` included when the planner takes one
    horizon: int | None
    seed: int
    steps: int
    noise_scale: float
    estimator_label: str = DEFAULT_ESTIMATOR  # the `estimator` column
    estimator_name: str = DEFAULT_ESTIMATOR  # models.estimators name
    estimator_options: tuple = ()  # sorted (key, value) pairs

    @property
    def cell(self) -> tuple:
        """``(scenario, planner, horizon, estimator)`` labels: the table cell the run belongs to."""
        return self.scenario_label, self.planner_label, self.horizon, self.estimator_label

    @property
    def key(self) -> str:
        h = "-" if self.horizon is None else str(self.horizon)
        return f"{self.scenario_label}__{self.planner_label}__H{h}__E{self.estimator_label}__s{self.seed}"


@dataclass(frozen=True)
class EstimatorEntry:
    label: str  # the `estimator` column
    name: str  # models.estimators name
    options: dict


@dataclass(frozen=True)
class Suite:
    name: str
    description: str
    source: str
    scenarios: tuple  # of ScenarioEntry
    planners: tuple  # of PlannerEntry
    seeds: tuple
    steps: int | None  # None: each scenario's own
    horizons: tuple
    baseline: str
    divergence_m: float
    noise_scale: float
    estimators: tuple = (EstimatorEntry(DEFAULT_ESTIMATOR, DEFAULT_ESTIMATOR, {}),)

    def scenario(self, label: str) -> Scenario:
        return next(e.scenario for e in self.scenarios if e.label == label)

    def planner(self, label: str) -> PlannerEntry:
        return next(p for p in self.planners if p.label == label)

    def steps_of(self, label: str) -> int:
        return self.steps if self.steps is not None else self.scenario(label).steps

    @property
    def pairs_by_horizon(self) -> bool:
        """Whether the baseline pairs horizon by horizon: it has several horizons in the
        suite.  Decided by the suite, not by which runs finished: if every baseline run at
        one horizon failed, that horizon's cells have no paired difference rather than one
        against another horizon."""
        return len(self.planner(self.baseline).horizons) > 1

    @property
    def d_min_m(self) -> dict:
        """Scenario label -> its clearance radius d_min (m)."""
        return {e.label: e.scenario.d_min_m for e in self.scenarios}

    @property
    def horizon_planners(self) -> list:
        """The planners that take a horizon, in the suite's order."""
        return [p for p in self.planners if p.takes_horizon]

    @property
    def reference_planners(self) -> list:
        """The planners without a horizon: greedy first, the rest in the suite's order."""
        return sorted((p for p in self.planners if not p.takes_horizon), key=lambda p: p.label != "greedy")

    def runs(self) -> list[RunSpec]:
        """Every run, in the suite's order: scenario, planner, horizon, estimator, seed."""
        out = []
        for s in self.scenarios:
            for p in self.planners:
                for h in p.horizons:
                    options = dict(p.options) if h is None else {**p.options, "horizon": h}
                    for e in self.estimators:
                        out += [RunSpec(s.label, p.label, p.name, tuple(sorted(options.items())), h, seed,
                                        self.steps_of(s.label), self.noise_scale, e.label, e.name,
                                        tuple(sorted(e.options.items())))
                                for seed in self.seeds]
        return out

    def resolved(self) -> dict:
        """The suite as plain data (JSON): everything a run depends on, scenarios in SI."""
        return {
            "format": FORMAT, "name": self.name, "description": self.description,
            "seeds": list(self.seeds), "steps": self.steps, "horizons": list(self.horizons),
            "baseline": self.baseline, "divergence_m": self.divergence_m, "noise_scale": self.noise_scale,
            "scenarios": [e.resolved() for e in self.scenarios],
            "estimators": [{"label": e.label, "name": e.name, "options": e.options} for e in self.estimators],
            "planners": [{"label": p.label, "name": p.name, "options": p.options,
                          "horizons": list(p.horizons), "resolved_options": p.defaults,
                          **({} if p.threat_models is None else {"threat_models": list(p.threat_models)})}
                         for p in self.planners],
        }


def suite_from_resolved(data: dict, source: str) -> Suite:
    """The typed suite of a resolved one (``Suite.resolved()``, the ``suite`` of a store's
    suite.json, as ``store.files.read_manifest`` checked it): its ``runs()`` are the store's runs
    and its ``resolved()`` is ``data`` again.  A field of another shape is an
    ``InputError`` of one line naming ``source``; every value gets the checks ``load_suite``
    gives it (``resolved_problem``), so a store read back is never trusted more than a
    suite file."""
    problem = resolved_problem(data)
    if problem:
        raise InputError(f"{source}: damaged: {problem[0]}: {problem[1]}; use a new --out, or restore the file")
    try:
        scenarios = tuple(ScenarioEntry(e["label"], e.get("source", ""), Scenario(**e["scenario"]),
                                        e.get("family"), e.get("geometry")) for e in data["scenarios"])
        planners = tuple(PlannerEntry(p["label"], p["name"], dict(p["options"]), tuple(p["horizons"]),
                                      dict(p.get("resolved_options", {})),
                                      tuple(p["threat_models"]) if "threat_models" in p else None)
                         for p in data["planners"])
        estimators = tuple(EstimatorEntry(e["label"], e["name"], dict(e["options"]))
                           for e in data.get("estimators", [{"label": DEFAULT_ESTIMATOR, "name": DEFAULT_ESTIMATOR,
                                                             "options": {}}]))
        if data["baseline"] not in [p.label for p in planners]:
            raise ValueError(f"baseline {data['baseline']!r} is none of the planners")
        return Suite(data["name"], data.get("description", ""), source, scenarios, planners, tuple(data["seeds"]),
                     data["steps"], tuple(data["horizons"]), data["baseline"], float(data["divergence_m"]),
                     float(data["noise_scale"]), estimators)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{source}: damaged ({type(exc).__name__}: {str(exc).splitlines()[0][:80]}); "
                         "use a new --out, or restore the file") from None


# a planner named by its module and class, as planners.registry reads it (never imported here)
MODULE_CLASS = re.compile(r"[A-Za-z_][A-Za-z0-9_.]*:[A-Za-z_][A-Za-z0-9_.]*")


def resolved_problem(data: dict) -> tuple[str, str] | None:
    """``(field, problem)`` of the first value of a resolved suite (a store's suite.json)
    that ``load_suite`` would refuse, or None: labels (``LABEL_RULE``, none twice), seeds,
    steps and horizons within ``models.limits``, the divergence threshold and noise scale,
    planners that are registered or ``module:Class`` (checked by name, not imported) and
    a registered planner's options (as it checks them itself),
    estimators and their options (``models.estimators.estimator_problem``), the baseline,
    and the rows of runs.csv within ``MAX_ROWS``."""
    try:
        seed_list(data.get("seeds"))
    except ValueError as exc:
        return "seeds", str(exc)
    steps = data.get("steps")
    if steps is not None and count_problem(steps, MAX_STEPS):
        return "steps", count_problem(steps, MAX_STEPS)
    problem = _horizons_problem(data.get("horizons"), allow_none=False)
    if problem:
        return "horizons", problem
    divergence = data.get("divergence_m")
    if isinstance(divergence, bool) or not isinstance(divergence, (int, float)) or not (
            math.isfinite(divergence) and divergence > 0):
        return "divergence_m", f"must be a positive number, got {divergence!r:.40}"
    if noise_scale_problem(data.get("noise_scale")):
        return "noise_scale", noise_scale_problem(data.get("noise_scale"))
    groups = (("scenarios", data.get("scenarios")), ("planners", data.get("planners")),
              ("estimators", data.get("estimators", [{"label": DEFAULT_ESTIMATOR, "name": DEFAULT_ESTIMATOR,
                                                      "options": {}}])))
    for group, entries in groups:
        if not isinstance(entries, list) or not entries:
            return group, "must be a non-empty list"
        seen = set()
        for i, entry in enumerate(entries):
            where = f"{group}[{i}]"
            label = entry.get("label") if isinstance(entry, dict) else None
            if not label_ok(label):
                return f"{where}.label", f"must be {LABEL_RULE}, got {label!r:.80}"
            if label in seen:
                return f"{where}.label", f"{label!r} appears twice"
            seen.add(label)
            problem = _entry_problem(group, entry)
            if problem:
                return f"{where}.{problem[0]}", problem[1]
    labels = [p["label"] for p in data["planners"]]
    if data.get("baseline") not in labels:
        return "baseline", f"{data.get('baseline')!r:.80} is none of the planners ({', '.join(labels)})"
    runs_per_cell = len(data["seeds"]) * len(groups[2][1])
    rows = runs_per_cell * sum(len(p["horizons"]) for p in data["planners"]) * sum(
        (steps or e["scenario"].get("steps", 0)) + 1 for e in data["scenarios"])
    if rows > MAX_ROWS:
        return "seeds", f"runs.csv would have {rows:,} rows; at most {MAX_ROWS:,}"
    return None


def _entry_problem(group: str, entry: dict) -> tuple[str, str] | None:
    """``(field, problem)`` of a scenario, planner or estimator entry of a resolved suite."""
    if group == "scenarios":
        family, geometry = entry.get("family"), entry.get("geometry")
        if family is not None and not label_ok(family):
            return "family", f"must be {LABEL_RULE}, got {family!r:.80}"
        if geometry is not None and (isinstance(geometry, bool) or not isinstance(geometry, int)):
            return "geometry", f"must be a whole number, got {geometry!r:.40}"
        steps = entry.get("scenario", {}).get("steps") if isinstance(entry.get("scenario"), dict) else None
        if count_problem(steps, MAX_STEPS):
            return "scenario.steps", count_problem(steps, MAX_STEPS)
        return None
    if group == "planners":
        name = entry.get("name")
        if not isinstance(name, str) or not (name in planner_names() or MODULE_CLASS.fullmatch(name)):
            return "name", f"planner {name!r:.80} is not registered here and not module:Class"
        if not isinstance(entry.get("options"), dict):
            return "options", f"must be a table, got {entry.get('options')!r:.80}"
        if "threat_models" in entry and threat_models_problem(entry["threat_models"]):
            return "threat_models", threat_models_problem(entry["threat_models"])
        problem = _horizons_problem(entry.get("horizons"), allow_none=True)
        if problem:
            return "horizons", problem
        problem = _options_problem(name, entry["options"], entry["horizons"]) if name in planner_names() else None
        return ("options", problem) if problem else None
    problem = estimator_problem(entry.get("name"), entry.get("options"))
    return ("name" if "unknown estimator" in (problem or "") else "options", problem) if problem else None


def _options_problem(name: str, options: dict, horizons: list) -> str | None:
    """What planner ``name`` (registered here) says of ``options`` at each of ``horizons``,
    as ``load_suite`` asks it, or None.  A ``module:Class`` planner is not asked: reading a
    store never imports code."""
    for h in horizons:
        try:
            cls = planner_class(name)
            cls(**options) if h is None else cls(**options, horizon=h)
        except InputError as exc:
            return str(exc)
        except (TypeError, ValueError) as exc:
            return f"bad options {options}: {str(exc).splitlines()[0][:80]}"
    return None


def _horizons_problem(horizons, allow_none: bool) -> str | None:
    """Why ``horizons`` is not a list of distinct horizons (or, with ``allow_none``, ``[None]``
    of a planner without one), or None."""
    if allow_none and horizons == [None]:
        return None
    if not isinstance(horizons, list) or (allow_none and not horizons):
        return f"must be a list of horizons, got {horizons!r:.80}"
    for h in horizons:
        if horizon_problem(h):
            return horizon_problem(h)
    if len(set(horizons)) != len(horizons):
        return f"a horizon is given twice in {horizons!r:.80}"
    return None


# ---------------------------------------------------------------- the rules of its values


class SuiteError(InputError):
    """A suite that cannot be run: ``suite <source>: <field>: <problem>``."""

    def __init__(self, source: str, field: str, problem: str):
        super().__init__(f"suite {source}: {field}: {problem}")


def threat_models_problem(value) -> str | None:
    """Why ``value`` is not the threat models a planner honours (``Planner.threat_models``:
    distinct names of ``models.scenario.THREAT_MODELS``), or None."""
    if not isinstance(value, (list, tuple)) or any(m not in THREAT_MODELS for m in value) \
            or len(set(value)) != len(value):
        return f"must be distinct names of {', '.join(THREAT_MODELS)}, got {value!r:.80}"
    return None


def horizon_problem(h) -> str | None:
    """Why ``h`` is not a planner's horizon (a whole number in [1, ``MAX_HORIZON``]), or None:
    the one check of a suite's horizons and of ``simulate -o horizon=H``."""
    if isinstance(h, bool) or not isinstance(h, int) or h < 1:
        return f"a horizon must be a whole number >= 1, got {h!r}"
    if h > MAX_HORIZON:
        return f"a horizon must be at most {MAX_HORIZON}, got {h:,}"
    return None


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
