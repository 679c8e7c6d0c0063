"""Gain design (flexsync.stability.tune): a delay equation whose best gain is known in
closed form, the paper's network certified and confirmed by simulation, the command."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.special import lambertw

import flexsync
from flexsync import files, metrics, stability
from flexsync.stability.design import peak_torque, with_gains

PAPER = Path(flexsync.__file__).parent / "examples" / "paper.toml"


def scalar(p):
    """``x' = -k x(t - T)``: ``A0 = 0``, ``A1 = -k``."""
    return np.zeros((1, 1)), np.array([[-p[0]]])


def lambert_rate(k, delay):
    """Rate of ``x' = -k x(t - T)``: ``-Re W_0(-k T) / T`` (the principal branch is the
    rightmost root)."""
    return -lambertw(-k * delay, 0).real / delay


def test_the_best_gain_of_a_delay_equation_is_lamberts():
    """``x' = -k x(t - T)`` decays fastest at ``k = 1 / (e T)``, a double root at
    ``-1 / T`` where the rate, a cusp in ``k``, peaks at ``1 / T`` (measured: k within
    7.3e-6 and the rate within 4.9e-6, relative, at T = 2; 2.7e-7 and 1.8e-7 at 0.5)."""
    for delay in (0.5, 2.0):
        opt = stability.maximise_rate(scalar, [delay], [(0.01, 5.0 / delay)], n_starts=3)
        assert opt.params[0] == pytest.approx(1.0 / (np.e * delay), rel=3e-5)
        assert opt.rate == pytest.approx(1.0 / delay, rel=2e-5)
        assert opt.rate <= 1.0 / delay * (1 + 1e-12)  # never above the true optimum


def test_the_worst_case_over_delays_matches_a_brute_force_scan():
    """Over delays 0.5, 1 and 2 the best gain balances the first and the last; a scan of
    200,001 gains through the Lambert W function finds the same."""
    delays = [0.5, 1.0, 2.0]
    opt = stability.maximise_rate(scalar, delays, [(0.01, 2.0)], n_starts=3)
    k = np.linspace(0.01, 2.0, 200_001)
    worst = np.min([lambert_rate(k, t) for t in delays], axis=0)
    assert opt.rate == pytest.approx(worst.max(), rel=1e-4)
    assert opt.params[0] == pytest.approx(k[np.argmax(worst)], rel=1e-4)
    assert opt.rate == pytest.approx(min(lambert_rate(opt.params[0], t) for t in delays))


def test_tuning_the_paper_network_is_certified_and_confirmed_by_simulation():
    """lam1 and b1 of the paper's network over delays 0, 1.25 and 2.5 s: the tuned worst
    certified rate beats the paper's gains (0.066 1/s at 2.5 s) five times, each rate
    reported is the adaptive analysis', and a simulation started on the dominant mode
    decays at it (the mode found in it by the matrix pencil: measured within 1e-6)."""
    scenario = flexsync.paper_scenario(2.5)
    delays = [0.0, 1.25, 2.5]
    result = flexsync.tune(scenario, gains=("lam1", "b1"), delays=delays)
    assert result.worst_before == pytest.approx(0.0656, rel=1e-3)
    assert result.worst_after > 5 * result.worst_before
    assert set(result.gains) == {"lam1", "b1"}
    np.testing.assert_allclose(
        result.rates_after, stability.rate_against_delay(result.scenario, delays), rtol=1e-9
    )
    for delay in (0.0, 2.5):
        confirmed = stability.confirm_rate(result.scenario, delay)
        assert confirmed.fitted == pytest.approx(confirmed.rate, rel=1e-4)
        assert abs(confirmed.fitted_root.imag) == pytest.approx(abs(confirmed.root.imag), abs=1e-4)


@pytest.mark.slow
def test_tuning_five_gains_over_26_delays():
    """The issue's case: five gains over 0 to 2.5 s in steps of 0.1 s; every reported
    rate, before and after, confirmed by a simulation started on its dominant mode (the
    mode found in it by the matrix pencil: within 5e-6 at worst over the 52 cases; a line
    through the log-disagreement was up to 3 % off, by the phase of the oscillation)."""
    scenario = flexsync.paper_scenario(2.5)
    delays = np.round(np.arange(0.0, 2.51, 0.1), 10)
    result = flexsync.tune(scenario, delays=delays)
    assert result.worst_after > 4 * result.worst_before
    for design, rates in ((scenario, result.rates_before), (result.scenario, result.rates_after)):
        for delay, rate in zip(delays, rates, strict=True):
            confirmed = stability.confirm_rate(design, delay)
            assert confirmed.rate == pytest.approx(rate, rel=1e-9)
            assert confirmed.fitted == pytest.approx(rate, rel=1e-4), delay


def test_a_robust_design_takes_the_worst_plant():
    scenario = flexsync.paper_scenario(2.5)
    samples = stability.model_error_samples(scenario, 0.3, 2, seed=1)
    assert [s.name for s in samples] == [f"{scenario.name}, plant sample {k}" for k in (1, 2)]
    assert samples[0].nominal is scenario.nominal  # the controller's model is kept
    result = flexsync.tune(scenario, gains=("lam1",), delays=[2.5], samples=samples)
    each = [stability.rate_against_delay(with_gains(s, ("lam1",), result.gains.values()), [2.5])
            for s in (scenario, *samples)]  # fmt: skip
    assert result.samples == 2
    assert result.rates_after[0] == pytest.approx(np.min(each), rel=1e-9)


def test_a_torque_limit_moves_the_gains_back_within_it():
    """Tuning lam1 without delay raises it (faster consensus) and the torque with it; a
    limit between the given and the tuned peak torque stops it at the limit."""
    scenario = flexsync.paper_scenario(0.0, proposition=2)
    free = flexsync.tune(scenario, gains=("lam1",), delays=[0.0], bounds={"lam1": (0.5, 6.0)})
    given, tuned = peak_torque(scenario, {}), peak_torque(free.scenario, {})
    assert tuned > given
    limit = 0.5 * (given + tuned)
    held = flexsync.tune(
        scenario, gains=("lam1",), delays=[0.0], bounds={"lam1": (0.5, 6.0)}, torque_limit=limit
    )
    assert held.peak_torque <= limit
    assert held.peak_torque == pytest.approx(limit, rel=0.02)
    assert free.worst_after > held.worst_after > free.worst_before


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(gains=("zeta",)), "zeta"),
        (dict(gains=("lam1", "lam1")), "distinct"),
        (dict(gains=("lam1",), bounds={"b1": (0, 1)}), "b1"),
        (dict(gains=("lam1",), bounds={"lam1": (2, 1)}), "lam1"),
        (dict(gains=("lam1",), bounds={"lam1": (0, 1)}), "positive"),
        (dict(gains=("lam1",), delays=[-1.0]), "delays"),
    ],
)
def test_bad_arguments_are_named(kwargs, words):
    kwargs = {"delays": [0.5], **kwargs}
    with pytest.raises(ValueError, match=words):
        flexsync.tune(flexsync.paper_scenario(0.5), **kwargs)


def test_proposition_1_keeps_its_b_terms_at_zero():
    from flexsync.stability.design import _default_gains

    assert _default_gains(flexsync.paper_scenario(0.0)) == ("lam1", "lam2", "kd1", "kd2")
    assert _default_gains(flexsync.paper_scenario(0.5))[-1] == "b1"
    with pytest.raises(ValueError, match="Proposition 1"):
        flexsync.tune(flexsync.paper_scenario(0.0), gains=("lam1", "b1"), delays=[0.0])


def test_decay_rate_fits_an_exponential():
    run = flexsync.simulate(flexsync.paper_scenario(0.5), t_end=30.0, save_every=10)
    report = stability.analyse(flexsync.paper_scenario(0.5))
    assert metrics.decay_rate(run) == pytest.approx(report.rate, rel=0.01)
    with pytest.raises(ValueError, match="window"):
        metrics.decay_rate(run, window=(1e-3, 1e-2), after=29.0)


def test_tune_command_writes_the_design(tmp_path):
    out = tmp_path / "design"
    done = subprocess.run(
        [sys.executable, "-m", "flexsync.cli", "tune", str(PAPER), "--gains", "lam1,b1",
         "--delays", "0:2.5:1.25", "--out", str(out)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "worst certified rate over delays 0 to 2.5 s: 0.06563 -> 0.33" in done.stdout
    summary = json.loads((out / "tune.json").read_text())
    assert summary["worst_rate_after_per_s"] > 0.3
    confirmed = summary["confirmed_by_simulation"]["after"]
    assert confirmed["fitted"] == pytest.approx(confirmed["rate"], rel=0.02)
    for stem in ("rate_against_delay", "spectra", "simulation"):
        assert (out / f"{stem}.png").exists() and (out / f"{stem}.pdf").exists()
    tuned = files.load(out / "tuned.toml").scenario
    assert float(tuned.gains["lam1"][0, 0]) == pytest.approx(summary["gains"]["lam1"], rel=1e-12)
    rerun = subprocess.run(
        [sys.executable, "-m", "flexsync.cli", "run", str(out / "tuned.toml"), "--out",
         str(tmp_path / "run")], capture_output=True, text=True,
    )  # fmt: skip
    assert rerun.returncode == 0, rerun.stderr
    bad = subprocess.run(
        [sys.executable, "-m", "flexsync.cli", "tune", str(PAPER), "--bounds", "lam1=0.1",
         "--out", str(tmp_path / "bad")], capture_output=True, text=True,
    )  # fmt: skip
    assert bad.returncode == 2 and "NAME=LOW:HIGH" in bad.stderr
