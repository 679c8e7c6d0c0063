"""Reproduce the paper's Section V: four simulations, Figures 2-6 and a summary."""

from __future__ import annotations

import json
from pathlib import Path

from flexsync import metrics, plots
from flexsync._atomic import write_text
from flexsync.presets import PAPER_DELAYS, paper_scenario
from flexsync.simulate import simulate

__all__ = ["reproduce_paper"]


def reproduce_paper(
    out: str | Path = "results/paper",
    *,
    t_end: float = 40.0,
    dt: float = 1e-3,
    delays=PAPER_DELAYS,
    formats=("png", "pdf"),
) -> dict:
    """Run the Section V experiment for each delay and write figures and summaries.

    Parameters
    ----------
    out : path
        Output folder (created).
    t_end, dt : float
        Horizon and RK4 step [s].
    delays : sequence of float
        The first must be 0 (Figures 2-3); the others make Figures 4-6.
    formats : sequence of str
        Figure formats.

    Returns
    -------
    dict
        ``{"summary": {...}, "files": [paths]}``.
    """
    if not delays or delays[0] != 0:
        raise ValueError(f"delays must start with 0 (the case without delay), got {delays!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = {d: simulate(paper_scenario(d), t_end=t_end, dt=dt) for d in delays}
    files = []
    no_delay = results[0]
    delayed = [results[d] for d in delays[1:]]
    titles = [f"{'abc'[k]}) $T_{{ir}}$ = {d:g} s" for k, d in enumerate(delays[1:])]
    figs = {
        "fig2_link_angles_no_delay": plots.panels(
            [(no_delay, "q1", "without time delay")],
            degrees=True,
            suptitle="Fig. 2: non-actuated coordinates",
        ),
        "fig3_errors_no_delay": plots.panels(
            [(no_delay, "e1", "consensus errors"), (no_delay, "tracking", "tracking errors")],
            suptitle="Fig. 3: consensus and tracking errors without time delay",
        ),
    }
    for stem, name, caption, degrees in (
        ("fig4_link_angles_delays", "q1", "Fig. 4: non-actuated coordinates", True),
        ("fig5_consensus_errors_delays", "e1", "Fig. 5: consensus errors", False),
        ("fig6_tracking_errors_delays", "tracking", "Fig. 6: tracking errors", False),
    ):
        if delayed:
            items = [(res, name, title) for res, title in zip(delayed, titles, strict=True)]
            figs[stem] = plots.panels(items, degrees=degrees, suptitle=caption)
    for stem, fig in figs.items():
        files += plots.save(fig, out / stem, formats)
    summary = {f"{d:g}": metrics.summary(res) for d, res in results.items()}
    files.append(write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n"))
    files.append(write_text(out / "summary.md", _markdown(summary, t_end, dt)))
    return {"summary": summary, "files": files}


def _markdown(summary: dict, t_end: float, dt: float) -> str:
    lines = [
        "# Section V reproduced",
        "",
        f"RK4, dt = {dt:g} s, t_end = {t_end:g} s. Disagreement = max_ij |q1_i - q1_j|; "
        "settling time to 2 % of the initial disagreement.",
        "",
        "| delay [s] | final disagreement [rad] | consensus value [rad] | settling time [s] "
        "| peak abs(u_i) [N m] | final abs(eps) |",
        "|---|---|---|---|---|---|",
    ]
    for delay, s in summary.items():
        peaks = ", ".join(f"{p:.3f}" for p in s["peak_effort_Nm"])
        settle = s["settling_time_2pct_s"]
        settle = f"{settle:.2f}" if settle == settle else f"> {t_end:g}"
        lines.append(
            f"| {delay} | {s['final_disagreement_rad']:.3g} | "
            f"{s['consensus_value_rad'][0]:.6f} | {settle} | "
            f"{peaks} | {s['final_eps_norm']:.3g} |"
        )
    return "\n".join(lines) + "\n"
