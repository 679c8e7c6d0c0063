"""Stability of the delayed closed loop: exact linearisation and characteristic roots.

The closed loop of a :class:`~flexsync.scenario.Scenario` is linearised about its
consensus equilibrium (every link at ``q_c``, at rest, motors at the spring deflection
that holds gravity in the true plant, controller states at rest) by differentiating the
one description of the dynamics, :func:`flexsync.closedloop.derivatives` and
:func:`flexsync.closedloop.transmitted`, with the complex-step method (Jacobians exact
to rounding; no physics is derived here). The result is a linear retarded system

    x'(t) = A0 x(t) + sum_k A_k x(t - tau_k),     x = (q1, q1', q2, q2', sigma) per agent

whose characteristic roots (:mod:`flexsync.spectrum`) give the convergence rate of the
consensus, its dominant frequency and a predicted settling time, for any initial state
close to consensus.

Front doors: :func:`linearise`, :func:`analyse` (a :class:`StabilityReport`),
:func:`rate_against_delay`, :func:`delay_margin`, :func:`gain_map`, and
:func:`stability_report` (figures and a JSON summary; what ``flexsync stability``
calls); :func:`tune` designs gains that maximise the worst certified rate over delays
and :func:`tune_report` writes its report (what ``flexsync tune`` calls);
:func:`confirm_rate` checks a rate against a simulation started on its mode.

Three kinds of roots are told apart:

* the **consensus modes**: ``n`` roots at exactly 0 (one per joint), from the family of
  equilibria ``q_c`` (translation invariance of consensus). They are recognised (the
  equilibrium tangent ``t`` is checked to satisfy ``Delta(0) t = 0``), counted and set
  aside;
* **hidden modes**: roots whose eigenvector moves no link apart from the others. The
  motor filter of the paper's law has one per agent and joint at exactly
  ``-Lambda_2`` (its state ``q2 - q2d`` does not feed back when ``b2 = 0``); they set the
  convergence of the controller state but not of the robots;
* the rest, which show in the disagreement ``max_ij |q1_i - q1_j|``: the rightmost of
  them sets the convergence ``rate`` that a simulation shows.

The package, one module a concept: :mod:`~flexsync.stability.system` (a sparse linear
delay system), :mod:`~flexsync.stability.linearisation` (equilibrium and linearisation),
:mod:`~flexsync.stability.roots` (characteristic roots), :mod:`~flexsync.stability.report`
(:class:`StabilityReport`, :func:`analyse`), :mod:`~flexsync.stability.scans` (delay and
gain scans), :mod:`~flexsync.stability.design` (gain design), :mod:`~flexsync.stability.confirm`
(a rate confirmed by simulation) and :mod:`~flexsync.stability.figures` (plots and the
report folders).
"""

from flexsync.stability.confirm import Confirmation, confirm_rate, mode_start
from flexsync.stability.design import (
    Optimum,
    TuneResult,
    maximise_rate,
    model_error_samples,
    tune,
)
from flexsync.stability.figures import (
    parse_delays,
    plot_gain_map,
    plot_rate_against_delay,
    plot_spectrum,
    stability_report,
    tune_report,
)
from flexsync.stability.linearisation import ROW_NAMES, equilibrium, linearise
from flexsync.stability.report import StabilityReport, analyse
from flexsync.stability.roots import SOLVERS, default_degree
from flexsync.stability.scans import delay_margin, gain_map, rate_against_delay
from flexsync.stability.system import SparseDelaySystem

__all__ = [
    "Confirmation",
    "Optimum",
    "SparseDelaySystem",
    "TuneResult",
    "confirm_rate",
    "maximise_rate",
    "mode_start",
    "model_error_samples",
    "tune",
    "tune_report",
    "StabilityReport",
    "ROW_NAMES",
    "SOLVERS",
    "analyse",
    "default_degree",
    "delay_margin",
    "equilibrium",
    "gain_map",
    "linearise",
    "parse_delays",
    "plot_gain_map",
    "plot_rate_against_delay",
    "plot_spectrum",
    "rate_against_delay",
    "stability_report",
]
