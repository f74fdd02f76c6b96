"""The rail step ([scenario.rail_step]): the C2 ramp, its inputs against the closed form,
the key checks, and the vehicle's response (translation invariance, symmetry, linearity)."""

import math
import subprocess
import sys

import numpy as np
import pytest

from maglev_ctrl import Simulation, load_scenario
from maglev_ctrl.config.params import ParameterError
from maglev_ctrl.guideway.rail_step import RailStep, RailStepProfile, smoothstep5

H, L, XJ = 0.003, 1.0, 12.0  # step height, ramp length (24 steps of 0.5 ms at 300 km/h), joint position (m)


def step_scenario(**kw):
    over = {"scenario.model": "2d", "scenario.irregularity.grade": "none", "scenario.layout.rigid_track": True,
            "scenario.layout.run_in_m": 25.0, "scenario.layout.run_out_m": 15.0,
            "scenario.rail_step.position_m": XJ, "scenario.rail_step.height_m": H,
            "scenario.rail_step.ramp_length_m": L, "scenario.output.vehicle_channels": ["gaps", "currents"]}
    over.update({f"scenario.{k}": v for k, v in kw.items()})
    return load_scenario(overrides=over)


def test_smoothstep_closed_form_and_smoothness():
    u = np.linspace(-0.5, 1.5, 2001)
    s0, s1, s2 = (smoothstep5(u, k) for k in range(3))
    # closed form and its end values: 0 / 1 with zero slope and curvature at both ends (C2)
    v = np.clip(u, 0, 1)
    assert np.allclose(s0, 10 * v**3 - 15 * v**4 + 6 * v**5, atol=1e-15)
    assert np.all(s0[u <= 0] == 0) and np.all(s0[u >= 1] == 1)
    for k, s in ((1, s1), (2, s2)):
        assert np.all(s[(u <= 0) | (u >= 1)] == 0), k
    # the derivatives are the derivatives: central differences, error O(du^2)
    du = 1e-5
    uu = np.linspace(0.01, 0.99, 99)
    for k in (1, 2):
        fd = (smoothstep5(uu + du, k - 1) - smoothstep5(uu - du, k - 1)) / (2 * du)
        assert np.max(np.abs(fd - smoothstep5(uu, k))) < 1e-8, k
    # the peaks quoted in the module: 15/8 at u = 1/2, 10/sqrt(3) at u = 1/2 - sqrt(3)/6
    assert smoothstep5(0.5, 1) == pytest.approx(1.875, rel=1e-15)
    assert smoothstep5(0.5 - math.sqrt(3) / 6, 2) == pytest.approx(10 / math.sqrt(3), rel=1e-12)
    assert np.max(s2) <= 10 / math.sqrt(3) + 1e-12


def test_inputs_are_the_closed_form_step():
    """The sensor inputs of the run (displacement, V r', V^2 r'') are the closed-form ramp at
    each sensor's position, exactly; the magnets' inputs are the displacement."""
    sim = Simulation(step_scenario())
    V = sim.sc.speed
    t = np.linspace(0.0, sim.n_steps * sim.sc.dt_s, 4001)
    U = sim.inputs(t)
    x_s = sim.X0[0] + V * t
    checked = 0
    for r in sim.iface.rail_inputs:
        xj = x_s + r.offset
        uu = (xj - XJ) / L + 0.5
        want = H * (V / L) ** r.order * smoothstep5(uu, r.order)
        assert r.channel == "vertical_right"  # the 2D vehicle runs on the right plate
        assert np.max(np.abs(U[r.column] - want)) <= 1e-12 * max(1.0, np.max(np.abs(want))), (r, r.order)
        checked += 1
    assert checked == len(sim.iface.rail_inputs) and {r.order for r in sim.iface.rail_inputs} == {0, 1, 2}
    # the time integrals of V r' and V^2 r'' over the crossing are the offset and 0
    # (trapezoid on 20001 points over the ramp, error ~1e-9 relative)
    slope, curv = ([r for r in sim.iface.rail_inputs if r.order == k][0] for k in (1, 2))
    t0 = (XJ - L / 2 - slope.offset - sim.X0[0]) / V
    tt = np.linspace(t0 - 1e-4, t0 + L / V + 1e-4, 20001)
    Ut = sim.inputs(tt)
    assert np.trapezoid(Ut[slope.column], tt) == pytest.approx(H, rel=1e-8)
    assert abs(np.trapezoid(Ut[curv.column], tt)) <= 1e-8 * H * V / L


def test_step_adds_to_the_irregularity_on_both_vertical_plates():
    """On an irregular track the step adds to both plates' vertical profiles and leaves the
    lateral ones alone (3D inputs with and without the step differ by the closed form)."""
    kw = {"model": "3d", "irregularity.grade": "normal"}
    with_step, without = Simulation(step_scenario(**kw)), Simulation(step_scenario(**kw, **{"rail_step.height_m": 0.0}))
    t = np.linspace(0.0, 0.5, 1501)
    dU = with_step.inputs(t) - without.inputs(t)
    V, x0 = with_step.sc.speed, with_step.X0[0]
    channels = set()
    for r in with_step.iface.rail_inputs:
        if r.channel.startswith("lateral"):
            assert np.all(dU[r.column] == 0)
            continue
        channels.add(r.channel)
        want = H * (V / L) ** r.order * smoothstep5((x0 + V * t + r.offset - XJ) / L + 0.5, r.order)
        assert np.max(np.abs(dU[r.column] - want)) <= 1e-10 * np.max(np.abs(want)), r
    assert channels == {"vertical_left", "vertical_right"}
    prof = with_step.profile
    assert isinstance(prof, RailStepProfile) and prof.evaluate("lateral_left", np.array([XJ])).shape == (1,)


@pytest.mark.parametrize("key, value, expected", [
    ("rail_step.ramp_length_m", 0.0, "expected a value > 0"),
    ("rail_step.height_m", float("nan"), "expected a finite real number"),
    ("rail_step.position_m", -1.0, "expected a value >= 0"),
])
def test_bad_keys_one_line(key, value, expected):
    with pytest.raises(ParameterError) as e:
        step_scenario(**{key: value})
    msg = str(e.value)
    assert f"scenario.{key}" in msg and expected in msg and "\n" not in msg


def test_step_behind_the_train_or_off_the_track_is_refused():
    for pos in (0.2, 39.95):  # the ramp starts under the train (front at 0.295 m) / ends past the 40 m track
        with pytest.raises(ParameterError, match="scenario.rail_step.position_m.*ahead of the train"):
            Simulation(step_scenario(**{"rail_step.position_m": pos}))
    with pytest.warns(UserWarning, match="crossed in 1.92 time steps"):
        Simulation(step_scenario(**{"rail_step.ramp_length_m": 0.08}))
    with pytest.raises(ValueError, match="ramp_length"):
        RailStep(0.0, 0.001, 0.0)


def test_cli_bad_step_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "maglev_ctrl.cli", "simulate", "--set",
                        "scenario.rail_step.ramp_length_m=-0.1"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "scenario.rail_step.ramp_length_m" in lines[0] and "> 0" in lines[0]


def test_vehicle_rides_the_step_linear_and_symmetric():
    """The linear 2D vehicle's gap response is proportional to the step height (to 1e-9) and
    returns to the nominal gap (a rail moved as a whole: translation invariance; within
    3.4 s the slow observer mode has decayed to below 1e-3 of the peak); the 3D vehicle on
    a level step responds left/right symmetrically."""
    res = [Simulation(step_scenario(extra_time_s=3.0, **{"rail_step.height_m": h})).run() for h in (H, H / 2)]
    g1, g2 = (r["vehicle1.bogie1.sensor1.gap"] for r in res)
    assert np.max(np.abs(g1 - 2 * g2)) <= 1e-9 * np.max(np.abs(g1))
    assert np.min(g1) < -0.2 * H  # the rail comes closer: the gap closes first (by 0.27 H here)
    assert abs(g1[-1]) < 1e-3 * np.max(np.abs(g1))
    r3 = Simulation(step_scenario(model="3d")).run()
    left, right = r3["vehicle1.bogie1.sensor1.gap"], r3["vehicle1.bogie1.sensor2.gap"]
    assert np.max(np.abs(left - right)) <= 1e-9 * np.max(np.abs(left))
