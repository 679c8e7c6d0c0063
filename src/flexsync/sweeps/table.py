"""A sweep's results table at a glance: the ``flexsync`` accessor of its Dataset.

:func:`flexsync.sweep` and :func:`~flexsync.sweeps.to_dataset` give an
:class:`xarray.Dataset` with one dimension per axis; ``ds.flexsync`` (an xarray accessor,
registered when this module is imported, which ``to_dataset`` does) adds
:meth:`~SweepTable.summary`, :meth:`~SweepTable.plot` and, in Jupyter, a display of the
runs by status, the spread of the metrics and a figure (``ds.flexsync`` as a cell's
last line).
"""

from __future__ import annotations

import numpy as np
import xarray as xr

__all__ = ["SweepTable", "censored_median", "SUMMARY_METRICS"]

#: The columns :meth:`SweepTable.summary` spreads over the successful runs.
SUMMARY_METRICS = ("settling_time_s", "final_disagreement_rad", "peak_effort_Nm", "wall_s")


def censored_median(settling) -> float:
    """Median settling time [s] with the runs that never settled counted as longer than
    any that did (censored at the end of their run): ``inf`` when more than half never
    settled, ``nan`` for no run."""
    values = np.asarray(settling, float)
    return float(np.median(np.where(np.isnan(values), np.inf, values))) if values.size else np.nan


@xr.register_dataset_accessor("flexsync")
class SweepTable:
    """``ds.flexsync``: the results of a sweep (a Dataset of :func:`flexsync.sweep`)."""

    def __init__(self, ds: xr.Dataset):
        self._ds = ds

    def _values(self, name: str) -> np.ndarray:
        return np.asarray(self._ds[name].values).ravel()

    def status_counts(self) -> dict[str, int]:
        """Runs by status (``"pending"`` for those not stored yet)."""
        status = np.array([s if isinstance(s, str) else "pending" for s in self._values("status")])
        names, counts = np.unique(status, return_counts=True)
        return {str(k): int(v) for k, v in zip(names, counts, strict=True)}

    def summary(self):
        """Min, median and max of :data:`SUMMARY_METRICS` over the successful runs, and
        how many runs have each (:class:`pandas.DataFrame`, one row a metric). The
        settling median counts the runs that did not settle as longer than any that did
        (:func:`censored_median`)."""
        import pandas as pd

        ok = self._values("status") == "success"
        rows = {}
        for name in SUMMARY_METRICS:
            if name not in self._ds:
                continue
            v = self._values(name).astype(float)[ok]
            finite = v[np.isfinite(v)]
            median = censored_median(v) if name == "settling_time_s" else np.median(finite)
            rows[name] = {
                "runs": int(finite.size),
                "min": finite.min() if finite.size else np.nan,
                "median": median if finite.size else np.nan,
                "max": finite.max() if finite.size else np.nan,
            }
        return pd.DataFrame.from_dict(rows, orient="index")

    def plot(self, metric: str = "settling_time_s"):
        """``metric`` against the first axis (a line per value of a second axis, up to
        ten), or its histogram over the runs of a one-axis Monte Carlo; returns the
        figure."""
        import matplotlib.pyplot as plt

        if metric not in self._ds:
            names = [k for k, v in self._ds.data_vars.items() if v.dtype.kind == "f"]
            raise ValueError(f"metric must be one of {', '.join(names)}, got {metric!r}")
        da = self._ds[metric]
        fig, ax = plt.subplots(figsize=(6.4, 3.4))
        dims = da.dims
        x = self._ds[dims[0]].values if dims else None
        if not dims:
            ax.axhline(float(da), color="k")
        elif x.dtype.kind not in "iuf" or dims[0] == "sample":
            values = np.asarray(da.values, float).ravel()
            ax.hist(values[np.isfinite(values)], bins=30, color="0.4")
            ax.set_xlabel(metric)
            ax.set_ylabel("runs")
        else:
            rest = da.stack(rest=dims[1:]) if len(dims) > 1 else da.expand_dims(rest=[0], axis=1)
            for j in range(min(rest.sizes["rest"], 10)):
                column = rest.isel(rest=j)
                label = ", ".join(f"{d}={v}" for d, v in zip(dims[1:], np.atleast_1d(
                    rest["rest"].values[j]), strict=False)) if len(dims) > 1 else None  # fmt: skip
                ax.plot(x, column.values, marker=".", label=label)
            ax.set_xlabel(dims[0])
            ax.set_ylabel(metric)
            if len(dims) > 1:
                ax.legend(fontsize=7)
        ax.set_title(self._ds.attrs.get("name", "") or "sweep", fontsize=10)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        return fig

    def _repr_html_(self) -> str:
        from flexsync import _display

        counts = self.status_counts()
        shape = " x ".join(f"{d} {n}" for d, n in self._ds.sizes.items())
        rows = [
            ("runs", f"{sum(counts.values())} ({shape})"),
            ("by status", ", ".join(f"{k} {v}" for k, v in counts.items())),
        ]
        for name, r in self.summary().iterrows():
            rows.append((name, f"min {r['min']:.4g}, median {r['median']:.4g}, "
                               f"max {r['max']:.4g} ({int(r['runs'])} runs)"))  # fmt: skip
        title = f"flexsync sweep: {self._ds.attrs.get('name', '') or 'unnamed'}"
        return _display.html_card(title, rows, self.plot())
