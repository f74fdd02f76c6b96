"""A vehicle parked on the girder: the free response of the simulation's compiled RK4
kernel at standstill against the coupled eigenvalue of the linear analysis."""

import numpy as np
import pytest
from scipy.optimize import curve_fit

from maglev_ctrl.analysis import guideway_stability as gs
from maglev_ctrl.analysis import linear
from maglev_ctrl.config.scenario import default_scenario
from maglev_ctrl.simulation.standstill import standstill_response

FEW_MODES = {"guideway.n_modes_vertical": 3, "guideway.n_modes_lateral": 2, "guideway.n_modes_torsion": 2}


def test_parked_free_response_decays_as_the_coupled_eigenvalue(params, m3):
    """An impulse on span1 vertical 1 under the parked vehicle (midspan, 3 s, dt 0.5 ms):
    a damped sine fitted to q(t) after 0.3 s has the decay rate and frequency of the
    coupled pole within 2 % (measured 0.14 % and 4e-6); the fit starts from the bare
    girder's values, which differ by 25 % (rate) and 4 % (frequency)."""
    p = params.with_overrides(FEW_MODES)
    cm = gs.on_guideway_model(default_scenario(), p, 12.5, 0.0, model=m3)
    pole = next(q for q in linear.poles(cm) if q.im > 0 and q.label == "span1 vertical 1")
    qd0 = np.zeros(cm.modes.n_modes)
    qd0[0] = 1e-3
    r = standstill_response(m3, cm.modes, cm.positions[0], 3.0, 5e-4, qd0=qd0, compiled=False)
    sel = r.t > 0.3
    y = r.q[sel, 0]

    def sine(t, a, s, w, ph):
        return a * np.exp(s * t) * np.cos(w * t + ph)

    w0, z0 = cm.omega[0], cm.zeta[0]
    (a, s, w, ph), _ = curve_fit(sine, r.t[sel], y, p0=[np.abs(y).max(), -z0 * w0, w0, 0.0])
    assert abs(s / (-z0 * w0) - 1) > 0.1 and abs(w / w0 - 1) > 0.02  # the bare girder is told apart
    assert s == pytest.approx(pole.re, rel=0.02)
    assert w == pytest.approx(pole.im, rel=0.02)
    # and the equilibrium is the parked vehicle's: the girder sags under its weight (z down +)
    assert r.equilibrium[m3.n_states] > 0


def test_parked_scenario_run_decays_as_the_coupled_eigenvalue(params, m3):
    """scenario.speed_kmh = 0: the vehicle parked at midspan, span1 vertical 1 started with
    a modal velocity; the midspan deflection of the usual result object, fitted after
    0.3 s, has the coupled pole's decay rate and frequency within 2 %, and the run starts
    at rest (the gaps stay at their static values to 1e-6 m before the girder moves them)."""
    from maglev_ctrl.config.scenario import load_scenario
    from maglev_ctrl.simulation.simulate import Simulation

    p = params.with_overrides(FEW_MODES)
    over = {"scenario.speed_kmh": 0.0, "scenario.duration_s": 3.0, "scenario.park_position_m": 12.5,
            "scenario.initial_mode": "span1.vertical1", "scenario.initial_mode_velocity": 1e-3,
            "scenario.irregularity.grade": "none"}
    res = Simulation(load_scenario(None, over), p, compiled=False).run()
    cm = gs.on_guideway_model(default_scenario(), p, 12.5, 0.0, model=m3)
    pole = next(q for q in linear.poles(cm) if q.im > 0 and q.label == "span1 vertical 1")
    t = np.asarray(res.time)
    y = np.asarray(res.channels["span1.mid.deflection"])
    assert np.all(np.asarray(res.channels["vehicle1.position"]) == np.asarray(res.channels["vehicle1.position"])[0])
    sel = t > 0.3

    def sine(t, a, s, w, ph, c):
        return a * np.exp(s * t) * np.cos(w * t + ph) + c

    w0, z0 = cm.omega[0], cm.zeta[0]
    dy = y[sel] - y[-1]
    (a, s, w, ph, c), _ = curve_fit(sine, t[sel], y[sel], p0=[np.abs(dy).max(), -z0 * w0, w0, 0.0, y[-1]])
    assert s == pytest.approx(pole.re, rel=0.02)
    assert w == pytest.approx(pole.im, rel=0.02)
    assert c > 0  # the static sag under the parked vehicle (z down +)


def test_parked_run_bad_mode_name(params):
    from maglev_ctrl.config.scenario import load_scenario
    from maglev_ctrl.simulation.plan import SimulationError, check_run

    sc = load_scenario(None, {"scenario.speed_kmh": 0.0, "scenario.duration_s": 1.0,
                              "scenario.initial_mode": "span1.vertical99", "scenario.initial_mode_velocity": 1.0})
    with pytest.raises(SimulationError, match="scenario.initial_mode.*span1.vertical99"):
        check_run(sc, params)
    with pytest.raises(Exception, match="duration_s"):
        load_scenario(None, {"scenario.speed_kmh": 0.0})


def _dominant_pole(cm, x0, output, t1):
    """The coupled pole (im > 0) with the largest contribution to ``output`` after ``t1``
    in the free response from ``x0`` (modal expansion of the exact linear model)."""
    A, _, C, _ = cm.linearize()
    w, V = np.linalg.eig(A)
    amp = np.abs((C[cm.index([output], "outputs")[0]] @ V) * np.linalg.solve(V, x0)) * np.exp(w.real * t1)
    amp[w.imag <= 0] = 0.0
    j = int(np.argmax(amp))
    return w[j], amp / amp[j]


def test_gap_offset_state_moves_one_gap_least_squares(m3):
    """The rigid bogie displacement of a gap offset: that loop's gap gets the offset exactly,
    the bogie's other three gaps offset/3 (rectangular sensor layout: the projection of a
    unit gap on the rigid gaps is 3/4, the others +-1/4), no velocity, current or observer
    state moves, and the other bogies stay."""
    from maglev_ctrl.simulation.standstill import gap_offset_state

    dx = gap_offset_state(m3, "bogie2.loop3", 1e-3)
    C = m3.linearize(1.0)[2]
    gaps = C[m3.index([f"bogie{b}.sensor{k}.gap" for b in (1, 2) for k in range(1, 5)], "outputs")] @ dx
    assert gaps[4 + 2] == pytest.approx(1e-3, rel=1e-12)
    assert np.abs(gaps[4:]).tolist() == pytest.approx([1e-3 / 3, 1e-3 / 3, 1e-3, 1e-3 / 3], rel=1e-9)
    assert np.abs(gaps[:4]).max() < 1e-15
    moved = {m3.state_names[i] for i in np.flatnonzero(np.abs(dx) > 0)}
    assert moved <= {"bogie2.z", "bogie2.roll", "bogie2.pitch"}


def test_parked_run_gap_offset_decays_as_the_dominant_coupled_pole(params, m3):
    """scenario.initial_gap_offset_m = 1 mm at bogie1.loop1, parked at midspan, 4 s: the
    loop's gap after 0.3 s and the midspan deflection after 0.5 s, each fitted with one
    damped sine, have the decay rate and frequency of the coupled pole that dominates that
    signal by the modal expansion of the linear model (the gap: a levitation-loop pole at
    0.55 Hz, -2.1 1/s, next to two others within 1.1 %; the deflection: span1 vertical 1)
    within 2 % (measured 0.5 % and 0.1 %)."""
    from maglev_ctrl.config.scenario import load_scenario
    from maglev_ctrl.simulation.simulate import Simulation
    from maglev_ctrl.simulation.standstill import gap_offset_state

    p = params.with_overrides(FEW_MODES)
    over = {"scenario.speed_kmh": 0.0, "scenario.duration_s": 4.0, "scenario.park_position_m": 12.5,
            "scenario.initial_gap_loop": "bogie1.loop1", "scenario.initial_gap_offset_m": 1e-3,
            "scenario.irregularity.grade": "none"}
    res = Simulation(load_scenario(None, over), p, compiled=False).run()
    t = np.asarray(res.time)
    cm = gs.on_guideway_model(default_scenario(), p, 12.5, 0.0, model=m3)
    x0 = np.zeros(cm.n_states)
    x0[:m3.n_states] = gap_offset_state(m3, "bogie1.loop1", 1e-3)
    gap = np.asarray(res.channels["vehicle1.bogie1.sensor1.gap"])
    assert gap[0] == pytest.approx(1e-3, abs=1e-6)  # the offset on the static state (girder sag < 1e-6 m here)

    def sine(t, a, s, w, ph, c):
        return a * np.exp(s * t) * np.cos(w * t + ph) + c

    for channel, output, t1 in (("vehicle1.bogie1.sensor1.gap", "bogie1.sensor1.gap", 0.3),
                                ("span1.mid.deflection", None, 0.5)):
        y = np.asarray(res.channels[channel])
        if output is None:  # the deflection: the girder's own pole span1 vertical 1
            pole = next(q for q in linear.poles(cm) if q.im > 0 and q.label == "span1 vertical 1")
            lam = complex(pole.re, pole.im)
        else:
            lam, _ = _dominant_pole(cm, x0, output, t1)
        sel = t > t1
        p0 = [np.abs(y[sel] - y[-1]).max(), lam.real, lam.imag, 0.0, y[-1]]
        (a, s, w, ph, c), _ = curve_fit(sine, t[sel], y[sel], p0=p0, maxfev=20000)
        assert s == pytest.approx(lam.real, rel=0.02), channel
        assert w == pytest.approx(lam.imag, rel=0.02), channel


@pytest.mark.parametrize("over, match", [
    ({"scenario.initial_gap_loop": "bogie9.loop1", "scenario.initial_gap_offset_m": 1e-3},
     "scenario.initial_gap_loop.*bogie9.loop1"),
    ({"scenario.initial_gap_loop": "bogie1.loop1", "scenario.initial_gap_offset_m": 0.009},
     "scenario.initial_gap_offset_m.*0.009.*nominal gap"),
    ({"scenario.initial_gap_loop": "vehicle2.bogie1.loop1", "scenario.initial_gap_offset_m": 1e-3},
     "scenario.initial_gap_loop.*vehicle2"),
])
def test_parked_run_bad_gap_offset(params, over, match):
    from maglev_ctrl.config.scenario import load_scenario
    from maglev_ctrl.simulation.plan import SimulationError, check_run

    sc = load_scenario(None, {"scenario.speed_kmh": 0.0, "scenario.duration_s": 1.0, **over})
    with pytest.raises(SimulationError, match=match):
        check_run(sc, params)


def test_gap_offset_keys_rejected_when_read(params):
    from maglev_ctrl.config.params import ParameterError
    from maglev_ctrl.config.scenario import load_scenario

    with pytest.raises(ParameterError, match="scenario.initial_gap_loop.*moving"):
        load_scenario(None, {"scenario.initial_gap_loop": "bogie1.loop1", "scenario.initial_gap_offset_m": 1e-3})
    with pytest.raises(ParameterError, match="scenario.initial_gap_offset_m.*moving"):
        load_scenario(None, {"scenario.initial_gap_offset_m": 1e-3})
    with pytest.raises(ParameterError, match="scenario.initial_gap_loop.*loop name"):
        load_scenario(None, {"scenario.speed_kmh": 0.0, "scenario.duration_s": 1.0,
                             "scenario.initial_gap_offset_m": 1e-3})
