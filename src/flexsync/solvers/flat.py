"""The closed loop as the compiled drivers' flat arrays, and their records back.

:func:`flatten` lays a :class:`~flexsync.closedloop.ClosedLoop` out as the kernels read
it (one row per agent-joint: state, parameters; the graph as CSR by receiver with a
lookup row per delay class and per time-varying channel), :func:`channel_tables` the
time-varying channels, :func:`past_history` a past that varies in time; the recording
helpers allocate the outputs (in memory or spilled to disk) and turn them back into
``(time, agent, row, joint)`` arrays.
"""

from __future__ import annotations

import numpy as np

from flexsync import closedloop
from flexsync.armloop import ArmLoop
from flexsync.channels import ConstantDelay, Sampled, SineDelay, SwitchingDelay
from flexsync.closedloop import PAPER
from flexsync.history import past_nodes
from flexsync.result import empty_record
from flexsync.solvers import armkernel, compiled, kernel
from flexsync.solvers.kernel import (
    _CH_HOLD,
    _CH_SINE,
    _CH_SWITCH,
    _DEGREE,
    _GAINS,
    _MODEL,
    _PAST_JET,
    _PLANT,
    H_ROWS,
    N_PARAMS,
    N_SIGNALS,
)

__all__ = [
    "flatten",
    "model_of",
    "lookup_rows",
    "channel_tables",
    "past_history",
    "ring_size",
    "recording",
    "all_records",
    "CHANNEL_TYPES",
]


def ring_size(times: np.ndarray, max_delay: float) -> int:
    """Nodes the history must hold so every delayed lookup finds its interval, rounded
    up to a power of two."""
    if max_delay <= 0:
        need = 2
    else:
        # A stage of the step into node k reads back to the interval that holds
        # t_{k-1} - max_delay while node k is written: one more than the nodes spanned.
        start = np.searchsorted(times, times - max_delay, side="right") - 1
        need = int(np.max(np.arange(times.size) - np.maximum(start, 0))) + 3
    return 1 << int(np.ceil(np.log2(max(need, 2))))


def model_of(cl: closedloop.ClosedLoop | ArmLoop) -> compiled.Model:
    """The compiled parts that run ``cl``: the arms' or the one-joint robots'."""
    return armkernel.MODEL if isinstance(cl, ArmLoop) else kernel.MODEL


def flatten(cl: closedloop.ClosedLoop | ArmLoop):
    """The kernels' inputs: ``x0`` as ``(N n, rows)``, the network tuple,
    parameters, flags and the distinct constant delays.

    The parameters are the rows ``(N n, N_PARAMS)`` of the one-joint robots, or for
    arms the tuple of :mod:`flexsync.solvers.armkernel`. The network tuple's
    ``classes`` give each constant-delay channel its delay class and the ``v``-th other
    channel (in CSR order) the lookup row ``n_classes + v`` (its tables:
    :func:`channel_tables`).
    """
    if isinstance(cl, ArmLoop):
        return _flatten_arms(cl)
    if cl.custom is not None and cl.compiled is None:
        raise ValueError(
            "a custom controller that writes torque runs on solver='rk4-reference' only; "
            "write its law (CustomController.law) to compile it"
        )
    N, R, n = cl.x0.shape
    unique, net = _network(cl)
    Pr = np.empty((N, n, N_PARAMS))
    Pr[:, :, _PLANT : _PLANT + 6] = cl.plant.transpose(1, 2, 0)
    Pr[:, :, _MODEL : _MODEL + 6] = cl.model.transpose(1, 2, 0)
    Pr[:, :, _GAINS : _GAINS + 7] = cl.gains[:7].transpose(1, 2, 0)
    Pr[:, :, _PAST_JET : _PAST_JET + 4] = cl.past_jet.transpose(0, 2, 1)
    Pr[:, :, _DEGREE] = cl.in_degree[:, None]
    x0 = np.ascontiguousarray(cl.x0.transpose(0, 2, 1).reshape(N * n, R))
    flags = (bool(cl.two_state), bool(cl.velocity_damping), int(getattr(cl, "law", PAPER)))
    return (
        x0,
        net,
        Pr.reshape(N * n, N_PARAMS),
        flags,
        unique.astype(float),
    )


def _network(cl):
    """The distinct constant delays and the network tuple ``(indptr, senders, weights,
    lookup rows)`` of the CSR graph by receiver."""
    unique, rows = lookup_rows(cl)
    net = (cl.indptr.astype(np.int64), cl.senders.astype(np.int64), cl.weights.astype(float),
           rows)  # fmt: skip
    return unique, net


def _flatten_arms(loop: ArmLoop):
    N, R, n = loop.x0.shape
    unique, net = _network(loop)
    params = (
        np.ascontiguousarray(loop.plant_p, dtype=float),
        np.ascontiguousarray(loop.model_p, dtype=float),
        np.ascontiguousarray(loop.gain_rows, dtype=float),
        np.ascontiguousarray(loop.past_jet, dtype=float),
        loop.in_degree.astype(float),
    )
    x0 = np.ascontiguousarray(loop.x0.transpose(0, 2, 1).reshape(N * n, R), dtype=float)
    flags = (bool(loop.two_state), bool(loop.velocity_damping), int(loop.law))
    return x0, net, params, flags, unique.astype(float)


def lookup_rows(cl) -> tuple[np.ndarray, np.ndarray]:
    """The distinct constant delays [s] and per channel (CSR order) its lookup row: its
    delay class, or ``n_classes + v`` for the ``v``-th other channel."""
    plain = _constant_channels(cl)
    unique, classes = np.unique(cl.delays[plain], return_inverse=True)
    rows = np.empty(plain.size, dtype=np.int64)
    rows[plain] = classes.reshape(-1)
    rows[~plain] = unique.size + np.arange(np.count_nonzero(~plain))
    return unique, rows


def _constant_channels(cl: closedloop.ClosedLoop) -> np.ndarray:
    """Per channel (CSR order): is it a plain constant delay (no Channel object)?"""
    if cl.channels is None:
        return np.ones(cl.senders.shape, dtype=bool)
    return np.array([c is None for c in cl.channels], dtype=bool)


#: The channel models the RK4 kernel runs (others run on the NumPy reference).
CHANNEL_TYPES = (ConstantDelay, SineDelay, SwitchingDelay, Sampled)


def channel_tables(cl: closedloop.ClosedLoop, t_end: float, dt: float):
    """The channels of ``cl`` other than plain constant delays, as the flat arrays the
    RK4 kernel reads, and how far back [s] their lookups reach into the senders' past.

    Returns ``(tables, lookback)`` with ``tables`` the tuple ``(vch, kind, par, off,
    tt, ta, tb, pos, latch)``: per such channel ``v`` (lookup row ``n_classes + v``) its
    CSR index ``vch``, ``kind`` (sine, switching, held), sine parameters ``par`` (mean,
    amplitude, angular frequency, phase), its slice ``off[v]..off[v+1]`` of the tables
    ``tt`` (switch or arrival times, closed by ``inf``), ``ta`` (delays or send times)
    and ``tb`` (newest sender time before each switch, in order, else ``-inf``); and
    the run's state: table pointers and latched packet indices ``pos`` and the latched
    packets ``latch`` (``(V n, 4)``).

    A held packet is latched on arrival, so a sampled channel's lookback is its
    transport delay and a step, however long it holds a packet.
    """
    plain = _constant_channels(cl)
    var = np.flatnonzero(~plain)
    n = cl.n_joints
    kind = np.empty(var.size, dtype=np.int64)
    par = np.zeros((var.size, 4))
    tt, ta, tb = [], [], []
    lookback = 0.0
    for v, e in enumerate(var):
        ch = cl.channels[e]
        if isinstance(ch, SineDelay):
            kind[v] = _CH_SINE
            par[v] = ch.mean, ch.amplitude, ch.angular_frequency, ch.phase
            times = values = newest = np.zeros(0)
            lookback = max(lookback, ch.max_delay(t_end))
        elif isinstance(ch, ConstantDelay | SwitchingDelay):
            kind[v] = _CH_SWITCH
            if isinstance(ch, ConstantDelay):
                times, values, newest = np.zeros(1), np.array([ch.delay]), np.array([-np.inf])
            else:
                times, values, newest = ch.pieces()
            lookback = max(lookback, ch.max_delay(t_end))
        elif isinstance(ch, Sampled):
            kind[v] = _CH_HOLD
            values, times = ch.packets(t_end)  # send and arrival times
            newest = np.zeros(values.shape)
            lookback = max(lookback, ch.delay + dt)
        else:
            raise ValueError(
                f"channels[{e}] of type {type(ch).__name__} runs on solver='rk4-reference' "
                "only (the RK4 kernel knows ConstantDelay, SineDelay, SwitchingDelay and "
                "Sampled)"
            )
        tt.append(np.append(times, np.inf))
        ta.append(np.append(values, 0.0))
        tb.append(np.append(newest, -np.inf))
    sizes = np.array([a.size for a in tt], dtype=np.int64)
    off = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    pos = np.empty((var.size, 2), dtype=np.int64)
    pos[:, 0] = -1  # no table entry passed yet
    pos[:, 1] = -2  # no packet latched
    tables = (
        var.astype(np.int64),
        kind,
        par,
        off,
        np.concatenate(tt) if tt else np.zeros(0),
        np.concatenate(ta) if ta else np.zeros(0),
        np.concatenate(tb) if tb else np.zeros(0),
        pos,
        np.zeros((var.size * n, 4)),
    )
    return tables, lookback


def past_history(cl, lookback: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """The nodes of ``cl``'s past where it varies in time
    (:class:`~flexsync.history.PastFunction`), sampled on ``[-lookback, 0]`` at most
    ``spacing`` [s] apart (:func:`flexsync.history.past_nodes`), as the drivers read
    them: ``(times (M,), nodes (M, N n, H_ROWS))``; none (``M = 0``) for a constant
    past, which the drivers read from the parameter rows."""
    N, _, n = cl.x0.shape
    if cl.past is None or lookback <= 0:
        return np.zeros(0), np.zeros((0, N * n, H_ROWS))
    times, jets, rates = past_nodes(cl.past, lookback, spacing)
    nodes = np.concatenate([jets, rates], axis=2).transpose(0, 1, 3, 2)  # (M, N, n, rows)
    return times, np.ascontiguousarray(nodes.reshape(times.size, N * n, H_ROWS))


def recording(n_out: int, x0: np.ndarray, rows, cols, spill=None) -> tuple[np.ndarray, np.ndarray]:
    """Empty records of the state ``rows`` ``(rows, T, N n)`` and the signal ``cols``
    ``(cols, T, N n)`` for ``n_out`` output times of the kernel state ``x0``
    (``(N n, rows)``): one contiguous slab per row and signal, so that each recorded
    variable is copied out in one pass; with ``spill`` (a folder) memory-mapped files
    there (:func:`flexsync.result.empty_record`)."""
    Np = x0.shape[0]
    return (
        empty_record((len(rows), n_out, Np), spill, "states"),
        empty_record((len(cols), n_out, Np), spill, "signals"),
    )


def unflatten_states(rec: np.ndarray, n_agents: int) -> np.ndarray:
    """``(rows, T, N n)`` records to a ``(T, N, rows, n)`` view (each row contiguous)."""
    R, T, Np = rec.shape
    return rec.reshape(R, T, n_agents, Np // n_agents).transpose(1, 2, 0, 3)


def unflatten_signals(rec: np.ndarray, n_agents: int, cols) -> dict:
    """``(cols, T, N n)`` records to a dict of contiguous ``(T, N, n)`` arrays, by the
    names of the signal columns ``cols`` (:data:`flexsync.closedloop.SIGNALS`)."""
    S, T, Np = rec.shape
    rec = rec.reshape(S, T, n_agents, Np // n_agents)
    return {closedloop.SIGNALS[c]: rec[j] for j, c in enumerate(cols)}


def all_records(n_rows: int, rows=None, cols=None) -> tuple[np.ndarray, np.ndarray]:
    """The state rows and signal columns to record as int64 arrays (default: all
    ``n_rows`` rows, all :data:`flexsync.closedloop.SIGNALS`)."""
    rows = np.arange(n_rows) if rows is None else rows
    cols = np.arange(N_SIGNALS) if cols is None else cols
    return np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)


def _unflatten_index(flat: int, cl: closedloop.ClosedLoop | ArmLoop) -> int:
    """A flat index into the kernel's ``(N n, rows)`` state as one into ``(N, rows, n)``."""
    N, R, n = cl.x0.shape
    p, row = divmod(flat, R)
    agent, joint = divmod(p, n)
    return (agent * R + row) * n + joint
