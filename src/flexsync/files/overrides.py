"""Dotted-path overrides of a plain document (``controller.lam1=2.0``)."""

from __future__ import annotations

import copy
import re
import tomllib
from collections.abc import Mapping
from typing import Any

import numpy as np

from flexsync.files.errors import Issue, ScenarioFileError, format_path, show_value

_SEGMENT = re.compile(r"^([A-Za-z0-9_\-]+)((?:\[\d+\])*)$")


def parse_path(path: str) -> tuple[str | int, ...]:
    """``"network.edges[3]"`` -> ``("network", "edges", 3)``."""
    if not isinstance(path, str) or not path:
        raise ValueError(f"a path must be a non-empty string like 'controller.lam1', got {path!r}")
    parts: list[str | int] = []
    for segment in path.split("."):
        m = _SEGMENT.match(segment.strip())
        if not m:
            raise ValueError(
                f"bad path {path!r}: segment {segment!r} is not a key (letters, digits, _ or -) "
                "optionally followed by [index]"
            )
        parts.append(m.group(1))
        parts.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return tuple(parts)


def set_path(document: dict, path: str | tuple, value) -> None:
    """Set ``document[path] = value`` in place, creating tables on the way.

    A list index may equal the list's length to append.
    """
    parts = parse_path(path) if isinstance(path, str) else tuple(path)
    text = path if isinstance(path, str) else format_path(parts)
    node: Any = document
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        where = format_path(parts[:depth]) or "the document"
        if isinstance(part, int):
            if not isinstance(node, list):
                raise ValueError(f"{text}: {where} is not a list, so [{part}] does not apply")
            if part > len(node):
                raise ValueError(
                    f"{text}: index {part} is out of range ({where} has {len(node)} entries)"
                )
            if last:
                if part == len(node):
                    node.append(value)
                else:
                    node[part] = value
                return
            if part == len(node):
                node.append({} if isinstance(parts[depth + 1], str) else [])
            node = node[part]
        else:
            if not isinstance(node, dict):
                raise ValueError(
                    f"{text}: {where} is {show_value(node)}, not a table, so it has no key {part!r}"
                )
            if last:
                node[part] = value
                return
            if part not in node:
                node[part] = {} if isinstance(parts[depth + 1], str) else []
            node = node[part]


def parse_value(text: str):
    """A command-line value as TOML (``2``, ``0.5``, ``[1, 2]``, ``true``, ``"x"``);
    anything that is not TOML is taken as a string (``cycle``)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def parse_assignment(text: str) -> tuple[str, Any]:
    """``"controller.lam1=2"`` -> ``("controller.lam1", 2)``."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"expected KEY=VALUE (e.g. controller.lam1=2.0), got {text!r}")
    return key.strip(), parse_value(value.strip())


def apply_overrides(document: Mapping, overrides) -> dict:
    """A copy of ``document`` with dotted-path ``overrides`` applied.

    Parameters
    ----------
    document : mapping
        A plain scenario document (as ``tomllib`` gives it).
    overrides : mapping or iterable
        ``{"controller.lam1": 2.0, "network.edges[3]": [1, 2]}``, or
        ``"path=value"`` strings (values parsed as TOML, see :func:`parse_value`),
        or ``(path, value)`` pairs. Applied in order.

    Raises
    ------
    ScenarioFileError
        For a path that cannot be set (the value itself is validated later).
    """
    out, _ = apply_with_origins(document, overrides, None)
    return out


def apply_with_origins(document, overrides, source) -> tuple[dict, list[tuple[str, str]]]:
    doc = as_plain(document, "")
    if isinstance(overrides, Mapping):
        items = list(overrides.items())
    elif isinstance(overrides, str):
        items = [overrides]
    else:
        items = list(overrides)
    origins: list[tuple[str, str]] = []
    issues = []
    for item in items:
        try:
            if isinstance(item, str):
                text = item
                key, value = parse_assignment(item)
            else:
                key, value = item
                text = f"{key}={show_value(value)}"
            parts = parse_path(key)
            set_path(doc, parts, as_plain(value, key))
            origins.append((format_path(parts), text))
        except (ValueError, TypeError) as exc:
            issues.append(Issue("", str(exc), origin=str(item) if isinstance(item, str) else None))
    if issues:
        raise ScenarioFileError(issues, source)
    return doc, origins


def as_plain(value, path: str):
    """Deep copy into TOML types (dict, list, str, int, float, bool)."""
    if isinstance(value, Mapping):
        return {str(k): as_plain(v, path) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return as_plain(value.tolist(), path)
    if isinstance(value, list | tuple):
        return [as_plain(v, path) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return copy.copy(value)
