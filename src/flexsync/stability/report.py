"""The stability report of a scenario: roots told apart (consensus, hidden, the rest),
rate, frequency and predicted settling; :func:`analyse`."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse
import scipy.sparse.linalg

from flexsync.scenario import Scenario
from flexsync.stability.linearisation import Linearisation, linearisation
from flexsync.stability.roots import (
    DEGREE_CAP,
    DEGREE_RTOL,
    DENSE_MAX,
    LADDER_BASE,
    SOLVERS,
    collocation_size,
    history,
    ladder_step,
    mode_disagreement,
    resolved_frequency,
    rightmost_roots,
)
from flexsync.stability.system import SparseDelaySystem

#: Relative size of the link disagreement in a unit eigenvector below which a mode is
#: hidden (exactly hidden modes measure ~1e-15, the faintest visible ones ~1e-4).
_HIDDEN_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class StabilityReport:
    """What the characteristic roots say about one scenario's consensus.

    Attributes
    ----------
    name : str
        The scenario's name.
    q_c : ndarray, shape (n,)
        Consensus link angle of the equilibrium [rad].
    delays : ndarray
        Distinct positive channel delays of the linear system [s].
    degree : int
        Collocation degree used (0 without delays).
    dim : int
        State dimension of the linear system (5 per agent and joint).
    roots : ndarray of complex
        The rightmost roots found [1/s], sorted by real part (descending), each polished
        by Newton's method.
    residuals : ndarray
        Relative residual ``||Delta(lam) v|| / (||v|| scale)`` of each root (~1e-16).
    disagreement_share : ndarray
        Size of the link disagreement (``q1`` less its mean over agents) in each root's
        unit eigenvector.
    kind : ndarray of str
        ``"consensus"`` (``|lam| < zero_tol``: set aside), ``"hidden"`` (no link
        disagreement: share below 1e-9) or ``"visible"``, per root.
    consensus_roots : ndarray of complex
        The consensus modes (one per joint expected, at 0).
    consensus_residual : float
        ``max|Delta(0) t| / (||A||_1 max|t|)`` for the equilibrium tangents ``t``
        (``d state / d q_c``): how exactly the linearisation has the zero root that
        translation invariance demands (~1e-16).
    abscissa : float
        Largest real part of the roots but the consensus modes [1/s]: the whole state
        (motor filter and controller included) converges like ``exp(abscissa t)``.
    rate : float
        Convergence rate of the disagreement [1/s]: minus the largest real part of the
        visible roots. ``max_ij |q1_i - q1_j|`` decays like ``exp(-rate t)``.
    frequency : float
        ``|Im|`` of the dominant visible root [rad/s].
    dominant_root : complex
        The rightmost visible root [1/s].
    settling_time : float
        ``ln(1 / settle) / rate`` [s]: time for a small disagreement to fall to
        ``settle`` of its size (``inf`` when ``rate <= 0``).
    settle : float
        Fraction that defines the settling time (0.02: 2 %).
    degree_change : float
        Largest change of ``rate`` and ``abscissa`` (relative to ``1e-3 + |value|``)
        between an explicit ``degree`` and 1.5 times it (``check_degree``); ``nan``
        otherwise (the adaptive default accepts a degree by resolution instead, see
        :func:`~flexsync.stability.default_degree`).
    """

    name: str
    q_c: np.ndarray
    delays: np.ndarray
    degree: int
    dim: int
    roots: np.ndarray
    residuals: np.ndarray
    disagreement_share: np.ndarray
    kind: np.ndarray
    consensus_roots: np.ndarray
    consensus_residual: float
    abscissa: float
    rate: float
    frequency: float
    dominant_root: complex
    settling_time: float
    settle: float
    degree_change: float = float("nan")

    @property
    def resolved_frequency(self) -> float:
        """Frequency [rad/s] up to which the collocation resolves roots to about 1e-10
        before Newton's polish, ``1.4 (degree - 18) / tau_max`` (``inf`` without delay).
        A root beyond it can be missed (see :func:`default_degree`)."""
        return resolved_frequency(self.degree, float(self.delays.max(initial=0.0)))

    @property
    def stable(self) -> bool:
        """Every root but the consensus modes has a negative real part."""
        return bool(self.abscissa < 0)

    @property
    def hidden_roots(self) -> np.ndarray:
        """Roots that move no link apart (e.g. the motor filter's ``-Lambda_2``)."""
        return self.roots[self.kind == "hidden"]

    def to_dict(self) -> dict:
        """Plain-Python summary (JSON-ready: complex as ``[re, im]``, inf/nan as None)."""
        return jsonable(
            {
                "name": self.name,
                "q_c_rad": self.q_c,
                "delays_s": self.delays,
                "degree": self.degree,
                "degree_change": self.degree_change,
                "resolved_frequency_rad_s": self.resolved_frequency,
                "dim": self.dim,
                "stable": self.stable,
                "rate_per_s": self.rate,
                "abscissa_per_s": self.abscissa,
                "frequency_rad_s": self.frequency,
                "dominant_root": self.dominant_root,
                f"settling_time_{round(self.settle * 100)}pct_s": self.settling_time,
                "consensus_roots": self.consensus_roots,
                "consensus_residual": self.consensus_residual,
                "hidden_roots": self.hidden_roots,
                "roots": self.roots,
                "kind": self.kind.tolist(),
            }
        )

    def plot(self):
        """The roots in the complex plane (:func:`~flexsync.stability.plot_spectrum`);
        returns the figure."""
        import matplotlib.pyplot as plt

        from flexsync.stability.figures import plot_spectrum

        fig, ax = plt.subplots(figsize=(6.5, 4.5))
        plot_spectrum(self, ax)
        fig.tight_layout()
        return fig

    def summary(self):
        """The scalar figures of :meth:`to_dict` as a :class:`pandas.Series`."""
        import pandas as pd

        scalars = {k: v for k, v in self.to_dict().items() if not isinstance(v, list | dict)}
        scalars["dominant_root"] = self.dominant_root
        return pd.Series(scalars, name=self.name, dtype=object)

    def _repr_html_(self) -> str:
        """Jupyter's rich display: rate, dominant root, settling, the roots told apart,
        and the spectrum."""
        from flexsync import _display

        z = self.dominant_root
        counts = {k: int(np.sum(self.kind == k)) for k in ("visible", "hidden", "consensus")}
        rows = [
            ("stable", "yes" if self.stable else "no"),
            ("rate", _display.number(self.rate, "1/s", 6)),
            ("dominant root", f"{z.real:.6g} ± {abs(z.imag):.6g}j 1/s"),
            ("settling time", _display.number(self.settling_time, "s")),
            ("abscissa", _display.number(self.abscissa, "1/s", 6)),
            ("delays", ", ".join(f"{d:g}" for d in self.delays[:6]) + " s"
             + (" ..." if self.delays.size > 6 else "") if self.delays.size else "none"),
            ("roots", ", ".join(f"{n} {k}" for k, n in counts.items())),
            ("degree", f"{self.degree} (resolves {self.resolved_frequency:.3g} rad/s)"),
        ]  # fmt: skip
        return _display.html_card(f"flexsync StabilityReport: {self.name}", rows, self.plot())

    def __repr__(self) -> str:
        return (
            f"StabilityReport(name={self.name!r}, rate={self.rate:.6g} 1/s, "
            f"frequency={self.frequency:.6g} rad/s, settling_time={self.settling_time:.4g} s, "
            f"abscissa={self.abscissa:.6g}, consensus_roots={self.consensus_roots.size}, "
            f"degree={self.degree})"
        )


def jsonable(value):
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return [jsonable(v) for v in value.tolist()]
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, complex | np.complexfloating):
        return [jsonable(float(value.real)), jsonable(float(value.imag))]
    if isinstance(value, float | np.floating):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def check_options(degree, n_roots, zero_tol, settle, solver) -> None:
    for name, value in (("degree", degree), ("n_roots", n_roots)):
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1
        ):
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if isinstance(zero_tol, bool) or not (
        isinstance(zero_tol, int | float) and np.isfinite(zero_tol) and zero_tol > 0
    ):
        raise ValueError(f"zero_tol must be a finite number > 0, got {zero_tol!r}")
    if isinstance(settle, bool) or not (isinstance(settle, int | float) and 0 < settle < 1):
        raise ValueError(f"settle must be a fraction in (0, 1), got {settle!r}")
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")


def _roots(lin, system, degree, n_roots, solver):
    """Polished rightmost roots, their residuals and disagreement shares."""
    roots, unit, residuals = rightmost_roots(system, max(degree, 1), n_roots, solver)
    shares = mode_disagreement(np.reshape(unit, (len(roots), system.dim)), lin.shape)
    order = np.lexsort((-roots.imag, -roots.real))
    return roots[order], residuals[order], shares[order]


def _classify(roots, shares, zero_tol):
    hidden = np.where(shares > _HIDDEN_TOL, "visible", "hidden")
    return np.where(np.abs(roots) < zero_tol, "consensus", hidden)


def _rate_of(roots, kind) -> tuple[float, float, complex]:
    """``(abscissa, rate, dominant visible root)``."""
    rest = roots[kind != "consensus"]
    visible = roots[kind == "visible"]
    abscissa = float(rest.real.max(initial=-np.inf))
    dominant = complex(visible[0]) if visible.size else complex(np.nan, np.nan)
    return abscissa, -dominant.real, dominant


def _change(a: tuple, b: tuple) -> float:
    """Largest relative change of ``(abscissa, rate)`` between two root sets."""
    out = 0.0
    for x, y in zip(a, b, strict=True):
        if x == y or (np.isnan(x) and np.isnan(y)):
            continue
        if not (np.isfinite(x) and np.isfinite(y)):
            return float("inf")
        out = max(out, abs(x - y) / (1e-3 + abs(x)))
    return out


def _summary(found, zero_tol) -> tuple[float, float]:
    roots, _, shares = found
    return _rate_of(roots, _classify(roots, shares, zero_tol))[:2]


def _starts_dense(system, solver, degree: int) -> bool:
    """Whether a ladder from ``degree`` starts on the dense solver (and so stays there)."""
    return solver == "auto" and collocation_size(system, degree) <= DENSE_MAX


def _finer(system, degree: int, dense: bool) -> int | None:
    """The ladder's degree after ``degree``: 1.5 times it, at most ``DEGREE_CAP`` and,
    on a ladder that started dense (``dense``), no more than the dense solver takes;
    ``None`` at the ladder's end."""
    finer = min(ladder_step(degree), DEGREE_CAP)
    if dense and collocation_size(system, finer) > DENSE_MAX:
        finer = (DENSE_MAX - system.dim) // history(system, finer)[0].shape[0]
        if finer <= degree or collocation_size(system, finer) > DENSE_MAX:
            return None
    return finer if finer > degree else None


def _needed_frequency(found, zero_tol) -> float:
    """``|lam|`` [rad/s] of the roots that set the abscissa and the rate (0 if none)."""
    roots, _, shares = found
    kind = _classify(roots, shares, zero_tol)
    setting = [roots[kind != "consensus"][:1], roots[kind == "visible"][:1]]
    return float(np.abs(np.concatenate(setting)).max(initial=0.0))


def _spectrum(lin, system, *, degree, n_roots, solver, zero_tol, check_degree, stacklevel):
    """Roots at a fixed or the adaptive degree: ``(roots, residuals, shares, degree, change)``.

    ``degree=None``: degrees 45, 68, 102, ... until the roots that set the abscissa and
    the rate lie within what the degree before resolves (see :func:`default_degree`);
    ``change`` is ``nan``. An explicit degree is used as it is (``check_degree``:
    compared with 1.5 times it, ``change`` the relative change of abscissa and rate).
    """
    tau = system.tau_max
    if tau == 0:
        return (*_roots(lin, system, 0, n_roots, solver), 0, float("nan"))
    if degree is not None:
        found = _roots(lin, system, int(degree), n_roots, solver)
        finer_degree = (
            _finer(system, int(degree), _starts_dense(system, solver, int(degree)))
            if check_degree
            else None
        )
        if finer_degree is None:  # unchecked, or no finer degree within the limits
            return (*found, int(degree), float("nan"))
        finer = _roots(lin, system, finer_degree, n_roots, solver)
        change = _change(_summary(found, zero_tol), _summary(finer, zero_tol))
        if change > DEGREE_RTOL:
            warnings.warn(
                f"{lin.name}: the rate or abscissa changed by {change:.2g} (relative) "
                f"between collocation degrees {degree} and {finer_degree}; pass a larger "
                "degree (and solver='dense' or n_roots)",
                RuntimeWarning,
                stacklevel=stacklevel,
            )
        return (*found, int(degree), change)
    dense = _starts_dense(system, solver, LADDER_BASE)
    # the base itself where the dense limit allows nothing finer
    coarser, current = LADDER_BASE, _finer(system, LADDER_BASE, dense) or LADDER_BASE
    while True:
        found = _roots(lin, system, current, n_roots, solver)
        needed = _needed_frequency(found, zero_tol)
        if needed <= resolved_frequency(coarser, tau):
            break
        finer = _finer(system, current, dense)
        if finer is None:
            break
        coarser, current = current, finer
    if needed > resolved_frequency(coarser, tau):
        warnings.warn(
            f"{lin.name}: the roots that set the rate and abscissa lie at |lam| = "
            f"{needed:.3g} rad/s, beyond the {resolved_frequency(coarser, tau):.3g} rad/s "
            f"that degree {coarser} resolves (delay {tau:g} s), up to degree {current}; "
            "pass a larger degree (and solver='dense' or n_roots)",
            RuntimeWarning,
            stacklevel=stacklevel,
        )
    return (*found, current, float("nan"))


def analyse_system(
    lin: Linearisation,
    system: SparseDelaySystem,
    *,
    degree: int | None,
    n_roots: int | None,
    zero_tol: float,
    settle: float,
    solver: str = "auto",
    check_degree: bool = False,
    warn_stacklevel: int = 3,
) -> StabilityReport:
    roots, residuals, shares, degree, change = _spectrum(
        lin,
        system,
        degree=degree,
        n_roots=n_roots,
        solver=solver,
        zero_tol=zero_tol,
        check_degree=check_degree,
        stacklevel=warn_stacklevel + 1,
    )
    kind = _classify(roots, shares, zero_tol)
    consensus = roots[kind == "consensus"]
    n_joints = lin.shape[2]
    if consensus.size != n_joints:
        warnings.warn(
            f"{lin.name}: found {consensus.size} roots with |lam| < zero_tol = {zero_tol:g}, "
            f"expected {n_joints} consensus mode(s) (one per joint); the other roots are "
            "reported as they are",
            RuntimeWarning,
            stacklevel=warn_stacklevel,
        )
    abscissa, rate, dominant = _rate_of(roots, kind)
    total = system.a0.copy()
    for a in system.matrices:
        total = total + a
    t = lin.tangent
    norm = scipy.sparse.linalg.norm(total, 1) * np.abs(t).max()
    consensus_residual = float(np.abs(total @ t).max() / norm) if norm > 0 else 0.0
    settling = math.log(1.0 / settle) / rate if rate > 0 else float("inf")
    return StabilityReport(
        name=lin.name,
        q_c=lin.q_c.copy(),
        delays=system.delays.copy(),
        degree=degree,
        dim=system.dim,
        roots=roots,
        residuals=residuals,
        disagreement_share=shares,
        kind=kind,
        consensus_roots=consensus,
        consensus_residual=consensus_residual,
        abscissa=abscissa,
        rate=float(rate),
        frequency=float(abs(dominant.imag)),
        dominant_root=dominant,
        settling_time=float(settling),
        settle=float(settle),
        degree_change=change,
    )


def analyse(
    scenario: Scenario,
    *,
    q_c=None,
    degree: int | None = None,
    n_roots: int | None = None,
    zero_tol: float = 1e-8,
    settle: float = 0.02,
    solver: str = "auto",
    check_degree: bool = False,
) -> StabilityReport:
    """Characteristic roots of the linearised closed loop and what they predict.

    Parameters
    ----------
    scenario : Scenario
        What to analyse, with its channel delays as they are.
    q_c : float, array (n,), "mean" or "simulate", optional
        Consensus link angle [rad] (see :func:`equilibrium`; default: the mean initial
        link angle).
    degree : int, optional
        Collocation degree. Default: adaptive from 45 (see :func:`default_degree`).
    n_roots : int, optional
        How many roots to compute and polish: the rightmost (default 40). Required for
        large systems (collocation matrix above 2000: ``m + p N`` for ``m`` states, ``p``
        histories and degree ``N``, e.g. 41 or more one-joint robots at degree 45, 22 or
        more where short delays keep the delayed outputs' history, see
        :func:`~flexsync.stability.roots.history`): the sparse shift-invert solver then
        returns the
        ``n_roots`` roots nearest 0.
    zero_tol : float
        Roots with ``|lam| < zero_tol`` [1/s] are the consensus modes.
    settle : float
        Fraction for the settling time (0.02: 2 %).
    solver : {"auto", "dense", "sparse"}
        Dense QR eigenvalues of the collocation matrix, or sparse shift-invert
        (``scipy.sparse.linalg.eigs``); "auto" picks by size.
    check_degree : bool
        With an explicit ``degree``: also compute at 1.5 times it and warn if the rate or
        abscissa moves by more than 1e-6 (relative); the change is
        ``report.degree_change``.

    Returns
    -------
    StabilityReport
    """
    check_options(degree, n_roots, zero_tol, settle, solver)
    lin = linearisation(scenario, q_c)
    return analyse_system(
        lin,
        lin.system(),
        degree=degree,
        n_roots=n_roots,
        zero_tol=zero_tol,
        settle=settle,
        solver=solver,
        check_degree=check_degree,
    )
