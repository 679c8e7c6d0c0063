"""Simulation results: immutable named arrays, xarray, NetCDF and CSV."""

from __future__ import annotations

from dataclasses import InitVar, dataclass, field
from pathlib import Path

import numpy as np

from flexsync._atomic import atomic_write

__all__ = [
    "Result", "SimulationError", "load_result", "RECORDABLE", "check_record", "PRECISIONS",
    "empty_record",
]  # fmt: skip

#: (name, dims after time, unit, description) of every array a Result holds.
VARIABLES = (
    ("q1", ("agent", "joint"), "rad", "link angle"),
    ("dq1", ("agent", "joint"), "rad/s", "link velocity"),
    ("q2", ("agent", "joint"), "rad", "motor angle"),
    ("dq2", ("agent", "joint"), "rad/s", "motor velocity"),
    ("q2d", ("agent", "joint"), "rad", "desired motor angle"),
    ("u", ("agent", "joint"), "N m", "motor torque"),
    ("e1", ("agent", "joint"), "rad", "consensus error (12)"),
    ("eps", ("agent", "side", "joint"), "rad/s", "control errors eps1 (link), eps2 (motor)"),
    ("controller_state", ("agent", "state", "joint"), "rad", "controller states"),
    ("identity", ("agent", "side", "joint"), "N m", "residual of the closed-loop identity (20)"),
)


#: What a run can record (``simulate(record=...)``, ``[output] record``); ``q1`` always.
RECORDABLE = tuple(v[0] for v in VARIABLES)
#: Float types a result can be stored in (``Result.to_netcdf(precision=...)``).
PRECISIONS = ("float64", "float32")


def check_record(record) -> tuple[str, ...]:
    """``record`` as the tuple of recorded variables in :data:`RECORDABLE` order, ``q1``
    included (every consensus measure reads it); ``None`` records everything."""
    if record is None:
        return RECORDABLE
    if isinstance(record, str) or not all(isinstance(r, str) for r in record):
        raise TypeError(f"record must be a list of variable names, got {record!r}")
    unknown = [r for r in record if r not in RECORDABLE]
    if unknown:
        raise ValueError(
            f"record: {', '.join(map(repr, unknown))} is not a recorded variable; "
            f"expected some of {', '.join(RECORDABLE)}"
        )
    return tuple(r for r in RECORDABLE if r in record or r == "q1")


def empty_record(shape: tuple, spill=None, name: str = "record") -> np.ndarray:
    """An uninitialised float64 array for a run's records: in memory, or with ``spill``
    (a folder) backed by the file ``NAME.npy`` there, memory-mapped: the operating
    system writes it to disk as the run fills it and keeps in memory only what it has
    room for. (A plain ``ndarray`` view of the map, so that the compiled kernels take
    it as any array.)"""
    if spill is None:
        return np.empty(shape)
    path = Path(spill) / f"{name}.npy"
    return np.asarray(np.lib.format.open_memmap(path, mode="w+", dtype=float, shape=shape))


#: ``Result.status``: reached ``t_end``, or stopped early (left the bound, or the
#: adaptive step control gave up).
STATUSES = ("success", "diverged")


class SimulationError(RuntimeError):
    """A simulation that could not be completed (for instance, it diverged)."""

    def __init__(self, message: str, result: Result | None = None):
        super().__init__(message)
        self.result = result


@dataclass(frozen=True, eq=False)
class Result:
    """One simulated trajectory, recorded at the output times.

    Arrays are shaped ``(time, agent, joint)`` (``eps`` and ``identity``:
    ``(time, agent, 2, joint)`` with link then motor row) and read-only.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Output times [s].
    q1 : ndarray
        Link angles [rad].
    dq1 : ndarray
        Link velocities [rad/s]. This and every variable below but the scenario and
        what follows it is ``None`` where the run did not record it
        (``simulate(record=...)``; :attr:`recorded` lists those it holds).
    q2 : ndarray
        Motor angles [rad].
    dq2 : ndarray
        Motor velocities [rad/s].
    q2d : ndarray
        Desired motor angle [rad]; ``q2 - q2d`` is the motor tracking error.
    u : ndarray
        Motor torques [N m].
    e1 : ndarray
        Consensus error ``e_i1`` of (12) [rad].
    eps : ndarray
        Control errors ``eps1``, ``eps2`` [rad/s].
    controller_state : ndarray
        ``sigma`` (or ``zeta, z``) per joint.
    identity : ndarray
        Residual of the design note's closed-loop identity (20) [N m]: zero up to
        integration error when the nominal model equals the plant.
    scenario : Scenario or None
        What was simulated (``None`` for a result read from a file).
    status : str
        ``"success"`` or ``"diverged"``.
    message : str
        Human-readable account of ``status``.
    stats : dict
        Steps, right-hand-side evaluations, wall time [s], solver name.
    settings : dict
        The arguments of :func:`flexsync.simulate` that made it (``t_end``, ``dt``,
        ``solver``, ... : a scenario file's ``[simulation]`` table); empty for a result
        built by hand.
    attrs : dict
        Provenance kept with the result in files (scenario text, versions, seed, ...;
        see :mod:`flexsync.provenance`).
    copy : bool
        Copy the arrays (default). ``False`` takes each as it is when it is already a
        C-contiguous float64 array (copying only those that are not) and makes it
        read-only: the caller hands it over. The solvers do, so that a result holds its
        records once.
    """

    t: np.ndarray
    q1: np.ndarray
    dq1: np.ndarray | None = None
    q2: np.ndarray | None = None
    dq2: np.ndarray | None = None
    q2d: np.ndarray | None = None
    u: np.ndarray | None = None
    e1: np.ndarray | None = None
    eps: np.ndarray | None = None
    controller_state: np.ndarray | None = None
    identity: np.ndarray | None = None
    scenario: object = None
    status: str = "success"
    message: str = "completed"
    stats: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    attrs: dict = field(default_factory=dict)
    copy: InitVar[bool] = True

    def __post_init__(self, copy: bool) -> None:
        for name in ("t",) + RECORDABLE:
            value = getattr(self, name)
            if value is None and name != "q1":
                continue
            arr = np.array(value, dtype=float) if copy else np.require(value, float, "C")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        self._check_shapes()
        if self.status not in STATUSES:
            raise ValueError(f"Result.status must be one of {STATUSES}, got {self.status!r}")

    def _check_shapes(self) -> None:
        if self.t.ndim != 1:
            raise ValueError(f"Result.t must be 1-D (time,), got shape {self.t.shape}")
        sizes = {"time": self.t.size}
        for name, dims, *_ in VARIABLES:
            if getattr(self, name) is None:
                continue
            shape = getattr(self, name).shape
            names = ("time",) + dims
            if len(shape) != len(names) or any(
                sizes.setdefault(d, n) != n for d, n in zip(names, shape, strict=True)
            ):
                expected = ", ".join(f"{d} = {sizes.get(d, '?')}" for d in names)
                raise ValueError(
                    f"Result.{name} must have dims ({', '.join(names)}) with {expected}, "
                    f"got shape {shape}"
                )

    @property
    def ok(self) -> bool:
        """Whether the run reached ``t_end``."""
        return self.status == "success"

    @property
    def n_agents(self) -> int:
        return self.q1.shape[1]

    @property
    def recorded(self) -> tuple[str, ...]:
        """The variables this result holds, in :data:`RECORDABLE` order."""
        return tuple(name for name in RECORDABLE if getattr(self, name) is not None)

    def need(self, name: str, what: str) -> np.ndarray:
        """Variable ``name``, or a ``ValueError`` saying that ``what`` needs it and the
        run did not record it."""
        value = getattr(self, name)
        if value is None:
            raise ValueError(
                f"{what} needs {name}, which this result did not record (it holds "
                f"{', '.join(self.recorded)}); simulate with record=(..., {name!r}) or "
                f"[output] record = [..., {name!r}]"
            )
        return value

    def plot(self, kind: str = "standard", *, degrees: bool = True):
        """Draw a standard figure and return it (a :class:`matplotlib.figure.Figure`).

        Parameters
        ----------
        kind : str
            ``"standard"`` (link angles, consensus errors, torques, disagreement), or one
            signal of :data:`flexsync.plots.SIGNALS` (``"q1"``, ``"e1"``, ``"u"``, ...).
        degrees : bool
            Link and motor angles in degrees (errors stay in radians).
        """
        import matplotlib.pyplot as plt

        from flexsync import plots

        if kind == "standard":
            return plots.standard_figure(self, degrees=degrees)
        if kind not in plots.SIGNALS:
            raise ValueError(
                f"kind must be 'standard' or one of {', '.join(plots.SIGNALS)}, got {kind!r}"
            )
        fig, ax = plt.subplots(figsize=(7, 3.2))
        plots.plot_signal(self, kind, ax, degrees=degrees)
        if self.n_agents <= plots.LEGEND_ROBOTS:
            ax.legend(fontsize=8)
        fig.tight_layout()
        return fig

    def summary(self, *, tol: float = 0.02):
        """The measures of :func:`flexsync.metrics.summary` as a :class:`pandas.Series`
        (settling to ``tol`` of the initial disagreement)."""
        import pandas as pd

        from flexsync import metrics

        return pd.Series(metrics.summary(self, tol=tol), name=self._title(), dtype=object)

    def _title(self) -> str:
        return self.scenario.name if self.scenario is not None else "result"

    def _repr_html_(self) -> str:
        """Jupyter's rich display: name, status, robots, delays, final disagreement,
        settling time, solver, and the link angles and disagreement in a small figure."""
        from flexsync import _display, metrics

        d = metrics.disagreement(self)
        settling = metrics.settling_time(self)
        rows = [
            ("status", f"{self.status} ({self.message})"),
            ("robots", f"{self.n_agents} x {self.q1.shape[2]} joint(s)"),
            ("delays", _delays_text(self.scenario)),
            ("time", f"0 .. {self.t[-1]:g} s, {self.t.size} outputs"),
            ("final disagreement", _display.number(d[-1], "rad", 3)),
            (
                "settling time (2 %)",
                _display.number(settling, "s") if settling == settling else "not settled",
            ),  # fmt: skip
            ("solver", self.stats.get("solver", "n/a")),
            ("recorded", ", ".join(self.recorded)),
        ]
        return _display.html_card(f"flexsync Result: {self._title()}", rows, self._glance())

    def _glance(self, points: int = 400, robots: int = 20):
        """A small figure: link angles [deg] (up to ``robots`` of them, first joint) and
        the disagreement [rad] against time, at up to ``points`` times."""
        import matplotlib.pyplot as plt

        from flexsync import metrics

        every = max(1, self.t.size // points)
        agents = np.unique(
            np.linspace(0, self.n_agents - 1, min(self.n_agents, robots)).astype(int)
        )
        fig, (left, right) = plt.subplots(1, 2, figsize=(6.4, 2.3))
        left.plot(self.t[::every], np.degrees(self.q1[::every, agents, 0]), lw=1)
        left.set_ylabel("link angle [deg]" + (" (joint 1)" if self.q1.shape[2] > 1 else ""))
        d = metrics.disagreement(self)[::every]
        right.semilogy(self.t[::every], np.maximum(d, 1e-16), color="k")
        right.set_ylabel("disagreement [rad]")
        for ax in (left, right):
            ax.set_xlabel("time [s]")
            ax.grid(alpha=0.3, which="both")
            ax.tick_params(labelsize=7)
            ax.xaxis.label.set_size(8)
            ax.yaxis.label.set_size(8)
        fig.tight_layout()
        return fig

    def to_xarray(self):
        """A labelled :class:`xarray.Dataset` with dims time, agent, joint; units in attrs,
        and the provenance of :func:`flexsync.provenance.attributes` (the scenario file
        that reruns it, versions, time) in its global attributes."""
        from flexsync.provenance import attributes

        return self._dataset(attributes(self))

    def _dataset(self, provenance: dict):
        """The labelled dataset of :meth:`to_xarray` with ``provenance`` in its global
        attributes after ``status``, ``message`` and the stats."""
        import xarray as xr

        data = {}
        for name, dims, unit, description in VARIABLES:
            if getattr(self, name) is None:
                continue
            data[name] = xr.Variable(
                ("time",) + dims, getattr(self, name), {"units": unit, "long_name": description}
            )
        coords = {
            "time": ("time", self.t, {"units": "s"}),
            "agent": np.arange(self.n_agents),
            "joint": np.arange(self.q1.shape[2]),
            "side": ["link", "motor"],
        }
        attrs = {"status": self.status, "message": self.message}
        attrs.update({f"stats_{k}": v for k, v in self.stats.items()})
        attrs.update(provenance)
        return xr.Dataset(data, coords=coords, attrs=attrs)

    def to_netcdf(
        self, path: str | Path, *, attrs: dict | None = None, precision: str = "float64"
    ) -> Path:
        """Write the dataset to NetCDF (netCDF4 engine), atomically; returns the path.

        ``attrs`` are added to the file's global attributes (provenance). ``precision =
        "float32"`` stores the variables (not the times) in half the space, to about 7
        significant digits (a relative error below 6e-8).
        """
        ds = self.to_xarray()
        ds.attrs.update(attrs or {})
        return write_netcdf(ds, path, precision)

    def to_csv(self, path: str | Path) -> Path:
        """Write a long-format CSV: time, agent, joint and one column per recorded signal."""
        path = Path(path)
        ds = self._dataset({})  # a table of numbers: no provenance to form
        columns = [v for v in ("q1", "dq1", "q2", "dq2", "q2d", "u", "e1") if v in ds]
        flat = ds[columns].to_dataframe()
        if "eps" in ds:
            for side in ("link", "motor"):
                flat[f"eps_{side}"] = ds["eps"].sel(side=side).to_dataframe()["eps"]
        return atomic_write(path, lambda tmp: flat.reset_index().to_csv(tmp, index=False))


def _delays_text(scenario) -> str:
    """The channels' delays in a few words."""
    if scenario is None:
        return "n/a"
    d = scenario.delays
    text = "none" if d.size == 0 else f"{d.min():g} s" if d.min() == d.max() else (
        f"{d.min():g} .. {d.max():g} s")  # fmt: skip
    text += f" on {scenario.graph.n_edges} channels"
    if scenario.channels is not None:
        kinds = sorted({type(c).__name__ for c in scenario.channels if c is not None})
        text += f" ({', '.join(kinds)})"
    return text


def write_netcdf(ds, path: str | Path, precision: str = "float64") -> Path:
    """Write the dataset of a result (:meth:`Result.to_xarray`) to NetCDF atomically,
    its variables as ``precision`` (:data:`PRECISIONS`); returns the path."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    encoding = {name: {"dtype": precision} for name in ds.data_vars}
    return atomic_write(path, lambda tmp: ds.to_netcdf(tmp, engine="netcdf4", encoding=encoding))


def load_result(path: str | Path) -> Result:
    """Read a :class:`Result` written by :meth:`Result.to_netcdf` or ``flexsync run``.

    Its ``scenario`` is rebuilt from the scenario file the result keeps (``None`` when it
    keeps none: see :mod:`flexsync.provenance`), its ``settings`` are the arguments of
    :func:`flexsync.simulate` that made it, and ``attrs`` hold the rest of the file's
    attributes (versions, creation time, references, ...).
    """
    import json

    import xarray as xr

    with xr.open_dataset(path, engine="netcdf4") as ds:
        ds = ds.load()
    missing = [name for name in ("time", "q1") if name not in ds.variables]
    if missing:
        raise ValueError(
            f"{path}: not a flexsync result (written by Result.to_netcdf); it lacks "
            f"{', '.join(missing)}"
        )
    held = [name for name in RECORDABLE if name in ds.variables]
    for name, dims, *_ in VARIABLES:
        if name in held and ds[name].dims != ("time",) + dims:
            raise ValueError(
                f"{path}: variable {name} has dims {ds[name].dims}, a flexsync result has "
                f"{('time',) + dims}"
            )
    stats = {k[len("stats_") :]: v for k, v in ds.attrs.items() if k.startswith("stats_")}
    kept = {
        k: v
        for k, v in ds.attrs.items()
        if not k.startswith("stats_") and k not in ("status", "message")
    }
    settings = json.loads(kept.get("simulation", "{}"))
    return Result(
        t=ds["time"].values,
        **{name: ds[name].values for name in held},
        scenario=_kept_scenario(kept, path),
        status=str(ds.attrs.get("status", "success")),
        message=str(ds.attrs.get("message", "")),
        stats=stats,
        settings=settings,
        attrs=kept,
    )


def _kept_scenario(attrs: dict, path):
    """The scenario of the file text in ``attrs``, or ``None`` where there is none."""
    from flexsync.files import loads
    from flexsync.provenance import rerun_text

    try:
        text = rerun_text(attrs, str(path))
    except ValueError:
        return None
    return loads(text, source=str(path)).scenario
