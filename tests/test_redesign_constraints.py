"""The redesign's controller family (exact models as functions of the controller
constants), its eigenvalue functions, the guideway constraint, the RMS budget and the
infeasible-problem detection, each checked by code other than the optimiser's."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from maglev_ctrl.analysis import guideway_stability as gs
from maglev_ctrl.analysis import linear
from maglev_ctrl.analysis.delay import with_loop_delay
from maglev_ctrl.analysis.random_response import random_response
from maglev_ctrl.config.params import ParameterError, default_params
from maglev_ctrl.config.scenario import load_scenario
from maglev_ctrl.design.eigen import GirderModeDampingRatios, RightmostEigenvalues
from maglev_ctrl.design.options import parse_observer, parse_positions, redesign_spec
from maglev_ctrl.design.parametric import ControllerFamily
from maglev_ctrl.design.redesign import RedesignSpec, guideway_positions, redesign
from maglev_ctrl.analysis.coupled import girder_state_names
from maglev_ctrl.vehicle.model import build_vehicle

NEW = {"k1": 150.0, "k4": 30000.0, "T1": 0.25, "T3": 0.011, "V1": 1.6, "V3": 1.1}


def _delayed(tau=0.002):
    return default_params().with_overrides({"controller.loop_delay_s": tau})


@pytest.mark.parametrize("kind", ["single_loop", "2d", "3d", "2d on the guideway"])
@pytest.mark.parametrize("tau", [0.0, 0.002])
def test_family_is_the_model_built_with_those_constants(kind, tau):
    """The family's matrices at other gains and observer constants equal the model built
    from scratch with them (loop delay as its Pade filter), within 1e-12 of the largest
    entry: the affine form in the controller entries is exact."""
    p = _delayed(tau)
    p1 = p.with_overrides({f"controller.{k}": v for k, v in NEW.items()})
    if kind.endswith("guideway"):
        sc = load_scenario()
        model = gs.on_guideway_model(sc, p, 8.0, model=build_vehicle(p, "2d"))
        ref = with_loop_delay(gs.on_guideway_model(sc, p1, 8.0, model=build_vehicle(p1, "2d"))).linearize(1.0)
    else:
        model = build_vehicle(p, kind)
        ref = with_loop_delay(build_vehicle(p1, kind)).linearize(1.0)
    fam = ControllerFamily(model, tuple(NEW))
    th = ca.MX.sym("th", len(NEW))
    got = ca.Function("M", [th], list(fam.matrices(th)))(list(NEW.values()))
    for G, R in zip(got, ref):
        np.testing.assert_allclose(np.array(G), R, rtol=0, atol=1e-12 * max(1.0, np.abs(R).max()))


def _central_difference(f, x0, h=1e-3):
    return np.column_stack([(np.array(f(x0 + h * e)).ravel() - np.array(f(x0 - h * e)).ravel()) / (2 * h)
                            for e in np.eye(len(x0))])


def test_observer_constants_derivatives_match_central_differences():
    """With T1, T3, V1 and k4 free (factors of their start values, delay 2 ms): the exact
    Jacobians of the rightmost eigenvalues, of the girder-mode damping on the guideway and
    of a mean square of the objective against central differences (step 1e-3 of the
    factors: the matrices hold entries up to 1e6, so at 1e-6 the difference drowns in the
    eigenvalues' rounding): within 1e-4 relative (measured: <= 6e-6, the difference's
    truncation error)."""
    p = _delayed()
    names = ("T1", "T3", "V1", "k4")
    th0 = np.array([p[f"controller.{n}"] for n in names])
    s = ca.MX.sym("s", len(names))
    theta = s * ca.DM(th0)
    x0 = np.array([1.05, 0.97, 1.02, 1.1])
    m2 = build_vehicle(p, "2d")
    fam = ControllerFamily(m2, names, p)
    rm = RightmostEigenvalues("rm", fam.base[0], fam.dA(), 4)
    cm = gs.on_guideway_model(load_scenario(), p, 12.5, model=m2)
    cf = ControllerFamily(cm, names, p)
    gn = girder_state_names(cm.modes)
    idx = {n: i for i, n in enumerate(cf.state_names)}
    nm = len(gn) // 2
    gd = GirderModeDampingRatios("gd", cf.base[0], cf.dA(), [[idx[gn[i]], idx[gn[nm + i]]] for i in range(nm)])
    for expr in (rm(fam.delta(theta)), gd(cf.delta(theta))):
        f = ca.Function("f", [s], [expr])
        J = np.array(ca.Function("J", [s], [ca.jacobian(expr, s)])(x0))
        fd = _central_difference(f, x0)
        np.testing.assert_allclose(J, fd, rtol=1e-4, atol=1e-4 * np.abs(fd).max())
    from maglev_ctrl.design import redesign as rd

    ms = rd._symbolic_ms(RedesignSpec(model="2d", n_bins=6), p, m2, fam, theta)
    f = ca.Function("ms", [s], [ms["current"]])
    J = np.array(ca.Function("J", [s], [ca.jacobian(ms["current"], s)])(x0))
    np.testing.assert_allclose(J, _central_difference(f, x0), rtol=1e-4)


# --------------------------------------------------------------------------- infeasible problems
@pytest.mark.parametrize("spec, named", [
    (RedesignSpec(model="2d", guideway_zeta_min=0.5, guideway_positions_m=(6.25, 12.5)),
     "cannot be met is 'girder-mode damping on base_case at x = "),
    (RedesignSpec(model="2d", gains=("k4", "k5"), current_rms_max_A=0.001), "cannot be met is 'RMS current <= 0.001 A'"),
])
def test_infeasible_problem_is_named_by_the_feasibility_phase(spec, named):
    """No controller within the bounds gives every girder mode a damping ratio of 0.5 (the
    structural one is 0.02), nor an RMS current of 1 mA (Table 3: 58 mA): the feasibility
    phase (at most 40 iterations, before the main solve) names the constraint, in one
    line.  Measured times are in the README."""
    with pytest.raises(ParameterError, match="feasibility phase") as err:
        redesign(spec)
    assert named in str(err.value) and "\n" not in str(err.value)


# --------------------------------------------------------------------------- the guideway constraint
GUIDEWAY_2D = dict(model="2d", observer=("T1",), guideway_zeta_min=0.006, guideway_sigma_min=0.05,
                   current_rms_max_A=0.08)


@pytest.fixture(scope="module")
def guideway_2d():
    """The 2D redesign of the README with a loop delay of 2 ms (Table 3 then leaves span1
    vertical 5 with a damping ratio of 0.0032 at midspan, against 0.02 structural, and an
    RMS current of 87 mA) under the guideway constraint (every girder mode's pole damped
    >= 0.006 at five positions over the span) and RMS current <= 80 mA, T1 free."""
    p = _delayed(0.002)
    return redesign(RedesignSpec(**GUIDEWAY_2D), p), p


@pytest.mark.slow
def test_guideway_constraint_holds_at_the_optimum(guideway_2d):
    """Re-checked by the guideway-stability analysis (poles and girder-mode table of the
    coupled model with the loop delay), not by the optimiser: at each constrained position
    the least girder-mode damping is >= 0.006 (to 1e-6) and the spectral abscissa <= -0.05;
    it was below 0.006 before, so the constraint is what moved the controller; the
    rigid-track margins (single loop) are in the before/after table as the margin code
    computes them."""
    res, p = guideway_2d
    p1 = p.with_overrides({f"controller.{k}": v for k, v in res.gains_after.items()})
    sc = load_scenario()
    from maglev_ctrl.simulation.plan import build_layout

    xs = guideway_positions(res.spec, build_layout(sc, p))
    assert len(xs) == 5
    for x in xs:
        m = build_vehicle(p1, "2d")
        rep = gs.guideway_stability_report(gs.on_guideway_model(sc, p1, x, 0.0, model=m), [x], 0.0,
                                           margins=False, multiloop=False)
        assert rep.least_girder_damping >= 0.006 - 1e-6, x
        assert rep.report.spectral_abscissa <= -0.05 + 1e-9, x
    t = res.table
    assert t["on base_case: least girder-mode damping, worst position"]["before"] < 0.006
    assert t["on base_case: least girder-mode damping, worst position"]["after"] >= 0.006 - 1e-6
    assert any(a.name.startswith("girder-mode damping on base_case") and a.multiplier > 0 for a in res.active)
    for tag, pp in (("before", p), ("after", p1)):
        lm = linear.loop_margins(with_loop_delay(build_vehicle(pp, "single_loop")))[0]
        assert t["single loop: phase margin [deg]"][tag] == pytest.approx(lm.phase_margin_deg, rel=1e-12)
        assert t["single loop: delay margin [ms]"][tag] == pytest.approx(1e3 * lm.delay_margin_s, rel=1e-12)
        assert t["single loop: lower gain margin [dB]"][tag] == pytest.approx(lm.gain_margin_low_db, rel=1e-12)


# --------------------------------------------------------------------------- the RMS current budget
CURRENT_LIMIT_A = 0.0565  # Table 3: 0.0582 A; the unconstrained 2D redesign: 0.0572 A; reachable: < 0.0560 A


@pytest.fixture(scope="module")
def current_limited():
    return redesign(RedesignSpec(model="2d", current_rms_max_A=CURRENT_LIMIT_A))


@pytest.mark.slow
def test_rms_current_limit_is_met_and_active(current_limited):
    """The 2D redesign with RMS current <= 56.5 mA (below the unconstrained optimum's
    57.2 mA, above the least the bounds allow): feasible, and active at the optimum with a
    positive multiplier; the RMS current of the redesigned vehicle by the random response
    (full harmonic grid, the mean over the loops' mean squares) equals the limit within
    1e-4, and the objective is above the unconstrained optimum's (the budget costs)."""
    res = current_limited
    item = next(a for a in res.active if a.name.startswith("RMS current"))
    assert item.multiplier > 0 and item.objective_per_unit > 0
    p1 = default_params().with_overrides({f"controller.{k}": v for k, v in res.gains_after.items()})
    m = build_vehicle(p1, "2d")
    loops = [f"{lp}.current" for lp in m.loop_names()]
    rr = random_response(m, 300 / 3.6, loops, "normal", p1)
    rms = math.sqrt(np.mean([rr.rms[o] ** 2 for o in loops]))
    assert rms == pytest.approx(CURRENT_LIMIT_A, rel=1e-4)
    assert res.objective_after > 1.2489599636429458  # the unconstrained 2D redesign (test_redesign)
    assert res.table["RMS current deviation (mean over loops) [A]"]["after"] == pytest.approx(rms, rel=1e-9)


# --------------------------------------------------------------------------- options
@pytest.mark.parametrize("argv, words", [
    (["--observer", "T9"], ["--observer", "'T9'", "T1, T2"]),
    (["--observer", "T1,T1"], ["--observer", "distinct"]),
    (["--observer-bounds", "2,3"], ["--observer-bounds", "'2,3'"]),
    (["--guideway-positions", "0:25"], ["--guideway-positions", "'0:25'", "A:B:N"]),
    (["--guideway-positions", "0:25:5"], ["without a guideway constraint"]),
    (["--constraint", "guideway_zeta_min=1.5"], ["guideway_zeta_min = 1.5", "0 < zeta < 1"]),
    (["--constraint", "voltage_rms_max_V=-1"], ["voltage_rms_max_V = -1.0", "> 0 V"]),
    (["--constraint", "guideway_sigma_min=0.1", "--guideway", "no_such_file.toml"],
     ["'no_such_file.toml' is not a file"]),
])
def test_cli_bad_redesign_options_are_one_line_exit_2(argv, words, capsys):
    from maglev_ctrl.cli import main

    rc = main(["redesign", "--model", "2d", *argv])
    err = capsys.readouterr()
    assert rc == 2 and err.out == "" and err.err.count("\n") == 1
    for w in words:
        assert w in err.err, (w, err.err)


def test_option_parsers():
    assert parse_observer("T1, V3") == ("T1", "V3")
    assert parse_positions("0:25:5") == (0.0, 6.25, 12.5, 18.75, 25.0)
    assert parse_positions("5,12.5") == (5.0, 12.5)
    spec = redesign_spec(model="2d", observer="T1,T4", observer_bounds="0.8,1.25", guideway_positions="12.5",
                         constraint=["guideway_zeta_min=0.01,voltage_rms_max_V=7"])
    assert spec.variables == ("k1", "k2", "k4", "k5", "T1", "T4")
    assert spec.observer_bounds == (0.8, 1.25) and spec.guideway_positions_m == (12.5,)
    assert spec.guideway_zeta_min == 0.01 and spec.voltage_rms_max_V == 7.0


def test_random_response_reads_the_delayed_model(m2):
    """The budget's full-grid check runs the random response on the delayed model: with a
    zero delay (explicit DelayedModel, no filter states) it is the vehicle's own response
    (1e-12), and a 2 ms delay raises the 2D vehicle's RMS current by more than 30 % (the
    README: 58.2 -> 87.1 mA, mean over the loops) and keeps the cabin's within 0.1 %."""
    from maglev_ctrl.analysis.delay import DelayedModel

    outs = ["bogie1.loop1.current", "cabin.acc_z"]
    ref = random_response(m2, 300 / 3.6, outs, "normal")
    got = random_response(DelayedModel(m2, 0.0, 4), 300 / 3.6, outs, "normal")
    for o in outs:
        assert got.rms[o] == pytest.approx(ref.rms[o], rel=1e-12)
    p = _delayed(0.002)
    d = random_response(with_loop_delay(build_vehicle(p, "2d")), 300 / 3.6, outs, "normal", p)
    assert d.rms["bogie1.loop1.current"] > 1.3 * ref.rms["bogie1.loop1.current"]
    assert d.rms["cabin.acc_z"] == pytest.approx(ref.rms["cabin.acc_z"], rel=1e-3)
