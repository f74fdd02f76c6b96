"""The nonlinear-limits study code (maglev_ctrl.analysis.limits_study): tables, the
bisection, the outcome of a run and the amplitude scaling of a profile.  The studies
themselves run in notebook 07 (tests/test_notebooks.py) and docs/figures/make_limits.py."""

import csv
import math
from types import SimpleNamespace

import numpy as np
import pytest

from maglev_ctrl import Simulation, load_scenario
from maglev_ctrl.analysis import limits_study as ls
from maglev_ctrl.guideway.irregularity import IrregularityProfile


def test_table_csv_is_whole_and_carries_units(tmp_path):
    t = ls.Table(("speed_kmh", "model", "gap_min", "contact"), ("km/h", "-", "m", "-"),
                 ((440.0, "linear", -1.5e-3, True), (450.0, "non,linear", 2.0e-3, False)))
    path = t.to_csv(tmp_path / "t.csv")
    rows = list(csv.reader(path.open()))
    assert rows[0] == ["speed_kmh [km/h]", "model", "gap_min [m]", "contact"]
    assert rows[1] == ["440.0", "linear", "-0.0015", "true"] and rows[2][1] == "non,linear"
    assert [p.name for p in tmp_path.iterdir()] == ["t.csv"]  # no temporary left behind
    assert t.where(model="linear")[0]["gap_min"] == -1.5e-3 and t.column("speed_kmh") == [440.0, 450.0]


def test_bisection_brackets_a_known_threshold(monkeypatch):
    """With a stand-in run whose outcome changes at a known height, the bracket holds that
    height, is no wider than the tolerance, and costs 2 + ceil(log2(h_max / tol)) runs."""
    threshold, tol, h_max = 3.37e-3, 1e-4, 0.016

    def fake_run(sc, p, magnet, scenario_sets=None, param_sets=None, profile=None):
        h = scenario_sets["scenario.rail_step.height_m"]
        bad = abs(h) > threshold
        return SimpleNamespace(summary={"magnet_model": magnet, "gap_min_m": 0.0 if bad else 4e-3,
                                        "gap_max_m": 9e-3, "contact_events": int(bad)}, channels=[])

    monkeypatch.setattr(ls, "run_case", fake_run)
    for sign in (1, -1):
        b = ls.step_limit(None, None, sign=sign, tol=tol, h_max=h_max)
        assert abs(b.ok) <= threshold < abs(b.fail) and b.width <= tol
        assert math.copysign(1, b.fail) == sign
        assert len(b.runs) == 2 + math.ceil(math.log2(h_max / tol))
        assert all((o == "ok") == (abs(h) <= threshold) for h, o, *_ in b.runs)
    b = ls.step_limit(None, None, tol=tol, h_max=2e-3)  # no contact up to h_max: no upper bracket
    assert b.fail == math.inf and len(b.runs) == 2
    with pytest.raises(ValueError, match="sign"):
        ls.step_limit(None, None, sign=0)


def test_outcome_of_runs():
    """A contact-free linear run is 'ok'; a gap beyond 2 z_o is 'contact' for the linear model
    (not physically valid); a non-finite gap, or a nonlinear gap beyond the contact springs'
    range (ls.gap_bounds), is 'diverged'."""
    sc = load_scenario(overrides={"scenario.model": "2d", "scenario.layout.rigid_track": True,
                                  "scenario.layout.run_in_m": 25.0, "scenario.layout.run_out_m": 10.0})
    res = Simulation(sc).run()
    assert ls.outcome(res) == "ok" and not ls.has_contact(res)
    big = Simulation(sc.replace(rail_step_position_m=12.0, rail_step_height_m=-0.04, rail_step_ramp_length_m=1.0)).run()
    assert big.summary["gap_max_m"] >= 0.016 and ls.outcome(big) == "contact"
    nan = SimpleNamespace(summary={"gap_min_m": float("nan"), "gap_max_m": 0.01, "magnet_model": "nonlinear",
                                   "contact_events": 3}, channels=[])
    assert ls.outcome(nan) == "diverged"
    # a finite gap deeper than z_o into a contact spring is a blown-up integration too
    prm = {"vehicle.magnet.nominal_gap": 0.008, "vehicle.limits.skid_gap": 0.016, "vehicle.limits.contact": True}
    assert ls.gap_bounds(prm) == (-0.008, 0.024)
    for gmin, gmax, expected in ((-0.0049, 0.0189, "contact"), (-0.0081, 0.0189, "diverged"),
                                 (0.001, 0.0241, "diverged"), (-2e126, 0.01, "diverged")):
        r = SimpleNamespace(summary={"gap_min_m": gmin, "gap_max_m": gmax, "magnet_model": "nonlinear",
                                     "contact_events": 3}, channels=[], params=prm)
        assert ls.outcome(r) == expected, (gmin, gmax)


def test_scaled_profile_scales_every_channel_and_derivative():
    from maglev_ctrl import default_params

    prof = IrregularityProfile.synthesize(default_params(), "normal", 1)
    x = np.linspace(0.0, 50.0, 201)
    orders = [("vertical_left", 0), ("vertical_left", 2), ("lateral_right", 1)]
    base, half = prof.evaluate_many(x, orders), ls.ScaledProfile(prof, 0.5).evaluate_many(x, orders)
    assert set(base) == set(half) and all(np.array_equal(half[k], 0.5 * base[k]) for k in base)
