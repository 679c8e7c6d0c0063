"""The fixed-step RK4 driver and its Python side.

Classical RK4 on the nodes of a :class:`~flexsync.solvers.grid.TimeGrid` (every
breakpoint of the delays and channels on it): three stages from the previous node and
the derivative at the node itself, which is the next step's first stage and gives the
history node; at a jump node also the left-hand derivative (the rates of the packets
just before the jump). Each evaluation is one call of the stage function of
:mod:`flexsync.solvers.kernel`; the numbers are the NumPy reference's
(:mod:`flexsync.solvers.reference`) bit for bit.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from flexsync import closedloop
from flexsync.armloop import ArmLoop
from flexsync.solvers import armkernel, compiled, kernel
from flexsync.solvers.flat import (
    _unflatten_index,
    all_records,
    channel_tables,
    flatten,
    model_of,
    past_history,
    recording,
    ring_size,
    unflatten_signals,
    unflatten_states,
)
from flexsync.solvers.grid import TimeGrid
from flexsync.solvers.kernel import (
    _END,
    _MID,
    _SNAP,
    _START,
    H_ROWS,
    N_SIGNALS,
    _copy_into,
    _first_bad,
    _left_rates,
    _locate,
    _locate_channels_block_call,
    _locate_channels_parallel,
    _record,
    _record_parallel,
    _rk4_update_block,
    _rk4_update_parallel,
    _stage_block,
    _stage_parallel,
    _store_past,
    n_blocks,
)

__all__ = ["integrate", "rk4_driver", "rk4_evaluation"]


@nb.njit(inline="always", error_model="numpy")
def rk4_evaluation(job, k, times, h, acoef, slot):
    """Evaluation ``job`` at node ``k`` of an RK4 driver: 1-3 the remaining stages of the
    step from node ``k - 1`` (``h`` long; their weight is set in ``acoef``), 4 the
    left-hand derivative where received jets jump, 5 the node itself. Returns ``(ts,
    side, m0, ns, ko, node_slot)``: the time and side of the lookups, the stage
    combination ``K[m0:ns]``, the slot of ``K`` written and the history slot stored
    (-1: none)."""
    if job <= 3:
        acoef[job - 1] = 0.5 * h if job < 3 else h
        if job < 3:
            return times[k - 1] + h / 2, _MID, job - 1, job, job, -1
        return times[k], _END, job - 1, job, job, -1
    if job == 4:
        return times[k], _END, 0, 0, 4, -1
    return times[k], _START, 0, 0, 0, slot


def _rk4_driver(parallel: bool, channels: bool, law=None, model=kernel.MODEL):
    """The fixed-step RK4 driver: serial or in ``nblk`` blocks of agents (``parallel``),
    with or without the lookups of non-constant channels (``channels``), for the
    built-in laws or a user's ``law``, of the ``model``'s agents."""

    def run(
        x0, times, jump, record, B, BJ, net, Pr, flags, cls_delay, var, past, tol, blowup,
        rec_x, rec_sig, rows, cols, nblk,
    ):  # fmt: skip
        """RK4 on the nodes ``times``; at nodes with ``jump`` the left rates of every packet
        are kept (in a ring of ``BJ`` jump nodes); the state ``rows`` and signal ``cols``
        are recorded; ``past`` holds the nodes of a past that varies in time
        (:func:`past_history`). Returns ``(k, bad, n_rhs, n_rec)``."""
        Np, R = x0.shape
        n_agents = net[0].shape[0] - 1  # a stage block runs over agents, Np over rows
        mask = B - 1
        X3 = np.empty((2, Np, R))
        _copy_into(X3[0], x0)
        K = np.empty((5, Np, R))  # k1..k4 and the left-hand derivative at a jump node
        sig = np.empty((Np, N_SIGNALS))
        jets = np.empty((Np, 2))
        Hh = np.zeros((B, Np, H_ROWS))
        Th = np.zeros(B)
        Ch = np.full(B, -1, dtype=np.int64)
        Hm = np.zeros((BJ, Np, 3))
        n_cls = cls_delay.shape[0]
        n_var = var[0].shape[0]
        latch = var[8]
        n_look = n_cls + n_var  # a lookup row per delay class and other channel
        n = Np // (net[0].shape[0] - 1)
        Li = np.zeros((n_look, 5), dtype=np.int64)
        Lc = np.zeros((n_look, 4))
        acoef = np.zeros(4)
        no_err = np.zeros(0)
        n_past, t_past = _store_past(past, Hh, Th)
        n_rhs = 0
        n_rec = 0
        n_jump = 0
        n_nodes = times.shape[0]
        for k in range(n_nodes):
            first = max(-n_past, k - B + 2)
            slot = k & mask
            h = times[k] - times[k - 1] if k > 0 else 0.0
            want = n_rec < record.shape[0] and record[n_rec] == k
            # Evaluations at this node: the three remaining stages of the RK4 step from node
            # k - 1 (jobs 1-3), the left-hand derivative where received jets jump (job 4),
            # and the node itself (job 5). One call site keeps the inlined stage single.
            job = 1 if k > 0 else 4
            while job <= 5:
                if job == 4 and not jump[k]:
                    job = 5
                ts, side, m0, ns, ko, node_slot = rk4_evaluation(job, k, times, h, acoef, slot)
                _locate(ts, side, first, k - 1, mask, Th, Ch, cls_delay, tol, t_past, Li, Lc)
                if channels and n_var > 0:  # the other channels' lookups, in blocks
                    at = (ts, side, first, k - 1, tol, t_past)
                    if parallel:
                        _locate_channels_parallel(nblk, n, at, Th, Ch, var, Li, Lc, Hh, Hm, net)
                    else:  # compiled once, called once per stage
                        _locate_channels_block_call(
                            0, n_var, n, at, Th, Ch, var, Li, Lc, Hh, Hm, net
                        )
                if job == 5:
                    Th[slot] = times[k]
                    Ch[slot] = n_jump if jump[k] else -1
                want_sig = want and job == 5 and cols.shape[0] > 0
                if parallel:  # (dispatched here: a call inside an inlined helper that takes
                    # arrays would keep their reference counting in the loop)
                    _stage_parallel(
                        nblk, X3, 0, 1, K, m0, ns, acoef, ko, sig, want_sig, jets, node_slot,
                        Hh, Hm, latch, Li, Lc, net, Pr, flags, no_err, 0, 0.0, 0.0,
                    )  # fmt: skip
                else:
                    _stage_block(
                        0, n_agents, X3, 0, 1, K, m0, ns, acoef, ko, sig, want_sig, jets, node_slot,
                        Hh, Hm, latch, Li, Lc, net, Pr, flags, no_err, 0, 0.0, 0.0,
                    )  # fmt: skip
                n_rhs += 1
                if job == 3:
                    if parallel:
                        n_bad = _rk4_update_parallel(nblk, X3, K, h, blowup)
                    else:
                        n_bad = _rk4_update_block(0, Np, X3, K, h, blowup)
                    if n_bad > 0:
                        return k, _first_bad(X3[0], n_agents, blowup), n_rhs, n_rec
                elif job == 4:
                    # Kept for the lookups whose right node this is.
                    _left_rates(n_jump & (BJ - 1), X3, 1, K, 4, jets, Hm, Pr, flags)
                job += 1
            if jump[k]:
                n_jump += 1
            if want:
                if parallel:
                    _record_parallel(nblk, rec_x, rec_sig, n_rec, X3, 0, sig, rows, cols)
                else:
                    _record(0, Np, rec_x, rec_sig, n_rec, X3, 0, sig, rows, cols)
                n_rec += 1
        return n_nodes, -1, n_rhs, n_rec

    name = "rk4" + ("-parallel" if parallel else "-channels" if channels else "")
    return compiled.driver(run, name, parallel=parallel, law=law, model=model)


#: The RK4 drivers by ``(parallel, channels)``.
rk4_driver = compiled.Variants(
    _rk4_driver, {kernel.MODEL: compiled.DRIVER_KEYS, armkernel.MODEL: compiled.DRIVER_KEYS}
)


def integrate(
    cl: closedloop.ClosedLoop | ArmLoop,
    grid: TimeGrid,
    *,
    blowup: float = 1e6,
    rows=None,
    cols=None,
    spill=None,
    parallel: bool | None = None,
):
    """Run the RK4 kernel on ``grid``; returns the tuple ``simulate`` turns into a Result.

    ``cl``: one-joint robots or arms. ``grid`` must land on the jumps and releases of
    ``cl``'s channels (``simulate._grid``). ``rows``, ``cols``: the state rows and
    signal columns recorded (default: all); ``spill``: a folder for the records
    (:func:`recording`). ``parallel``: split every stage over the numba threads
    (default: for networks of at least the model's ``parallel_min_rows`` agent-joints).
    """
    x0, net, Pr, flags, unique = flatten(cl)
    t_end = float(grid.times[-1])
    tables, lookback = channel_tables(cl, t_end, grid.dt)
    lookback = max(lookback, float(unique.max(initial=0.0)))
    past = past_history(cl, lookback, grid.dt)
    # Left rates are kept at every jump node a lookup may still read.
    jump_times = grid.times[grid.jump]
    BJ = ring_size(jump_times, lookback + grid.dt) if jump_times.size else 1
    N = cl.n_agents
    rows, cols = all_records(x0.shape[1], rows, cols)
    rec_x, rec_sig = recording(grid.record.size, x0, rows, cols, spill)
    model = model_of(cl)
    nblk = n_blocks(x0.shape[0], parallel, model.parallel_min_rows)
    run = rk4_driver(nblk > 1, nblk > 1 or tables[0].size > 0, model=model,
                     law=getattr(cl, "compiled", None))  # fmt: skip
    k_end, bad, n_rhs, n_rec = compiled.call(
        run, x0, grid.times, grid.jump, grid.record.astype(np.int64),
        ring_size(np.concatenate([past[0], grid.times]), lookback), BJ, net, Pr, flags, unique,
        tables, past, _SNAP * grid.dt, float(blowup), rec_x, rec_sig, rows, cols, nblk,
    )  # fmt: skip
    status = "success" if bad < 0 else "diverged"
    failed_time = None if bad < 0 else float(grid.times[k_end])
    return (
        grid.times[grid.record[:n_rec]],
        unflatten_states(rec_x[:, :n_rec], N),
        unflatten_signals(rec_sig[:, :n_rec], N, cols),
        status,
        failed_time,
        None if bad < 0 else _unflatten_index(int(bad), cl),
        n_rhs,
    )
