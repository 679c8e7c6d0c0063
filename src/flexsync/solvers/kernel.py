"""Compiled RK4 kernel of the delayed closed loop (numba, cached on disk).

The same algorithm as :mod:`flexsync.solvers.reference` specialised to the closed loop
of :mod:`flexsync.closedloop` and written over flat arrays:

* the transmitted link jets and their rates live in a ring buffer of the last
  ``B`` nodes (``B`` set by the largest delay and the grid), so memory does not grow
  with ``t_end``;
* channels are grouped by delay: one search pointer and one set of Hermite weights per
  distinct delay and stage, so lookups cost O(1) per channel;
* at a node equal to a delay, the left rate of the jet (which jumps there) is kept per
  channel, only for the receivers whose input jumps;

The physics is the elementwise code of :mod:`flexsync.robots`,
:mod:`flexsync.controllers.paper` and :func:`flexsync.closedloop.agent_dynamics`,
compiled here, never rewritten.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from flexsync import closedloop
from flexsync.closedloop import agent_dynamics
from flexsync.robots import link_acceleration, link_jerk, link_jet_rate
from flexsync.solvers.grid import TimeGrid

__all__ = ["integrate"]

_SNAP = 1e-9
_PAST, _INNER, _NOW = 0, 1, 2
_START, _MID, _END = 0, 1, 2
N_SIGNALS = len(closedloop.SIGNALS)


@nb.njit(cache=True)
def _rhs(
    k, ts, side, x, dx, sig, want_signals, jets,
    times, node_class, B, Yh, DYh, DJm, ptr, mode, coef, jump_right,
    indptr, senders, receivers, weights, classes, cls_delay, in_degree, past_jet,
    plant, model, gains, two_state, velocity_damping, tol,
):  # fmt: skip
    N, R, n = x.shape
    # Per delay class: where its delayed time falls, and the Hermite weights.
    for c in range(cls_delay.shape[0]):
        tau = cls_delay[c]
        s = ts - tau
        if tau == 0.0:
            mode[c] = _NOW
        elif s < -tol or (s <= tol and side == _END):
            mode[c] = _PAST
        else:
            mode[c] = _INNER
            j = ptr[c]
            while j + 1 <= k - 1 and times[j + 1] <= s:
                j += 1
            ptr[c] = j
            h = times[j + 1] - times[j]
            th = min(max((s - times[j]) / h, 0.0), 1.0)
            t2 = th * th
            t3 = t2 * th
            coef[c, 0] = 2 * t3 - 3 * t2 + 1
            coef[c, 1] = (t3 - 2 * t2 + th) * h
            coef[c, 2] = -2 * t3 + 3 * t2
            coef[c, 3] = (t3 - t2) * h
            jump_right[c] = node_class[j + 1]
    # Own jets (needed first: zero-delay channels read them).
    for i in range(N):
        for q in range(n):
            a1n = link_acceleration(
                x[i, 0, q], x[i, 1, q], x[i, 2, q],
                model[0, i, q], model[1, i, q], model[2, i, q], model[4, i, q],
            )  # fmt: skip
            jets[i, 0, q] = x[i, 0, q]
            jets[i, 1, q] = x[i, 1, q]
            jets[i, 2, q] = a1n
            jets[i, 3, q] = link_jerk(
                x[i, 0, q], x[i, 1, q], a1n, x[i, 3, q],
                model[0, i, q], model[1, i, q], model[2, i, q], model[4, i, q],
            )  # fmt: skip
    for i in range(N):
        for q in range(n):
            e0 = in_degree[i] * jets[i, 0, q]
            e1 = in_degree[i] * jets[i, 1, q]
            e2 = in_degree[i] * jets[i, 2, q]
            e3 = in_degree[i] * jets[i, 3, q]
            for ch in range(indptr[i], indptr[i + 1]):
                r = senders[ch]
                c = classes[ch]
                w = weights[ch]
                if mode[c] == _PAST:
                    e0 -= w * past_jet[r, 0, q]
                    e1 -= w * past_jet[r, 1, q]
                    e2 -= w * past_jet[r, 2, q]
                    e3 -= w * past_jet[r, 3, q]
                elif mode[c] == _NOW:
                    e0 -= w * jets[r, 0, q]
                    e1 -= w * jets[r, 1, q]
                    e2 -= w * jets[r, 2, q]
                    e3 -= w * jets[r, 3, q]
                else:
                    s0 = ptr[c] % B
                    s1 = (ptr[c] + 1) % B
                    left = DYh[s1, r, 2, q]
                    if jump_right[c] >= 0:  # right node is a jump: left rate
                        for ch2 in range(indptr[r], indptr[r + 1]):
                            if classes[ch2] == jump_right[c]:
                                left = DJm[ch2, q]
                                break
                    h0, h1, h2, h3 = coef[c, 0], coef[c, 1], coef[c, 2], coef[c, 3]
                    y0 = Yh[s0, r]
                    y1 = Yh[s1, r]
                    d0 = DYh[s0, r]
                    d1 = DYh[s1, r]
                    e0 -= w * (h0 * y0[0, q] + h1 * y0[1, q] + h2 * y1[0, q] + h3 * y1[1, q])
                    e1 -= w * (h0 * y0[1, q] + h1 * d0[0, q] + h2 * y1[1, q] + h3 * d1[0, q])
                    e2 -= w * (h0 * y0[2, q] + h1 * d0[1, q] + h2 * y1[2, q] + h3 * d1[1, q])
                    e3 -= w * (h0 * y0[3, q] + h1 * d0[2, q] + h2 * y1[3, q] + h3 * left)
            c1 = 0.0
            if two_state:
                c1 = x[i, 5, q]
            out = agent_dynamics(
                x[i, 0, q], x[i, 1, q], x[i, 2, q], x[i, 3, q], x[i, 4, q], c1,
                x[i, R - 2, q], x[i, R - 1, q], e0, e1, e2, e3,
                jets[i, 2, q], jets[i, 3, q],
                plant[0, i, q], plant[1, i, q], plant[2, i, q],
                plant[3, i, q], plant[4, i, q], plant[5, i, q],
                model[0, i, q], model[1, i, q], model[2, i, q],
                model[3, i, q], model[4, i, q], model[5, i, q],
                gains[0, i, q], gains[1, i, q], gains[2, i, q], gains[3, i, q],
                gains[4, i, q], gains[5, i, q], gains[6, i, q],
                two_state, velocity_damping,
            )  # fmt: skip
            a1, a2, dc0, dc1, eps1, eps2, u_, ur, id_link, id_motor, q2d = out
            dx[i, 0, q] = x[i, 1, q]
            dx[i, 1, q] = a1
            dx[i, 2, q] = x[i, 3, q]
            dx[i, 3, q] = a2
            dx[i, 4, q] = dc0
            if two_state:
                dx[i, 5, q] = dc1
            dx[i, R - 2, q] = eps1
            dx[i, R - 1, q] = eps2
            if want_signals:
                sig[i, 0, q] = u_
                sig[i, 1, q] = e0
                sig[i, 2, q] = eps1
                sig[i, 3, q] = eps2
                sig[i, 4, q] = ur
                sig[i, 5, q] = id_link
                sig[i, 6, q] = id_motor
                sig[i, 7, q] = q2d


@nb.njit(cache=True)
def _run(
    x0, times, jump, node_class, record, B, indptr, senders, receivers, weights,
    classes, cls_delay, in_degree, past_jet, plant, model, gains,
    two_state, velocity_damping, tol, blowup, rec_x, rec_sig,
):  # fmt: skip
    N, R, n = x0.shape
    n_cls = cls_delay.shape[0]
    x = x0.copy()
    xs = np.empty_like(x)
    k1 = np.empty_like(x)
    k2 = np.empty_like(x)
    k3 = np.empty_like(x)
    k4 = np.empty_like(x)
    sig = np.empty((N, rec_sig.shape[2], n))
    jets = np.empty((N, 4, n))
    Yh = np.zeros((B, N, 4, n))
    DYh = np.zeros((B, N, 3, n))
    DJm = np.zeros((senders.shape[0], n))
    ptr = np.zeros(n_cls, dtype=np.int64)
    mode = np.zeros(n_cls, dtype=np.int64)
    coef = np.zeros((n_cls, 4))
    jump_right = np.full(n_cls, -1, dtype=np.int64)
    n_rhs = 0
    n_rec = 0
    n_nodes = times.shape[0]
    for k in range(n_nodes):
        if k > 0:
            # One RK4 step from node k - 1 to node k.
            h = times[k] - times[k - 1]
            t0 = times[k - 1]
            for idx in range(3):
                c = 0.5 * h if idx < 2 else h
                src = k1 if idx == 0 else (k2 if idx == 1 else k3)
                dst = k2 if idx == 0 else (k3 if idx == 1 else k4)
                for i in range(N):
                    for a in range(R):
                        for q in range(n):
                            xs[i, a, q] = x[i, a, q] + c * src[i, a, q]
                stage_side = _MID if idx < 2 else _END
                _rhs(
                    k - 1, t0 + c, stage_side, xs, dst, sig, False, jets,
                    times, node_class, B, Yh, DYh, DJm, ptr, mode, coef, jump_right,
                    indptr, senders, receivers, weights, classes, cls_delay, in_degree,
                    past_jet, plant, model, gains, two_state, velocity_damping, tol,
                )  # fmt: skip
                n_rhs += 1
            n_bad = 0
            for i in range(N):
                for a in range(R):
                    for q in range(n):
                        v = x[i, a, q] + h / 6.0 * (
                            k1[i, a, q] + 2.0 * k2[i, a, q] + 2.0 * k3[i, a, q] + k4[i, a, q]
                        )
                        x[i, a, q] = v
                        if not (abs(v) <= blowup):
                            n_bad += 1
            if n_bad > 0:
                flat = x.ravel()
                for idx in range(flat.size):
                    if not (abs(flat[idx]) <= blowup):
                        return k, idx, n_rhs, n_rec
        slot = k % B
        if jump[k]:
            # Left-hand rate at a node where received jets jump: keep it for the
            # channels of that delay, i.e. for the receivers whose input jumps.
            _rhs(
                k, times[k], _END, x, k2, sig, False, jets,
                times, node_class, B, Yh, DYh, DJm, ptr, mode, coef, jump_right,
                indptr, senders, receivers, weights, classes, cls_delay, in_degree,
                past_jet, plant, model, gains, two_state, velocity_damping, tol,
            )  # fmt: skip
            n_rhs += 1
            for ch in range(senders.shape[0]):
                if classes[ch] == node_class[k]:
                    i = receivers[ch]
                    for q in range(n):
                        rate = link_jet_rate(
                            x[i, 0, q], x[i, 1, q], k2[i, 1, q], k2[i, 3, q],
                            jets[i, 2, q], x[i, 3, q],
                            model[0, i, q], model[1, i, q], model[2, i, q], model[4, i, q],
                        )  # fmt: skip
                        DJm[ch, q] = rate[3]
        want = n_rec < record.shape[0] and record[n_rec] == k
        _rhs(
            k, times[k], _START, x, k1, sig, want, jets,
            times, node_class, B, Yh, DYh, DJm, ptr, mode, coef, jump_right,
            indptr, senders, receivers, weights, classes, cls_delay, in_degree,
            past_jet, plant, model, gains, two_state, velocity_damping, tol,
        )  # fmt: skip
        n_rhs += 1
        for i in range(N):
            for q in range(n):
                rate = link_jet_rate(
                    x[i, 0, q], x[i, 1, q], k1[i, 1, q], k1[i, 3, q],
                    jets[i, 2, q], x[i, 3, q],
                    model[0, i, q], model[1, i, q], model[2, i, q], model[4, i, q],
                )  # fmt: skip
                for m in range(4):
                    Yh[slot, i, m, q] = jets[i, m, q]
                for m in range(3):
                    DYh[slot, i, m, q] = rate[m + 1]
        if want:
            rec_x[n_rec] = x
            rec_sig[n_rec] = sig
            n_rec += 1
    return n_nodes, -1, n_rhs, n_rec


def ring_size(times: np.ndarray, max_delay: float) -> int:
    """Nodes the history must hold so every delayed lookup finds its interval."""
    if max_delay <= 0:
        return 2
    start = np.searchsorted(times, times - max_delay, side="right") - 1
    return int(np.max(np.arange(times.size) - np.maximum(start, 0))) + 2


def integrate(cl: closedloop.ClosedLoop, grid: TimeGrid, *, blowup: float):
    """Run the kernel on ``grid``; returns the tuple ``simulate`` turns into a Result."""
    unique, classes = np.unique(cl.delays, return_inverse=True)
    tol = _SNAP * grid.dt
    node_class = np.full(grid.times.size, -1, dtype=np.int64)
    if unique.size:
        nearest = np.argmin(np.abs(grid.times[:, None] - unique[None, :]), axis=1)
        hit = grid.jump & (np.abs(grid.times - unique[nearest]) <= tol)
        node_class[hit] = nearest[hit]
    N, R, n = cl.x0.shape
    rec_x = np.empty((grid.record.size, N, R, n))
    rec_sig = np.empty((grid.record.size, N, N_SIGNALS, n))
    k_end, bad, n_rhs, n_rec = _run(
        cl.x0, grid.times, grid.jump, node_class, grid.record.astype(np.int64),
        ring_size(grid.times, float(cl.delays.max(initial=0.0))),
        cl.indptr, cl.senders, cl.receivers, cl.weights, classes.astype(np.int64),
        unique.astype(float), cl.in_degree, cl.past_jet, cl.plant, cl.model, cl.gains,
        cl.two_state, cl.velocity_damping, tol, float(blowup), rec_x, rec_sig,
    )  # fmt: skip
    signals = {name: rec_sig[:n_rec, :, j] for j, name in enumerate(closedloop.SIGNALS)}
    status = "success" if bad < 0 else "diverged"
    failed_time = None if bad < 0 else float(grid.times[k_end])
    return (
        grid.times[grid.record[:n_rec]],
        rec_x[:n_rec],
        signals,
        status,
        failed_time,
        None if bad < 0 else int(bad),
        n_rhs,
    )
