"""Certify before you simulate: the paper's network, from its characteristic roots.

Prints the predicted convergence of the Section V experiment (Proposition 2) at the
paper's delays and writes the figures and a JSON summary:

    python examples/stability_paper.py [OUT_DIR]

Several minutes on one core: the delay-margin scan takes about a minute and the
default 6 x 6 gain map most of the rest.
"""

import sys

import numpy as np

import flexsync
from flexsync import stability

out_dir = sys.argv[1] if len(sys.argv) > 1 else "results/stability-paper"

print(f"{'delay [s]':>9} {'rate [1/s]':>11} {'freq [rad/s]':>12} {'2% settling [s]':>15}")
for delay in (0.0, 0.05, 0.5, 2.5, 5.0):
    report = stability.analyse(flexsync.paper_scenario(delay, proposition=2))
    print(f"{delay:9.2f} {report.rate:11.5f} {report.frequency:12.4f} {report.settling_time:15.1f}")

scenario = flexsync.paper_scenario(2.5)
margin = stability.delay_margin(scenario, t_max=20.0, n_scan=10)
print("delay margin up to 20 s:", "none (stable for every delay)" if margin is None else margin)

paths = stability.stability_report(
    scenario,
    delays="0:5:0.25",
    out_dir=out_dir,
    gains=("lam1", np.linspace(0.5, 3.0, 6), "b1", np.linspace(0.0, 1.0, 6)),
)
for key, path in paths.items():
    print(f"{key:>13}: {path}")
