"""Step control and the growing history ring of the adaptive drivers.

Shared by the explicit pairs (:mod:`flexsync.solvers.explicit`) and the W-method
(:mod:`flexsync.solvers.rosenbrock`): the step-size controller (a PI controller with
the usual safety factor and limits), the first step guess, the landing on breakpoints,
and the history ring that doubles when the nodes inside the longest lookback outgrow it.
"""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable

from flexsync.solvers.kernel import _L_PTR, H_ROWS, _copy_into

__all__ = ["OK", "DIVERGED", "STEP_TOO_SMALL", "TOO_MANY_STEPS"]

#: Exit codes of the adaptive drivers.
OK, DIVERGED, STEP_TOO_SMALL, TOO_MANY_STEPS = 0, 1, 2, 3


_SHRINK = 5.0  # a step shrinks at most 5x
_GROW = 10.0  # and grows at most 10x
_SAFE = 0.9


@register_jitable
def next_step(h, hh, err, facold, rejected_before, expo, beta):
    """Hairer's PI controller after an accepted step ``hh`` with error ``err <= 1``:
    ``(h, facold)`` for the next trial; a step shortened to land on a breakpoint
    (``hh < h``) does not shorten the next one, and after a rejection it does not grow."""
    fac = max(1.0 / _GROW, min(_SHRINK, err**expo / facold**beta / _SAFE))
    hnew = hh / fac
    if rejected_before:
        hnew = min(hnew, hh)
    return (max(h, hnew) if hh < h else hnew), max(err, 1e-4)


@register_jitable
def shorter_step(hh, err, expo):
    """The step to retry after ``hh`` was rejected with error ``err > 1`` (or NaN)."""
    if err == err:
        return hh / min(_SHRINK, err**expo / _SAFE)
    return hh / _SHRINK  # not finite: shrink hard


@register_jitable
def trial_step(t, h, hmax, breakpoint):
    """The next trial from ``t``: ``(hh, land, t_new)``, ``h`` capped at ``hmax`` and
    shortened to land on ``breakpoint`` (or to halve the rest when it is near)."""
    hh = min(h, hmax)
    rem = breakpoint - t
    if rem <= hh * (1.0 + 1e-9):
        return rem, True, breakpoint
    if rem < 2.0 * hh:
        hh = 0.5 * rem
    return hh, False, t + hh


@register_jitable
def adaptive_history(B, Np, n_look, BJ):
    """The history of an adaptive driver: node ring ``Hh, Th, Ch`` of ``B`` nodes, the
    ring ``Hm`` of the left rates at the last ``BJ`` jump nodes, and the lookup rows
    ``Li, Lc`` (one per delay class and other channel)."""
    return (
        np.zeros((B, Np, H_ROWS)),
        np.zeros(B),
        np.full(B, -1, dtype=np.int64),
        np.zeros((BJ, Np, 3)),
        np.zeros((n_look, 5), dtype=np.int64),
        np.zeros((n_look, 4)),
    )


@register_jitable
def first_guess(x, f, rtol, atol):
    """Hairer's first step guess from the scaled norms of the state ``x`` and its rate
    ``f``: ``0.01 |x| / |f|``, or 1e-6 s where either is tiny."""
    acc0 = 0.0
    acc1 = 0.0
    for p in range(x.shape[0]):
        for a in range(x.shape[1]):
            sk = atol + rtol * abs(x[p, a])
            acc0 += (x[p, a] / sk) ** 2
            acc1 += (f[p, a] / sk) ** 2
    dny = np.sqrt(acc0 / x.size)
    dnf = np.sqrt(acc1 / x.size)
    return 1e-6 if (dnf <= 1e-5 or dny <= 1e-5) else 0.01 * dny / dnf


@register_jitable
def oldest_needed(first, last, Th, t_oldest):
    """The oldest node a lookup back to ``t_oldest`` can still read (from ``first``)."""
    mask = Th.shape[0] - 1
    while first + 1 < last and Th[(first + 1) & mask] <= t_oldest:
        first += 1
    return first


@register_jitable
def grown_ring(Hh, Th, Ch, Li, first, last):
    """The history ring at twice its size, nodes ``first..last`` kept (and the lookups'
    search pointers moved into them)."""
    B = Th.shape[0]
    B2 = 2 * B
    Hh2 = np.zeros((B2, Hh.shape[1], Hh.shape[2]))
    Th2 = np.zeros(B2)
    Ch2 = np.full(B2, -1, dtype=np.int64)
    for j in range(first, last + 1):
        _copy_into(Hh2[j & (B2 - 1)], Hh[j & (B - 1)])
        Th2[j & (B2 - 1)] = Th[j & (B - 1)]
        Ch2[j & (B2 - 1)] = Ch[j & (B - 1)]
    for cc in range(Li.shape[0]):
        Li[cc, _L_PTR] = max(Li[cc, _L_PTR], first)
    return Hh2, Th2, Ch2


@register_jitable
def _scaled_rms(a, b, x, rtol, atol, inv_h):
    """RMS over all entries of ``(a - b) inv_h / (atol + rtol |x|)``."""
    fa = a.ravel()
    fb = b.ravel()
    fx = x.ravel()
    acc = 0.0
    for j in range(fa.size):
        v = (fa[j] - fb[j]) * inv_h / (atol + rtol * abs(fx[j]))
        acc += v * v
    return np.sqrt(acc / fa.size)
