"""Fixed-step classical RK4 for delay equations, in plain NumPy (the reference path).

Solves ``x'(t) = f(t, x(t), z(t))`` where ``z`` holds delayed components of a
transmitted signal ``y = g(x)``: ``z_l = y[components[l]](t - delays[l])`` (for a
plain delay equation ``y = x``). The nodes of ``y`` and of its rate ``y'`` are stored,
and delayed values come from cubic Hermite interpolation between them; at nodes where
the rate jumps (``grid.jump``) both one-sided rates are kept, so every interval is
interpolated with its own end slopes. Delayed times before ``t = 0`` are served by a
history function; a delay of zero, or a held packet sent at the current time, gives
the current value.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from flexsync.channels import Sampled, SwitchingDelay
from flexsync.solvers.grid import TimeGrid

__all__ = ["Lags", "integrate", "Trajectory", "hermite"]

#: Relative snap for a delayed time that hits ``t = 0``: decides past versus start.
_SNAP = 1e-9
#: Stage offsets of classical RK4 and the side a delayed lookup takes at each.
_START, _MID, _END = 0, 1, 2


@dataclass(frozen=True)
class Lags:
    """Delayed components: ``z[l] = y[components[l]](t - delays[l])``.

    Attributes
    ----------
    delays : ndarray, shape (L,)
        Delays [s], >= 0.
    components : ndarray of int, shape (L, c)
        Indices into the transmitted signal ``y`` that each lag delivers.
    channels : sequence of Channel or None, optional
        Per lag, a :class:`~flexsync.channels.Channel` whose sender time replaces
        ``t - delays[l]`` (``None``: the constant delay).
    """

    delays: np.ndarray
    components: np.ndarray
    channels: tuple | None = None


@dataclass(frozen=True)
class Trajectory:
    """What :func:`integrate` returns: recorded nodes and how the run ended."""

    times: np.ndarray
    states: np.ndarray
    signals: dict
    status: str
    failed_time: float | None
    failed_index: int | None
    n_rhs: int


def hermite(theta, h, x0, f0, x1, f1):
    """Cubic Hermite interpolant at ``t0 + theta h`` from values and slopes at both ends."""
    t2 = theta * theta
    t3 = t2 * theta
    return (
        (2 * t3 - 3 * t2 + 1) * x0
        + (t3 - 2 * t2 + theta) * h * f0
        + (-2 * t3 + 3 * t2) * x1
        + (t3 - t2) * h * f1
    )


def integrate(
    f: Callable,
    x0: np.ndarray,
    grid: TimeGrid,
    lags: Lags,
    history: Callable[[np.ndarray, np.ndarray], np.ndarray],
    *,
    transmit: Callable[[np.ndarray], np.ndarray] | None = None,
    transmit_rate: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    blowup: float = 1e8,
) -> Trajectory:
    """Integrate a delay equation with RK4 on ``grid``.

    Parameters
    ----------
    f : callable
        ``f(t, x, z) -> (dx, signals)`` with ``z`` of shape ``(L, c)`` and ``signals``
        a dict of arrays (or ``None``) recorded at output times.
    x0 : ndarray, shape (M,)
        State at ``t = 0``.
    grid : TimeGrid
        Step nodes; ``grid.dt`` must not exceed the smallest positive delay.
    lags : Lags
    history : callable
        ``history(s, components) -> values`` of ``y`` for delayed times ``s < 0``.
    transmit, transmit_rate : callable, optional
        ``y = transmit(x)`` and ``y' = transmit_rate(x, x')``; default ``y = x``.
    blowup : float
        A state entry beyond this magnitude counts as divergence.
    """
    transmit = transmit or (lambda x: x)
    transmit_rate = transmit_rate or (lambda x, dx: dx)
    t = grid.times
    n_nodes = t.shape[0]
    x = np.asarray(x0, dtype=float).copy()
    y0 = transmit(x)
    Y = np.zeros((n_nodes, y0.size))
    DYp = np.zeros_like(Y)
    DYm = np.zeros_like(Y)
    delays = np.asarray(lags.delays, dtype=float)
    comps = np.asarray(lags.components)
    channels = [
        (ch, np.array([i for i, c in enumerate(lags.channels) if c is ch]))
        for ch in {id(c): c for c in lags.channels or () if c is not None}.values()
    ]
    held = np.zeros(delays.shape, dtype=bool)
    for ch, idx in channels:
        held[idx] = ch.held
    now = (delays == 0) & (np.array([c is None for c in lags.channels]) if lags.channels else True)
    tol = _SNAP * grid.dt
    n_rhs = 0

    def delayed(kb: int, ts: float, xs: np.ndarray, side: int):
        """Delayed values at stage time ``ts``; nodes up to ``kb`` are stored."""
        s = ts - delays
        for ch, idx in channels:
            if isinstance(ch, SwitchingDelay | Sampled):  # a node within tol of a switch
                s[idx] = ch.timestamps(ts, left=side == _END, within=tol)  # is at it
            else:
                s[idx] = ch.timestamps(ts, left=side == _END)
        # A held packet sent now (no transport delay) carries the current jet.
        current = now | (held & (s >= ts - tol))
        # At s = 0 a streaming channel's left limit is the past; a held packet sent
        # at 0 carries the state at 0.
        past = ~current & ((s < -tol) | ((s <= tol) & (side == _END) & ~held))
        inner = ~current & ~past
        z = np.empty(comps.shape)
        if np.any(past):
            z[past] = history(s[past], comps[past])
        if np.any(inner):
            j = np.searchsorted(t[: kb + 1], s[inner], side="right") - 1
            j = np.clip(j, 0, max(kb - 1, 0))
            h = t[j + 1] - t[j]
            theta = np.clip((s[inner] - t[j]) / h, 0.0, 1.0)[:, None]
            ci = comps[inner]
            rows = j[:, None]
            z[inner] = hermite(
                theta, h[:, None], Y[rows, ci], DYp[rows, ci], Y[rows + 1, ci], DYm[rows + 1, ci]
            )
        if np.any(current):
            z[current] = transmit(xs)[comps[current]]
        return z

    def rhs(kb, ts, xs, side):
        nonlocal n_rhs
        n_rhs += 1
        return f(ts, xs, delayed(kb, ts, xs, side))

    record = set(grid.record.tolist())
    rec_t, rec_x, rec_sig = [], [], []

    def node(k, xk):
        """Store node ``k`` (value and one-sided rates); return ``x'(t_k+)``."""
        if grid.jump[k]:
            dx_left, _ = rhs(k - 1, t[k], xk, _END)
            DYm[k] = transmit_rate(xk, dx_left)
        dx, signals = rhs(k - 1, t[k], xk, _START)
        Y[k] = transmit(xk)
        DYp[k] = transmit_rate(xk, dx)
        if not grid.jump[k]:
            DYm[k] = DYp[k]
        if k in record:
            rec_t.append(t[k])
            rec_x.append(xk.copy())
            rec_sig.append(signals)
        return dx

    status, failed_time, failed_index = "success", None, None
    k1 = node(0, x)
    for k in range(n_nodes - 1):
        h = t[k + 1] - t[k]
        k2, _ = rhs(k, t[k] + h / 2, x + h / 2 * k1, _MID)
        k3, _ = rhs(k, t[k] + h / 2, x + h / 2 * k2, _MID)
        k4, _ = rhs(k, t[k + 1], x + h * k3, _END)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        bad = ~np.isfinite(x) | (np.abs(x) > blowup)
        if np.any(bad):
            status, failed_time, failed_index = "diverged", float(t[k + 1]), int(np.argmax(bad))
            break
        k1 = node(k + 1, x)
    signals = {}
    if rec_sig and rec_sig[0] is not None:
        signals = {name: np.stack([s[name] for s in rec_sig]) for name in rec_sig[0]}
    return Trajectory(
        times=np.array(rec_t),
        states=np.array(rec_x),
        signals=signals,
        status=status,
        failed_time=failed_time,
        failed_index=failed_index,
        n_rhs=n_rhs,
    )
