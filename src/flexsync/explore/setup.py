"""The explorer's setup: a scenario document, where it starts, what the page may ask.

The page edits a plain scenario document (the dict a TOML scenario file reads as) and
sends it whole. :func:`check` validates it exactly as a file is validated
(:func:`flexsync.files.from_document`) and adds the explorer's own limits: no custom
control laws (a file that names one runs its module's code), and a bounded amount of
work per request, so that no request can tie the server up or fill its memory.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from flexsync import files
from flexsync.files.errors import Issue, ScenarioFileError

__all__ = ["Start", "bundled_starts", "open_start", "check", "export_toml", "LIMITS"]

#: The explorer's limits per request: robots, simulated steps times robots, output
#: points, and the size of a request body [bytes].
LIMITS = {"agents": 400, "agent_steps": 6e7, "points": 2e5, "body_bytes": 1_000_000}

#: The bundled examples offered as starting points: key -> (file, label, changes to its
#: [simulation] table). They run on dp54 so that a change redraws live: the paper
#: experiment at rtol = atol = 1e-10, an output every 50 ms (for delays 0 to 5 s its
#: link angles within 4.4e-10 rad of RK4's at 1 ms, its disagreement within 1e-4
#: relative above 1e-8 rad and 0.5 % above 1e-10 rad; 13 ms instead of 60 ms); the
#: ring, which dp54 steps about 10x faster than RK4 at 1 ms, at the default tolerance.
_BUNDLED = {
    "paper": (
        "paper.toml",
        "Paper, Section V (3 robots, cycle)",
        {"solver": "dp54", "rtol": 1e-10, "atol": 1e-10, "save_every": 50},
    ),
    "ring100": (
        "ring100.toml",
        "Ring of 100 robots (dp54, 40 s)",
        {"solver": "dp54", "t_end": 40.0},
    ),
    "lossy": ("lossy.toml", "Paper robots, sampled lossy channels", {}),
    "arms": ("arms.toml", "Six two-link arms (20 % inertia errors)", {}),
}


@dataclass(frozen=True)
class Start:
    """A starting point of the page.

    Attributes
    ----------
    key : str
        How the page names it (the only thing a request may name: never a path).
    label : str
        What the page shows.
    document : dict
        Its scenario document, read and validated when the explorer started.
    """

    key: str
    label: str
    document: dict


def _bundled_path(file: str) -> Path:
    return Path(str(resources.files("flexsync") / "examples" / file))


def open_start(path: str | None, key: str = "file", label: str | None = None) -> Start:
    """The scenario file ``path`` as a :class:`Start` (``None``: the paper experiment).

    Raises
    ------
    ScenarioFileError
        If the file is invalid, names a custom control law, or exceeds :data:`LIMITS`.
    """
    if path is None:
        return bundled_starts()[0]
    document = files.load_document(path)
    _refuse_custom(document, str(path))
    _check_work(files.load(path), str(path))  # the file's messages, with line numbers
    return Start(key, label or f"{Path(path).name} (opened)", document)


def bundled_starts() -> list[Start]:
    """The bundled examples the page offers (the paper experiment first)."""
    out = []
    for key, (file, label, simulation) in _BUNDLED.items():
        document = files.load_document(_bundled_path(file))
        document["simulation"].update(simulation)
        check(document, source=file)
        out.append(Start(key, label, document))
    return out


def check(document, *, source: str | None = None) -> files.ScenarioRun:
    """Validate a document from the page as a scenario file, within the explorer's limits.

    Parameters
    ----------
    document : object
        What the page sent (anything: it is checked to be a table first).
    source : str, optional
        Where it came from, for the messages.

    Returns
    -------
    ScenarioRun

    Raises
    ------
    ScenarioFileError
        Naming each problem by its field path, the value and what was expected.
    """
    if not isinstance(document, Mapping):
        raise ScenarioFileError(
            [Issue("", f"expected a scenario table, got {type(document).__name__}")], source
        )
    _refuse_custom(document, source)
    run = files.from_document(copy.deepcopy(dict(document)), source=None)
    _check_work(run, source)
    return run


def _refuse_custom(document: Mapping, source: str | None) -> None:
    """Refuse a custom law before anything reads its module."""
    controller = document.get("controller")
    if isinstance(controller, Mapping) and controller.get("type") == "custom":
        raise ScenarioFileError(
            [
                Issue(
                    "controller.type",
                    'the explorer does not run custom laws (type = "custom" imports and '
                    "runs code named by the file); run it with flexsync run",
                )
            ],
            source,
        )


def _check_work(run: files.ScenarioRun, source: str | None) -> None:
    """Refuse a run larger than :data:`LIMITS`."""
    sc, sim = run.scenario, run.simulation
    issues = []
    if sc.n_agents > LIMITS["agents"]:
        issues.append(
            Issue(
                "robots.n_agents",
                f"the explorer runs at most {LIMITS['agents']} robots, got {sc.n_agents}",
            )
        )
    steps = sim["t_end"] / sim["dt"]
    if steps * sc.n_agents > LIMITS["agent_steps"]:
        issues.append(
            Issue(
                "simulation.t_end",
                f"t_end / dt x robots must be at most {LIMITS['agent_steps']:.0e} in the "
                f"explorer, got {sim['t_end']:g} / {sim['dt']:g} x {sc.n_agents} = "
                f"{steps * sc.n_agents:.3g}; shorten t_end or run it with flexsync run",
                related=("simulation.dt",),
            )
        )
    points = len(sim["times"]) if sim.get("times") is not None else steps / sim["save_every"]
    if points > LIMITS["points"]:
        issues.append(
            Issue(
                "simulation.save_every",
                f"the explorer records at most {LIMITS['points']:.0e} output times, got "
                f"{math.ceil(points)}; raise save_every",
            )
        )
    if issues:
        raise ScenarioFileError(issues, source)


def export_toml(document: Mapping, start: str) -> str:
    """The page's setup as a scenario file that ``flexsync run`` accepts.

    Parameters
    ----------
    document : mapping
        A document that :func:`check` accepted.
    start : str
        The label of the start it was explored from (for the header).
    """
    from flexsync import __version__

    header = (
        f"# Exported by flexsync explore (flexsync {__version__}), explored from: "
        f"{' '.join(start.split())}.\n"
        "# Run it with: flexsync run <this file>\n\n"
    )
    return header + files.to_toml(document)
