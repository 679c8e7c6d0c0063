"""A sweep's definition: read and checked, normalised into a :class:`Sweep` that knows
every run's overrides."""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError

from flexsync import files
from flexsync.files.schema_errors import models_in
from flexsync.sweeps.errors import SweepFileError
from flexsync.sweeps.spec import (
    DRAWS,
    FORMAT_VERSION,
    ChoiceDraw,
    DigraphDraw,
    GridAxis,
    IntegersDraw,
    LogUniformDraw,
    NormalDraw,
    Options,
    PerEdgeDraw,
    SamplesAxis,
    SeedDraw,
    SweepSpec,
    UniformDraw,
    ZipAxis,
)

#: Most values a linspace or geomspace axis may have.
MAX_GRID_POINTS = 10_000_000
_EXECUTION_ONLY = ("batch_size",)


# ---------------------------------------------------------------------------
# The normalised sweep


@dataclass(frozen=True)
class _Axis:
    kind: str  # "grid", "zip", "samples"
    name: str
    size: int
    paths: tuple[str, ...]
    values: tuple[tuple, ...] = ()  # grid/zip: one tuple per path
    draws: tuple = ()  # samples: validated draw models


@dataclass(frozen=True, eq=False)
class Sweep:
    """A validated sweep: the base document, the axes and the options.

    Attributes
    ----------
    name, description : str
    seed : int
        Root of every random draw (``numpy.random.SeedSequence(seed)``).
    base : dict
        The base scenario document (a file's document, read once).
    overrides : dict
        Dotted-path changes applied to the base for every run.
    axes : tuple
        The axes in order; the last varies fastest.
    options : Options
    definition : dict
        Everything the results depend on, as plain JSON; ``hash`` is its SHA-256.
    source : str or None
        The sweep file.
    """

    name: str
    description: str
    seed: int
    base: dict = field(repr=False)
    overrides: dict = field(repr=False)
    axes: tuple
    options: Options
    definition: dict = field(repr=False)
    hash: str = ""
    source: str | None = None

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(a.size for a in self.axes)

    @property
    def n_runs(self) -> int:
        return math.prod(self.shape)

    @property
    def dims(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    @property
    def parameters(self) -> tuple[str, ...]:
        """The swept paths, in order (one column each)."""
        return tuple(p for a in self.axes for p in a.paths)

    def index(self, run: int) -> tuple[int, ...]:
        """The position of ``run`` on every axis."""
        if not 0 <= run < self.n_runs:
            raise IndexError(f"run must be in 0..{self.n_runs - 1}, got {run}")
        return tuple(int(i) for i in np.unravel_index(run, self.shape)) if self.axes else ()

    def assignments(self, run: int) -> tuple[dict, list[tuple[str, Any]]]:
        """The document of ``run`` and the ``(path, value)`` pairs its axes set."""
        doc = files.apply_overrides(self.base, self.overrides)
        pairs: list[tuple[str, Any]] = []
        for a, (axis, i) in enumerate(zip(self.axes, self.index(run), strict=True)):
            if axis.kind in ("grid", "zip"):
                for path, values in zip(axis.paths, axis.values, strict=True):
                    files.set_path(doc, path, _copy(values[i]))
                    pairs.append((path, values[i]))
                continue
            for f, draw in enumerate(axis.draws):
                rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(a, i, f)))
                value = _draw(draw, rng, doc)
                files.set_path(doc, draw.path, _copy(value))
                pairs.append((draw.path, value))
        return doc, pairs

    def derive(self, run: int) -> files.ScenarioRun:
        """The scenario of ``run`` (raises :class:`~flexsync.files.ScenarioFileError`)."""
        doc, _ = self.assignments(run)
        return files.from_document(doc, source=self.source, default_name=self.name)

    def column_types(self) -> dict[str, str]:
        """Arrow type of every parameter column: float64, int64, bool, string or json."""
        out = {}
        for axis in self.axes:
            if axis.kind in ("grid", "zip"):
                for path, values in zip(axis.paths, axis.values, strict=True):
                    out[path] = infer_type(values)
            else:
                for d in axis.draws:
                    out[d.path] = _draw_type(d)
        return out


def _copy(value):
    return json.loads(json.dumps(value)) if isinstance(value, list | dict) else value


def infer_type(values) -> str:
    if all(type(v) is bool for v in values):
        return "bool"
    if all(type(v) is int for v in values):
        return "int64"
    if all(type(v) in (int, float) for v in values):
        return "float64"
    if all(isinstance(v, str) for v in values):
        return "string"
    return "json"


def _draw_type(d) -> str:
    if getattr(d, "size", None) is not None:
        return "json"
    if isinstance(d, UniformDraw | LogUniformDraw | NormalDraw):
        return "float64"
    if isinstance(d, IntegersDraw | SeedDraw):
        return "int64"
    if isinstance(d, ChoiceDraw):
        return infer_type(d.values)
    return "json"


def _get_path(doc, path: str):
    node = doc
    for part in files.parse_path(path):
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            raise ValueError(f"{path!r} is not set in the scenario of this run") from None
    return node


def _count(value, what: str, doc) -> int:
    n = _get_path(doc, value) if isinstance(value, str) else value
    if type(n) is not int or n < 1:
        raise ValueError(f"{what}: expected a positive integer, got {n!r}")
    return n


def _draw(d, rng: np.random.Generator, doc):
    """One draw of ``d`` (plain Python values)."""
    if isinstance(d, SeedDraw):
        return int(rng.integers(0, 2**63 - 1))
    if isinstance(d, DigraphDraw):
        from flexsync.network import Graph

        n = _count(d.nodes, f"{d.path}: nodes", doc)
        g = Graph.random_strongly_connected(n, d.p, seed=rng)
        return {"edges": [[int(s), int(r)] for s, r in zip(g.senders, g.receivers, strict=True)]}
    if isinstance(d, PerEdgeDraw):
        edges = _get_path(doc, d.edges)
        if not isinstance(edges, list) or not all(isinstance(e, list) for e in edges):
            raise ValueError(f"{d.path}: {d.edges} is not a list of [sender, receiver] pairs")
        values = _uniform(d.law, d.low, d.high, rng, len(edges))
        return {"per_edge": [[e[0], e[1], float(v)] for e, v in zip(edges, values, strict=True)]}
    size = None if d.size is None else _count(d.size, f"{d.path}: size", doc)
    shape = () if size is None else (size,)
    if isinstance(d, UniformDraw | LogUniformDraw):
        law = "uniform" if isinstance(d, UniformDraw) else "loguniform"
        out = _uniform(law, d.low, d.high, rng, shape)
    elif isinstance(d, NormalDraw):
        out = d.mean + d.std * rng.standard_normal(shape)
    elif isinstance(d, IntegersDraw):
        out = rng.integers(d.low, d.high, size=shape, endpoint=True)
    else:
        p = None
        if d.weights is not None:
            w = np.asarray(d.weights, float)
            p = w / w.sum()
        picks = rng.choice(len(d.values), size=shape, p=p)
        if size is None:
            return _copy(d.values[int(picks)])
        return [_copy(d.values[int(k)]) for k in picks]
    return np.asarray(out).tolist()


def _uniform(law, low, high, rng, shape):
    if law == "uniform":
        return rng.uniform(low, high, shape)
    return np.exp(rng.uniform(math.log(low), math.log(high), shape))


# ---------------------------------------------------------------------------
# Reading a definition


def load_sweep(path: str | os.PathLike) -> Sweep:
    """Read and validate the sweep file ``path`` (TOML; see ``docs/sweeps.md``).

    Raises
    ------
    SweepFileError
        Naming every problem by its path in the file (``axes[1].draw[0].low``).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepFileError([files.Issue("", f"cannot read the file: {exc}")], str(path)) from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepFileError([files.Issue("", f"TOML syntax error: {exc}")], str(path)) from None
    return from_document(doc, source=str(path), root=path.parent, default_name=path.stem)


def from_document(
    document: Mapping,
    *,
    source: str | None = None,
    root: str | os.PathLike | None = None,
    default_name: str = "sweep",
) -> Sweep:
    """Validate a plain sweep document (what ``tomllib`` gives for a sweep file).

    ``root`` is the folder a ``base`` path is relative to (default: the working folder).
    """
    document = as_plain(document)
    issues: list[files.Issue] = []
    try:
        spec = SweepSpec.model_validate(document)
    except ValidationError as exc:
        raise SweepFileError(_issues(exc, ()), source) from None
    # the base scenario
    if isinstance(spec.base, str):
        base_path = Path(root or ".") / spec.base
        try:
            base = files.load_document(base_path)
        except files.ScenarioFileError as exc:
            raise SweepFileError(
                [files.Issue("base", f"{base_path}: {i.message}") for i in exc.issues], source
            ) from None
    else:
        base = spec.base
    try:
        files.from_document(base, overrides=spec.overrides)
    except files.ScenarioFileError as exc:
        raise SweepFileError(
            [
                files.Issue(
                    "overrides" if i.origin else "base",
                    f"the base scenario{' with its overrides' if spec.overrides else ''} "
                    f"is not valid on its own: {i.path + ': ' if i.path else ''}{i.message}",
                )
                for i in exc.issues
            ],
            source,
        ) from None
    for key in spec.overrides:
        issues += [files.Issue(f"overrides.{key}", m) for m in _path_problems(key)]
    axes, seen_paths, seen_names = [], {}, set()
    for a, raw in enumerate(spec.axes):
        where = f"axes[{a}]"
        axis, found = _axis(raw, where)
        issues += found
        if axis is None:
            continue
        for p in axis.paths:
            issues += [files.Issue(where, f"path {p!r}: {m}") for m in _path_problems(p)]
            if p in seen_paths:
                issues.append(files.Issue(where, f"path {p!r} is already set by {seen_paths[p]}"))
            seen_paths[p] = where
        if axis.name in seen_names:
            issues.append(files.Issue(f"{where}.name", f"axis name {axis.name!r} is used twice"))
        seen_names.add(axis.name)
        axes.append(axis)
    if issues:
        raise SweepFileError(issues, source)
    definition = {
        "format_version": FORMAT_VERSION,
        "seed": spec.seed,
        "base": base,
        "overrides": spec.overrides,
        "axes": [_axis_definition(ax) for ax in axes],
        "options": {k: v for k, v in spec.options.model_dump().items() if k not in _EXECUTION_ONLY},
    }
    digest = hashlib.sha256(canonical_json(definition).encode()).hexdigest()
    plan = Sweep(
        name=spec.name or default_name,
        description=spec.description,
        seed=spec.seed,
        base=base,
        overrides=spec.overrides,
        axes=tuple(axes),
        options=spec.options,
        definition=definition,
        hash=digest,
        source=source,
    )
    if plan.n_runs > 100_000_000:
        raise SweepFileError(
            [files.Issue("axes", f"{plan.n_runs} runs; at most 100000000 are allowed")], source
        )
    return plan


def _axis(raw, where) -> tuple[_Axis | None, list[files.Issue]]:
    if not isinstance(raw, dict):
        return None, [files.Issue(where, f"expected a table, got {raw!r}")]
    try:
        if "samples" in raw or "draw" in raw:
            spec = SamplesAxis.model_validate(raw)
        elif "zip" in raw:
            spec = ZipAxis.model_validate(raw)
        else:
            spec = GridAxis.model_validate(raw)
    except ValidationError as exc:
        return None, _issues(exc, (where,))
    if isinstance(spec, SamplesAxis):
        draws, issues = [], []
        for f, d in enumerate(spec.draw):
            at = f"{where}.draw[{f}]"
            kind = d.get("distribution") if isinstance(d, dict) else None
            if kind not in DRAWS:
                msg = "needs 'distribution', one of " + ", ".join(map(repr, DRAWS))
                close = difflib.get_close_matches(str(kind), list(DRAWS), n=1)
                if kind is not None:
                    msg += f"; got {kind!r}" + (f" (did you mean {close[0]!r}?)" if close else "")
                issues.append(files.Issue(f"{at}.distribution", msg))
                continue
            try:
                draw = DRAWS[kind].model_validate(d)
            except ValidationError as exc:
                issues += _issues(exc, (at,))
                continue
            issues += _draw_problems(draw, at)
            draws.append(draw)
        paths = tuple(d.path for d in draws)
        if len(set(paths)) != len(paths):
            issues.append(files.Issue(where, "a path is drawn twice in one axis"))
        axis = _Axis("samples", spec.name, spec.samples, paths, draws=tuple(draws))
        return (None if issues else axis), issues
    members = spec.zip if isinstance(spec, ZipAxis) else [spec]
    values, issues = [], []
    for m, member in enumerate(members):
        at = f"{where}.zip[{m}]" if isinstance(spec, ZipAxis) else where
        vals, found = _grid_values(member, at)
        issues += found
        values.append(vals)
    if issues:
        return None, issues
    sizes = {len(v) for v in values}
    if len(sizes) != 1:
        return None, [
            files.Issue(f"{where}.zip", f"zipped lists must have one length, got {sorted(sizes)}")
        ]
    paths = tuple(m.path for m in members)
    if len(set(paths)) != len(paths):
        return None, [files.Issue(f"{where}.zip", "a path is given twice")]
    kind = "zip" if isinstance(spec, ZipAxis) else "grid"
    name = spec.name or paths[0]
    return _Axis(kind, name, sizes.pop(), paths, values=tuple(tuple(v) for v in values)), []


def _grid_values(member, where) -> tuple[list, list[files.Issue]]:
    forms = [k for k in ("values", "linspace", "geomspace") if getattr(member, k) is not None]
    if len(forms) != 1:
        got = ", ".join(forms) if forms else "none"
        return [], [
            files.Issue(where, f"give exactly one of values, linspace, geomspace; got {got}")
        ]
    form = forms[0]
    if form == "values":
        return list(member.values), []
    start, stop, num = getattr(member, form)
    if num != int(num) or not 1 <= num <= MAX_GRID_POINTS:
        return [], [
            files.Issue(
                f"{where}.{form}[2]",
                f"expected a whole count from 1 to {MAX_GRID_POINTS:.0e}, got {num!r}",
            )
        ]
    if form == "geomspace" and (start <= 0 or stop <= 0):
        return [], [files.Issue(f"{where}.geomspace", "start and stop must be > 0")]
    fn = np.linspace if form == "linspace" else np.geomspace
    return [float(v) for v in fn(start, stop, int(num))], []


def _draw_problems(d, at) -> list[files.Issue]:
    out = []
    if isinstance(d, UniformDraw | LogUniformDraw | PerEdgeDraw | IntegersDraw) and d.high < d.low:
        out.append(files.Issue(f"{at}.high", f"must be >= low = {d.low!r}, got {d.high!r}"))
    if isinstance(d, PerEdgeDraw) and d.law == "loguniform" and d.low <= 0:
        out.append(files.Issue(f"{at}.low", "must be > 0 for law = 'loguniform'"))
    if isinstance(d, ChoiceDraw) and d.weights is not None:
        if len(d.weights) != len(d.values):
            out.append(files.Issue(f"{at}.weights", "give one weight per value"))
        elif sum(d.weights) <= 0:
            out.append(files.Issue(f"{at}.weights", "must not all be 0"))
    for key in ("size", "nodes"):
        ref = getattr(d, key, None)
        if isinstance(ref, str):
            out += [files.Issue(f"{at}.{key}", m) for m in _path_problems(ref)]
    if isinstance(d, PerEdgeDraw):
        out += [files.Issue(f"{at}.edges", m) for m in _path_problems(d.edges)]
    return out


def _axis_definition(axis: _Axis) -> dict:
    if axis.kind == "samples":
        return {
            "kind": "samples",
            "name": axis.name,
            "samples": axis.size,
            "draw": [d.model_dump() for d in axis.draws],
        }
    return {
        "kind": axis.kind,
        "name": axis.name,
        "paths": list(axis.paths),
        "values": [list(v) for v in axis.values],
    }


def _path_problems(path: str) -> list[str]:
    """What is wrong with a dotted path against the scenario schema (empty if fine)."""
    try:
        parts = files.parse_path(path)
    except ValueError as exc:
        return [str(exc)]
    models: list[type[BaseModel]] = [files.ScenarioSpec]
    for depth, part in enumerate(parts):
        if isinstance(part, int):
            continue
        known = [m for m in models if part in m.model_fields]
        if not known:
            allowed = sorted({k for m in models for k in m.model_fields})
            msg = f"unknown key {part!r}"
            close = difflib.get_close_matches(part, allowed, n=1, cutoff=0.6)
            if close:
                msg += f"; did you mean {close[0]!r}?"
            where = ".".join(str(p) for p in parts[:depth]) or "the top level"
            return [f"{msg} (allowed at {where}: {', '.join(allowed)})"]
        models = [m for k in known for m in models_in(k.model_fields[part].annotation)]
        if not models:
            return []  # a value, not a table: deeper parts index into it
    return []


#: pydantic's names of union branches in an error's location (not keys of the file).
_BRANCHES = {"int", "str", "float", "bool", "list", "dict", "none"}


def _issues(exc: ValidationError, prefix: tuple) -> list[files.Issue]:
    """One issue per field path; of a union's branches, the one for the value's type."""
    found: dict[str, list[dict]] = {}
    for e in exc.errors(include_url=False):
        loc = list(prefix) + [
            p
            for p in e["loc"]
            if not (isinstance(p, str) and ("[" in p or "-" in p or p in _BRANCHES))
        ]
        path = ""
        for p in loc:
            path += f"[{p}]" if isinstance(p, int) else (f".{p}" if path else str(p))
        found.setdefault(path, []).append(e)
    out = []
    for path, errors in found.items():
        fitting = [e for e in errors if not e["type"].endswith("_type")] or errors
        e = fitting[0]
        if e["type"] == "extra_forbidden":
            msg = f"unknown key {str(e['loc'][-1])!r}"
        elif e["type"] == "missing":
            msg = "required, but missing"
        else:
            msg = f"{e['msg']}, got {e.get('input')!r}"
        out.append(files.Issue(path, msg))
    return out


def as_plain(value):
    if isinstance(value, Mapping):
        return {str(k): as_plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return as_plain(value.tolist())
    if isinstance(value, list | tuple):
        return [as_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def canonical_json(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)
