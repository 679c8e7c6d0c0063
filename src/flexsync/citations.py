"""What to cite: the references a result depends on (:func:`references`, :func:`cite`).

A result depends on the paper whose controller ran (or the baseline's paper), the robot
model, the integration method and flexsync itself. The references are kept as plain
text, one a key, in :data:`REFERENCES`; result files list the keys and the texts in
their attributes (``references``).
"""

from __future__ import annotations

__all__ = ["REFERENCES", "references", "cite", "as_text", "result_references"]

#: Reference texts by key. The paper's copy that flexsync was built from gives no
#: authors or venue, so it is cited by its title.
REFERENCES = {
    "flexsync": (
        "flexsync {version}: simulation, analysis and design of networks of "
        "flexible-joint robots with delayed communication (software)."
    ),
    "paper": (
        "Towards the Synchronization of Under-actuated Lagrangian Systems: the Flexible "
        "Joint Robots with Uncertain Communication Delays case. (The controllers of its "
        "Propositions 1 and 2, made implementable in flexsync's docs/theory.md.)"
    ),
    "nuno2011": (
        "E. Nuño, R. Ortega, L. Basañez and D. Hill, Synchronization of networks of "
        "nonidentical Euler-Lagrange systems with uncertain parameters and communication "
        "delays, IEEE Transactions on Automatic Control 56(4), 935-941, 2011."
    ),
    "tomei1991": (
        "P. Tomei, A simple PD controller for robots with elastic joints, IEEE "
        "Transactions on Automatic Control 36(10), 1208-1213, 1991."
    ),
    "spong1987": (
        "M. W. Spong, Modeling and control of elastic joint robots, ASME Journal of "
        "Dynamic Systems, Measurement, and Control 109(4), 310-319, 1987."
    ),
    "kutta1901": (
        "W. Kutta, Beitrag zur näherungsweisen Integration totaler "
        "Differentialgleichungen, Zeitschrift für Mathematik und Physik 46, 435-453, 1901."
    ),
    "bogacki1989": (
        "P. Bogacki and L. F. Shampine, A 3(2) pair of Runge-Kutta formulas, Applied "
        "Mathematics Letters 2(4), 321-325, 1989."
    ),
    "dormand1980": (
        "J. R. Dormand and P. J. Prince, A family of embedded Runge-Kutta formulae, "
        "Journal of Computational and Applied Mathematics 6(1), 19-26, 1980."
    ),
    "rang2005": (
        "J. Rang and L. Angermann, New Rosenbrock W-methods of order 3 for partial "
        "differential algebraic equations of index 1, BIT Numerical Mathematics 45(4), "
        "761-787, 2005."
    ),
}

#: The reference of each controller's law, by the controller's class name.
_CONTROLLER = {
    "PaperController": "paper",
    "StackedProposition1": "paper",
    "RigidConsensus": "nuno2011",
    "MotorPD": "tomei1991",
}
#: The reference of each solver's method.
_SOLVER = {
    "rk4": "kutta1901",
    "rk4-reference": "kutta1901",
    "bs32": "bogacki1989",
    "dp54": "dormand1980",
    "ros34pw2": "rang2005",
}


def references(controller: str | None = None, solver: str | None = None) -> dict[str, str]:
    """The references of a run, by key: flexsync, the robot model, the law of
    ``controller`` (a controller's class name; every law when ``None``) and the method of
    ``solver`` (a :data:`flexsync.simulate.SOLVERS` name; every method when ``None``).
    A user's law (an unknown class name) adds no reference of its own."""
    from flexsync import __version__

    keys = ["flexsync", "spong1987"]
    laws = sorted(set(_CONTROLLER.values()), key=list(REFERENCES).index)
    keys += laws if controller is None else [k for k in [_CONTROLLER.get(controller)] if k]
    if solver is not None and solver not in _SOLVER:
        raise ValueError(f"solver must be one of {', '.join(_SOLVER)}, got {solver!r}")
    methods = sorted(set(_SOLVER.values()), key=list(REFERENCES).index)
    keys += methods if solver is None else [_SOLVER[solver]]
    return {k: REFERENCES[k].format(version=__version__) for k in dict.fromkeys(keys)}


def cite(result=None, *, file=None) -> str:
    """Print (to ``file``, default standard output) and return the references that
    ``result`` depends on (a :class:`~flexsync.Result`; one read from a file gives those
    it was written with), or every reference of flexsync when ``None``."""
    import sys

    if result is None:
        text = as_text(references())
    elif isinstance(result.attrs.get("references"), str):
        text = result.attrs["references"]
    else:
        text = as_text(result_references(result))
    print(text, file=sys.stdout if file is None else file)
    return text


def as_text(refs: dict[str, str]) -> str:
    """References as lines ``[key] text``."""
    return "\n".join(f"[{k}] {v}" for k, v in refs.items())


def result_references(result) -> dict[str, str]:
    """:func:`references` of ``result``: its controller and solver (from its scenario
    and settings, or from the attributes of a result read from a file)."""
    controller = result.attrs.get("controller_class")
    if result.scenario is not None:
        controller = type(result.scenario.controller).__name__
    solver = result.settings.get("solver", result.stats.get("solver"))
    return references(controller or "", solver)
