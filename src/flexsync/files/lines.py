"""Line numbers of the keys of a TOML text, so that problems can name their line."""

from __future__ import annotations

import re


class LineIndex:
    """Lines of the tables and keys of a TOML text (a light scanner, not a parser)."""

    _HEADER = re.compile(r"^\s*\[\[?\s*([^\[\]]+?)\s*\]\]?\s*(#.*)?$")
    _KEY = re.compile(
        r"^\s*((?:[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*')(?:\s*\.\s*(?:[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*'))*)\s*="
    )

    def __init__(self, text: str):
        self.lines: dict[tuple[str, ...], int] = {}
        self.owner: dict[int, tuple[str, ...]] = {}
        table: tuple[str, ...] = ()
        depth = 0
        key: tuple[str, ...] = ()
        in_string = None
        for number, line in enumerate(text.splitlines(), start=1):
            if in_string:
                if in_string in line:
                    in_string = None
                self.owner[number] = key
                continue
            if depth == 0:
                m = self._HEADER.match(line)
                if m:
                    table = self._split(m.group(1))
                    self.lines.setdefault(table, number)
                    self.owner[number] = key = table
                    continue
                m = self._KEY.match(line)
                if m:
                    key = table + self._split(m.group(1))
                    self.lines.setdefault(key, number)
                    rest = line[m.end() :]
                else:
                    rest = line
            else:
                rest = line
            self.owner[number] = key
            depth, in_string = self._scan(rest, depth)

    @staticmethod
    def _split(dotted: str) -> tuple[str, ...]:
        parts = re.findall(r"\"([^\"]*)\"|'([^']*)'|([A-Za-z0-9_\-]+)", dotted)
        return tuple(next(p for p in groups if p) if any(groups) else "" for groups in parts)

    @staticmethod
    def _scan(rest: str, depth: int):
        i = 0
        while i < len(rest):
            c = rest[i]
            if rest.startswith('"""', i) or rest.startswith("'''", i):
                quote = rest[i : i + 3]
                end = rest.find(quote, i + 3)
                if end < 0:
                    return depth, quote
                i = end + 3
                continue
            if c in "\"'":
                end = i + 1
                while end < len(rest) and rest[end] != c:
                    end += 2 if c == '"' and rest[end] == "\\" else 1
                i = end + 1
                continue
            if c == "#":
                break
            if c in "[{":
                depth += 1
            elif c in "]}":
                depth = max(0, depth - 1)
            i += 1
        return depth, None

    def find(self, path: str) -> int | None:
        """Line of the longest prefix of ``path`` (indices dropped) that appears."""
        keys = tuple(p for p in re.split(r"\.|\[\d+\]", path) if p)
        for n in range(len(keys), 0, -1):
            if keys[:n] in self.lines:
                return self.lines[keys[:n]]
        return None

    def path_at(self, line: int) -> str:
        return ".".join(self.owner.get(line, ()))
