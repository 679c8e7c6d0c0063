"""The paper's controller against the two baselines on the paper's network.

Run: python examples/compare_baselines.py [OUT]
Delays 0, 0.05, 0.5 and 2.5 s, with Table I's stiffness and with K ten times smaller;
40 s per run. Writes OUT/comparison.md (default results/comparison/comparison.md) and
prints it; ``python examples/compare_baselines.py docs`` refreshes docs/comparison.md.
"""

import sys
from pathlib import Path

import flexsync as fs
from flexsync import compare

CONTROLLERS = {
    "paper": None,  # the scenario's own (Proposition 1 without delay, 2 with)
    "rigid (motor)": fs.RigidConsensus(kp=1.0, kd=0.5),
    "rigid (link)": fs.RigidConsensus(kp=1.0, kd=0.5, measure="link"),
    "pd": fs.MotorPD(kp=1.0, kd=0.5),
}


def soft(scenario, factor=0.1):
    """The same scenario with every joint stiffness scaled by ``factor``."""
    return scenario.replace(
        plant=scenario.plant.replace(stiffness=scenario.plant.stiffness * factor),
        model=scenario.nominal.replace(stiffness=scenario.nominal.stiffness * factor),
    )


def study():
    sections = []
    for label, make in (("Table I stiffness", lambda s: s), ("stiffness K / 10", soft)):
        for delay in fs.PAPER_DELAYS:
            sc = make(fs.paper_scenario(delay))
            ctrls = {k: (v if v is not None else sc.controller) for k, v in CONTROLLERS.items()}
            runs = compare.compare(sc, ctrls, t_end=40.0, dt=1e-3, save_every=10)
            title = f"{label}, delay {delay:g} s"
            sections.append(compare.markdown_table(compare.comparison_table(runs), title))
    return "\n".join(sections)


if __name__ == "__main__":
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "results/comparison")
    out.mkdir(parents=True, exist_ok=True)
    text = study()
    (out / "comparison.md").write_text("# The paper's controller against baselines\n\n" + text)
    print(text)
