"""Animations of a run: the robots moving in their plane, with their link angles.

Each robot is drawn at its own base, side by side: an arm
(:class:`~flexsync.arms.PlanarArms`) as its chain of links with their lengths and
``zero_angle``; a one-joint robot of :mod:`flexsync.robots` as a pendulum of unit
length that hangs down at ``q1 = 0`` (its gravity torque is ``Mgl sin q1``). A short
tick at every joint shows the motor angle ``q2`` in the same frame as the link, so the
joint spring's deflection ``q1 - q2`` is visible. Below, the link angles against time
with a cursor. GIF needs nothing beyond matplotlib (Pillow); MP4 needs ``ffmpeg``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation as mpl_animation

from flexsync._atomic import atomic_write
from flexsync.arms import PlanarArms
from flexsync.result import Result

__all__ = ["chain_points", "frame_indices", "animate"]

#: Length of the drawn motor tick, as a fraction of the link it sits on.
_TICK = 0.3


def chain_points(q: np.ndarray, lengths: np.ndarray, zero_angle: np.ndarray) -> np.ndarray:
    """Joint positions of planar chains with relative joint angles.

    Parameters
    ----------
    q : ndarray, shape (T, N, n)
        Relative joint angles [rad] (``q[..., k]`` is link ``k`` against link ``k - 1``).
    lengths : ndarray, shape (N, n)
        Link lengths [m].
    zero_angle : ndarray, shape (N,)
        Direction of the stretched chain at ``q = 0`` [rad], counter-clockwise from +x.

    Returns
    -------
    ndarray, shape (T, N, n + 1, 2)
        ``(x, y)`` of the base (the origin) and of the end of every link [m].
    """
    theta = zero_angle[None, :, None] + np.cumsum(q, axis=2)
    steps = lengths[None] * np.stack([np.cos(theta), np.sin(theta)], axis=-1).transpose(3, 0, 1, 2)
    ends = np.cumsum(steps, axis=3)
    base = np.zeros(ends.shape[:3] + (1,))
    return np.moveaxis(np.concatenate([base, ends], axis=3), 0, -1)


def frame_indices(t: np.ndarray, fps: float, speed: float) -> np.ndarray:
    """Indices of the samples of ``t`` shown at ``fps`` frames per second of video when
    ``speed`` seconds of simulation pass per second of video (the last sample at or
    before each frame time)."""
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps!r}")
    if not speed > 0:
        raise ValueError(f"speed must be > 0, got {speed!r}")
    frames = np.arange(t[0], t[-1] + 1e-12, speed / fps)
    return np.unique(np.clip(np.searchsorted(t, frames, side="right") - 1, 0, t.size - 1))


def geometry(result: Result, plant=None) -> tuple[np.ndarray, np.ndarray]:
    """``(lengths (N, n) [m], zero_angle (N,) [rad])`` of the robots drawn: arms as they
    are, one-joint robots as pendulums of unit length hanging down."""
    n_agents, n_joints = result.q1.shape[1:]
    plant = plant if plant is not None else getattr(result.scenario, "plant", None)
    if isinstance(plant, PlanarArms):
        if plant.length.shape != (n_agents, n_joints):
            raise ValueError(
                f"plant has {plant.length.shape} (agents, joints), the result "
                f"{(n_agents, n_joints)}"
            )
        return np.asarray(plant.length), np.asarray(plant.zero_angle)
    if n_joints != 1:
        raise ValueError(
            f"only arms (PlanarArms) and one-joint robots have a drawing; this result has "
            f"{n_joints} decoupled joints per robot and plant {type(plant).__name__}"
        )
    return np.ones((n_agents, 1)), np.full(n_agents, -np.pi / 2)


def animate(
    result: Result,
    path: str | Path,
    *,
    plant: PlanarArms | None = None,
    fps: float = 20.0,
    speed: float = 1.0,
    dpi: int = 80,
    progress=None,
) -> Path:
    """Write an animation of ``result`` to ``path`` (``.gif`` or ``.mp4``).

    Parameters
    ----------
    result : Result
        A run; its scenario's plant gives the geometry of arms (a result read from a
        file has no scenario: pass ``plant``).
    path : str or Path
        Output file; the suffix picks the format.
    plant : PlanarArms, optional
        Geometry of arm robots, when ``result`` does not carry its scenario.
    fps : float
        Frames per second of video.
    speed : float
        Seconds of simulation per second of video.
    dpi : int
        Resolution of the frames.
    progress : callable, optional
        ``progress(done, total)`` after each frame drawn.

    Returns
    -------
    Path
        The file written (atomically).
    """
    path = Path(path)
    writers = {".gif": "pillow", ".mp4": "ffmpeg"}
    if path.suffix not in writers:
        raise ValueError(f"path must end in .gif or .mp4, got {str(path)!r}")
    if not mpl_animation.writers.is_available(writers[path.suffix]):
        raise RuntimeError(f"writing {path.suffix} needs {writers[path.suffix]}, not found")
    lengths, zero = geometry(result, plant)
    idx = frame_indices(result.t, fps, speed)
    pts = chain_points(result.q1[idx], lengths, zero)
    motor = chain_points(result.need("q2", "an animation (its motors)")[idx], lengths, zero)
    reach = lengths.sum(axis=1)
    spacing = 2.2 * reach.max()
    n_agents = lengths.shape[0]
    base_x = spacing * np.arange(n_agents)
    pts[..., 0] += base_x[None, :, None]

    fig, (ax, ax_q) = plt.subplots(
        2, 1, figsize=(max(4.0, 1.6 * n_agents), 5.5), gridspec_kw=dict(height_ratios=(3, 2))
    )
    ax.set_aspect("equal")
    ax.set_xlim(base_x[0] - 1.1 * reach.max(), base_x[-1] + 1.1 * reach.max())
    ax.set_ylim(-1.1 * reach.max(), 1.1 * reach.max())
    ax.set_xticks([])
    ax.set_yticks([])
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    links = [
        ax.plot([], [], "-o", lw=3, ms=4, color=colors[i % len(colors)])[0] for i in range(n_agents)
    ]
    ticks = [ax.plot([], [], "-", lw=1.5, color="k")[0] for _ in range(n_agents)]
    clock = ax.text(0.02, 0.95, "", transform=ax.transAxes, va="top")
    for i in range(n_agents):
        for k in range(lengths.shape[1]):
            ax_q.plot(result.t, result.q1[:, i, k], lw=1, color=colors[i % len(colors)])
    ax_q.set_xlabel("t [s]")
    ax_q.set_ylabel("link angles $q_{i1}$ [rad]")
    ax_q.grid(alpha=0.3)
    cursor = ax_q.axvline(result.t[0], color="k", lw=0.8)
    fig.tight_layout()

    def draw(f):
        for i in range(n_agents):
            links[i].set_data(pts[f, i, :, 0], pts[f, i, :, 1])
            # motor tick: from each joint, along the motor's absolute direction
            joints = pts[f, i, :-1]
            heading = motor[f, i, 1:] - motor[f, i, :-1]
            tips = joints + _TICK * heading
            segs = np.stack([joints, tips, np.full_like(joints, np.nan)], axis=1).reshape(-1, 2)
            ticks[i].set_data(segs[:, 0], segs[:, 1])
        clock.set_text(f"t = {result.t[idx[f]]:.2f} s")
        cursor.set_xdata([result.t[idx[f]]] * 2)
        return links + ticks + [clock, cursor]

    movie = mpl_animation.FuncAnimation(fig, draw, frames=idx.size, blit=False)

    def write(tmp: Path) -> None:
        movie.save(
            tmp, writer=writers[path.suffix], fps=fps, dpi=dpi,
            progress_callback=None if progress is None else lambda i, n: progress(i + 1, n),
        )  # fmt: skip

    try:
        atomic_write(path, _with_suffix(write, path.suffix))
    finally:
        plt.close(fig)
    return path


def _with_suffix(write, suffix):
    """matplotlib picks the format from the file name: give the temporary file one."""

    def run(tmp: Path) -> None:
        named = tmp.with_name(tmp.name + suffix)
        try:
            write(named)
            named.replace(tmp)
        finally:
            named.unlink(missing_ok=True)

    return run
