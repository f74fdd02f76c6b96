"""Controller gain redesign: the affine gain model, the eigenvalue derivatives, and a
redesign from Table 3 whose constraints are verified independently."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from maglev_ctrl.analysis import linear
from maglev_ctrl.cli import main
from maglev_ctrl.config.params import ParameterError, default_params, load_params
from maglev_ctrl.analysis.random_response import random_response
from maglev_ctrl.design import redesign as rd
from maglev_ctrl.design.options import parse_factor_bounds, parse_gains
from maglev_ctrl.design.options import redesign_spec
from maglev_ctrl.design.eigen import RightmostEigenvalues
from maglev_ctrl.design.redesign import (RedesignSpec, affine_gain_model, objective_mean_squares,
                                         place_loop_poles, redesign, target_pole)
from maglev_ctrl.vehicle.model import build_vehicle

ROOT = Path(__file__).resolve().parents[1]


def _pythonpath() -> str:
    """This checkout first, then whatever the caller had."""
    return os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)


def test_model_is_affine_in_the_gains():
    """A(k0 + d) built from scratch equals A0 + sum d_i A_i (the decomposition is exact)."""
    p = default_params()
    gains = ("k1", "k2", "k4", "k5")
    m0, (A0, B0, C0, D0), dM = affine_gain_model(p, "2d", gains)
    d = {"k1": 7.0, "k2": -120.0, "k4": 9000.0, "k5": -15000.0}
    m1 = build_vehicle(p.with_overrides({f"controller.{g}": p[f"controller.{g}"] + v for g, v in d.items()}), "2d")
    for idx, (M1, M0) in enumerate(zip((m1.A, m1.B, m1.C, m1.D), (A0, B0, C0, D0))):
        pred = M0 + sum(v * dM[g][idx] for g, v in d.items())
        np.testing.assert_allclose(pred, M1, atol=1e-9 * max(1.0, np.abs(M1).max()))


def test_eigenvalue_derivatives():
    """The callback's Jacobian (w^H dA v) against central differences of the eigenvalues."""
    rng = np.random.default_rng(3)
    A0 = rng.normal(size=(6, 6)) - 3 * np.eye(6)
    dA = [rng.normal(size=(6, 6)) for _ in range(2)]
    f = RightmostEigenvalues("r", A0, dA, 3)
    s = ca.MX.sym("s", 2)
    J = ca.Function("J", [s], [ca.jacobian(f(s), s)])
    s0 = np.array([0.3, -0.2])
    Jn = np.array(J(s0))
    h = 1e-6
    fd = np.column_stack([(np.array(f(s0 + h * e)) - np.array(f(s0 - h * e))).ravel() / (2 * h) for e in np.eye(2)])
    np.testing.assert_allclose(Jn, fd, rtol=1e-5, atol=1e-7)


@pytest.fixture(scope="module")
def result(redesign_2d):
    return redesign_2d


@pytest.mark.slow
def test_redesign_improves_and_constraints_hold_independently(result):
    SPEC = result.spec
    assert result.objective_after < result.objective_before * 0.98
    p = default_params().with_overrides({f"controller.{g}": v for g, v in result.gains_after.items()})
    # eigenvalues, recomputed on the redesigned models (2D, 3D and the single loop)
    for kind in ("2d", "single_loop"):
        assert np.linalg.eigvals(build_vehicle(p, kind).A).real.max() <= -SPEC.sigma_min + 1e-9, kind
    assert np.linalg.eigvals(build_vehicle(p, "3d").A).real.max() < 0
    # the single loop's sensitivity peak by the margin code
    lm = linear.loop_margins(build_vehicle(p, "single_loop"))[0]
    assert lm.sensitivity_peak <= SPEC.ms_max
    # gain bounds
    lo, hi = SPEC.factor_bounds
    for g, v in result.gains_after.items():
        assert lo - 1e-9 <= v / result.gains_before[g] <= hi + 1e-9
    # the optimiser's reduced-grid mean squares against the full random response
    rr = random_response(build_vehicle(p, "2d"), 300 / 3.6, ["bogie1.sensor1.gap", "cabin.acc_z"], "normal")
    t = result.table
    assert t["RMS gap deviation (mean over sensors) [mm]"]["after"] == pytest.approx(
        1e3 * rr.rms["bogie1.sensor1.gap"], rel=0.05)
    assert t["RMS cabin vertical acceleration [m/s^2]"]["after"] == pytest.approx(rr.rms["cabin.acc_z"], rel=1e-9)


# The shared 2D redesign as solved by the per-channel objective (independent plates, each
# plate channel weighted by its own variance) before the objective was written over the
# independent input components; the component form is the same algebra for independent
# plates, so the result must not move.  Since the models are written over the controller
# matrices' entries (parametric.ControllerFamily) instead of per gain, the matrices differ
# from the earlier ones by rounding only, and IPOPT's path with them: the objective and the
# three gains on their bounds agree within 1e-9, k5, in a direction along which the
# objective is flat (3.5e-6 in k5 moves it by 2e-10), within 1e-5.
PER_CHANNEL_2D = {"gains_after": {"k1": 131.9999999834764, "k2": 1979.9999995121445, "k4": 105599.9998408185,
                                  "k5": 155034.9891720953},
                  "objective_before": 2.2, "objective_after": 1.2489599636429458}


def test_independent_plates_keep_the_per_channel_redesign(result):
    assert result.spec.plates == "independent"
    for g, v in PER_CHANNEL_2D["gains_after"].items():
        assert result.gains_after[g] == pytest.approx(v, rel=1e-5 if g == "k5" else 1e-9), g
    assert result.objective_before == pytest.approx(PER_CHANNEL_2D["objective_before"], rel=1e-9)
    assert result.objective_after == pytest.approx(PER_CHANNEL_2D["objective_after"], rel=1e-9)


def _random_response_ms(model, speed, params, plates):
    """The three groups' mean squares by the random response (full harmonic grid)."""
    sensors = [f"{s}.gap" for s in model.groups["sensors"]]
    loops = [f"{lp}.current" for lp in model.loop_names()]
    rr = random_response(model, speed, ["cabin.acc_z", *sensors, *loops], "normal", params, plates=plates)
    return {"acc": rr.rms["cabin.acc_z"] ** 2, "gap": np.mean([rr.rms[o] ** 2 for o in sensors]),
            "current": np.mean([rr.rms[o] ** 2 for o in loops])}


@pytest.mark.slow
@pytest.mark.parametrize("plates", ["coherent", "independent"])
def test_objective_is_the_random_response_mean_squares(plates):
    """With one bin per harmonic the redesign's objective terms at the start gains are the
    random response's mean squares (3D, so that the left/right cross-spectrum of the
    coherent plates matters): within 1e-6.  A coarser wavenumber step (0.02 1/m, 314
    harmonics) keeps the symbolic objective small."""
    p = default_params().with_overrides({"irregularity.delta_Omega": 0.02})
    spec = RedesignSpec(model="3d", plates=plates, n_bins=10 ** 6)
    ms = objective_mean_squares(spec, p)
    n_harm = len(random_response(build_vehicle(p, "2d"), 1.0, ["cabin.acc_z"], "normal", p).freq_hz)
    assert ms["n_bins"] == n_harm
    want = _random_response_ms(build_vehicle(p, "3d"), 300 / 3.6, p, plates)
    for k, v in want.items():
        assert ms[k] == pytest.approx(v, rel=1e-6), k


def test_plates_option_reaches_the_spec():
    assert redesign_spec(model="2d", plates="coherent").plates == "coherent"
    assert redesign_spec(model="2d").plates == RedesignSpec().plates == "independent"


def test_cli_bad_plates_is_exit_2(capsys):
    with pytest.raises(SystemExit) as ex:
        main(["redesign", "--plates", "twisted"])
    err = capsys.readouterr()
    assert ex.value.code == 2 and err.out == "" and "--plates" in err.err and "twisted" in err.err


@pytest.mark.slow
def test_redesigned_rms_by_time_simulation(result):
    """RMS of the redesigned 2D vehicle on a rigid track at 300 km/h, by time simulation
    (seed 1, 2000 m after 500 m of start-up) against the frequency domain: within 5 %."""
    from maglev_ctrl.config.scenario import load_scenario
    from maglev_ctrl.simulation.simulate import Simulation

    p = default_params().with_overrides({f"controller.{g}": v for g, v in result.gains_after.items()})
    outs = ["bogie1.sensor1.gap", "bogie1.loop1.current", "cabin.acc_z"]
    sc = load_scenario(overrides={"scenario.model": "2d", "scenario.layout.rigid_track": True,
                                  "scenario.layout.run_in_m": 2500.0, "scenario.layout.run_out_m": 0.0,
                                  "scenario.output.vehicle_channels": outs})
    r = Simulation(sc, p).run()
    w = r["vehicle1.position"] > 500.0
    rr = random_response(build_vehicle(p, "2d"), 300 / 3.6, outs, "normal")
    for o in outs:
        assert np.sqrt(np.mean(r[f"vehicle1.{o}"][w] ** 2)) == pytest.approx(rr.rms[o], rel=0.05), o


def test_infeasible_constraint_is_named_quickly_and_stdout_stays_clean(tmp_path):
    """sigma_min = 20 1/s cannot be met within the gain bounds: the feasibility phase names
    the constraint (exit 2, one line) instead of 200 IPOPT iterations.  The command runs
    in a child process so that its stdout is the real file descriptor 1 (IPOPT writes
    there directly, past Python's sys.stdout): with --json it must hold nothing, not even
    IPOPT's banner.  Measured: 11 s for the whole child process on a busy 2-core machine."""
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "maglev_ctrl.cli", "redesign", "--model", "2d",
                          "--constraint", "sigma_min=20", "--json"], cwd=tmp_path, capture_output=True,
                         text=True, env={**os.environ, "PYTHONPATH": _pythonpath()}, timeout=120)
    elapsed = time.perf_counter() - t0
    assert res.returncode == 2, res.stderr
    assert res.stdout == ""
    assert res.stderr.count("\n") == 1 and "cannot be met is 'spectral abscissa of the 2d vehicle" in res.stderr
    assert elapsed < 60.0  # 37 s before the feasibility phase for the solve alone; generous for a shared machine


def test_bad_spec():
    with pytest.raises(ParameterError, match="controller.k3 = 0"):
        redesign(RedesignSpec(model="2d", gains=("k1", "k3")))
    with pytest.raises(ParameterError, match="ms_max"):
        redesign(RedesignSpec(model="2d", ms_max=0.9))


@pytest.mark.parametrize("call, pattern", [
    (lambda: parse_factor_bounds("abc"), r"--factor-bounds: value 'abc'; expected LO,HI"),
    (lambda: parse_factor_bounds("2,4"), r"--factor-bounds: value '2,4'; expected LO,HI with 0 < LO <= 1"),
    (lambda: parse_gains("k1,k9"), r"--gains: value 'k1,k9'"),
    (lambda: RedesignSpec(gains=("k1", "k1")).check(), r"gains k1,k1; expected distinct"),
    (lambda: RedesignSpec(factor_bounds=("a", "b")).check(), r"factor_bounds \('a', 'b'\); expected two numbers"),
    (lambda: RedesignSpec(speeds_kmh=(-300.0,)).check(), r"speeds_kmh"),
    (lambda: RedesignSpec(weight_gap=float("nan")).check(), r"weight_gap"),
    (lambda: RedesignSpec(current_rms_max_A=0.0).check(), r"current_rms_max_A"),
    (lambda: RedesignSpec(gains=("k9",)).check(), r"unknown: k9"),
    (lambda: RedesignSpec(plates="twisted").check(), r"redesign: plates 'twisted'; expected one of independent"),
    (lambda: place_loop_poles([target_pole(12.0, 0.7)], gains=("k9",)), r"place_loop_poles: gains k9.*unknown: k9"),
])
def test_bad_options_raise_one_line_parameter_errors(call, pattern):
    """What the command line's --factor-bounds, --gains and --place pass on: one line each,
    naming the option and the value (the CLI turns ParameterError into exit 2)."""
    with pytest.raises(ParameterError, match=pattern) as err:
        call()
    assert "\n" not in str(err.value)


def test_cli_unknown_gain_with_place_is_exit_2(capsys):
    rc = main(["redesign", "--gains", "k9", "--place", "12:0.7"])
    err = capsys.readouterr()
    assert rc == 2 and err.out == ""
    assert "--gains" in err.err and "k9" in err.err and err.err.count("\n") == 1


@pytest.mark.slow
def test_cli_writes_a_controller_file_every_command_accepts(result, tmp_path, capsys, monkeypatch):
    """The command line asks the library for exactly the redesign of ``result`` (the
    option mapping is checked by comparing the specs), so the solved result is reused
    instead of solving the same problem again; what is tested here is what the command
    does with it: the JSON document and a controller file that --params accepts."""
    asked = []

    def solved(spec, params=None, verbose=False, on_iteration=None, scenario=None):
        asked.append(spec)
        return result

    monkeypatch.setattr(rd, "redesign", solved)
    out = tmp_path / "ctrl.toml"
    rc = main(["redesign", "--model", "2d", "--constraint", "ms_max=1.5", "--out", str(out), "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert asked == [result.spec]
    assert rc == 0 and doc["objective_after"] < doc["objective_before"]
    assert doc["gains_after"] == pytest.approx(result.gains_after, rel=1e-15)
    p = load_params([out])
    for g, v in doc["gains_after"].items():
        assert p[f"controller.{g}"] == pytest.approx(v, rel=1e-12)
    assert "redesign" in p.sources["controller.k1"]
    rc = main(["stability", "--model", "2d", "--params", str(out), "--json", "--no-disk-margin"])
    assert rc == 0 and json.loads(capsys.readouterr().out)["stable"] is True


def test_classical_pole_placement():
    """Move the loop's levitation pair (11.27 Hz, damping 0.45) to 12 Hz, damping 0.7:
    the redesigned single loop has that pole exactly and stays stable."""
    t = target_pole(12.0, 0.7)
    res = place_loop_poles([t])
    p = default_params().with_overrides({f"controller.{g}": v for g, v in res.gains_after.items()})
    ev = np.linalg.eigvals(build_vehicle(p, "single_loop").A)
    assert np.min(np.abs(ev - t)) < 1e-8 * abs(t)
    assert ev.real.max() < 0
    assert np.linalg.eigvals(build_vehicle(p, "2d").A).real.max() < 0
    with pytest.raises(ParameterError, match="damping"):
        target_pole(10.0, 1.5)



@pytest.mark.slow
def test_iteration_callback_reports_every_ipopt_iteration():
    """Progress of the redesign: one call per IPOPT iteration, numbered 1..n, the last
    objective reported is the optimum's (the callback sees the iterates the solver returns)."""
    from maglev_ctrl.design.redesign import MAX_ITER, RedesignSpec, redesign

    seen = []
    r = redesign(RedesignSpec(model="2d", gains=("k4", "k5")), default_params(),
                 on_iteration=lambda k, f: seen.append((k, f)))
    assert 1 <= len(seen) <= 5 * MAX_ITER
    assert [k for k, _ in seen] == list(range(1, len(seen) + 1))
    assert seen[-1][1] == pytest.approx(r.objective_after, rel=1e-12)
    assert seen[0][1] == pytest.approx(r.objective_before, rel=1e-9)
