"""Tables and figures of a sweep folder (``flexsync sweep-report DIR``).

Writes into ``DIR/report/`` (or another folder):

* ``summary.txt``: runs by status, the metrics' spread, the most common failure
  messages; ``by_<column>.csv``: the same grouped by each swept number;
* ``heatmap_settling.<fmt>``: median settling time over two columns (the first two
  swept numbers, else the robots and the largest delay of a Monte Carlo);
* ``delay.<fmt>``: settling time and final disagreement against the delay (one line per
  value of another swept number, or points and binned medians);
* ``failures.<fmt>``: where the failed runs lie over the heatmap's two columns.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from flexsync.sweeps import SweepError, read_manifest, read_rows
from flexsync.sweeps.table import censored_median

__all__ = ["report", "summary_text"]

_STATUS_STYLE = {
    "success": dict(marker=".", color="0.7", s=12),
    "diverged": dict(marker="x", color="tab:red", s=30),
    "invalid": dict(marker="^", color="tab:orange", s=26),
    "error": dict(marker="s", color="tab:purple", s=26),
}
_LABELS = {
    "delays": "delay T [s]",
    "max_delay_s": "largest channel delay [s]",
    "mean_delay_s": "mean channel delay [s]",
    "n_agents": "robots",
    "robots.n_agents": "robots",
    "n_channels": "channels",
    "settling_time_s": "settling time [s]",
    "final_disagreement_rad": "final disagreement [rad]",
}


def _label(col: str) -> str:
    return _LABELS.get(col, col)


def _numeric_columns(rows, manifest) -> list[str]:
    """Swept numeric columns in axis order, then varying scenario columns."""
    params = manifest["parameters"]
    cols = [c for c, t in params.items() if t in ("float64", "int64") and c in rows]
    cols = [c for c in cols if rows[c].dropna().nunique() > 1]
    for c in ("n_agents", "max_delay_s", "mean_delay_s", "n_channels"):
        if c not in rows or rows[c].dropna().nunique() <= 1:
            continue
        if not any(rows[c].equals(rows[p].astype(rows[c].dtype)) for p in cols):
            cols.append(c)
    return cols


def _delay_column(rows, manifest, numeric) -> str | None:
    params = manifest["parameters"]
    for c in ("delays", "delays.value"):
        if c in numeric and params.get(c) in ("float64", "int64"):
            return c
    for c in ("max_delay_s", "mean_delay_s"):
        if c in numeric:
            return c
    return None


def summary_text(rows, manifest) -> tuple[str, dict]:
    """The text of ``summary.txt`` and the per-column tables (pandas DataFrames)."""
    import pandas as pd

    n_runs = manifest["n_runs"]
    lines = [
        f"sweep {manifest.get('name', '')!r} (hash {manifest['hash'][:12]}): "
        f"{len(rows)}/{n_runs} runs stored",
    ]
    counts = rows["status"].value_counts()
    lines.append("runs by status: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    ok = rows[rows["status"] == "success"]
    if len(ok):
        settled = ok["settling_time_s"].notna()
        lines.append(f"settled within the run: {int(settled.sum())} of {len(ok)} successful runs")
        table = []
        for m in ("settling_time_s", "final_disagreement_rad", "peak_effort_Nm", "wall_s"):
            v = ok[m].dropna()
            if len(v):
                med = censored_median(ok[m]) if m == "settling_time_s" else v.median()
                shown = "not settled" if math.isinf(med) else f"{med:.4g}"
                table.append(
                    f"  {m:<24} min {v.min():<10.4g} median {shown:<10} max {v.max():<10.4g}"
                )
        lines.append(
            "  (the settling median counts the runs that did not settle as longer than "
            "any that did)"
        )
        lines += ["metrics of the successful runs:"] + table
    bad = rows[rows["status"] != "success"]
    if len(bad):
        lines.append("most common failures:")
        short = bad["message"].astype(str).str.replace(r"[-\d.e]+", "#", regex=True).str[:90]
        for msg, n in short.value_counts().head(5).items():
            example = bad.loc[short == msg, "message"].iloc[0]
            lines.append(f"  {n} x {example[:160]}")
    tables = {}
    numeric = _numeric_columns(rows, manifest)
    swept = [c for c in numeric if c in manifest["parameters"]]
    for col in swept + [c for c in ("n_agents",) if c in numeric]:
        if rows[col].nunique() > 60:
            continue
        g = rows.groupby(col, dropna=False)
        t = pd.DataFrame(
            {
                "runs": g.size(),
                "success": g["status"].apply(lambda s: int((s == "success").sum())),
                "settled": g["settling_time_s"].apply(lambda s: int(s.notna().sum())),
                "settling_median_s": g["settling_time_s"].apply(censored_median),
                "settling_max_s": g["settling_time_s"].max(),
                "final_disagreement_median_rad": g["final_disagreement_rad"].median(),
            }
        )
        tables[col] = t
        if len(t) <= 60 and col in manifest["parameters"]:
            lines.append(f"by {col}:")
            lines += ["  " + s for s in t.to_string(float_format=lambda v: f"{v:.4g}").split("\n")]
    return "\n".join(lines), tables


def _cells(values, max_cells: int = 60):
    """Cells of ``values``: one per distinct value (up to ``max_cells``), else 12 bins.

    Returns the cell labels (values or bin centres), the cell of each value, and
    whether the cells are categories.
    """
    v = np.asarray(values, float)
    uniq = np.unique(v[np.isfinite(v)])
    if uniq.size <= max_cells:
        return uniq, np.searchsorted(uniq, v), True
    edges = np.linspace(uniq[0], uniq[-1], 13)
    centres = (edges[1:] + edges[:-1]) / 2
    return centres, np.clip(np.searchsorted(edges, v, side="right") - 1, 0, 11), False


def _ticks(axis, labels, categorical, n_max=11):
    step = max(1, math.ceil(labels.size / n_max))
    pos = np.arange(0, labels.size, step)
    axis.set_ticks(pos)
    axis.set_ticklabels([f"{labels[i]:.3g}" for i in pos])
    if not categorical:
        axis.set_label_text(axis.get_label_text() + " (bin centres)")


def _heatmap(ax, rows, x, y, fig):
    from matplotlib.colors import LogNorm

    cx, ix, cat_x = _cells(rows[x])
    cy, iy, cat_y = _cells(rows[y])
    settle = rows["settling_time_s"].to_numpy(float)
    ok = (rows["status"] == "success").to_numpy()
    med = np.full((cy.size, cx.size), np.nan)
    state = np.zeros((cy.size, cx.size), int)  # 0 no success, 1 values, 2 never settled
    for j in range(cy.size):
        for i in range(cx.size):
            sel = ok & (ix == i) & (iy == j)
            if not sel.any():
                continue
            vals = np.where(np.isnan(settle[sel]), np.inf, settle[sel])
            m = float(np.median(vals))
            if math.isinf(m):
                state[j, i] = 2
            else:
                med[j, i], state[j, i] = m, 1
    finite = med[np.isfinite(med)]
    norm = None
    if finite.size and finite.min() > 0:
        norm = LogNorm(vmin=finite.min(), vmax=max(finite.max(), finite.min() * 1.01))
    ex, ey = np.arange(cx.size + 1) - 0.5, np.arange(cy.size + 1) - 0.5
    mesh = ax.pcolormesh(ex, ey, np.ma.masked_invalid(med), cmap="viridis", norm=norm)
    for j in range(cy.size):
        for i in range(cx.size):
            if state[j, i] != 1:
                ax.add_patch(_rect(i - 0.5, j - 0.5, 1.0, 1.0, state[j, i]))
    fig.colorbar(mesh, ax=ax, label="median settling time [s]")
    ax.set_xlabel(_label(x))
    ax.set_ylabel(_label(y))
    _ticks(ax.xaxis, cx, cat_x)
    _ticks(ax.yaxis, cy, cat_y)
    ax.set_title("settling time (grey: not settled within the run; hatched: no successful run)")
    ax.title.set_fontsize(9)


def _rect(x, y, w, h, state):
    from matplotlib.patches import Rectangle

    if state == 2:
        return Rectangle((x, y), w, h, facecolor="0.75", edgecolor="none")
    return Rectangle((x, y), w, h, facecolor="white", edgecolor="0.5", hatch="xx", lw=0)


def _delay_figure(rows, delay, group, plt):
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    ok = rows[rows["status"] == "success"]
    for ax, metric, log in zip(
        axes, ("settling_time_s", "final_disagreement_rad"), (False, True), strict=True
    ):
        if group is not None:
            for value, part in ok.groupby(group):
                part = part.sort_values(delay)
                ax.plot(part[delay], part[metric], marker=".", label=f"{group} = {value:g}")
            ax.legend(fontsize=8)
        else:
            ax.scatter(ok[delay], ok[metric], s=8, alpha=0.5, color="tab:blue", label="runs")
            centres, idx, _ = _cells(ok[delay], max_cells=25)
            values = ok[metric].to_numpy(float)
            middle = censored_median if metric == "settling_time_s" else np.nanmedian
            med = np.array(
                [middle(values[idx == i]) if np.any(idx == i) else np.nan
                 for i in range(centres.size)]
            )  # fmt: skip
            ax.plot(centres, np.where(np.isinf(med), np.nan, med), color="black", lw=2,
                    label="median (unsettled: longer)")  # fmt: skip
            ax.legend(fontsize=8)
        ax.set_xlabel(_label(delay))
        ax.set_ylabel(_label(metric))
        if log:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].set_title("settling time (missing: not settled within the run)", fontsize=9)
    axes[1].set_title("disagreement at the end of the run", fontsize=9)
    return fig


def _failure_map(rows, x, y, plt):
    fig, ax = plt.subplots(figsize=(6, 4.5), constrained_layout=True)
    rng = np.random.default_rng(0)
    for status, part in rows.groupby("status"):
        style = _STATUS_STYLE.get(status, dict(marker="o", color="black", s=20))
        xs = part[x].to_numpy(float)
        ys = part[y].to_numpy(float) if y is not None else part["run"].to_numpy(float)
        if y is not None and rows[y].nunique() < 60:  # jitter stacked integer values
            ys = ys + rng.uniform(-0.15, 0.15, ys.size) * np.ptp(rows[y]) / max(
                rows[y].nunique(), 1
            )
        ax.scatter(xs, ys, label=f"{status} ({len(part)})", **style)
    ax.set_xlabel(_label(x))
    ax.set_ylabel(_label(y) if y is not None else "run")
    n_bad = int((rows["status"] != "success").sum())
    ax.set_title(f"failed runs: {n_bad} of {len(rows)}", fontsize=9)
    ax.legend(fontsize=8)
    return fig


def report(
    folder: str | os.PathLike,
    dest: str | os.PathLike | None = None,
    *,
    formats=("png", "pdf"),
    x: str | None = None,
    y: str | None = None,
) -> tuple[list[Path], str]:
    """Write the tables and figures of the sweep in ``folder``.

    Parameters
    ----------
    folder : path
        A folder written by :func:`flexsync.sweeps.run` (complete or not).
    dest : path, optional
        Where to write (default ``folder/report``).
    formats : sequence of {"png", "pdf", "svg"}
    x, y : str, optional
        Columns of the heatmap and the failure map (default: chosen from the swept
        numbers).

    Returns
    -------
    (paths, text)
        The files written and the summary text.
    """
    from flexsync import plots

    plt = plots.plt
    folder = Path(folder)
    manifest = read_manifest(folder)
    rows = read_rows(folder)
    if not len(rows):
        raise SweepError(f"{folder}: no finished run yet")
    dest = Path(dest) if dest is not None else folder / "report"
    dest.mkdir(parents=True, exist_ok=True)
    text, tables = summary_text(rows, manifest)
    written = []
    path = dest / "summary.txt"
    path.write_text(text + "\n", encoding="utf-8")
    written.append(path)
    for col, table in tables.items():
        path = dest / f"by_{col}.csv"
        table.to_csv(path)
        written.append(path)
    numeric = _numeric_columns(rows, manifest)
    for name, col in (("--x", x), ("--y", y)):
        if col is not None and col not in rows:
            raise SweepError(f"{name} {col}: no such column; numeric ones: {', '.join(numeric)}")
    delay = _delay_column(rows, manifest, numeric)
    pick = [c for c in numeric if c not in (x, y)]
    x = x or (pick.pop(0) if pick else None)
    if y is None:
        y = next((c for c in pick if c != x), None)
    figures = {}
    if x is not None and y is not None:
        fig, ax = plt.subplots(figsize=(6.5, 4.5), constrained_layout=True)
        _heatmap(ax, rows, x, y, fig)
        figures["heatmap_settling"] = fig
    if delay is not None:
        others = [c for c in manifest["parameters"] if c in numeric and c != delay]
        group = next((c for c in others if rows[c].nunique() <= 8), None)
        figures["delay"] = _delay_figure(rows, delay, group, plt)
    if x is not None:
        figures["failures"] = _failure_map(rows, x, y, plt)
    for name, fig in figures.items():
        written += plots.save(fig, dest / name, formats, dpi=130)
    return written, text
