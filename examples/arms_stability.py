"""The six-arm demo's certified rate against a common delay, and the simulated decay.

Run: python examples/arms_stability.py [OUT]
For each common delay T on every channel of ``fs.arm_scenario(model_error=0.2,
lam1=1.5)`` (``examples/arms.toml`` with its delays replaced): the rate that
``flexsync.stability.analyse`` predicts at the run's consensus configuration (the
linearisation is local: under gravity it depends on where the arms agree), and the
slowest mode that ``flexsync.metrics.decay_modes`` finds in the simulated disagreement
(RK4, dt = 1 ms). Writes OUT (default results/arms/arms_rate_against_delay.png) and
prints the table; ``python examples/arms_stability.py
docs/images/arms_rate_against_delay.png`` refreshes the documentation's. About two
minutes (one analysis of six two-link arms is two dense eigenproblems of size 1140 and
1680).
"""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import flexsync as fs  # noqa: E402
from flexsync import metrics, stability  # noqa: E402


def chart(delays) -> list[dict]:
    """Predicted and simulated rates [1/s] at each common delay [s]."""
    base = fs.arm_scenario(model_error=0.2, lam1=1.5)
    rows = []
    for delay in delays:
        scenario = base.replace(delays=float(delay))
        report = stability.analyse(scenario)  # to size the run: a few time constants
        t_end = float(np.clip(30.0 / report.rate, 20.0, 150.0))
        run = fs.simulate(scenario, t_end=t_end, dt=1e-3, save_every=50)
        report = stability.analyse(scenario, q_c=run.q1[-1].mean(axis=0))
        slowest = metrics.decay_modes(run)[0]
        rows.append(
            dict(delay=float(delay), predicted=report.rate, simulated=-slowest.real,
                 frequency=report.frequency, simulated_frequency=abs(slowest.imag))
        )  # fmt: skip
        print(
            f"T = {delay:4.2f} s: predicted {report.rate:.4f} 1/s "
            f"({report.frequency:.3f} rad/s), simulated {-slowest.real:.4f} 1/s "
            f"({abs(slowest.imag):.3f} rad/s), {-slowest.real / report.rate - 1:+.2%}",
            flush=True,
        )
    return rows


def main(out: str = "results/arms/arms_rate_against_delay.png") -> None:
    rows = chart(np.arange(0.0, 2.01, 0.25))
    fig, ax = plt.subplots(figsize=(6.4, 3.6), layout="constrained")
    delay = [r["delay"] for r in rows]
    ax.plot(delay, [r["predicted"] for r in rows], "-", color="C0", label="certified (roots)")
    ax.plot(delay, [r["simulated"] for r in rows], "o", mfc="none", color="C3",
            label="simulated (slowest mode of the disagreement)")  # fmt: skip
    ax.set_xlabel("common delay T on every channel [s]")
    ax.set_ylabel("convergence rate [1/s]")
    ax.set_title("Six two-link arms, 20 % inertia errors")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=150)
    print(out)


if __name__ == "__main__":
    main(*sys.argv[1:])
