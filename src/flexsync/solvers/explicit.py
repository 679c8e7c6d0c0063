"""The compiled driver of the explicit embedded pairs (``bs32``, ``dp54``).

FSAL pairs with dense output (tableaux in :mod:`flexsync.solvers.adaptive`): steps
land on every breakpoint; at a jump the step ending there is evaluated from the left,
the left rates are kept and the next step starts from the right-hand derivative;
outputs and the history ring interpolate with the pair's dense output. Each stage is
one call of the stage function of :mod:`flexsync.solvers.kernel`, which also
accumulates the error estimate.
"""

from __future__ import annotations

import numpy as np

from flexsync.solvers import armkernel, compiled, kernel
from flexsync.solvers.kernel import (
    _END,
    _MID,
    _START,
    N_SIGNALS,
    _copy_into,
    _first_bad,
    _left_rates,
    _locate,
    _locate_channels_block_call,
    _locate_channels_parallel,
    _node_block,
    _node_parallel,
    _record,
    _record_dense,
    _record_dense_parallel,
    _record_parallel,
    _stage_block,
    _stage_parallel,
    _store_past,
    _worst_error,
)
from flexsync.solvers.stepping import (
    DIVERGED,
    OK,
    STEP_TOO_SMALL,
    TOO_MANY_STEPS,
    _scaled_rms,
    adaptive_history,
    first_guess,
    grown_ring,
    next_step,
    oldest_needed,
    shorter_step,
    trial_step,
)

__all__ = ["explicit_driver"]

_JOB_NODE0, _JOB_HINIT, _JOB_TRIAL, _JOB_RIGHT, _JOB_OUT = 0, 1, 2, 3, 4


def _explicit_driver(parallel: bool, channels: bool, law=None, model=kernel.MODEL):
    """The driver of the explicit embedded pairs, serial or in ``nblk`` blocks of agents
    (``parallel``), with or without the lookups of non-constant channels
    (``channels``), of the ``model``'s agents."""

    def run(
        x0, A, c, e, P, expo, beta, order, rtol, atol, h_first, hmax, hmin, max_steps,
        bps, bp_jump, out_times, B, BJ, net, Pr, flags, cls_delay, var, past, lookback, tol,
        blowup, rec_x, rec_sig, rows, cols, nblk,
    ):  # fmt: skip
        """Integrate with the FSAL embedded pair ``(A, c, b = A[-1], e = b - bhat)``.

        Steps land on every breakpoint ``bps`` (the last is ``t_end``); at those where the
        right-hand side jumps (``bp_jump``: a delay, a switch, a packet's arrival) the step
        ending there is evaluated from the left, the left rates are kept (in a ring of
        ``BJ`` jump nodes) and the next step starts from the right-hand derivative.
        Accepted steps are stored in the history ring (grown when steps shrink), which
        lookups read back to ``lookback`` [s]; outputs at ``out_times`` use the dense
        output ``x + h sum_m (sum_p P[m, p] theta^(p+1)) K[m]`` and one evaluation each
        for their signals. The channels other than constant delays are the tables
        ``var`` (:func:`channel_tables`); ``past`` holds the nodes of a past that varies
        in time (:func:`past_history`).

        Returns
        ``(code, t_fail, index, n_acc, n_rej, n_rhs, n_out, B)``; ``index`` is the entry that
        left the bound (``DIVERGED``) or the largest entry of the last error estimate (when
        the step control gave up).
        """
        Np, R = x0.shape
        n_agents = net[0].shape[0] - 1  # a stage block runs over agents, Np over rows
        S = c.shape[0]
        M = Np * R
        KR = S  # right-hand derivative at a jump node
        KO = S + 1  # derivative at an output time (unused)
        mask = B - 1
        X3 = np.empty((3, Np, R))  # x, x_new (alternating) and a scratch stage state
        _copy_into(X3[0], x0)
        ix = 0
        K = np.empty((S + 2, Np, R))
        sig = np.empty((Np, N_SIGNALS))
        jets = np.empty((Np, 2))
        n_var = var[0].shape[0]
        latch = var[8]
        n = Np // n_agents
        Hh, Th, Ch, Hm, Li, Lc = adaptive_history(B, Np, cls_delay.shape[0] + n_var, BJ)
        n_past, t_past = _store_past(past, Hh, Th)
        n_jump = 0
        acoef = np.zeros(S)
        ecoef = np.zeros(S)
        n_out = out_times.shape[0]
        io = 0
        t = 0.0
        first = -n_past
        last = -1
        ib = 0
        h = h_first
        h0 = 0.0
        hh = 0.0
        t_new = 0.0
        land = False
        facold = 1e-4
        rejected_before = False
        n_acc = 0
        n_rej = 0
        n_rhs = 0
        s = 1
        new_slot = 0
        job = _JOB_NODE0
        while True:
            # ---- what to evaluate
            base = ix
            target = 2
            m0 = 0
            ns = 0
            ko = 0
            want = False
            node_slot = -1
            use_err = False
            side = _START
            ts = t
            if job == _JOB_NODE0:
                node_slot = 0
                want = True
                Th[0] = 0.0
                Ch[0] = -1
            elif job == _JOB_HINIT:
                ts = h0
                side = _MID
                ns = 1
                acoef[0] = h0
                ko = KR
            elif job == _JOB_TRIAL:
                for m in range(s):
                    acoef[m] = hh * A[s, m]
                ns = s
                ko = s
                if c[s] == 1.0:
                    ts = t_new
                    side = _END
                else:
                    ts = t + c[s] * hh
                    side = _MID
                if s == S - 1:
                    target = 1 - ix
                    use_err = True
                    for m in range(S):
                        ecoef[m] = hh * e[m]
            elif job == _JOB_RIGHT:
                ts = t_new
                base = 1 - ix
                ko = KR
                node_slot = new_slot
            else:  # _JOB_OUT
                ts = out_times[io]
                th = (ts - t) / hh
                for m in range(S):
                    v = 0.0
                    for pp in range(P.shape[1] - 1, -1, -1):
                        v = (v + P[m, pp]) * th
                    acoef[m] = hh * v
                ns = S
                ko = KO
                want = True
            n_err = S if use_err else 0
            acc = 0.0
            if job != _JOB_OUT or cols.shape[0] > 0:  # an output of states only: no call
                _locate(ts, side, first, last, mask, Th, Ch, cls_delay, tol, t_past, Li, Lc)
                if channels and n_var > 0:  # the other channels' lookups, in blocks
                    at = (ts, side, first, last, tol, t_past)
                    if parallel:
                        _locate_channels_parallel(nblk, n, at, Th, Ch, var, Li, Lc, Hh, Hm, net)
                    else:
                        _locate_channels_block_call(
                            0, n_var, n, at, Th, Ch, var, Li, Lc, Hh, Hm, net
                        )
                if parallel:  # (dispatched here, as in the RK4 driver)
                    acc = _stage_parallel(
                        nblk, X3, base, target, K, m0, ns, acoef, ko, sig, want, jets,
                        node_slot, Hh, Hm, latch, Li, Lc, net, Pr, flags, ecoef, n_err, rtol,
                        atol,
                    )  # fmt: skip
                else:
                    acc = _stage_block(
                        0, n_agents, X3, base, target, K, m0, ns, acoef, ko, sig, want, jets,
                        node_slot, Hh, Hm, latch, Li, Lc, net, Pr, flags, ecoef, n_err, rtol,
                        atol,
                    )  # fmt: skip
                n_rhs += 1
            # ---- what follows
            start_trial = False
            after_step = False
            if job == _JOB_NODE0:
                last = 0
                if n_out > 0 and out_times[0] <= 0.0:
                    _record(0, Np, rec_x, rec_sig, 0, X3, 0, sig, rows, cols)
                    io = 1
                if h_first > 0.0:
                    h = min(h_first, hmax)
                    start_trial = True
                else:  # Hairer's initial step from |x| and |x'| ...
                    h0 = min(first_guess(X3[0], K[0], rtol, atol), hmax)
                    job = _JOB_HINIT
                    continue
            elif job == _JOB_HINIT:
                # ... and the second difference of an explicit Euler step.
                der2 = _scaled_rms(K[KR], K[0], X3[0], rtol, atol, 1.0 / h0)
                acc1 = 0.0
                for p in range(Np):
                    for a in range(R):
                        acc1 += (K[0, p, a] / (atol + rtol * abs(X3[0, p, a]))) ** 2
                der1 = np.sqrt(acc1 / M)
                der12 = max(der2, der1)
                h1 = max(1e-6, h0 * 1e-3) if der12 <= 1e-15 else (0.01 / der12) ** (1.0 / order)
                h = min(100.0 * h0, h1, hmax)
                start_trial = True
            elif job == _JOB_TRIAL:
                if s < S - 1:
                    s += 1
                    continue
                err = np.sqrt(acc / M)
                if err <= 1.0:
                    n_acc += 1
                    # Store the node, growing the ring if the steps got shorter.
                    if last + 1 - first >= B - 1:
                        Hh, Th, Ch = grown_ring(Hh, Th, Ch, Li, first, last)
                        B = Th.shape[0]
                        mask = B - 1
                    new_slot = (last + 1) & mask
                    Th[new_slot] = t_new
                    jump_node = land and bp_jump[ib]
                    Ch[new_slot] = n_jump if jump_node else -1
                    xn = 1 - ix
                    if jump_node:
                        # The last stage (from the left) gives the left rates.
                        _left_rates(n_jump & (BJ - 1), X3, xn, K, S - 1, jets, Hm, Pr, flags)
                        n_jump += 1
                        n_bad = 0
                        for p in range(Np):
                            for a in range(R):
                                if not (abs(X3[xn, p, a]) <= blowup):
                                    n_bad += 1
                    elif parallel:
                        n_bad = _node_parallel(
                            nblk, new_slot, X3, xn, K, S - 1, jets, Hh, Pr, flags, blowup
                        )
                    else:
                        n_bad = _node_block(
                            0, Np, new_slot, X3, xn, K, S - 1, jets, Hh, Pr, flags, blowup
                        )
                    if n_bad > 0:
                        bad = _first_bad(X3[xn], n_agents, blowup)
                        return DIVERGED, t_new, bad, n_acc, n_rej, n_rhs, io, B
                    # Step-size control: Hairer's PI controller; a step shortened to land
                    # on a breakpoint does not shorten the next one.
                    h, facold = next_step(h, hh, err, facold, rejected_before, expo, beta)
                    rejected_before = False
                    if jump_node:
                        job = _JOB_RIGHT  # the right-hand derivative, stored as the node
                        continue
                    last += 1
                    after_step = True
                else:
                    n_rej += 1
                    h = shorter_step(hh, err, expo)
                    rejected_before = True
                    if n_acc + n_rej >= max_steps:
                        worst = _worst_error(K, ecoef, X3, ix, 1 - ix, rtol, atol)
                        return TOO_MANY_STEPS, t, worst, n_acc, n_rej, n_rhs, io, B
                    start_trial = True
            elif job == _JOB_RIGHT:
                last += 1
                after_step = True
            else:  # _JOB_OUT
                if cols.shape[0] > 0 and parallel:
                    _record_parallel(nblk, rec_x, rec_sig, io, X3, 2, sig, rows, cols)
                elif cols.shape[0] > 0:
                    _record(0, Np, rec_x, rec_sig, io, X3, 2, sig, rows, cols)
                elif parallel:  # the states from the dense output, without an evaluation
                    _record_dense_parallel(nblk, rec_x, io, X3, ix, K, 0, S, acoef, rows)
                else:
                    _record_dense(0, Np, rec_x, io, X3, ix, K, 0, S, acoef, rows)
                io += 1
                after_step = True
            if after_step:
                if io < n_out and out_times[io] <= t_new:
                    job = _JOB_OUT
                    continue
                # The step is complete.
                if Ch[new_slot] >= 0:
                    _copy_into(K[0], K[KR])
                else:
                    _copy_into(K[0], K[S - 1])
                ix = 1 - ix
                t = t_new
                if land:
                    ib += 1
                first = oldest_needed(first, last, Th, t - lookback)
                if ib >= bps.shape[0]:
                    return OK, t, -1, n_acc, n_rej, n_rhs, io, B
                if n_acc + n_rej >= max_steps:
                    worst = _worst_error(K, ecoef, X3, ix, 1 - ix, rtol, atol)
                    return TOO_MANY_STEPS, t, worst, n_acc, n_rej, n_rhs, io, B
                start_trial = True
            if start_trial:
                # The next trial from t, shortened to land on the next breakpoint.
                s = 1
                job = _JOB_TRIAL
                hh, land, t_new = trial_step(t, h, hmax, bps[ib])
                if hh < hmin:
                    worst = _worst_error(K, ecoef, X3, ix, 1 - ix, rtol, atol)
                    return STEP_TOO_SMALL, t, worst, n_acc, n_rej, n_rhs, io, B

    name = "explicit" + ("-parallel" if parallel else "-channels" if channels else "")
    return compiled.driver(run, name, parallel=parallel, law=law, model=model)


#: The explicit pairs' drivers by ``(parallel, channels)``.
explicit_driver = compiled.Variants(
    _explicit_driver, {kernel.MODEL: compiled.DRIVER_KEYS, armkernel.MODEL: compiled.DRIVER_KEYS}
)
