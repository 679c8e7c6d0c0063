"""Scans: the rate against a common delay, the delay margin, a map over two gains."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse
import scipy.sparse.linalg

from flexsync.scenario import Scenario
from flexsync.stability.linearisation import check_scenario, linearisation
from flexsync.stability.report import StabilityReport, analyse_system, check_options

QUANTITIES = ("rate", "abscissa")


def as_values(values, name: str) -> np.ndarray:
    try:
        arr = np.array(values, dtype=float).ravel()
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a sequence of numbers, got {values!r}") from exc
    if arr.size == 0:
        raise ValueError(f"{name} must not be empty")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr[~np.isfinite(arr)][0]!r}")
    return arr


def _quantity(report: StabilityReport, quantity: str) -> float:
    return report.rate if quantity == "rate" else report.abscissa


def rate_against_delay(
    scenario: Scenario,
    delays,
    *,
    quantity: str = "rate",
    q_c=None,
    degree: int | None = None,
    n_roots: int | None = None,
    zero_tol: float = 1e-8,
) -> np.ndarray:
    """A stability chart: the convergence rate with the same delay on every channel.

    The scenario is linearised once; for each delay ``T`` every channel is put on ``T``
    (the linearisation's blocks do not depend on the delay, only on where they act). A
    Proposition 1 controller is analysed as the same law with delays (law (19) with
    ``b1 = b2 = 0``), although :class:`Scenario` would not simulate it so.

    Parameters
    ----------
    scenario : Scenario
    delays : array_like of float
        Common delays [s], >= 0.
    quantity : {"rate", "abscissa"}
        ``rate`` of the disagreement [1/s] (positive: converges), or the ``abscissa``
        of all roots but the consensus modes [1/s] (negative: stable).
    q_c, degree, n_roots, zero_tol
        As in :func:`analyse`.

    Returns
    -------
    ndarray of float, same shape as ``delays``
    """
    if quantity not in QUANTITIES:
        raise ValueError(f"quantity must be one of {QUANTITIES}, got {quantity!r}")
    check_options(degree, n_roots, zero_tol, 0.02, "auto")
    shape = np.shape(delays)
    grid = as_values(delays, "delays")
    if np.any(grid < 0):
        raise ValueError(f"delays must be >= 0, got {grid[grid < 0][0]!r}")
    lin = linearisation(scenario, q_c)
    out = [
        _quantity(
            analyse_system(
                lin,
                lin.system(t),
                degree=degree,
                n_roots=n_roots,
                zero_tol=zero_tol,
                settle=0.02,
                warn_stacklevel=4,
            ),
            quantity,
        )
        for t in grid
    ]
    return np.array(out).reshape(shape)


def first_crossing(function, grid: np.ndarray, values: np.ndarray, rtol: float) -> float | None:
    crossed = np.flatnonzero(values >= 0)
    if crossed.size == 0:
        return None
    i = int(crossed[0])
    if i == 0:
        return 0.0
    return float(
        scipy.optimize.brentq(
            function, grid[i - 1], grid[i], xtol=1e-3 * rtol * grid[-1], rtol=rtol
        )
    )


def delay_margin(
    scenario: Scenario,
    *,
    t_max: float,
    n_scan: int = 50,
    rtol: float = 1e-8,
    q_c=None,
    degree: int | None = None,
    n_roots: int | None = None,
    zero_tol: float = 1e-8,
) -> float | None:
    """Smallest common delay [s] at which the consensus is lost, if any up to ``t_max``.

    The abscissa (consensus modes set aside) with every channel on delay ``T`` is scanned
    at ``n_scan + 1`` points of ``[0, t_max]``; the first sign change to ``>= 0`` is
    narrowed by :func:`scipy.optimize.brentq` to ``rtol``. Crossings back and forth
    within one scan interval are not seen.

    Returns
    -------
    float or None
        The margin [s]; 0.0 if the loop is unstable without delay; ``None`` if it stays
        stable on the whole of ``[0, t_max]`` (the paper's network under Proposition 2:
        its rate only tends to 0, like ``T^-2.5`` to ``T^-3``).
    """
    if isinstance(t_max, bool) or not (
        isinstance(t_max, int | float) and np.isfinite(t_max) and t_max > 0
    ):
        raise ValueError(f"t_max must be a finite positive delay [s], got {t_max!r}")
    if isinstance(n_scan, bool) or not isinstance(n_scan, int | np.integer) or n_scan < 1:
        raise ValueError(f"n_scan must be a positive integer, got {n_scan!r}")
    if not (isinstance(rtol, int | float) and 0 < rtol < 1):
        raise ValueError(f"rtol must be in (0, 1), got {rtol!r}")
    check_options(degree, n_roots, zero_tol, 0.02, "auto")
    lin = linearisation(scenario, q_c)

    def abscissa(t: float) -> float:
        report = analyse_system(
            lin,
            lin.system(float(t)),
            degree=degree,
            n_roots=n_roots,
            zero_tol=zero_tol,
            settle=0.02,
            warn_stacklevel=5,
        )
        return report.abscissa

    grid = np.linspace(0.0, float(t_max), int(n_scan) + 1)
    values = np.array([abscissa(t) for t in grid])
    return first_crossing(abscissa, grid, values, rtol)


def gain_names(scenario: Scenario) -> tuple[str, ...]:
    """The controller gains a map may vary (``c_hat`` is an estimate, not a gain)."""
    return tuple(k for k in scenario.gains if k != "c_hat")


def _with_gains(scenario: Scenario, changes: dict) -> Scenario:
    ctrl = scenario.controller
    if dataclasses.is_dataclass(ctrl):
        controller = dataclasses.replace(ctrl, **changes)
    else:  # a user's law keeps its gains as attributes (CustomController.gain_names)
        controller = copy.copy(ctrl)
        for name, value in changes.items():
            setattr(controller, name, value)
    return scenario.replace(controller=controller)


def gain_map(
    scenario: Scenario,
    *,
    gain_a: str = "lam1",
    values_a,
    gain_b: str = "b1",
    values_b,
    quantity: str = "rate",
    q_c=None,
    degree: int | None = None,
    n_roots: int | None = None,
    zero_tol: float = 1e-8,
    progress=None,
) -> np.ndarray:
    """The convergence rate over a grid of two controller gains (to help choose them).

    Each point is the scenario with ``controller.<gain_a> = a`` and
    ``controller.<gain_b> = b`` (scalars for every agent), rebuilt with
    ``scenario.replace(controller=dataclasses.replace(scenario.controller, ...))`` and so
    validated as usual; the channel delays are the scenario's.

    Parameters
    ----------
    scenario : Scenario
    gain_a, gain_b : str
        Controller gains, the keys of ``scenario.gains`` but ``c_hat``: for the paper's
        law ``lam1, lam2, kd1, kd2, b1, b2`` (``b1, b2`` need Proposition 2).
    values_a, values_b : array_like of float
        The values of each gain.
    quantity : {"rate", "abscissa"}
        As in :func:`rate_against_delay`.
    q_c, degree, n_roots, zero_tol
        As in :func:`analyse`.
    progress : callable, optional
        Called as ``progress(done, total, what)`` before each point (a few seconds
        each for a network of ten robots).

    Returns
    -------
    ndarray, shape (len(values_a), len(values_b))
    """
    check_scenario(scenario)
    allowed = gain_names(scenario)
    for name, gain in (("gain_a", gain_a), ("gain_b", gain_b)):
        if gain not in allowed:
            raise ValueError(f"{name} must be one of {allowed}, got {gain!r}")
    if gain_a == gain_b:
        raise ValueError(f"gain_a and gain_b must differ, got {gain_a!r} twice")
    if quantity not in QUANTITIES:
        raise ValueError(f"quantity must be one of {QUANTITIES}, got {quantity!r}")
    check_options(degree, n_roots, zero_tol, 0.02, "auto")
    va, vb = as_values(values_a, "values_a"), as_values(values_b, "values_b")
    out = np.empty((va.size, vb.size))
    for i, a in enumerate(va):
        for j, b in enumerate(vb):
            if progress is not None:
                progress(i * vb.size + j, out.size, f"gain map: {gain_a} = {a:g}, {gain_b} = {b:g}")
            lin = linearisation(_with_gains(scenario, {gain_a: a, gain_b: b}), q_c)
            report = analyse_system(
                lin,
                lin.system(),
                degree=degree,
                n_roots=n_roots,
                zero_tol=zero_tol,
                settle=0.02,
                warn_stacklevel=4,
            )
            out[i, j] = _quantity(report, quantity)
    return out
