"""A scenario's file form: the TOML loader (a file, or a shipped scenario by name), the
unit suffixes a file may use, and the plain-data form both ways (``scenario_from_dict``,
``scenario_to_dict``).

A scenario file may give a field whose name ends in a unit in another unit by
changing the suffix (``d_min_km = 0.5`` for ``d_min_m``); the conversion
happens once, here, at load time.  Arrays of one dimension may carry a suffix
too (``platform_positions0_km``, ``platform_headings0_deg``).  States,
covariances and acceleration variances mix dimensions, so they are SI only.
"""

from __future__ import annotations

import dataclasses
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import ScenarioError
from .scenario import Scenario, Threat
from .tomlfile import TomlError, is_file, read_toml
from .units import convert_units

# canonical field -> (base name in a file, dimension); a field whose canonical
# name carries no suffix (the arrays) is SI when written without one.
UNIT_FIELDS = {
    "dt_s": ("dt", "time"),
    "speed_mps": ("speed", "speed"),
    "max_turn_rad": ("max_turn", "angle"),
    "d_min_m": ("d_min", "length"),
    "threat_weight_m2": ("threat_weight", "area"),
    "bearing_sigma_rad": ("bearing_sigma", "angle"),
    "fd_step_m": ("fd_step", "length"),
    "platform_positions0": ("platform_positions0", "length"),
    "platform_headings0": ("platform_headings0", "angle"),
}
THREAT_UNIT_FIELDS = {"center_m": ("center", "length"), "kappa_m2": ("kappa", "area")}


def shipped_scenarios() -> list[str]:
    """Names of the scenarios shipped in ``models/scenarios``."""
    folder = resources.files("models") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scenario(path_or_name) -> Scenario:
    """Load a scenario from a TOML file, or by the name of a shipped one.

    Raises ``ScenarioError`` (a ``ValueError``) whose message names the file,
    the field and what is wrong.
    """
    path = Path(path_or_name)
    if is_file(path):
        return _load_file(path, str(path))
    name = str(path_or_name)
    shipped = resources.files("models") / "scenarios" / f"{name}.toml"
    if is_file(shipped):
        return _load_file(shipped, f"{name} (shipped)")
    raise ScenarioError("scenario", f"not a file and not a shipped scenario "
                        f"(shipped: {', '.join(shipped_scenarios())})", source=name)


def _load_file(path, source: str) -> Scenario:
    try:
        data = read_toml(path)
    except TomlError as exc:
        raise ScenarioError(exc.field, exc.problem, source=source) from None
    try:
        return scenario_from_dict(data, default_name=Path(str(path)).stem)
    except ScenarioError as exc:
        raise exc.at(source) from None


def scenario_from_dict(data: dict, default_name: str = "scenario") -> Scenario:
    """Build a ``Scenario`` from a file's table, converting unit suffixes to SI."""
    known = {f.name for f in dataclasses.fields(Scenario)}
    kwargs = convert_units(data, known, UNIT_FIELDS, prefix="")
    if "threats" in kwargs:
        threats = kwargs["threats"]
        if not isinstance(threats, list):
            raise ScenarioError("threats", "must be an array of tables ([[threats]])")
        kwargs["threats"] = tuple(_threat_from_dict(t, i) for i, t in enumerate(threats))
    kwargs.setdefault("name", default_name)
    missing = sorted(n for n in known if n not in kwargs and not _has_default(n))
    if missing:
        raise ScenarioError(missing[0], "is required but missing")
    return Scenario(**kwargs)


def scenario_to_dict(s: Scenario) -> dict:
    """A scenario's fields in SI as plain data; ``Scenario(**d)`` rebuilds it exactly."""
    out = {}
    for f in dataclasses.fields(Scenario):
        v = getattr(s, f.name)
        if f.name == "threats":
            v = [{"center_m": t.center_m.tolist(), "kappa_m2": t.kappa_m2} for t in v]
        elif isinstance(v, np.ndarray):
            v = v.tolist()
        out[f.name] = v
    return out


def _has_default(name: str) -> bool:
    f = {f.name: f for f in dataclasses.fields(Scenario)}[name]
    return f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING


def _threat_from_dict(table, i: int) -> Threat:
    where = f"threats[{i}]."
    if not isinstance(table, dict):
        raise ScenarioError(f"threats[{i}]", "must be a table with center_m and kappa_m2")
    kwargs = convert_units(table, set(THREAT_UNIT_FIELDS), THREAT_UNIT_FIELDS, prefix=where)
    for name in THREAT_UNIT_FIELDS:
        if name not in kwargs:
            raise ScenarioError(where + name, "is required but missing")
    try:
        return Threat(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"threats[{i}]", str(exc)) from None
