"""Problems found in a scenario file: :class:`Issue` (one, named by its field path) and
:class:`ScenarioFileError` (all of them), and the helpers that write their messages."""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(frozen=True)
class Issue:
    """One problem in a scenario document.

    Attributes
    ----------
    path : str
        Dotted path of the field (``"network.edges[3]"``); ``""`` for the whole file.
    message : str
        What is wrong: the rule, the value received and what was expected.
    line : int or None
        The line in the file, when known (1-based).
    column : int or None
        The column in the line, when known (1-based).
    origin : str or None
        The ``--set`` override that supplied the value, when one did.
    related : tuple of str
        Other fields the problem depends on (``t_end`` for a step count reported at
        ``dt``): an override of one of them is named as its origin too.
    """

    path: str
    message: str
    line: int | None = None
    column: int | None = None
    origin: str | None = None
    related: tuple[str, ...] = ()

    def format(self, source: str | None = None) -> str:
        """``source:line: path: message``, as compilers print it."""
        if self.origin is not None:  # an override, even an empty one
            where = f"--set {self.origin!r}" if not self.origin else f"--set {self.origin}"
        else:
            where = source or "<scenario>"
            if self.line is not None:
                where += f":{self.line}"
                if self.column is not None:
                    where += f":{self.column}"
        path = f"{self.path}: " if self.path else ""
        return f"{where}: {path}{self.message}"

    def to_dict(self) -> dict:
        return {
            "path": self.path,
            "message": self.message,
            "line": self.line,
            "column": self.column,
            "origin": self.origin,
        }


class ScenarioFileError(ValueError):
    """A scenario document that cannot be used; ``issues`` lists every problem found."""

    def __init__(self, issues: Iterable[Issue], source: str | None = None):
        self.issues = list(issues)
        self.source = source
        super().__init__(self.report())

    #: What the heading calls the invalid input.
    kind = "scenario"

    def report(self) -> str:
        """All issues, one per line, after a heading."""
        n = len(self.issues)
        head = f"invalid {self.kind}{f' {self.source}' if self.source else ''}"
        head += f" ({n} problem{'s' if n != 1 else ''}):"
        return "\n".join([head] + [f"  {i.format(self.source)}" for i in self.issues])


class StopResolving(Exception):
    """Internal: stop resolving, problems already recorded."""


def dedupe(issues: list[Issue]) -> list[Issue]:
    seen, out = set(), []
    for i in issues:
        if (i.path, i.message) not in seen:
            seen.add((i.path, i.message))
            out.append(i)
    return out


def format_path(parts) -> str:
    out = ""
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += f".{p}" if out else str(p)
    return out


def show_value(value, limit: int = 60) -> str:
    """A value as a TOML user would write it, shortened."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, str):
        text = json.dumps(value, ensure_ascii=False)
    elif isinstance(value, float):
        text = repr(value)
    elif isinstance(value, dict):
        text = "{" + ", ".join(f"{k} = {show_value(v, limit)}" for k, v in value.items()) + "}"
        text = f"a table {text}"
    elif isinstance(value, list | tuple):
        text = "[" + ", ".join(show_value(v, limit) for v in value) + "]"
    else:
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
