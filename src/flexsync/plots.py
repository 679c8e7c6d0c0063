"""Figures: the paper's (Section V) and the standard views of one run."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from flexsync import metrics
from flexsync._atomic import atomic_write
from flexsync.result import Result

__all__ = [
    "SIGNALS", "NEEDS", "signal", "plot_signal", "panels", "standard_figure", "overlay", "save",
]  # fmt: skip

#: Plottable signals: name -> (label, unit, function of a Result giving (T, N, n)).
SIGNALS = {
    "q1": ("link angle $q_{i1}$", "rad", lambda r: r.q1),
    "q2": ("motor angle $q_{i2}$", "rad", lambda r: r.q2),
    "e1": ("consensus error $e_{i1}$", "rad", lambda r: r.e1),
    "tracking": ("tracking error $q_{i2} - q_{i2d}$", "rad", lambda r: r.q2 - r.q2d),
    "eps1": (r"control error $\epsilon_{i1}$", "rad/s", lambda r: r.eps[:, :, 0]),
    "eps2": (r"control error $\epsilon_{i2}$", "rad/s", lambda r: r.eps[:, :, 1]),
    "u": ("motor torque $u_i$", "N m", lambda r: r.u),
}


#: The recorded variables (``simulate(record=...)``) each figure draws.
NEEDS = {
    "q1": ("q1",),
    "q2": ("q2",),
    "e1": ("e1",),
    "tracking": ("q2", "q2d"),
    "eps1": ("eps",),
    "eps2": ("eps",),
    "u": ("u",),
    "standard": ("q1", "e1", "u"),
}


def check_recorded(result: Result, figure: str) -> None:
    """Refuse to draw ``figure`` from a result that did not record what it needs."""
    for name in NEEDS[figure]:
        result.need(name, f"the {figure!r} figure")


def signal(result: Result, name: str) -> np.ndarray:
    """The named signal of ``result``, shape (T, N, n)."""
    if name not in SIGNALS:
        raise ValueError(f"signal must be one of {sorted(SIGNALS)}, got {name!r}")
    check_recorded(result, name)
    return SIGNALS[name][2](result)


#: The signals drawn in degrees when asked (the paper's Figures 2 and 4 give the link
#: angles so); errors stay in radians everywhere, as in every table and summary.
ANGLES = ("q1", "q2")
#: Robots up to which each gets a colour of its own and a legend entry; more share a
#: colour map with a colour bar.
LEGEND_ROBOTS = 10
#: Line styles of the joints of one robot.
_JOINT_STYLES = ("-", "--", ":", "-.")


def plot_signal(result: Result, name: str, ax=None, *, degrees: bool = False):
    """Plot one signal of every robot (and joint) against time on ``ax``: a colour per
    robot (from a colour map with a colour bar beyond :data:`LEGEND_ROBOTS` robots), a
    line style per joint. ``degrees``: angles (:data:`ANGLES`) in degrees."""
    ax = ax or plt.gca()
    label, unit, _ = SIGNALS[name]
    values = signal(result, name)
    if degrees and name in ANGLES:
        values, unit = np.degrees(values), "deg"
    n_robots, n_joints = values.shape[1], values.shape[2]
    many = n_robots > LEGEND_ROBOTS
    cmap = plt.get_cmap("viridis")
    for i in range(n_robots):
        color = cmap(i / (n_robots - 1)) if many else f"C{i}"
        for k in range(n_joints):
            suffix = f", joint {k + 1}" if n_joints > 1 else ""
            style = _JOINT_STYLES[k % len(_JOINT_STYLES)]
            ax.plot(result.t, values[:, i, k], lw=0.8 if many else 1.2, color=color, ls=style,
                    label=f"robot {i + 1}{suffix}")  # fmt: skip
    if many:
        scale = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(1, n_robots))
        ax.figure.colorbar(scale, ax=ax, label="robot")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"{label} [{unit}]")
    ax.grid(alpha=0.3)
    return ax


def panels(
    items: Sequence[tuple[Result, str, str]],
    *,
    degrees: bool = False,
    suptitle: str | None = None,
):
    """Stacked panels, one per ``(result, signal name, title)``."""
    fig, axes = plt.subplots(len(items), 1, figsize=(7, 2.6 * len(items)), squeeze=False)
    for ax, (res, name, title) in zip(axes[:, 0], items, strict=True):
        plot_signal(res, name, ax, degrees=degrees)
        ax.set_title(title, fontsize=10)
    if items[0][0].n_agents <= LEGEND_ROBOTS:
        axes[0, 0].legend(fontsize=8, loc="best")
    if suptitle:
        fig.suptitle(suptitle)
    fig.tight_layout()
    return fig


def standard_figure(result: Result, *, degrees: bool = True):
    """Link angles, consensus errors, torques and the disagreement (log scale)."""
    check_recorded(result, "standard")
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5))
    plot_signal(result, "q1", axes[0, 0], degrees=degrees)
    plot_signal(result, "e1", axes[0, 1])
    plot_signal(result, "u", axes[1, 0])
    d = metrics.disagreement(result)
    axes[1, 1].semilogy(result.t, np.maximum(d, 1e-16), color="k")
    axes[1, 1].set_xlabel("time [s]")
    axes[1, 1].set_ylabel(r"disagreement $\max_{ij}|q_{i1}-q_{j1}|$ [rad]")
    axes[1, 1].grid(alpha=0.3, which="both")
    if result.n_agents <= LEGEND_ROBOTS:
        axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def overlay(runs: dict[str, Result]):
    """Disagreement (log scale) and largest torque of several runs of one scenario."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for name, res in runs.items():
        res.need("u", "the overlay figure")
        d = metrics.disagreement(res)
        axes[0].semilogy(res.t, np.maximum(d, 1e-16), label=f"{name} ({res.status})")
        axes[1].plot(res.t, np.abs(res.u).max(axis=(1, 2)), label=name)
    axes[0].set_ylabel(r"disagreement $\max_{ij}|q_{i1}-q_{j1}|$ [rad]")
    axes[1].set_ylabel(r"$\max_i |u_i|$ [N m]")
    for ax in axes:
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def save(
    fig, path_stem: str | Path, formats: Sequence[str] = ("png", "pdf"), dpi: int = 150
) -> list[Path]:
    """Save ``fig`` as ``path_stem.<format>`` for each format (atomically); close it."""
    paths = []
    for fmt in formats:
        path = Path(f"{path_stem}.{fmt}")
        paths.append(atomic_write(path, lambda tmp, f=fmt: fig.savefig(tmp, format=f, dpi=dpi)))
    plt.close(fig)
    return paths
