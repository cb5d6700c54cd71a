"""Guards on the shape of the code, read from the source (nothing is imported):

- sizes: no module of ``models/``, ``planners/`` or ``compare/`` over ``MAX_MODULE_LINES``
  lines and no function or method there over ``MAX_FUNCTION_LINES`` (decorators included),
  argument parsers aside (functions named ``*parser``, which read as one table of
  options); ``SIZE_ALLOWED`` lists what may stay over, and starts empty;
- imports: no circle between the modules of those packages.  Module-level imports count
  (those run when a module is first imported: a circle of them can fail half-way);
  so do imports inside functions (those run later, but a circle closed by one still ties
  the two modules to each other): each circle found is named, and ``LAZY_CIRCLES`` lists
  the circles of the second kind that may stay, each closed by a function-level import.
  Imports under ``if TYPE_CHECKING:`` are not counted (they never run);
- tests on private names: at most ``MAX_PRIVATE_LINES`` lines of ``tests/`` name a private
  name (one leading underscore): an attribute of anything but ``self`` or ``cls`` (a
  test's own classes keep their own), a name imported from another module, or a private
  attribute named by a string to ``getattr``, ``setattr``, ``hasattr``, ``delattr`` or
  ``monkeypatch.setattr``/``delattr``.  Tests go through the public surface."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("models", "planners", "compare")
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 60
SIZE_ALLOWED: set = set()  # "path" or "path:function" allowed over the limits
# circles closed by an import inside a function, allowed to stay: (module, module) pairs
LAZY_CIRCLES: set = set()
MAX_PRIVATE_LINES = 15


def _modules() -> dict[str, Path]:
    """Dotted name -> path of every module of the packages."""
    out = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _is_parser(name: str) -> bool:
    return name.endswith("parser")


def test_no_module_or_function_over_the_size_limits():
    over = []
    for path in _modules().values():
        text = path.read_text(encoding="utf-8")
        where = str(path.relative_to(ROOT))
        if len(text.splitlines()) > MAX_MODULE_LINES and where not in SIZE_ALLOWED:
            over.append(f"{where}: {len(text.splitlines())} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and not _is_parser(node.name):
                first = min([node.lineno] + [d.lineno for d in node.decorator_list])
                length = node.end_lineno - first + 1
                if length > MAX_FUNCTION_LINES and f"{where}:{node.name}" not in SIZE_ALLOWED:
                    over.append(f"{where}:{node.lineno} {node.name}: {length} lines")
    assert not over, "over the size limits:\n" + "\n".join(over)


def _type_checking_block(node) -> bool:
    test = node.test
    return isinstance(node, ast.If) and (getattr(test, "id", None) == "TYPE_CHECKING"
                                         or getattr(test, "attr", None) == "TYPE_CHECKING")


def _imports(tree: ast.Module, module: str, is_package: bool, known: set) -> list[tuple[str, bool]]:
    """``(imported module, at module level)`` for every import of ``module``'s tree that
    names a module of the packages (``from package import name`` counts ``package.name``
    where that is a module, else ``package``)."""
    base = module if is_package else module.rpartition(".")[0]
    found = []

    def visit(node, top: bool):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _type_checking_block(child):
                continue
            inner = top and not isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                found.extend((alias.name, top) for alias in child.names if alias.name.split(".")[0] in PACKAGES)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    parent = base
                    for _ in range(child.level - 1):
                        parent = parent.rpartition(".")[0]
                    source = f"{parent}.{child.module}" if child.module else parent
                else:
                    source = child.module or ""
                if source.split(".")[0] not in PACKAGES:
                    continue
                for alias in child.names:
                    sub = f"{source}.{alias.name}"
                    found.append((sub if sub in known else source, top))
            visit(child, inner)

    visit(tree, True)
    return [(name, top) for name, top in found if name in known and name != module]


@functools.lru_cache(maxsize=1)
def _import_graph() -> dict[str, dict[str, bool]]:
    """module -> {imported module: whether some import of it is at module level} (read
    once; not to be changed by its readers)."""
    modules = _modules()
    known = set(modules)
    graph = {}
    for module, path in modules.items():
        edges: dict[str, bool] = {}
        for name, top in _imports(ast.parse(path.read_text(encoding="utf-8")), module,
                                  path.name == "__init__.py", known):
            edges[name] = edges.get(name, False) or top
        graph[module] = edges
    return graph


def _circles(graph: dict[str, dict[str, bool]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index, low, stack, on_stack, out, counter = {}, {}, [], set(), [], [0]

    def connect(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return out


def test_no_import_circle_at_module_level():
    graph = _import_graph()
    top = {v: {w: True for w, at_top in edges.items() if at_top} for v, edges in graph.items()}
    assert not _circles(top), f"module-level import circles: {_circles(top)}"


def test_no_import_circle_through_imports_inside_functions_either():
    circles = [c for c in _circles(_import_graph()) if tuple(c) not in LAZY_CIRCLES]
    assert not circles, f"import circles (closed by an import inside a function): {circles}"


def test_the_import_graph_sees_what_it_must():
    """The graph is read right: a known module-level import, a relative import of a
    sibling, a function-level import (marked so), and a package import."""
    graph = _import_graph()
    assert graph["planners.nlp"]["planners.horizon"] is True
    assert graph["planners.stages"]["planners.horizon_nlp"] is True
    assert graph["compare.cli"] and not all(graph["compare.cli"].values())  # the roof imports the rooms lazily
    assert "models" in graph["planners.base"]
    assert _circles({"a": {"b": True}, "b": {"a": False}, "c": {}}) == [["a", "b"]]


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


PRIVATE_BY_STRING = {"getattr", "setattr", "hasattr", "delattr"}


def private_name_lines(tree: ast.Module) -> set[int]:
    """The lines of a test module that name a private name (the module docstring's rule)."""
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            if not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")):
                lines.add(node.lineno)
        elif isinstance(node, ast.ImportFrom) and any(_private(a.name) for a in node.names):
            lines.add(node.lineno)
        elif isinstance(node, ast.Call):
            func = node.func
            name = func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else ""
            if name in PRIVATE_BY_STRING and any(isinstance(a, ast.Constant) and isinstance(a.value, str)
                                                 and _private(a.value) for a in node.args[1:2]):
                lines.add(node.lineno)
    return lines


def test_at_most_15_test_lines_name_private_names():
    counted = {}
    for path in sorted((ROOT / "tests").rglob("*.py")):
        lines = private_name_lines(ast.parse(path.read_text(encoding="utf-8")))
        if lines:
            counted[str(path.relative_to(ROOT))] = sorted(lines)
    total = sum(map(len, counted.values()))
    assert total <= MAX_PRIVATE_LINES, f"{total} test lines name private names: {counted}"


def test_the_private_name_count_sees_what_it_must():
    code = ("import os\nfrom m import _hidden\nclass T:\n    def f(self):\n        return self._own\n"
            "x = planner._problem\nos._exit\nmonkeypatch.setattr(p, '_solve', 1)\ngetattr(p, 'public')\n"
            "y = a.__dict__\n")
    assert private_name_lines(ast.parse(code)) == {2, 6, 7, 8}
