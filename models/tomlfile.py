"""The one reader of TOML files (scenarios, suites) and TOML snippets (``-o KEY=VALUE``).

A file must be at most ``MAX_TOML_BYTES`` long, UTF-8 (TOML says so), parse,
and nest at most ``MAX_TOML_DEPTH`` arrays and tables deep; anything else is a
``TomlError`` of one line, never a traceback.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from .errors import InputError
from .limits import MAX_TOML_BYTES, MAX_TOML_DEPTH


class TomlError(InputError):
    """A TOML file or snippet that cannot be used; ``field`` is ``toml`` or ``file``."""

    def __init__(self, field: str, problem: str):
        self.field, self.problem = field, problem
        super().__init__(f"{field}: {problem}")


def is_file(path) -> bool:
    """Whether ``path`` (a path, or an importlib resource) is a file; False for a name the
    file system cannot take (a part longer than it allows), where ``is_file`` raises."""
    try:
        return (Path(path) if isinstance(path, str) else path).is_file()
    except OSError:
        return False


def read_toml(path) -> dict:
    """The table of the TOML file at ``path`` (a path or an importlib resource)."""
    try:
        with (open(path, "rb") if isinstance(path, (str, Path)) else path.open("rb")) as fh:
            data = fh.read(MAX_TOML_BYTES + 1)  # never more than the limit in memory
    except OSError as exc:
        raise TomlError("file", f"cannot be read: {exc.strerror or exc}") from None
    if len(data) > MAX_TOML_BYTES:
        raise TomlError("file", f"longer than {MAX_TOML_BYTES // 2**20} MiB")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TomlError("toml", f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})") from None
    return parse_toml(text)


# the tokens of TOML text that matter to its keys' depth: strings (whose dots are text),
# comments, the characters that end a key, and everything else in runs
_TOKENS = re.compile(r'''"""(?:[^\\]|\\.)*?"""|\'\'\'.*?\'\'\'|"(?:[^"\\\n]|\\.)*"|'[^'\n]*'|#[^\n]*|[=\[\]{},\n]|[^"'#=\[\]{},\n]+|["']''',
                     re.S)


_DOTTY_LINE = re.compile(r"^(?:[^\n.]*\.){%d}" % MAX_TOML_DEPTH, re.M)  # a line with MAX_TOML_DEPTH dots


def _key_depth_problem(text: str) -> str | None:
    """Why ``text`` holds a dotted key (``a.b.c = 1``, ``[a.b.c]``) of more than
    ``MAX_TOML_DEPTH`` parts, or None: found by counting the dots between the characters
    that end a key, outside strings and comments, before any parsing (a parser builds a
    table per part and takes time and memory that grow faster than the text).  A float's
    one dot never reaches the bound."""
    if _DOTTY_LINE.search(text) is None:  # a key is on one line: no line that long, no key that deep
        return None
    dots = 0
    for match in _TOKENS.finditer(text):
        token = match.group()
        first = token[0]
        if first in "\"'":
            continue  # a string (a quoted part of a key, or a value) goes on the same key
        if first == "#" or first in "=[]{},\n":
            dots = 0
            continue
        dots += token.count(".")
        if dots >= MAX_TOML_DEPTH:
            return f"a dotted key of more than {MAX_TOML_DEPTH} parts (nested more than {MAX_TOML_DEPTH} tables deep)"
    return None


def parse_toml(text: str) -> dict:
    """The table of TOML ``text``; too deep a nesting is refused, not a RecursionError,
    and too deep a dotted key before the text is parsed."""
    problem = _key_depth_problem(text)
    if problem:
        raise TomlError("toml", problem)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise TomlError("toml", f"syntax error: {exc}") from None
    except RecursionError:
        raise TomlError("toml", f"nested more than {MAX_TOML_DEPTH} arrays or tables deep") from None
    if _depth(data) > MAX_TOML_DEPTH:
        raise TomlError("toml", f"nested more than {MAX_TOML_DEPTH} arrays or tables deep")
    return data


def _depth(value) -> int:
    """How many arrays and tables deep ``value`` nests (a table alone is 1), without recursion."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict):
            children = node.values()
        elif isinstance(node, list):
            children = node
        else:
            continue
        deepest = max(deepest, depth)
        stack.extend((child, depth + 1) for child in children if isinstance(child, (dict, list)))
    return deepest
