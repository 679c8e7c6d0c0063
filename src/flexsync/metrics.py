"""Measures of a simulated consensus: disagreement, settling, effort, identity residuals."""

from __future__ import annotations

import functools

import numpy as np

from flexsync._validation import positive_float
from flexsync.result import Result

__all__ = [
    "disagreement",
    "consensus_value",
    "consensus_drift",
    "drifting",
    "DRIFT_TOL",
    "settling_time",
    "decay_rate",
    "decay_modes",
    "peak_effort",
    "rms_effort",
    "peak_deflection",
    "control_error_norm",
    "identity_residual",
    "summary",
]


def _measure(func=None, *, needs: tuple[str, ...] = ()):
    """A metric of a :class:`Result`: refuse anything else, a result without samples,
    and one that did not record the variables ``needs`` (``simulate(record=...)``)."""
    if func is None:
        return functools.partial(_measure, needs=needs)

    @functools.wraps(func)
    def checked(result, *args, **kwargs):
        if not isinstance(result, Result):
            raise TypeError(
                f"metrics.{func.__name__} takes a flexsync Result, got {type(result).__name__}"
            )
        if result.t.size == 0:
            raise ValueError(f"metrics.{func.__name__}: the result holds no samples")
        for name in needs:
            result.need(name, f"metrics.{func.__name__}")
        return func(result, *args, **kwargs)

    checked.needs = needs
    return checked


@_measure
def disagreement(result: Result) -> np.ndarray:
    """``max_ij |q1_i - q1_j|`` over agents (and the largest over joints) [rad], shape (T,)."""
    # Agents first and contiguous: NumPy then reduces whole time rows at once, 3-4x
    # faster than reducing the short agent axis in place (np.ptp(q1, axis=1)).
    q1 = np.ascontiguousarray(np.moveaxis(result.q1, 1, 0))
    return (q1.max(axis=0) - q1.min(axis=0)).max(axis=-1)


@_measure
def consensus_value(result: Result) -> np.ndarray:
    """Mean final link angle over agents [rad], shape (n,)."""
    return result.q1[-1].mean(axis=0)


#: A common link angle moving faster than this at the end of a run [rad/s] is a drift,
#: not a consensus (0.057 deg/s: the rigid-joint baseline drifts at 3e-3 to 2e-2 rad/s
#: on the paper's network, the converging designs at most 1e-4).
DRIFT_TOL = 1e-3


@_measure
def consensus_drift(result: Result) -> np.ndarray:
    """Rate of the common link angle (the mean over agents) over the last tenth of the
    run [rad/s], shape (n,): zero for a consensus, not for robots that agree while they
    move together (a least-squares slope; at least two samples)."""
    tail = result.t >= result.t[-1] - 0.1 * (result.t[-1] - result.t[0])
    if tail.sum() < 2:
        tail[-2:] = True
    mean = result.q1[tail].mean(axis=1)
    t = result.t[tail] - result.t[tail].mean()
    return (t[:, None] * (mean - mean.mean(axis=0))).sum(axis=0) / (t**2).sum()


def drifting(result: Result) -> bool:
    """Whether the common link angle still moves at the end (:data:`DRIFT_TOL`)."""
    return result.t.size > 1 and bool(np.abs(consensus_drift(result)).max() > DRIFT_TOL)


@_measure
def settling_time(result: Result, tol: float = 0.02) -> float:
    """First time [s] after which the disagreement stays below ``tol`` times its
    initial value; ``nan`` if it does not settle within the run."""
    return _settling_time(result.t, disagreement(result), positive_float(tol, "tol"))


def _settling_time(t: np.ndarray, d: np.ndarray, tol: float) -> float:
    above = np.nonzero(d > tol * d[0])[0]
    if above.size == 0:
        return float(t[0])
    last = above[-1]
    return float(t[last + 1]) if last + 1 < d.size else float("nan")


@_measure
def decay_rate(result: Result, *, window=(1e-10, 1e-3), after: float = 1.0) -> float:
    """Fitted exponential decay rate of the disagreement [1/s].

    Minus the slope of a least-squares line through ``log(disagreement)`` over the
    samples after ``after`` [s] whose disagreement lies inside ``window`` [rad] (from
    the first such sample to the last): what :mod:`flexsync.stability` predicts as the
    ``rate``, once the transient has passed and before rounding sets in.

    Raises
    ------
    ValueError
        If fewer than 10 samples lie in the window.
    """
    span = _window(result, window, after, "decay_rate")
    return float(-np.polyfit(result.t[span], np.log(disagreement(result)[span]), 1)[0])


def _window(result: Result, window, after: float, name: str) -> slice:
    """The samples from the first to the last after ``after`` [s] whose disagreement lies
    inside ``window`` [rad] (at least 10)."""
    low, high = (positive_float(v, "window") for v in window)
    d = disagreement(result)
    inside = np.flatnonzero((d > low) & (d < high) & (result.t > after))
    if inside.size < 10:
        raise ValueError(
            f"metrics.{name}: {inside.size} samples after {after:g} s have a disagreement "
            f"in the window [{low:g}, {high:g}] rad (10 needed): simulate longer or widen it"
        )
    return slice(inside[0], inside[-1] + 1)


@_measure
def decay_modes(
    result: Result,
    *,
    window=(1e-12, 1e-3),
    after: float = 1.0,
    rcond: float = 1e-6,
    max_samples: int = 600,
) -> np.ndarray:
    """Exponents ``-rate + i omega`` [1/s] of the damped modes in the link disagreement,
    slowest first.

    The matrix pencil method (Hua and Sarkar, IEEE Trans. ASSP 38, 1990) on the link
    disagreements ``q1 - mean over agents`` (every agent and joint a channel) over the
    samples of :func:`decay_rate`'s window: it separates modes whose rates lie close,
    where a line through ``log(disagreement)`` gives a blend of them (and of their
    oscillation). The order is the number of singular values of the Hankel matrix above
    ``rcond`` times the largest; the window is thinned to at most ``max_samples``
    samples. Needs samples evenly spaced in time (a fixed-step run, or outputs at fixed
    times).

    Returns
    -------
    ndarray of complex, the exponents sorted by real part, largest first.

    Raises
    ------
    ValueError
        If fewer than 10 samples lie in the window, or the samples are not evenly spaced.
    """
    span = _window(result, window, after, "decay_modes")
    t = result.t[span]
    step = max(1, -(-t.size // int(max_samples)))
    t = t[::step]
    gaps = np.diff(t)
    if not np.allclose(gaps, gaps[0], rtol=1e-9, atol=0.0):
        raise ValueError(
            "metrics.decay_modes: the samples in the window are not evenly spaced in time "
            f"(steps from {gaps.min():g} to {gaps.max():g} s)"
        )
    q1 = result.q1[span][::step]
    spread = (q1 - q1.mean(axis=1, keepdims=True)).reshape(t.size, -1)
    return _matrix_pencil(spread, float(gaps[0]), rcond=positive_float(rcond, "rcond"))


def _matrix_pencil(samples: np.ndarray, dt: float, *, rcond: float = 1e-6) -> np.ndarray:
    """Exponents ``s_k`` [1/s] of ``samples[j] = sum_k c_k exp(s_k j dt)`` (shape (n,) or
    (n, channels), ``dt`` [s]), by the matrix pencil of their Hankel matrix, largest
    real part first (see :func:`decay_modes`)."""
    y = np.asarray(samples, dtype=float).reshape(len(samples), -1)
    n = y.shape[0]
    rows = n - n // 2
    shifted = np.lib.stride_tricks.sliding_window_view(y, (n // 2, y.shape[1]))[:, 0]
    hankel = shifted.reshape(shifted.shape[0], -1)
    u, sv, vt = np.linalg.svd(hankel[:rows], full_matrices=False)
    order = max(1, int(np.count_nonzero(sv > rcond * sv[0])))
    pencil = (u[:, :order].T @ hankel[1 : rows + 1] @ vt[:order].T) / sv[:order]
    with np.errstate(divide="ignore"):
        exponents = np.log(np.linalg.eigvals(pencil).astype(complex)) / dt
    return exponents[np.lexsort((-exponents.imag, -exponents.real))]


@_measure(needs=("u",))
def peak_effort(result: Result) -> np.ndarray:
    """``max_t |u_i|`` per robot (largest over joints) [N m], shape (N,)."""
    return np.abs(result.u).max(axis=(0, 2))


@_measure(needs=("u",))
def rms_effort(result: Result) -> np.ndarray:
    """Root-mean-square motor torque per robot over the run [N m], shape (N,)."""
    return np.sqrt(np.mean(result.u**2, axis=(0, 2)))


@_measure(needs=("q2",))
def peak_deflection(result: Result) -> np.ndarray:
    """``max_t |q1_i - q2_i|`` per robot, the largest spring deflection [rad], (N,)."""
    return np.abs(result.q1 - result.q2).max(axis=(0, 2))


@_measure(needs=("eps",))
def control_error_norm(result: Result) -> np.ndarray:
    """Euclidean norm of all control errors ``eps`` [rad/s], shape (T,)."""
    return np.sqrt(np.sum(result.eps**2, axis=(1, 2, 3)))


@_measure(needs=("identity",))
def identity_residual(result: Result) -> np.ndarray:
    """Largest residual of the closed-loop identity (20) over agents, rows and joints
    [N m], shape (T,). Zero up to integration error when the nominal model equals the
    plant (see ``shared/design/controller.md``)."""
    return np.abs(result.identity).max(axis=(1, 2, 3))


@_measure
def summary(result: Result, *, tol: float = 0.02) -> dict:
    """The figures a results table shows for one run (plain Python types); ``None``
    for those whose variable the run did not record (effort: ``u``, control error:
    ``eps``, link speed: ``dq1``)."""
    d = disagreement(result)
    settling = _settling_time(result.t, d, positive_float(tol, "tol"))
    held = set(result.recorded)
    return {
        "t_end_s": float(result.t[-1]),
        "status": result.status,
        "initial_disagreement_rad": float(d[0]),
        "final_disagreement_rad": float(d[-1]),
        "consensus_value_rad": consensus_value(result).tolist(),
        "consensus_drift_rad_s": consensus_drift(result).tolist() if result.t.size > 1 else None,
        f"settling_time_{round(tol * 100)}pct_s": settling,
        "peak_effort_Nm": peak_effort(result).tolist() if "u" in held else None,
        "final_eps_norm": float(control_error_norm(result)[-1]) if "eps" in held else None,
        "final_link_speed_rad_s": (float(np.abs(result.dq1[-1]).max()) if "dq1" in held else None),
    }
