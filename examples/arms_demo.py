"""Six heterogeneous two-link flexible arms reach consensus over delayed channels.

Run: python examples/arms_demo.py [T_END] [OUT] [GIF]
The network of ``flexsync.presets.arm_scenario(model_error=0.2, lam1=1.5)`` (the same
as ``examples/arms.toml``): six two-link arms with their own parameters (+-20 %), a
nominal model with +-20 % errors in the link and motor inertias, per-agent Lambda_2,
on a random strongly connected digraph with a random delay in [0.1, 1] s on each
channel, under Proposition 2. The compiled arm kernel runs the default T_END = 12 s in
under a second. Writes OUT (default results/arms/arms_consensus.png), an animation GIF
(default results/arms/arms_consensus.gif) and prints the figures;
``python examples/arms_demo.py 12 docs/images/arms_consensus.png
docs/images/arms_consensus.gif`` refreshes the documentation's.
"""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import flexsync as fs  # noqa: E402
from flexsync import metrics  # noqa: E402
from flexsync.animation import animate  # noqa: E402
from flexsync.presets import arm_scenario  # noqa: E402


def main(
    t_end: float = 12.0,
    out: str = "results/arms/arms_consensus.png",
    gif: str = "results/arms/arms_consensus.gif",
) -> dict:
    sc = arm_scenario(model_error=0.2, lam1=1.5)
    res = fs.simulate(sc, t_end=t_end, dt=1e-3, save_every=20)
    d = metrics.disagreement(res)
    figures = dict(
        initial_disagreement_rad=float(d[0]),
        final_disagreement_rad=float(d[-1]),
        ratio=float(d[-1] / d[0]),
        consensus_value_rad=metrics.consensus_value(res).tolist(),
        max_final_speed_rad_s=float(np.abs(res.dq1[-1]).max()),
        peak_torque_Nm=float(np.abs(res.u).max()),
        wall_s=res.stats["wall_s"],
        n_rhs=res.stats["n_rhs"],
    )
    fig, axes = plt.subplots(3, 1, figsize=(7, 7.5), sharex=True)
    for j, ax in enumerate(axes[:2]):
        for i in range(sc.n_agents):
            ax.plot(res.t, res.q1[:, i, j], lw=1, label=f"arm {i + 1}")
        ax.set_ylabel(f"q1, joint {j + 1} [rad]")
    axes[0].legend(ncol=3, fontsize=8)
    axes[0].set_title("Six two-link flexible arms, delays in [0.1, 1] s (Proposition 2)")
    axes[2].semilogy(res.t, d)
    axes[2].set_ylabel("disagreement [rad]")
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    animate(res, gif, fps=10, speed=2.0, dpi=60)
    return figures


if __name__ == "__main__":
    args = sys.argv[1:]
    t_end = float(args[0]) if args else 12.0
    figs = main(t_end, *args[1:3])
    for key, value in figs.items():
        print(f"{key}: {value}")
