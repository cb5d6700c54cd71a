"""The toolkit's input errors: one line that names the source, the field and the problem."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from a user (a file, an option, a name). The CLI prints it as one line."""


class ScenarioError(InputError):
    """A scenario that cannot be used: ``<source>: <field>: <problem>``."""

    def __init__(self, field: str, problem: str, source: str | None = None):
        self.field = field
        self.problem = problem
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field}: {problem}")

    def at(self, source: str) -> "ScenarioError":
        """The same error, said of ``source`` (a file path or scenario name)."""
        return ScenarioError(self.field, self.problem, source=source)
