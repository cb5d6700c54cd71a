"""The scenarios of a suite file: ``scenarios = [...]`` entries (a shipped name, a file,
or a table over a ``base``) and ``[[families]]`` drawn per geometry seed, each
resolved into a ``ScenarioEntry``; a bad entry is a ``SuiteError`` naming its field."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from models import InputError, ScenarioError, load_scenario, shipped_scenarios
from models.family import MAX_GEOMETRIES, family_from_dict
from models.scenario_files import UNIT_FIELDS, scenario_from_dict
from models.tomlfile import TomlError, is_file, read_toml

from .model import LABEL_RULE, ScenarioEntry, SuiteError, label_ok, seed_list

FAMILY_KEYS = {"name", "base", "geometries"}  # and the ranges of models.family.RANGE_FIELDS

def _raw_scenario_table(ref: str, base: Path | None) -> tuple[dict, str]:
    """The TOML table of a scenario file or shipped name, and where it came from."""
    path = _relative(ref, base)
    if is_file(path):
        return read_toml(path), str(path)
    shipped = resources.files("models") / "scenarios" / f"{ref}.toml"
    if is_file(shipped):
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
    if not path.is_absolute() and base is not None and is_file(base / path):
        return base / path
    return path


def scenario_entry(entry, i: int, source: str, base: Path | None) -> ScenarioEntry:
    where = f"scenarios[{i}]"
    if isinstance(entry, str):
        try:
            path = _relative(entry, base)
            scenario = load_scenario(path if is_file(path) else entry)
        except InputError as exc:
            raise SuiteError(source, where, str(exc)) from None
        return ScenarioEntry(scenario.name, str(path) if is_file(path) else f"{entry} (shipped)", scenario)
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


def family_entries(table, i: int, source: str, base: Path | None) -> list:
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
                                  load_scenario(path if is_file(path) else ref))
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
