"""What the page's views draw: a simulation and a stability report as plain JSON.

Curves are thinned to at most :data:`CURVE_POINTS` samples (every k-th output time and
the last), robots to at most :data:`SHOWN_ROBOTS` (evenly spaced, with the band of all
of them); the numbers the page shows (final disagreement, certified rate) are the
full-resolution values, unrounded.
"""

from __future__ import annotations

import numpy as np

from flexsync import metrics
from flexsync.animation import chain_points, geometry

__all__ = ["simulation_view", "roots_view", "thin", "CURVE_POINTS", "SHOWN_ROBOTS"]

#: Samples per curve sent to the page.
CURVE_POINTS = 600
#: Frames of the robot animation.
FRAMES = 400
#: Robots drawn one by one; more are drawn as the band between the lowest and highest.
SHOWN_ROBOTS = 12


def thin(n: int, points: int) -> np.ndarray:
    """Indices of about ``points`` evenly strided samples of ``n``, the last included."""
    step = max(1, -(-n // points))
    idx = np.arange(0, n, step)
    return idx if idx[-1] == n - 1 else np.append(idx, n - 1)


def finite(values) -> list:
    """A float array as a (nested) list, non-finite entries as ``None`` (JSON null)."""
    arr = np.asarray(values, dtype=float)
    if np.isfinite(arr).all():
        return arr.tolist()
    return np.where(np.isfinite(arr), arr, None).tolist()


def shown_robots(n_agents: int) -> np.ndarray:
    """The robots drawn one by one: all, or :data:`SHOWN_ROBOTS` evenly spaced."""
    if n_agents <= SHOWN_ROBOTS:
        return np.arange(n_agents)
    return np.unique(np.linspace(0, n_agents - 1, SHOWN_ROBOTS).round().astype(int))


def simulation_view(result, elapsed: float) -> dict:
    """The curves, the network and the animation of one run.

    Parameters
    ----------
    result : Result
        A run that recorded ``q1`` and ``u``.
    elapsed : float
        Wall time of the simulation [s].
    """
    sc = result.scenario
    t = result.t
    idx = thin(t.size, CURVE_POINTS)
    robots = shown_robots(sc.n_agents)
    q1 = result.q1[:, :, 0]
    deg = np.degrees(q1[idx])
    d = metrics.disagreement(result)
    u = result.u[idx, :, 0] if result.u is not None else None
    frames = thin(t.size, FRAMES)
    graph = sc.graph
    view = {
        "name": sc.name,
        "status": result.status,
        "message": result.message,
        "n_agents": sc.n_agents,
        "n_joints": sc.n_joints,
        "robots": robots.tolist(),
        "t": finite(t[idx]),
        "q1_deg": finite(deg[:, robots].T),
        "u": None if u is None else finite(u[:, robots].T),
        "disagreement": finite(d[idx]),
        "final_disagreement": float(d[-1]),
        "initial_disagreement": float(d[0]),
        "t_end": float(t[-1]),
        "elapsed_s": elapsed,
        "graph": {
            "n": graph.n_agents,
            "senders": graph.senders.tolist(),
            "receivers": graph.receivers.tolist(),
            "weights": finite(graph.weights),
            "delays": finite(sc.delays),
            "channels": None if sc.channels is None else _channel_names(sc.channels),
        },
        "frames": {
            "t": finite(t[frames]),
            "q1": finite(q1[frames][:, robots].T),
            "points": _chains(result, frames, robots),
        },
    }
    if sc.n_agents > robots.size:
        view["band_deg"] = [finite(deg.min(axis=1)), finite(deg.max(axis=1))]
        if u is not None:
            view["band_u"] = [finite(u.min(axis=1)), finite(u.max(axis=1))]
    return view


def _chains(result, frames: np.ndarray, robots: np.ndarray) -> list:
    """The drawing of each shown robot at each frame: the ``(x, y)`` of its base and of
    the end of every link, in units of its reach (a pendulum for a one-joint robot),
    shape (robots, frames, joints + 1, 2)."""
    lengths, zero = geometry(result)
    points = chain_points(result.q1[frames][:, robots], lengths[robots], zero[robots])
    reach = lengths[robots].sum(axis=1)[None, :, None, None]
    return finite(np.round(points / reach, 4).transpose(1, 0, 2, 3))


def _channel_names(channels) -> list:
    return [None if ch is None else type(ch).__name__ for ch in channels]


def roots_view(report, elapsed: float) -> dict:
    """The characteristic roots and what they certify.

    Parameters
    ----------
    report : StabilityReport
        From :func:`flexsync.stability.analyse`.
    elapsed : float
        Wall time of the analysis [s].
    """
    roots = np.asarray(report.roots)
    return {
        "available": True,
        "rate": float(report.rate),
        "abscissa": float(report.abscissa),
        "stable": report.stable,
        "dominant": [float(report.dominant_root.real), float(report.dominant_root.imag)],
        "frequency": float(report.frequency),
        "settling_time": finite(report.settling_time),
        "degree": int(report.degree),
        "n_roots": int(roots.size),
        "roots": {
            "re": finite(roots.real),
            "im": finite(roots.imag),
            "kind": [str(k) for k in report.kind],
        },
        "elapsed_s": elapsed,
    }
