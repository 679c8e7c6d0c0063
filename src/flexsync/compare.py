"""Run one scenario under several controllers and tabulate how each does."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from flexsync import metrics, plots
from flexsync._atomic import write_text
from flexsync.controllers import MotorPD, PaperController, RigidConsensus
from flexsync.result import Result
from flexsync.scenario import Scenario
from flexsync.simulate import simulate

__all__ = [
    "compare", "default_controllers", "controller_label", "comparison_table", "write_comparison",
]  # fmt: skip

COLUMNS = (
    "controller",
    "status",
    "final_disagreement_rad",
    "settling_time_2pct_s",
    "consensus_drift_rad_s",
    "peak_effort_Nm",
    "rms_effort_Nm",
    "peak_deflection_rad",
)


def default_controllers(scenario: Scenario) -> dict[str, object]:
    """The scenario's own controller first, under its name (``paper``, ``rigid``,
    ``pd``, or a user's law by its class name), then those of the others it is not: the
    paper's law (its default gains; Proposition 2 with ``b1 = 0.5`` where there are
    delays, else Proposition 1) and the two baselines with gains of comparable
    stiffness, ``rigid`` (``kp = 1``, ``kd = 0.5``) and ``pd`` (same)."""
    own = scenario.controller
    delayed = bool(np.any(np.asarray(scenario.delays) > 0))
    paper = PaperController(proposition=2, b1=0.5) if delayed else PaperController(proposition=1)
    others = {"paper": paper, "rigid": RigidConsensus(), "pd": MotorPD()}
    label = controller_label(own)
    return {label: own} | {k: v for k, v in others.items() if k != label}


def controller_label(controller) -> str:
    """``paper``, ``rigid`` or ``pd`` for the built-in laws, else the class name."""
    if isinstance(controller, PaperController):
        return "paper"
    return getattr(controller, "name", None) or type(controller).__name__


def compare(
    scenario: Scenario,
    controllers: Mapping[str, object] | None = None,
    *,
    t_end: float = 40.0,
    dt: float = 1e-3,
    save_every: int = 10,
    **options,
) -> dict[str, Result]:
    """Simulate ``scenario`` once per controller (divergence is recorded, not raised).

    Parameters
    ----------
    scenario : Scenario
        The experiment; its controller is replaced in turn.
    controllers : mapping name -> controller, optional
        Default: :func:`default_controllers`.
    t_end, dt, save_every, **options
        As for :func:`~flexsync.simulate.simulate` (``solver``, ``rtol``, ...).
    """
    controllers = default_controllers(scenario) if controllers is None else controllers
    runs = {}
    for name, controller in controllers.items():
        sc = scenario.replace(controller=controller, name=f"{scenario.name} [{name}]")
        runs[name] = simulate(sc, t_end=t_end, dt=dt, save_every=save_every, throw=False, **options)
    return runs


def comparison_table(runs: Mapping[str, Result]) -> list[dict]:
    """One row per controller with the columns of ``COLUMNS``."""
    rows = []
    for name, res in runs.items():
        finite = res.t.size > 1
        rows.append(
            {
                "controller": name,
                "status": res.status,
                "final_disagreement_rad": float(metrics.disagreement(res)[-1])
                if res.ok
                else float("nan"),
                "settling_time_2pct_s": metrics.settling_time(res) if res.ok else float("nan"),
                "consensus_drift_rad_s": float(np.abs(metrics.consensus_drift(res)).max())
                if res.ok and finite
                else np.nan,
                "peak_effort_Nm": float(metrics.peak_effort(res).max()) if finite else np.nan,
                "rms_effort_Nm": float(metrics.rms_effort(res).max()) if finite else np.nan,
                "peak_deflection_rad": float(metrics.peak_deflection(res).max())
                if finite
                else np.nan,
            }
        )
    return rows


def write_comparison(runs: Mapping[str, Result], out: str | Path, *, title: str = "") -> list:
    """Write ``comparison.json``, ``comparison.md`` and overlay figures to ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = comparison_table(runs)
    files = [write_text(out / "comparison.json", json.dumps(rows, indent=2) + "\n")]
    files.append(write_text(out / "comparison.md", markdown_table(rows, title)))
    fig = plots.overlay({name: res for name, res in runs.items()})
    files += plots.save(fig, out / "comparison")
    return files


def markdown_table(rows: list[dict], title: str = "") -> str:
    """The comparison rows as a Markdown table."""
    head = ["controller", "status", "final disagreement [rad]", "settling 2 % [s]",
            "drift [rad/s]", "peak abs(u) [N m]", "RMS u [N m]",
            "peak abs(q1 - q2) [rad]"]  # fmt: skip
    lines = [f"## {title}", ""] if title else []
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        settling, drift = r["settling_time_2pct_s"], r["consensus_drift_rad_s"]
        if r["status"] == "success" and drift > metrics.DRIFT_TOL:
            # agreed (or not), but the common angle still moves
            settled = (
                "drifting, not settled" if np.isnan(settling) else f"drifting ({settling:.3g})"
            )
        elif r["status"] == "success" and np.isnan(settling):
            settled = "not settled"
        else:
            settled = _number(settling)
        cells = [
            r["controller"], r["status"], _number(r["final_disagreement_rad"]), settled,
            _number(drift), _number(r["peak_effort_Nm"]), _number(r["rms_effort_Nm"]),
            _number(r["peak_deflection_rad"]),
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _number(value: float) -> str:
    """A table cell: three significant digits, or a dash where there is no value."""
    return "-" if np.isnan(value) else f"{value:.3g}"
