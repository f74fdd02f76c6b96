"""The adaptive CVODES path (smooth spline inputs, restarts at support crossings) against
the compiled fixed-step RK4 path."""

import numpy as np
import pytest

from maglev_ctrl.config.scenario import load_scenario
from maglev_ctrl.simulation.cvodes import MIN_PIECE_S, cvodes_options, restart_times
from maglev_ctrl.simulation.simulate import Simulation, run

#: the main channels of the base case: girder midspan, one gap sensor and loop, the cabin
MAIN = ("span1.mid.deflection", "span1.mid.acceleration", "span1.mid.bending_moment", "span1.mid.lateral",
        "vehicle1.bogie1.sensor1.gap", "vehicle1.bogie1.loop1.current", "vehicle1.cabin.acc_z",
        "vehicle1.cabin.acc_y")
PEAKS = ("girder_midspan_deflection_max_m", "girder_midspan_moment_max_Nm", "girder_midspan_acceleration_max_ms2",
         "girder_midspan_lateral_max_m", "gap_deviation_max_m", "current_deviation_max_A",
         "cabin_acceleration_max_ms2", "cabin_lateral_acceleration_max_ms2")


def test_restart_times_cut_at_every_crossing_inside_the_run():
    """The pieces run from 0 to the end through every crossing strictly inside; crossings
    closer than MIN_PIECE_S to each other or to an end make no extra piece."""
    c = np.array([-0.1, 0.0, 0.2, 0.2 + MIN_PIECE_S / 4, 0.35, 1.0 - MIN_PIECE_S / 2, 1.0, 1.3])
    b = restart_times(c, 1.0)
    np.testing.assert_array_equal(b, [0.0, 0.2, 0.35, 1.0])
    np.testing.assert_array_equal(restart_times(np.zeros(0), 2.0), [0.0, 2.0])


def test_options_are_those_stated():
    """BDF up to order 5, Newton on the exact Jacobian (sparse direct LU), abstol 1e-4 rtol."""
    o = cvodes_options(1e-6)
    assert o["reltol"] == 1e-6 and o["abstol"] == pytest.approx(1e-10)
    assert o["linear_multistep_method"] == "bdf" and o["max_multistep_order"] == 5
    assert o["newton_scheme"] == "direct"


@pytest.mark.slow
@pytest.mark.cvodes
@pytest.mark.parametrize("magnet", ["linear", "nonlinear"])
def test_cvodes_matches_rk4_on_the_base_case(magnet):
    """Base case (3D, 300 km/h, one vehicle, one 25 m span), with the linear and with the
    nonlinear magnet (the CVODES path integrates the same ``CoupledModel.rhs_on``): the
    peaks and the RMS of the main channels agree within 0.5 %; the displacement-like
    histories within 0.1 % of their peak."""
    sc = load_scenario(overrides={"scenario.magnet_model": magnet})
    a, b = run(sc), run(sc.replace(integrator="cvodes", cvodes_rtol=1e-6))
    assert a.complete and b.complete and len(a.time) == len(b.time)
    for key in PEAKS:
        assert a.summary[key] == pytest.approx(b.summary[key], rel=0.005), key
    for ch in MAIN:
        ra, rb = np.sqrt(np.mean(a[ch] ** 2)), np.sqrt(np.mean(b[ch] ** 2))
        assert ra == pytest.approx(rb, rel=0.005), ch
    for ch in ("span1.mid.deflection", "span1.mid.bending_moment", "vehicle1.bogie1.sensor1.gap",
               "vehicle1.cabin.acc_z"):
        assert np.abs(a[ch] - b[ch]).max() < 1e-3 * np.abs(b[ch]).max(), ch


@pytest.mark.slow
@pytest.mark.cvodes
def test_rk4_converges_to_cvodes_at_fourth_order(short):
    """The largest history difference of the fixed-step path (the midspan acceleration
    while the magnets enter the span) is RK4's own error: against the CVODES run it
    falls at least 8-fold per halving of dt (2D model, short scenario)."""
    sc = short.scenario(model="2d", **{"output.vehicle_channels": ["gaps"]})
    ref = Simulation(sc.replace(integrator="cvodes", cvodes_rtol=1e-8)).run()
    ch = "span1.mid.acceleration"
    errs = []
    for k, dt in enumerate((0.0005, 0.00025, 0.000125)):
        r = run(sc.replace(dt_s=dt))[ch][::2 ** k][:len(ref[ch])]
        errs.append(np.abs(r - ref[ch][:len(r)]).max() / np.abs(ref[ch]).max())
    assert errs[0] > 1e-3, errs  # there is an RK4 error to see at 0.5 ms
    assert errs[0] / errs[1] > 8 and errs[1] / errs[2] > 8, errs


@pytest.mark.slow
@pytest.mark.cvodes
def test_the_jacobian_cvodes_gets_is_the_exact_one(short):
    """The Jacobian CasADi hands CVODES (the custom state Jacobian of the SX right-hand
    side, fed the spline inputs) equals central differences of the right-hand side itself
    (nonlinear magnet: the Jacobian depends on the state and the inputs), to 1e-6 of its
    largest entry, on the span with the irregularity on."""
    from maglev_ctrl.simulation import cvodes
    from maglev_ctrl.simulation.kernel import coupled_model
    from maglev_ctrl.simulation.smooth_inputs import SplineRailInputs, spline_range

    sim = Simulation(short.scenario(magnet_model="nonlinear"))
    plan = sim.plan
    cm = coupled_model(sim.model, 1, plan.modes, plan.p["guideway.torsion_coupling"], plan.kernel_outputs)
    P = cm.parameter_vector(sim.sc.speed, plan.X0, plan.modal_parameters())
    inputs = SplineRailInputs(sim.profile, sim.iface, sim.model.n_inputs, plan.X0, sim.sc.speed,
                              spline_range(plan.X0, sim.iface.extent, sim.sc.speed, 0.5))
    dae = cvodes._dae(cm, inputs, P)
    jac = dae.factory("jacF", ["t", "x", "p", "u"], ["jac:ode:x"])
    ode = dae.factory("odeF", ["t", "x", "p", "u"], ["ode"])
    rng = np.random.default_rng(3)
    t = 0.3  # the vehicle on the span
    x = 1e-3 * rng.standard_normal(cm.n_state)
    J = np.asarray(jac(t, x, t, [])).reshape(cm.n_state, cm.n_state)
    eps = 1e-7
    D = np.column_stack([(np.asarray(ode(t, x + eps * e, t, [])) - np.asarray(ode(t, x - eps * e, t, []))).ravel()
                         / (2 * eps) for e in np.eye(cm.n_state)])
    assert np.abs(J).max() > 0
    np.testing.assert_allclose(J, D, atol=1e-6 * np.abs(J).max())


@pytest.mark.cvodes
def test_interrupted_cvodes_run_keeps_the_finished_pieces(short):
    """A KeyboardInterrupt from the progress callback (as Ctrl-C from the command line)
    stops the CVODES run after the current piece: the result holds the grid points of
    the finished pieces, marked incomplete, and they equal those of the full run."""
    sc = short.scenario(model="2d", **{"output.vehicle_channels": ["gaps"]}).replace(integrator="cvodes")
    seen = []

    def stop(frac):
        seen.append(frac)
        raise KeyboardInterrupt

    part = Simulation(sc).run(on_progress=stop)
    full = Simulation(sc).run()
    assert len(seen) == 1 and 0 < seen[0] < 1
    assert not part.complete and part.summary.get("interrupted") is True
    n = len(part.time)
    assert 10 < n < len(full.time)
    ch = "vehicle1.bogie1.sensor1.gap"
    np.testing.assert_array_equal(part[ch], full[ch][:n])
