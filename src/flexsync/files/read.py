"""Reading scenario files: TOML text or a plain document -> :class:`ScenarioRun`."""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

from pydantic import ValidationError

from flexsync.files.errors import Issue, ScenarioFileError, StopResolving, dedupe
from flexsync.files.lines import LineIndex
from flexsync.files.overrides import apply_with_origins, as_plain
from flexsync.files.resolve import Problems, channel_table, resolve
from flexsync.files.schema import OutputSpec, ScenarioSpec
from flexsync.files.schema_errors import issue_from_pydantic
from flexsync.files.write import dumps, recorded_output, scenario_document
from flexsync.result import SimulationError
from flexsync.scenario import Scenario

# ---------------------------------------------------------------------------
# The resolved result of reading a file


@dataclass(frozen=True, eq=False)
class ScenarioRun:
    """A validated scenario file: the :class:`~flexsync.Scenario` and how to run it.

    Attributes
    ----------
    scenario : Scenario
        The experiment, validated by flexsync's constructors.
    simulation : dict
        Keyword arguments of :func:`flexsync.simulate` (``t_end``, ``dt``, ...).
    output : OutputSpec
        What ``flexsync run`` writes.
    seed : int
        The top-level seed.
    description : str
        The file's description.
    document : dict
        The plain document (after overrides) it was read from; derive variants with
        :func:`derive`.
    spec : ScenarioSpec
        The validated document.
    source : str or None
        The file it came from.
    """

    scenario: Scenario
    simulation: dict
    output: OutputSpec
    seed: int
    description: str
    document: dict = field(repr=False)
    spec: ScenarioSpec = field(repr=False)
    source: str | None = None

    def simulate(self, **changes):
        """Run :func:`flexsync.simulate` with the file's settings (``changes`` win).

        The result keeps, in ``attrs``, the resolved file of what ran (the settings of
        the run, its seed and channel table: see :mod:`flexsync.provenance`)."""
        from flexsync.simulate import simulate

        try:
            result = simulate(self.scenario, **{"record": self.output.record,
                                                **self.simulation, **changes})  # fmt: skip
        except SimulationError as exc:
            if exc.result is not None:
                self._keep_provenance(exc.result)
            raise
        return self._keep_provenance(result)

    def _keep_provenance(self, result):
        """``result`` with this file's resolved text, seed and source in its attrs."""
        output = recorded_output(self.output.model_dump(exclude_none=True), result.recorded)
        ran = replace(self, simulation=dict(result.settings), output=OutputSpec(**output))
        result.attrs.update(
            scenario=ran.to_toml(),
            scenario_name=self.scenario.name,
            seed=int(self.seed),
            source_file=self.source or "",
        )
        return result

    def to_toml(self, *, header: str | None = None) -> str:
        """The resolved file: every value explicit (see :func:`dumps`)."""
        return dumps(
            self.scenario,
            simulation=self.simulation,
            output=self.output.model_dump(exclude_none=True),
            seed=self.seed,
            description=self.description,
            header=header,
            channels=self._channel_table(),
        )

    def to_document(self) -> dict:
        """The resolved file as a plain dict."""
        return scenario_document(
            self.scenario,
            simulation=self.simulation,
            output=self.output.model_dump(exclude_none=True),
            seed=self.seed,
            description=self.description,
            channels=self._channel_table(),
        )

    def _channel_table(self) -> dict | None:
        return None if self.spec.channels is None else channel_table(self.spec)


# ---------------------------------------------------------------------------
# Reading


def load_document(path: str | os.PathLike) -> dict:
    """The plain TOML document of ``path`` (raises :class:`ScenarioFileError`)."""
    text = _read_text(path)
    return _parse(text, str(path))


def load(path: str | os.PathLike, overrides=None) -> ScenarioRun:
    """Read, validate and resolve the scenario file ``path``.

    Parameters
    ----------
    path : path
        A TOML scenario file.
    overrides : mapping or iterable, optional
        Dotted-path changes applied before validation (see :func:`apply_overrides`);
        those that change the experiment are added to its name.

    Raises
    ------
    ScenarioFileError
        Naming every problem by its field path and line.
    """
    text = _read_text(path)
    return loads(text, overrides=overrides, source=str(path), default_name=Path(path).stem)


def loads(
    text: str,
    *,
    overrides=None,
    source: str | None = None,
    default_name: str = "scenario",
) -> ScenarioRun:
    """Read, validate and resolve a scenario from TOML ``text``."""
    doc = _parse(text, source)
    return from_document(
        doc, overrides=overrides, source=source, text=text, default_name=default_name
    )


def from_document(
    document: Mapping,
    *,
    overrides=None,
    source: str | None = None,
    text: str | None = None,
    default_name: str = "scenario",
) -> ScenarioRun:
    """Validate and resolve a plain document (the dict ``tomllib`` gives).

    ``text`` (the TOML it came from) lets problems carry line numbers.
    """
    origins = []
    if overrides:
        document, origins = apply_with_origins(document, overrides, source)
        _name_changes(document, origins, default_name)
    else:
        document = as_plain(document, "")
    lines = LineIndex(text) if text is not None else None

    def locate(issue: Issue) -> Issue:
        fields = (issue.path, *issue.related)
        origin = next(
            (
                o
                for p, o in reversed(origins)
                for f in fields
                if f == p or f.startswith((p + ".", p + "["))
            ),
            None,
        )
        if origin is not None:
            return Issue(issue.path, issue.message, origin=origin)
        if lines is not None and issue.line is None:
            return Issue(issue.path, issue.message, line=lines.find(issue.path))
        return issue

    try:
        spec = ScenarioSpec.model_validate(document)
    except ValidationError as exc:
        issues = [issue_from_pydantic(e) for e in exc.errors(include_url=False)]
        raise ScenarioFileError([locate(i) for i in dedupe(issues)], source) from None
    problems = Problems()
    try:
        folder = Path(source).parent if source else None
        scenario, simulation = resolve(spec, problems, default_name, folder)
    except StopResolving:
        pass
    if problems.issues:
        raise ScenarioFileError([locate(i) for i in problems.issues], source) from None
    return ScenarioRun(
        scenario=scenario,
        simulation=simulation,
        output=spec.output,
        seed=spec.seed,
        description=spec.description,
        document=document,
        spec=spec,
        source=source,
    )


#: Top-level keys of a scenario document that change the experiment itself (an override
#: of one of them is added to the scenario's name).
_EXPERIMENT_KEYS = ("robots", "network", "delays", "controller", "channels", "initial", "seed")


def _name_changes(document: dict, origins, default_name: str) -> None:
    """Add the overrides that change the experiment to its name, in place:
    ``"paper, delay 0.5 s"`` with ``delays=2.5`` becomes
    ``"paper, delay 0.5 s (delays=2.5)"``, so results do not carry a stale label. An
    override of ``name`` itself is kept as given."""
    if any(path == "name" for path, _ in origins):
        return
    changes = [
        text for path, text in origins if path.split(".")[0].split("[")[0] in _EXPERIMENT_KEYS
    ]
    name = document.get("name", default_name)
    if changes and isinstance(name, str):
        document["name"] = f"{name} ({', '.join(changes)})"


def derive(base, overrides, **kwargs) -> ScenarioRun:
    """A scenario derived from ``base`` by dotted-path ``overrides``.

    ``base`` is a file path, a plain document or a :class:`ScenarioRun` (whose
    ``document`` is used). This is what a sweep calls once per member::

        base = files.load_document("ring.toml")
        runs = [files.derive(base, {"delays": d}) for d in (0.1, 0.5, 1.0)]
    """
    if isinstance(base, ScenarioRun):
        kwargs.setdefault("source", base.source)
        base = base.document
    elif isinstance(base, str | os.PathLike):
        kwargs.setdefault("source", str(base))
        kwargs.setdefault("default_name", Path(base).stem)
        base = load_document(base)
    return from_document(base, overrides=overrides, **kwargs)


def _read_text(path) -> str:
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ScenarioFileError(
            [Issue("", f"cannot read the file: {exc.strerror or exc}")], str(path)
        ) from None
    if data.startswith(b"\xef\xbb\xbf"):
        bom = "starts with a UTF-8 byte-order mark (BOM), which TOML does not allow"
        raise ScenarioFileError([Issue("", f"{bom}: save it as UTF-8 without BOM")], str(path))
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioFileError(
            [Issue("", f"not UTF-8 text (byte {exc.start}); TOML files are UTF-8")], str(path)
        ) from None


_TOML_POSITION = re.compile(r"\(at line (\d+), column (\d+)\)")


def _parse(text: str, source: str | None) -> dict:
    try:
        return tomllib.loads(text)
    except RecursionError:
        raise ScenarioFileError([Issue("", "TOML nested too deeply")], source) from None
    except ValueError as exc:
        message = str(exc)
        m = _TOML_POSITION.search(message)
        line = column = None
        if m:
            line, column = int(m.group(1)), int(m.group(2))
            message = message[: m.start()].rstrip()
        path = LineIndex(text).path_at(line) if line else ""
        raise ScenarioFileError(
            [Issue(path, f"TOML syntax error: {message}", line=line, column=column)], source
        ) from None
