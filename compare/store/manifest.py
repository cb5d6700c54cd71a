"""What a store's suite.json records besides the suite (the package versions) and how a
suite given to ``run`` is held to the one a store records: a resume goes ahead only
with the same suite (where a file was found aside) and the same package versions."""

from __future__ import annotations

import json
import platform
import re
from importlib.metadata import PackageNotFoundError, version

VERSIONED = ("numpy", "casadi", "cvxpy", "clarabel", "pandas", "aoa-pathopt")


def package_versions() -> dict:
    """The versions suite.json records: Python's and ``VERSIONED``'s (None where missing)."""
    out = {"python": platform.python_version()}
    for name in VERSIONED:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def same_suite_problem(stored: dict, resolved: dict, versions: dict) -> str | None:
    """How the suite.json ``stored`` differs from the suite ``resolved`` and the package
    ``versions`` of this call (the first difference, its values there and now), or None."""
    where = _first_difference(unsourced(stored.get("suite")), unsourced(resolved))
    if where is not None:
        old, new = _lookup(stored.get("suite"), where), _lookup(resolved, where)
        return (f"holds a different suite ({where}: {_show(old)} there, {_show(new)} now); resume it with the "
                "same suite or use a new --out")
    old_versions = stored.get("versions", {})
    for name, value in versions.items():
        if old_versions.get(name) != value:
            return (f"was started with {name} {old_versions.get(name)} (now {value}); results would mix "
                    "versions: finish it with the same packages or use a new --out")
    return None


def unsourced(value):
    """``value`` (a resolved suite, or part of one) without its ``source`` keys: where a
    file was found is not what it says, so two suites that differ there alone are one."""
    if isinstance(value, dict):
        return {k: unsourced(v) for k, v in value.items() if k != "source"}
    if isinstance(value, list):
        return [unsourced(v) for v in value]
    return value


def _first_difference(old, new, path="suite") -> str | None:
    if isinstance(old, dict) and isinstance(new, dict):
        for key in list(old) + [k for k in new if k not in old]:
            if key not in old or key not in new:
                return f"{path}.{key}"
            diff = _first_difference(old[key], new[key], f"{path}.{key}")
            if diff:
                return diff
        return None
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        for i, (a, b) in enumerate(zip(old, new)):
            diff = _first_difference(a, b, f"{path}[{i}]")
            if diff:
                return diff
        return None
    return None if old == new else path


def _show(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _lookup(data, path: str):
    node = data
    for name, index in re.findall(r"\.([^.\[]+)|\[(\d+)\]", path[len("suite"):]):
        try:
            node = node[int(index)] if index else node[name]
        except (KeyError, IndexError, TypeError):
            return None
    return node
