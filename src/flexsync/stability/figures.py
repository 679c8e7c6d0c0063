"""Figures of the stability analysis and the report folder (what ``flexsync stability``
writes)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from flexsync.scenario import Scenario
from flexsync.stability.linearisation import check_scenario, linearisation
from flexsync.stability.report import StabilityReport, analyse, analyse_system, jsonable
from flexsync.stability.scans import as_values, first_crossing, gain_map, gain_names


def _pyplot():
    from flexsync import plots  # matplotlib (Agg) on first use only

    return plots.plt


def plot_spectrum(report: StabilityReport, ax=None):
    """The roots of ``report`` in the complex plane; returns ``ax``."""
    plt = _pyplot()
    ax = ax or plt.gca()
    styles = {
        "visible": dict(marker="o", color="C0", label="shows in the disagreement"),
        "hidden": dict(marker="x", color="0.5", label="hidden (no link disagreement)"),
        "consensus": dict(marker="*", color="C3", s=120, label="consensus mode (set aside)"),
    }
    for kind, style in styles.items():
        z = report.roots[report.kind == kind]
        if z.size:
            ax.scatter(z.real, z.imag, zorder=3, **{"s": 25, **style})
    if np.isfinite(report.dominant_root.real):
        z = report.dominant_root
        ax.scatter(
            [z.real] * 2,
            [z.imag, -z.imag],
            s=160,
            facecolors="none",
            edgecolors="k",
            zorder=4,
            label=f"dominant: rate {report.rate:.4g} 1/s",
        )
    ax.axvline(0.0, color="k", lw=0.8)
    finite = report.roots[np.isfinite(report.roots)]
    if finite.size:
        left, right = float(finite.real.min()), float(finite.real.max())
        span = max(right - left, 1e-3)
        ax.set_xlim(left - 0.05 * span, max(right, 0.0) + 0.15 * span)
    ax.set_xlabel("Re $\\lambda$ [1/s]")
    ax.set_ylabel("Im $\\lambda$ [rad/s]")
    ax.set_title(f"{report.name}: rightmost {report.roots.size} roots (degree {report.degree})")
    ax.legend(fontsize="small", loc="best")
    ax.grid(alpha=0.3)
    return ax


def plot_rate_against_delay(
    delays, rates, ax=None, *, margin: float | None = None, label: str | None = None
):
    """Rate [1/s] against the common delay [s]; a log axis when every rate is positive."""
    plt = _pyplot()
    ax = ax or plt.gca()
    delays, rates = np.asarray(delays, float), np.asarray(rates, float)
    ax.plot(delays, rates, "o-", ms=3, label=label)
    if label is not None:
        ax.legend(fontsize="small")
    if np.all(rates > 0):
        ax.set_yscale("log")
    else:
        ax.axhline(0.0, color="k", lw=0.8)
    if margin is not None:
        ax.axvline(margin, color="C3", ls="--", label=f"delay margin {margin:.6g} s")
        ax.legend(fontsize="small")
    ax.set_xlabel("delay on every channel [s]")
    ax.set_ylabel("convergence rate of the disagreement [1/s]")
    ax.grid(alpha=0.3, which="both")
    return ax


def plot_gain_map(values_a, values_b, rates, gain_a: str, gain_b: str, ax=None, *, mark=None):
    """Map of the rate over two gains, the stability boundary (rate 0) as a contour."""
    plt = _pyplot()
    ax = ax or plt.gca()
    va, vb, rates = np.asarray(values_a, float), np.asarray(values_b, float), np.asarray(rates)
    mesh = ax.pcolormesh(vb, va, rates, shading="nearest", cmap="viridis")
    ax.figure.colorbar(mesh, ax=ax, label="convergence rate [1/s]")
    if rates.min() < 0 < rates.max() and min(va.size, vb.size) > 1:
        ax.contour(vb, va, rates, levels=[0.0], colors="w", linewidths=1.5)
    if mark is not None:
        ax.plot([mark[1]], [mark[0]], "r+", ms=14, mew=2, label="scenario's gains")
        ax.legend(fontsize="small")
    ax.set_xlabel(GAIN_LABELS.get(gain_b, gain_b))
    ax.set_ylabel(GAIN_LABELS.get(gain_a, gain_a))
    return ax


#: How the paper writes each gain, for axis labels.
GAIN_LABELS = {
    "lam1": r"$\lambda_1$", "lam2": r"$\Lambda_2$", "kd1": r"$K_{d1}$", "kd2": r"$K_{d2}$",
    "b1": r"$b_1$", "b2": r"$b_2$", "c_hat": r"$\hat c$",
}  # fmt: skip


#: The most delays a chart may take (each is one analysis, 0.1-10 s).
MAX_CHART_DELAYS = 10_000


def parse_delays(text: str) -> np.ndarray:
    """Delays from a command-line string [s]: ``"0:5:0.05"`` (start:stop:step, stop
    included), ``"0,0.5,2.5"`` or ``"2.5"``."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"delays must be 'start:stop:step', 'a,b,c' or a number, got {text!r}")
    try:
        if ":" in text:
            parts = [float(p) for p in text.split(":")]
            if len(parts) != 3:
                raise ValueError
            start, stop, step = parts
            if not step > 0 or stop < start:
                raise ValueError
            count = math.floor((stop - start) / step + 1e-9) + 1
            if count > MAX_CHART_DELAYS:
                raise OverflowError(count)
            values = start + step * np.arange(count)
        else:
            values = np.array([float(p) for p in text.split(",")])
    except OverflowError as exc:
        raise ValueError(
            f"delays {text!r} give {exc.args[0]:.3g} delays, more than {MAX_CHART_DELAYS:,} "
            "(each is one spectral analysis): use a larger step"
        ) from None
    except ValueError:
        raise ValueError(
            f"delays must be 'start:stop:step' (step > 0, stop >= start), 'a,b,c' or a "
            f"number, got {text!r}"
        ) from None
    if np.any(values < 0) or not np.all(np.isfinite(values)):
        raise ValueError(f"delays must be finite and >= 0, got {text!r}")
    return np.round(values, 12)


DEFAULT_DELAYS = "0:5:0.1"


def _resolve_gain_grid(scenario: Scenario, gains):
    """``(gain_a, values_a, gain_b, values_b)`` for :func:`stability_report`, or False."""
    if gains is False:
        return False
    if gains is None:
        if "lam1" not in scenario.gains:  # not the paper's law: no default map
            return False
        second = "b1" if getattr(scenario.controller, "proposition", 2) == 2 else "kd1"
        # Grids through the scenario's own gains (a cell centred on them): lam1 from a
        # third to twice its value, the second gain from 0 to twice.
        lam1 = float(np.mean(scenario.gains["lam1"]))
        own = float(np.mean(scenario.gains[second]))
        return (
            "lam1", lam1 * np.linspace(1 / 3, 2.0, 6),
            second, (own if own > 0 else 0.5) * np.linspace(0.0, 2.0, 5),
        )  # fmt: skip
    if not (isinstance(gains, tuple | list) and len(gains) == 4):
        raise ValueError(
            f"gains must be (gain_a, values_a, gain_b, values_b), None or False, got {gains!r}"
        )
    gain_a, values_a, gain_b, values_b = gains
    allowed = gain_names(scenario)
    for name, gain in (("gains[0] (gain_a)", gain_a), ("gains[2] (gain_b)", gain_b)):
        if gain not in allowed:
            raise ValueError(f"{name} must be one of {allowed}, got {gain!r}")
    return (
        gain_a,
        as_values(values_a, "gains[1] (values_a)"),
        gain_b,
        as_values(values_b, "gains[3] (values_b)"),
    )


def stability_report(
    scenario: Scenario,
    *,
    delays=DEFAULT_DELAYS,
    out_dir="results/stability",
    gains=None,
    t_max: float | None = None,
    q_c=None,
    degree: int | None = None,
    n_roots: int | None = None,
    progress=None,
) -> dict[str, Path]:
    """Figures and a JSON summary of the stability of ``scenario``, written to ``out_dir``.

    Writes ``spectrum``, ``rate_against_delay`` and ``gain_map`` as PNG and PDF, and
    ``stability.json`` (the :class:`StabilityReport`, the chart, the delay margin and the
    gain map).

    Parameters
    ----------
    scenario : Scenario
    delays : str or array_like of float
        Common delays of the chart [s]; a string as :func:`parse_delays` reads it
        (default ``"0:5:0.1"``). The chart always includes 0.
    out_dir : str or Path
        Output folder (created).
    gains : tuple (gain_a, values_a, gain_b, values_b), False or None
        The gain map; ``None``: ``lam1`` in 0.5..3 against ``b1`` in 0..1 (``kd1`` in
        0..1 under Proposition 1), 6 x 6 points, at the scenario's delays (no map for a
        controller without ``lam1``). ``False``: no map.
    t_max : float, optional
        Largest delay [s] searched for a margin; default the largest delay of the chart.
        The margin is found on the chart's points, then narrowed.
    q_c, degree, n_roots
        As in :func:`analyse`.
    progress : callable, optional
        Called as ``progress(done, total, what)`` before each analysis: the scenario,
        each delay of the chart, the margin's narrowing, each point of the gain map.

    Returns
    -------
    dict of str to Path
        ``spectrum_png``, ``spectrum_pdf``, ``rate_png``, ``rate_pdf``, ``gain_map_png``,
        ``gain_map_pdf`` (absent with ``gains=False``), ``summary_json``.
    """
    check_scenario(scenario)
    gains = _resolve_gain_grid(scenario, gains)
    plt = _pyplot()
    grid = parse_delays(delays) if isinstance(delays, str) else as_values(delays, "delays")
    if np.any(grid < 0):
        raise ValueError(f"delays must be >= 0, got {grid[grid < 0][0]!r}")
    grid = np.unique(np.concatenate([[0.0], grid]))  # the margin scan starts at 0
    if t_max is not None:
        if not (isinstance(t_max, int | float) and np.isfinite(t_max) and t_max > 0):
            raise ValueError(f"t_max must be a finite positive delay [s], got {t_max!r}")
        grid = np.unique(np.concatenate([grid, np.linspace(0.0, float(t_max), 26)]))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n_map = 0 if gains is False else gains[1].size * gains[3].size
    total = 2 + grid.size + n_map

    def step(done: int, what: str) -> None:
        if progress is not None:
            progress(done, total, what)

    step(0, f"roots of {scenario.name}")
    report = analyse(scenario, q_c=q_c, degree=degree, n_roots=n_roots)
    lin = linearisation(scenario, q_c)

    def at(t: float) -> StabilityReport:
        return analyse_system(
            lin,
            lin.system(float(t)),
            degree=degree,
            n_roots=n_roots,
            zero_tol=1e-8,
            settle=0.02,
            warn_stacklevel=4,
        )

    chart = []
    for k, t in enumerate(grid):
        step(1 + k, f"chart: every delay {t:g} s ({k + 1} of {grid.size})")
        chart.append(at(t))
    rates = np.array([r.rate for r in chart])
    abscissae = np.array([r.abscissa for r in chart])
    step(1 + grid.size, "delay margin")
    margin = first_crossing(lambda t: at(t).abscissa, grid, abscissae, 1e-8)
    paths: dict[str, Path] = {}

    from flexsync import plots

    def save(fig, stem: str, key: str) -> None:
        fig.tight_layout()
        for path in plots.save(fig, out / stem):
            paths[f"{key}_{path.suffix[1:]}"] = path

    fig, ax = plt.subplots(figsize=(7, 5))
    plot_spectrum(report, ax)
    save(fig, "spectrum", "spectrum")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    plot_rate_against_delay(grid, rates, ax, margin=margin)
    ax.set_title(f"{scenario.name}: rate against a common delay")
    save(fig, "rate_against_delay", "rate")
    summary = {
        "report": report.to_dict(),
        "chart": {"delays_s": grid, "rate_per_s": rates, "abscissa_per_s": abscissae},
        "delay_margin_s": margin,
        "delay_margin_searched_up_to_s": float(grid[-1]),
    }
    if gains is not False:
        gain_a, values_a, gain_b, values_b = gains
        table = gain_map(
            scenario,
            gain_a=gain_a,
            values_a=values_a,
            gain_b=gain_b,
            values_b=values_b,
            q_c=q_c,
            degree=degree,
            n_roots=n_roots,
            progress=lambda done, _, what: step(2 + grid.size + done, what),
        )
        current = [np.asarray(scenario.gains[g]) for g in (gain_a, gain_b)]
        mark = [float(c.flat[0]) for c in current] if all(np.ptp(c) == 0 for c in current) else None
        fig, ax = plt.subplots(figsize=(6.5, 5))
        plot_gain_map(values_a, values_b, table, gain_a, gain_b, ax, mark=mark)
        ax.set_title(f"{scenario.name}: rate over {gain_a} and {gain_b}")
        save(fig, "gain_map", "gain_map")
        summary["gain_map"] = {
            "gain_a": gain_a,
            "values_a": values_a,
            "gain_b": gain_b,
            "values_b": values_b,
            "rate_per_s": table,
        }
    path = out / "stability.json"
    path.write_text(json.dumps(jsonable(summary), indent=2) + "\n")
    paths["summary_json"] = path
    return paths


def tune_report(result, out_dir, *, simulation: dict | None = None, progress=None) -> dict:
    """Figures and a summary of a gain design (:func:`~flexsync.stability.tune`).

    Writes to ``out_dir``: ``rate_against_delay`` (the certified rate before and after
    at every delay), ``spectra`` (the roots before and after at the given gains' worst
    delay), ``simulation`` (the disagreement from the scenario's initial state, before
    and after, at that delay, with the certified rates' slopes), each as PNG
    and PDF; ``tuned.toml`` (the tuned scenario, for ``flexsync run``); and ``tune.json``
    (:meth:`TuneResult.to_dict`; the decay rates fitted to the simulations of the
    figure; and at the worst delay before and after, the rate a simulation started on
    the dominant mode shows, :func:`confirm_rate`).

    Parameters
    ----------
    result : TuneResult
    out_dir : str or Path
        Output folder (created).
    simulation : dict, optional
        Keyword arguments of :func:`flexsync.simulate` for the tuned file and the
        simulation figure (default ``t_end`` long enough for six decades at the
        tuned worst rate, ``dt = 1e-3``).
    progress : callable, optional
        ``progress(done, total, what)`` before each step.

    Returns
    -------
    dict of str to Path
    """
    from flexsync import files, metrics, plots
    from flexsync.simulate import simulate
    from flexsync.stability.confirm import confirm_rate

    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}

    def step(done: int, what: str) -> None:
        if progress is not None:
            progress(done, 4, what)

    def save(fig, stem: str) -> None:
        fig.tight_layout()
        for path in plots.save(fig, out / stem):
            paths[f"{stem}_{path.suffix[1:]}"] = path

    delays = result.delays
    worst = {
        "before": float(delays[np.argmin(result.rates_before)]),
        "after": float(delays[np.argmin(result.rates_after)]),
    }
    designs = {"before": result.initial, "after": result.scenario}
    fig, ax = plt.subplots(figsize=(7, 4.5))
    plot_rate_against_delay(delays, result.rates_before, ax, label="given gains")
    plot_rate_against_delay(delays, result.rates_after, ax, label="tuned gains")
    ax.set_title(
        f"{result.initial.name}: worst certified rate {result.worst_before:.4g} -> "
        f"{result.worst_after:.4g} 1/s"
    )
    save(fig, "rate_against_delay")
    t_worst = worst["before"]
    step(1, f"spectra at every delay {t_worst:g} s")
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, (key, sc) in zip(axes, designs.items(), strict=True):
        report = analyse(sc.replace(delays=t_worst))
        plot_spectrum(report, ax)
        ax.set_title(f"{key}: every delay {t_worst:g} s (degree {report.degree})")
    save(fig, "spectra")
    step(2, "simulations from the scenario's initial state, before and after")
    slowest = min(float(np.interp(t_worst, delays, r)) for r in (result.rates_before,
                                                                  result.rates_after))  # fmt: skip
    settings = {"t_end": 6 * math.log(10) / slowest + 2 * t_worst, "dt": 1e-3, **(simulation or {})}
    fig, ax = plt.subplots(figsize=(7, 4.5))
    simulated = {}
    for (key, sc), color in zip(designs.items(), ("C0", "C1"), strict=True):
        run = simulate(sc.replace(delays=t_worst), **settings)
        d = metrics.disagreement(run)
        try:  # the slowest mode in the disagreement (whatever the phase it oscillates at)
            fitted = -float(metrics.decay_modes(run)[0].real)
        except ValueError:  # never inside the fitting window
            fitted = float("nan")
        certified = float(np.interp(t_worst, delays, getattr(result, f"rates_{key}")))
        simulated[key] = {"delay": t_worst, "certified": certified, "fitted": fitted}
        ax.semilogy(run.t, d, color=color, label=f"{key}: simulated, fitted decay {fitted:.4g} 1/s")
        ax.semilogy(run.t, d[0] * np.exp(-certified * run.t), color=color, ls="--", lw=0.8,
                    label=f"{key}: certified rate {certified:.4g} 1/s")  # fmt: skip
    ax.set_ylim(1e-12, None)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("disagreement max |q1_i - q1_j| [rad]")
    ax.set_title(f"every delay {t_worst:g} s, the scenario's initial state")
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3, which="both")
    save(fig, "simulation")
    step(3, "confirming the worst rates by simulation")
    summary = result.to_dict()
    summary["simulation_from_the_initial_state"] = simulated
    summary["confirmed_by_simulation"] = {
        key: dataclasses.asdict(confirm_rate(designs[key], worst[key])) for key in designs
    }
    tuned = out / "tuned.toml"
    files.atomic_write_text(tuned, files.dumps(
        result.scenario, simulation={k: v for k, v in settings.items() if k in ("t_end", "dt")},
        header=f"{result.initial.name}, gains tuned by flexsync tune: worst certified rate "
        f"{result.worst_after:.6g} 1/s over delays {delays[0]:g} to {delays[-1]:g} s",
    ))  # fmt: skip
    paths["tuned_toml"] = tuned
    path = out / "tune.json"
    path.write_text(json.dumps(jsonable(summary), indent=2) + "\n")
    paths["summary_json"] = path
    return paths
