"""Provenance of a result file: what ran, where, when, and the text to rerun it.

Every result file (``Result.to_netcdf``, ``flexsync run``) keeps in its global
attributes the resolved scenario as the TOML of a scenario file (``scenario``: the file
alone reruns it, bit for bit on the same machine), the arguments of
:func:`flexsync.simulate` (``simulation``, JSON), the versions of flexsync, numba, NumPy
and Python, the platform, the creation time (UTC, ISO 8601), the wall time
(``stats_wall_s``) and the references it depends on (:mod:`flexsync.citations`).

A scenario that files cannot describe (a user's controller, channels built in Python
that differ) keeps its controller's class and module and the reason instead
(``scenario_error``); :func:`rerun_text` then says so.
"""

from __future__ import annotations

import datetime
import json
import platform

__all__ = ["environment", "attributes", "scenario_text", "rerun_text"]


def environment() -> dict[str, str]:
    """Versions, platform and the current time (UTC, ISO 8601)."""
    import numba
    import numpy

    from flexsync import __version__

    return {
        "flexsync_version": __version__,
        "numba_version": numba.__version__,
        "numpy_version": numpy.__version__,
        "python_version": platform.python_version(),
        "platform": platform.platform(),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }


def _is_scenario_text(value) -> bool:
    """Whether a kept ``scenario`` attribute is a scenario file (not an old ``repr``)."""
    return isinstance(value, str) and value.lstrip().startswith(("#", "format_version"))


def scenario_text(result) -> tuple[str | None, str]:
    """The scenario file that reruns ``result`` and ``""``, or ``None`` and why files
    cannot describe its scenario. A result of a scenario file's run keeps that file's
    resolved text (``result.attrs["scenario"]``), seed and channel table included."""
    from flexsync import files

    kept = result.attrs.get("scenario")
    if _is_scenario_text(kept):
        return kept, ""
    if result.scenario is None:
        return None, "the result holds no scenario"
    if not result.settings:
        return None, "the result holds no simulation settings (it was not made by simulate)"
    output = files.recorded_output({}, result.recorded)
    try:
        return files.dumps(result.scenario, simulation=result.settings, output=output), ""
    except (TypeError, ValueError) as exc:
        return None, str(exc)


def attributes(result) -> dict:
    """The global attributes of ``result``'s file: provenance, then ``result.attrs``
    (which win: a result read back keeps where and when it was made)."""
    from flexsync.citations import as_text, result_references
    from flexsync.files import FORMAT_VERSION

    text, reason = scenario_text(result)
    attrs: dict = environment() | {"format_version": FORMAT_VERSION}
    if text is None:
        attrs["scenario_error"] = reason
    if result.scenario is not None:
        ctrl = type(result.scenario.controller)
        attrs |= {
            "scenario_name": result.scenario.name,
            "controller_class": ctrl.__name__,
            "controller_module": ctrl.__module__,
        }
    attrs["simulation"] = json.dumps(result.settings)
    attrs["references"] = as_text(result_references(result))
    attrs.update(result.attrs)
    if text is not None:
        attrs["scenario"] = text
        attrs.pop("scenario_error", None)
    return attrs


def rerun_text(attrs: dict, source: str) -> str:
    """The scenario file text kept in a result file's ``attrs`` (read from ``source``),
    or a ``ValueError`` that says why the file cannot be rerun."""
    text = attrs.get("scenario")
    if _is_scenario_text(text):
        return text
    if attrs.get("controller_class") and attrs.get("scenario_error"):
        raise ValueError(
            f"{source} was simulated with a scenario that a scenario file cannot describe "
            f"({attrs['scenario_error']}; its controller: {attrs['controller_class']} from "
            f"module {attrs.get('controller_module', '?')}); rerun it from Python: build the "
            "Scenario and call flexsync.simulate with the file's `simulation` attribute as "
            "keyword arguments"
        )
    version = attrs.get("flexsync_version", "an unknown version")
    raise ValueError(
        f"{source} holds no scenario to rerun (written by flexsync {version}"
        + (f": {attrs['scenario_error']}" if attrs.get("scenario_error") else "")
        + "); results written by `flexsync run` or Result.to_netcdf keep their scenario "
        "file, unless files cannot describe it"
    )
