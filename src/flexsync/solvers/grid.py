"""Step grids that land on the points where a delayed solution is not smooth.

With a history that does not match the dynamics at ``t = 0``, the solution of a
retarded delay equation has derivative jumps at ``t = 0`` and at the sums of delays
``T_a + T_b + ...``; the jump moves one derivative higher with each delay added.
Fixed-step RK4 keeps its fourth order only when steps do not straddle the first few
of these points, so the grid is the uniform grid of step ``dt`` with every such point
up to ``order`` delays inserted (a step that contains one is split in two).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexsync._validation import int_at_least, positive_float

#: Most steps (``t_end / dt``) a run may have (a grid's times alone take 0.8 GB): the
#: API and scenario files share this one limit.
MAX_STEPS = 100_000_000

__all__ = [
    "TimeGrid", "make_grid", "breakpoints", "capped_breakpoints", "channel_breaks",
    "check_output_times",
]  # fmt: skip


@dataclass(frozen=True)
class TimeGrid:
    """Nodes of a fixed-step integration.

    Attributes
    ----------
    times : ndarray, shape (K + 1,)
        Step nodes [s], increasing, from 0 to ``t_end``.
    jump : ndarray of bool, shape (K + 1,)
        Nodes equal to a single delay: the first derivative of the state may jump
        there, so both one-sided derivatives are kept.
    record : ndarray of int
        Indices of the nodes that are output times (every ``save_every``-th node of
        the uniform grid and ``t_end``, or the nodes landed on given output times).
    dt : float
        The uniform step [s].
    """

    times: np.ndarray
    jump: np.ndarray
    record: np.ndarray
    dt: float

    @property
    def n_steps(self) -> int:
        return self.times.shape[0] - 1


def breakpoints(delays, t_end: float, order: int, channels=(), starts=()) -> np.ndarray:
    """Sums of 1 to ``order`` positive delays that are ``<= t_end``, sorted, unique; with
    ``channels``, their propagations too (:func:`capped_breakpoints`)."""
    return capped_breakpoints(delays, t_end, order, channels=channels, starts=starts)[0]


def capped_breakpoints(
    delays,
    t_end: float,
    order: int,
    max_points: float = np.inf,
    min_order: int = 1,
    channels=(),
    starts=(),
) -> tuple[np.ndarray, int]:
    """:func:`breakpoints` with the order lowered while there would be more than
    ``max_points`` of them (a network with ``D`` distinct delays has about
    ``D^k / k!`` sums of ``k``), but not below ``min_order``: at least the delays
    themselves, where the right-hand side jumps, are kept. Returns the points and the
    order they go up to.

    ``channels`` (:mod:`flexsync.channels`, beside the constant ``delays``) propagate
    the points through their sender-time maps (:meth:`~flexsync.channels.Channel.
    arrivals`), and ``starts`` (their jumps, releases and kinks, where a receiver's
    solution first loses smoothness) join the points of order 1. Order ``k`` is where
    a solution that was not smooth at 0 or at a start has passed ``k`` channels.

    The sums of each order are formed in blocks of at most :data:`SUM_BLOCK` and given
    up as soon as the budget is passed, so a budget bounds the work and memory too."""
    lags = np.unique(np.asarray(delays, dtype=float))
    lags = lags[lags > 0]
    channels = tuple(dict.fromkeys(channels))  # the same channel propagates once
    points = np.zeros(1)
    found = [np.zeros(0)]
    total = 0
    reached = order
    for k in range(order):
        room = np.inf if k < min_order else max_points - total
        points = _propagate(points, lags, channels, t_end * (1 + 1e-12), room)
        if points is not None and k == 0 and len(starts):
            points = np.union1d(points, np.asarray(starts, dtype=float))
            points = None if points.size > room else points
        if points is None:
            reached = k
            break
        if points.size == 0:  # no sum of more delays is reached either
            break
        found.append(points)
        total += points.size
    return merge_close(np.unique(np.concatenate(found)), 1e-12), reached


def _propagate(points, lags, channels, t_end: float, room: float) -> np.ndarray | None:
    """Where ``points`` arrive through the constant delays ``lags`` and ``channels``,
    or ``None`` as soon as there are more than ``room`` of them."""
    out = _sums(points, lags, t_end, room)
    for ch in channels:
        if out is None:
            return None
        out = np.union1d(out, ch.arrivals(points, t_end))
        out = None if out.size > room else out
    return out


#: Most pairwise sums formed at once while enumerating breakpoints (32 MB of floats).
SUM_BLOCK = 4_000_000


def _sums(points: np.ndarray, lags: np.ndarray, t_end: float, room: float) -> np.ndarray | None:
    """The distinct ``p + lag <= t_end`` of sorted ``points`` and ``lags``, or ``None``
    as soon as there are more than ``room`` of them."""
    if lags.size == 0:
        return np.zeros(0)
    points = points[points + lags[0] <= t_end]
    if points.size > room:  # each point plus the shortest delay is a distinct sum already
        return None
    rows = max(1, SUM_BLOCK // lags.size)
    out = np.zeros(0)
    for start in range(0, points.size, rows):
        block = (points[start : start + rows, None] + lags[None, :]).ravel()
        out = np.union1d(out, block[block <= t_end])
        if out.size > room:
            return None
    return out


def channel_breaks(delays, channels, t_end: float):
    """``(plain delays, time-varying channels, jumps, starts)``: the constant delays of
    the channels that are ``None``, the others, the times where what they deliver jumps
    (and their releases: both one-sided rates are kept there) and where a receiver's
    solution first loses smoothness (jumps and kinks: the breakpoints of order 1)."""
    delays = np.asarray(delays, dtype=float)
    if channels is None:
        return delays, [], np.zeros(0), np.zeros(0)
    varying = [c for c in channels if c is not None]
    plain = delays[[c is None for c in channels]]
    jumps = [np.zeros(0)] + [c.jumps(t_end) for c in varying]
    releases = [c.release(t_end) for c in varying]
    kinks = [c.kinks(t_end) for c in varying]
    return plain, varying, np.concatenate(jumps + releases), np.concatenate(jumps + kinks)


def check_output_times(times, t_end: float, save_every: int = 1) -> np.ndarray:
    """``times`` as a float array: 1-D, finite, strictly increasing, within ``[0, t_end]``,
    and given with ``save_every = 1`` (they replace it)."""
    if save_every != 1:
        raise ValueError(f"times: give times or save_every, not both (save_every = {save_every})")
    try:
        out = np.array(times, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"times must be a list of numbers [s], got {times!r}") from exc
    if out.ndim != 1 or out.size == 0:
        raise ValueError(f"times must be a non-empty 1-D list of times [s], got shape {out.shape}")
    bad = np.flatnonzero(~np.isfinite(out) | (out < 0) | (out > t_end * (1 + 1e-12)))
    if bad.size:
        k = int(bad[0])
        raise ValueError(
            f"times[{k}] must be within [0, t_end = {t_end:g}] s, got {float(out[k])!r}"
        )
    steps = np.flatnonzero(np.diff(out) <= 0)
    if steps.size:
        k = int(steps[0]) + 1
        raise ValueError(
            f"times must increase strictly: times[{k}] = {out[k]:g} s follows {out[k - 1]:g} s"
        )
    return np.minimum(out, t_end)


def check_step_count(t_end: float, dt: float) -> None:
    """Refuse ``t_end / dt`` above :data:`MAX_STEPS` before anything is allocated."""
    if t_end / dt > MAX_STEPS:
        raise ValueError(
            f"t_end / dt = {t_end:g} s / {dt:g} s = {t_end / dt:.3g} steps, more than "
            f"{MAX_STEPS:.0e} (every step is a node of the grid and of the history, some "
            "bytes per agent each); choose a larger dt"
        )


def make_grid(
    t_end: float,
    dt: float,
    delays,
    *,
    order: int = 3,
    save_every: int = 1,
    jumps=(),
    outputs=None,
    channels=(),
    starts=(),
) -> TimeGrid:
    """Uniform nodes ``k dt`` merged with the breakpoints of ``delays``.

    Parameters
    ----------
    t_end : float
        Final time [s]; rounded to a whole number of steps of ``dt`` (the uniform
        step is then ``t_end / round(t_end / dt)``).
    dt : float
        Step [s]. Must not exceed the smallest positive delay, so that every delayed
        value lies in an already completed step.
    delays : array
        Channel delays [s].
    order : int
        How many delays a breakpoint may sum (0 disables landing).
    save_every : int
        Record every ``save_every``-th uniform node.
    jumps : array, optional
        Further times [s] where the right-hand side jumps (time-varying, sampled or
        lossy channels): landed on and given both one-sided rates, not propagated.
    outputs : array, optional
        Output times [s] (:func:`check_output_times`): landed on and recorded, instead
        of every ``save_every``-th node (which must then be 1).
    channels, starts : optional
        Time-varying channels whose sender-time maps propagate the breakpoints, and
        further times where a solution first loses smoothness (:func:`breakpoints`).
    """
    t_end = positive_float(t_end, "t_end")
    dt = positive_float(dt, "dt")
    int_at_least(order, "discontinuity_order", minimum=0)
    int_at_least(save_every, "save_every")
    if dt > t_end:
        raise ValueError(f"dt must be <= t_end = {t_end:g} s, got {dt:g} s")
    check_step_count(t_end, dt)
    if outputs is not None:
        outputs = check_output_times(outputs, t_end, save_every)
    lags = np.asarray(delays, dtype=float)
    positive = lags[lags > 0]
    if positive.size and dt > positive.min() * (1 + 1e-12):
        raise ValueError(
            f"dt must be <= the smallest nonzero delay ({positive.min():g} s), got {dt:g} s"
        )
    n = max(1, int(round(t_end / dt)))
    h = t_end / n
    uniform = np.arange(n + 1) * h
    uniform[-1] = t_end
    extra = np.asarray(jumps, dtype=float).ravel()
    points = breakpoints(lags, t_end, order, channels, starts)
    if outputs is not None:
        points = np.union1d(points, outputs)
    landed_jumps = np.union1d(extra, positive) if order > 0 else extra

    def inside(p):
        return p[(p > 0) & (p < t_end)]

    points = land_on(inside(points), inside(landed_jumps), 1e-12)
    # Drop uniform nodes that sit on a breakpoint; keep the breakpoint's exact value.
    tol = 1e-9 * h
    near = np.searchsorted(points, uniform)
    close = np.zeros(n + 1, dtype=bool)
    for offset in (-1, 0):
        idx = np.clip(near + offset, 0, max(points.size - 1, 0))
        if points.size:
            close |= np.abs(points[idx] - uniform) <= tol
    close[[0, -1]] = False
    keep_uniform = ~close
    times = np.concatenate([uniform[keep_uniform], points])
    is_uniform = np.concatenate([np.nonzero(keep_uniform)[0], np.full(points.size, -1)])
    # Breakpoints that replaced a uniform node stand in for it when recording.
    if points.size:
        replaced = np.nonzero(close)[0]
        nearest = np.searchsorted(points, uniform[replaced] - tol)
        is_uniform[np.count_nonzero(keep_uniform) + nearest] = replaced
    order_idx = np.argsort(times, kind="stable")
    times, is_uniform = times[order_idx], is_uniform[order_idx]
    first_order = np.union1d(positive, extra)
    jump = np.zeros(times.shape, dtype=bool)
    if first_order.size:
        nearest = np.clip(np.searchsorted(first_order, times), 1, first_order.size) - 1
        for offset in (0, 1):
            idx = np.clip(nearest + offset, 0, first_order.size - 1)
            jump |= np.abs(first_order[idx] - times) <= tol
    if outputs is None:
        recorded = (is_uniform >= 0) & ((is_uniform % save_every == 0) | (is_uniform == n))
        record = np.nonzero(recorded)[0]
    else:  # the node each output time landed on (the points merge within 1e-12)
        record = np.clip(np.searchsorted(times, outputs - tol), 0, times.size - 1)
    return TimeGrid(times=times, jump=jump, record=record, dt=h)


def land_on(points, jumps, rel: float, spacing: float = 0.0) -> np.ndarray:
    """The sorted times to land on: ``points`` and ``jumps`` (where the right-hand side
    jumps), each merged where closer than ``rel max(1, |t|)`` or ``spacing`` [s]
    (:func:`merge_close`), and every point that close to a jump dropped, so that a step
    ends exactly at the jump (a table of switches or arrivals is read on its own
    values: a node a rounding error before a packet's arrival would not receive it)."""
    jumps = merge_close(np.unique(np.asarray(jumps, dtype=float)), rel, spacing)
    points = merge_close(np.unique(np.asarray(points, dtype=float)), rel, spacing)
    if jumps.size and points.size:
        j = np.searchsorted(jumps, points)
        gap = np.minimum(
            np.abs(points - jumps[np.maximum(j - 1, 0)]),
            np.abs(jumps[np.minimum(j, jumps.size - 1)] - points),
        )
        points = points[gap > np.maximum(rel * np.maximum(1.0, np.abs(points)), spacing)]
    return np.union1d(points, jumps)


def merge_close(points: np.ndarray, rel: float, spacing: float = 0.0) -> np.ndarray:
    """Sorted ``points`` without those within ``rel max(1, |t|)`` or ``spacing`` [s] of
    the one before."""
    if points.size < 2:
        return points
    gap = np.maximum(rel * np.maximum(1.0, points[1:]), spacing)
    keep = np.concatenate([[True], np.diff(points) > gap])
    return points[keep]
