"""The coupled vehicle-girder time simulation: equilibrium, convergence, the adaptive
reference path, the paper's base-case values, multi-vehicle bookkeeping, exports and the
errors reported before a run starts."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from maglev_ctrl.simulation.kernel import GroundSolver, coupled_model, rail_terms
from maglev_ctrl.guideway.girder import point_load_static_response
from maglev_ctrl.config.params import ParameterError, default_params
from maglev_ctrl.simulation.results import SimulationResult
from maglev_ctrl.config.scenario import load_scenario
from maglev_ctrl.simulation.simulate import Simulation, SimulationError, rk4_step_limit, run

# --------------------------------------------------------------------------- paper values
def test_base_case_impact_factors_paper(base_case):
    """Sec. 5.1: impact factors of deflection and moment both about 0.25 (+-0.05)."""
    s = base_case.summary
    assert abs(s["impact_factor_deflection"] - 0.25) <= 0.05
    assert abs(s["impact_factor_moment"] - 0.25) <= 0.05
    assert s["physically_valid"]
    assert base_case.complete


def test_2d_and_3d_midspan_deflection_agree(base_case, base_case_2d):
    """Sec. 5.1: the 2D and 3D models give nearly the same girder response (within 5 %)."""
    a = base_case.summary["girder_midspan_deflection_max_m"]
    b = base_case_2d.summary["girder_midspan_deflection_max_m"]
    assert abs(a / b - 1) < 0.05


def test_quasi_static_channel_is_the_influence_line(base_case):
    """The static reference channel equals the closed-form simply supported beam
    deflection under the static magnet forces at their current positions (10 modes:
    within 0.5 % of the peak)."""
    sim = Simulation(load_scenario())
    t = base_case.time
    pr = sim.layout.spans[0]
    x0 = float(sim.layout.span_starts[0])
    f = sim.iface
    pos = sim.X0[0] + f.magnet_x[:, None] + sim.sc.speed * t[None, :] - x0
    exact = np.array([float(point_load_static_response(pr, pos[:, k], f.magnet_weight, pr.length / 2)[0][0])
                      if np.any((pos[:, k] > 0) & (pos[:, k] < pr.length)) else 0.0
                      for k in range(0, len(t), 50)])
    got = base_case["span1.mid.static_deflection"][::50]
    assert np.max(np.abs(got - exact)) < 5e-3 * np.max(exact)
    # the static magnet forces carry the whole vehicle
    p = default_params()
    W = (p["vehicle.cabin.mass"] + p["vehicle.n_bogies"] * p["vehicle.bogie.mass"]) * p["vehicle.gravity"]
    assert f.magnet_weight.sum() == pytest.approx(W, rel=1e-12)


def test_summaries_are_consistent_with_channels(base_case):
    s = base_case.summary
    mid = base_case["span1.mid.deflection"]
    assert s["girder_midspan_deflection_max_m"] == pytest.approx(mid.max(), rel=1e-12)
    gaps = np.array([base_case[n] for n in base_case.names(".gap") if ".sensor" in n])
    assert s["gap_deviation_max_m"] == pytest.approx(np.abs(gaps).max(), rel=1e-12)
    z_o = default_params()["vehicle.magnet.nominal_gap"]
    assert s["gap_min_m"] == pytest.approx(z_o + gaps.min(), rel=1e-12)
    assert s["impact_factor_deflection"] == pytest.approx(
        mid.max() / base_case["span1.mid.static_deflection"].max() - 1, rel=1e-9)
    assert set(base_case.units.values()) <= {"m", "A", "N", "m/s^2", "rad/s^2", "N*m", "rad"}


# --------------------------------------------------------------------------- equilibrium
def test_static_equilibrium_on_a_span(short):
    """A levitated vehicle at rest on the span (V = 0 in the coupled right-hand side):
    the magnets carry exactly the vehicle's weight, and the girder's deflection is the
    beam's static deflection under those magnet forces."""
    sim = Simulation(short.scenario(**{"irregularity.grade": "none"}))
    cm = sim.coupled_model()
    x_mid = float(sim.layout.span_starts[0] + sim.layout.spans[0].length / 2)
    P = cm.parameter_vector(0.0, [x_mid], sim.modal_parameters)
    X = ca.SX.sym("X", cm.n_state)
    f = ca.Function("f", [X], [cm.rhs(X, 0.0, np.zeros(cm.nu), P)])
    J = np.array(ca.Function("J", [X], [ca.jacobian(f(X), X)])(np.zeros(cm.n_state)))
    r0 = np.array(f(np.zeros(cm.n_state))).ravel()
    Xs = np.linalg.solve(J, -r0)
    assert np.max(np.abs(J @ Xs + r0)) < 1e-8 * np.max(np.abs(r0))
    nx, nm = cm.nx, cm.nm
    xv, q = Xs[:nx], Xs[nx:nx + nm]
    Q, u = cm.vehicle_loads(xv, x_mid, x_mid, q, np.zeros(nm), np.zeros(cm.nu),
                            cm.girder_parameters(0.0, sim.modal_parameters))
    m = sim.model
    Fz = sim.iface.magnet_weight + m.C[sim.iface.out_force_z] @ xv + m.D[sim.iface.out_force_z] @ np.array(u).ravel()
    p = m.params
    weight = p["vehicle.gravity"] * (p["vehicle.cabin.mass"] + p["vehicle.n_bogies"] * p["vehicle.bogie.mass"])
    assert Fz.sum() == pytest.approx(weight, rel=1e-9)
    # girder: the 10 vertical modes under these forces against the closed-form beam
    pr = sim.layout.spans[0]
    x_local = x_mid + sim.iface.magnet_x - float(sim.layout.span_starts[0])
    w_exact = float(point_load_static_response(pr, x_local, Fz, pr.length / 2)[0][0])
    phi, _, _ = sim.layout.shapes(np.array([x_mid]), "vertical")
    w_modal = float(phi[0] @ q[:phi.shape[1]])
    assert w_modal == pytest.approx(w_exact, rel=3e-3)
    # lateral: no lateral load at rest, so no lateral deflection and no twist
    assert np.max(np.abs(q[phi.shape[1]:])) < 1e-12


def test_one_kinematic_map_for_gaps_and_loads(short):
    """The modal loads are the transpose of the map that gives the rails' motion at the
    magnets: dQ/dx_vehicle = (d u_magnets / d q)^T (dF/dx_vehicle), vertical and lateral
    (action = -reaction at every magnet, through one matrix)."""
    sim = Simulation(short.scenario(**{"irregularity.grade": "none"}))
    cm = sim.coupled_model()
    f = sim.iface
    xs = ca.SX.sym("x", cm.nx)
    q = ca.SX.sym("q", cm.nm)
    x_at = float(sim.layout.span_starts[0] + 7.3)
    gp = cm.girder_parameters(0.0, sim.modal_parameters)
    Q, u = cm.vehicle_loads(xs, x_at, x_at, q, np.zeros(cm.nm), np.zeros(cm.nu), gp)
    dQdx = np.array(ca.Function("a", [xs, q], [ca.jacobian(Q, xs)])(0, 0))
    mag_rows = list(f.in_mag_z) + list(f.in_mag_y)
    G = np.array(ca.Function("b", [xs, q], [ca.jacobian(u[mag_rows], q)])(0, 0))
    Cf = sim.model.C[list(f.out_force_z) + list(f.out_force_y)]
    assert np.abs(G).max() > 1e-3 and np.abs(dQdx).max() > 0  # mass-normalised shapes: phi ~ sqrt(2 / (m L))
    np.testing.assert_allclose(dQdx, G.T @ Cf, atol=1e-9 * np.abs(dQdx).max())


@pytest.mark.parametrize("coupling", ["consistent", "paper"])
def test_block_products_are_the_straight_rail_map(short, coupling):
    """The compiled kernel's rail motion and modal loads, from the dense blocks of the rows
    (one product function per block shape, shared by the units and families of that shape),
    equal the straight composition the coupled analysis reads (``rail_terms``: the unrolled
    products, the load maps transposed) to rounding, on two spans with the vehicle over the
    support between them (both units loaded), for both torsion couplings."""
    sim = Simulation(short.scenario(**{"irregularity.grade": "none", "layout.n_spans": 2}),
                     default_params().with_overrides({"guideway.torsion_coupling": coupling}))
    cm, f, m = sim.coupled_model(), sim.iface, sim.model
    assert cm.vmodes.n_units == 2
    per_unit = [sorted((len(b[3]), b[1] - b[0]) for b in cm.blocks if b[2] == u) for u in (0, 1)]
    assert per_unit[0] == per_unit[1] and len(per_unit[0]) == 3  # vertical, lateral, torsion: alike per unit
    assert sum(len(b[3]) * (b[1] - b[0]) for b in cm.blocks) == cm.vehicle_kinematics.sparsity_out(0).nnz()
    rng = np.random.default_rng(3)
    x, q, qd = rng.normal(0, 1e-3, cm.nx), rng.normal(0, 1e-3, cm.nm), rng.normal(0, 1e-2, cm.nm)
    V, x_at = 70.0, float(sim.layout.span_starts[1]) + 0.4
    modal = sim.modal_parameters
    Q, u = (np.array(v).ravel() for v in cm.vehicle_loads(x, x_at, x_at, q, qd, np.zeros(cm.nu),
                                                          cm.girder_parameters(V, modal)))
    prm = {k: ca.DM(np.reshape(modal[k], -1)) for k in ("start", "length", "H_g", "shape_data")}
    rz_m, ry_m, rz_s, rzd_s, acc_s, load_z, load_y = (np.array(ca.DM(e)) for e in rail_terms(
        f, cm.vmodes, coupling, V, x_at, x_at, ca.DM(q), ca.DM(qd), ca.DM.zeros(cm.nm), prm))
    for rows, ref in ((f.in_mag_z, rz_m), (f.in_mag_y, ry_m), (f.in_sen_z, rz_s), (f.in_sen_zd, rzd_s),
                      (f.in_sen_zdd, acc_s)):
        assert np.abs(ref).max() > 0
        np.testing.assert_allclose(u[list(rows)], ref.ravel(), rtol=1e-12, atol=1e-14 * np.abs(ref).max())
    F = m.C @ x + m.D @ u
    Fz, Fy = f.magnet_weight + F[list(f.out_force_z)], F[list(f.out_force_y)]
    ref = load_z.T @ Fz + load_y.T @ Fy
    np.testing.assert_allclose(Q, ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())


# --------------------------------------------------------------------------- convergence
@pytest.fixture(scope="module")
def short_runs(short):
    out = {}
    for dt in (0.0005, 0.00025):
        out[dt] = run(short.scenario(dt_s=dt))
    return out


@pytest.mark.parametrize("key", ["girder_midspan_deflection_max_m", "girder_midspan_acceleration_max_ms2",
                                 "gap_deviation_max_m", "current_deviation_max_A", "cabin_acceleration_max_ms2",
                                 "impact_factor_moment"])
def test_dt_convergence(short_runs, key):
    """Peak responses at dt and dt/2 agree within 1 % (normal irregularity, 300 km/h)."""
    a, b = short_runs[0.0005].summary[key], short_runs[0.00025].summary[key]
    assert abs(a / b - 1) < 0.01


def test_dt_halving_histories_converge(short_runs):
    """The histories on the common grid agree to well below 1 % of their peak."""
    a, b = short_runs[0.0005], short_runs[0.00025]
    for ch in ("span1.mid.deflection", "vehicle1.bogie1.sensor1.gap", "vehicle1.cabin.acc_z"):
        n = len(a[ch])
        d = np.abs(a[ch] - b[ch][::2][:n]).max() / np.abs(b[ch]).max()
        assert d < 0.01, ch


def test_fourth_order_convergence_through_support_crossings(short):
    """Every support crossing of a magnet or sensor is a step boundary and each step
    decides "on a span" at its middle, so RK4 keeps its order across entry and exit:
    halving dt divides the history error by about 16 (no irregularity, so that the only
    non-smooth events are the crossings; 2D model)."""
    sc = short.scenario(model="2d", **{"irregularity.grade": "none", "output.vehicle_channels": ["gaps", "cabin"]})
    r = {dt: run(sc.replace(dt_s=dt)) for dt in (0.0005, 0.00025, 0.000125)}
    for ch in ("span1.mid.deflection", "vehicle1.bogie1.sensor1.gap", "vehicle1.cabin.acc_z"):
        a, b, c = r[0.0005][ch], r[0.00025][ch][::2], r[0.000125][ch][::4]
        n = len(a)
        e1, e2 = np.abs(a - b[:n]).max(), np.abs(b[:n] - c[:n]).max()
        assert e1 / e2 > 10, (ch, e1, e2)
        assert e1 < 1e-5 * np.abs(c).max()


@pytest.mark.slow
@pytest.mark.cvodes
def test_rk4_matches_adaptive_cvodes(short):
    """The compiled fixed-step path against the CVODES reference path (whole coupled
    system at once, adaptive, rtol 1e-8) on the 2D model over the span: peaks within
    0.5 %, histories within 1 % of their peak."""
    sc = short.scenario(model="2d", **{"irregularity.grade": "normal", "output.vehicle_channels": ["gaps", "cabin"]})
    a = run(sc)
    b = run(sc.replace(integrator="cvodes"))
    for key in ("girder_midspan_deflection_max_m", "gap_deviation_max_m", "cabin_acceleration_max_ms2",
                "girder_midspan_acceleration_max_ms2"):
        assert abs(a.summary[key] / b.summary[key] - 1) < 0.005, key
    for ch in ("span1.mid.deflection", "span1.quarter.bending_moment", "vehicle1.bogie1.sensor1.gap"):
        assert np.abs(a[ch] - b[ch]).max() < 0.01 * np.abs(b[ch]).max(), ch


def test_ground_solver_equals_compiled_step(short):
    """On the ground the exact discrete RK4 map (modal coordinates) and the compiled
    coupled RK4 step (vehicle far from any span) give the same trajectory."""
    sim = Simulation(short.scenario())
    cm = sim.coupled_model()
    n = 400
    h = sim.sc.dt_s
    U = sim.inputs(0.5 * h * np.arange(2 * n + 1))
    g = GroundSolver(sim.model, h, cm.rec_rows)
    x_end, Y = g.run(np.zeros(cm.nx), U[:, 0:-1:2], U[:, 1::2], U[:, 2::2])
    ch = cm.chunk(n)
    P = cm.parameter_vector(sim.sc.speed, [-1e7], sim.modal_parameters)
    X0 = np.zeros(cm.n_state)
    Xe, Y2, _ = ch(X0, h * np.arange(n)[None, :], np.full((1, n), h), U[:, 0:-1:2], U[:, 1::2], U[:, 2::2], P)
    assert np.abs(Y).max() > 0
    np.testing.assert_allclose(np.array(Y2), Y, atol=1e-9 * np.abs(Y).max())
    np.testing.assert_allclose(np.array(Xe).ravel()[:cm.nx], x_end, atol=1e-9 * np.abs(x_end).max())



def test_padding_steps_leave_the_state_and_split_calls_equal_one():
    """A segment's last compiled call is padded with steps of h = 0 (whole blocks of them
    take the girder-alone case, no vehicle evaluated): 64 steps of the 2D vehicle moving
    over the base-case span, with random rail inputs, give the same end state and records
    as one call of 64 steps when taken as two calls of 21 and 43 steps, each padded to 64
    (the split falls inside a block, which must then run its 5 real steps).  The first
    call's 21 records are those of the whole call bit for bit; the second call starts its
    rows at 21 h instead of 20 h + h, so it agrees to 1e-12 of each record's peak."""
    sim = Simulation(load_scenario(overrides={"scenario.model": "2d"}))
    h, n, k = sim.sc.dt_s, 64, 21
    cm = coupled_model(sim.model, 1, sim.modes, sim.p["guideway.torsion_coupling"],
                       ("bogie1.sensor1.gap", "bogie1.loop1.current"), 0)
    P = cm.parameter_vector(sim.sc.speed, [float(sim.layout.span_starts[0]) + 6.0], sim.modal_parameters)
    rng = np.random.default_rng(5)
    U = [1e-4 * rng.standard_normal((sim.model.n_inputs, n)) for _ in range(3)]
    chunk = cm.chunk(n, compiled=False)
    t = h * np.arange(n)[None, :]
    X_all, Y_all, G_all = (np.asarray(a) for a in chunk(cm.static_state(P), t, np.full((1, n), h), *U, P))

    def part(X, j0, m):  # steps j0 .. j0 + m - 1, then n - m padding steps
        tt, hh = np.zeros((1, n)), np.zeros((1, n))
        tt[0, :m], hh[0, :m] = t[0, j0:j0 + m], h
        Us = [np.pad(u[:, j0:j0 + m], ((0, 0), (0, n - m))) for u in U]
        return (np.asarray(a) for a in chunk(X, tt, hh, *Us, P))

    X1, Y1, G1 = part(cm.static_state(P), 0, k)
    X2, Y2, G2 = part(X1, k, n - k)
    assert np.array_equal(Y1[:, :k], Y_all[:, :k]) and np.array_equal(G1[:, :k], G_all[:, :k])
    assert np.abs(Y_all).max(axis=1).min() > 0 and np.abs(X_all - cm.static_state(P)[:, None]).max() > 0
    for got, ref in ((Y2[:, :n - k], Y_all[:, k:]), (G2[:, :n - k], G_all[:, k:]), (X2, X_all)):
        scale = np.abs(ref).max(axis=1, keepdims=True)
        assert np.all(np.abs(got - ref) <= 1e-12 * scale + 1e-300), (np.abs(got - ref) / scale).max()

def test_uncompiled_path_gives_the_same_result(short):
    sc = short.scenario(model="2d", **{"output.vehicle_channels": ["gaps"]})
    a = Simulation(sc, compiled=True).run()
    b = Simulation(sc, compiled=False).run()
    for ch in ("span1.mid.deflection", "vehicle1.bogie1.sensor1.gap"):
        np.testing.assert_allclose(a[ch], b[ch], rtol=0, atol=1e-10 * np.abs(a[ch]).max())


# --------------------------------------------------------------------------- trains
def test_train_on_rigid_track_is_time_invariant(short):
    """On a rigid track every vehicle sees the same profile: vehicle 2 repeats vehicle 1
    exactly, delayed by d_v / V (chosen as a whole number of steps)."""
    V = 300 / 3.6
    sc = short.scenario(n_vehicles=3, vehicle_spacing_m=300 * V * 0.0005, **{"layout.rigid_track": True,
              "layout.run_in_m": 80.0, "output.vehicle_channels": ["gaps", "cabin"]})
    r = run(sc)
    for ch in ("bogie1.sensor1.gap", "cabin.acc_z"):
        a, b, c = (r[f"vehicle{i}.{ch}"] for i in (1, 2, 3))
        assert np.abs(a).max() > 0
        np.testing.assert_allclose(b[300:], a[:-300], atol=1e-9 * np.abs(a).max())
        np.testing.assert_allclose(c[600:], a[:-600], atol=1e-9 * np.abs(a).max())


@pytest.mark.slow
def test_two_vehicles_load_the_girder_by_superposition_when_light(short):
    """Two vehicles 30 m apart: when one is centred on the 25 m span the other is off it,
    so the static midspan peak equals the one-vehicle peak; and vehicle 1 is not affected
    by vehicle 2 until vehicle 2 reaches the span (the girder is their only link)."""
    one = run(short.scenario(**{"irregularity.grade": "none", "output.vehicle_channels": ["gaps"]}))
    two = run(short.scenario(n_vehicles=2, vehicle_spacing_m=30.0, **{"irregularity.grade": "none",
                                                              "output.vehicle_channels": ["gaps"]}))
    s1, s2 = one["span1.mid.static_deflection"], two["span1.mid.static_deflection"]
    assert s2.max() == pytest.approx(s1.max(), rel=1e-12)
    n = np.searchsorted(two["vehicle2.position"], 10.0 - 1.0)  # 1 m before its first sensor is on the span
    assert 400 < n < len(one.time)
    np.testing.assert_allclose(two["vehicle1.bogie1.sensor1.gap"][:n], one["vehicle1.bogie1.sensor1.gap"][:n],
                               atol=1e-12)


# --------------------------------------------------------------------------- results
def test_interrupted_run_keeps_the_finished_part(short):
    sim = Simulation(short.scenario(**{"output.vehicle_channels": ["gaps"]}))
    calls = [0]

    def stop(frac):
        calls[0] += 1
        if frac > 0.4:
            raise KeyboardInterrupt

    r = sim.run(on_progress=stop)
    assert not r.complete and "interrupted" in r.messages[0]
    assert 0 < len(r.time) < sim.n_steps
    assert np.abs(r["vehicle1.bogie1.sensor1.gap"]).max() > 0


def test_exports_round_trip(base_case, tmp_path):
    df = base_case.to_pandas()
    assert df.shape == (len(base_case.time), len(base_case.channels))
    assert df.attrs["units"]["span1.mid.deflection"] == "m"
    p = base_case.to_npz(tmp_path / "r.npz")
    r2 = SimulationResult.from_npz(p)
    np.testing.assert_array_equal(r2["span1.mid.deflection"], base_case["span1.mid.deflection"])
    assert r2.params["vehicle.cabin.mass"] == base_case.params["vehicle.cabin.mass"]
    assert r2.version == base_case.version
    c = base_case.to_csv(tmp_path / "r.csv")
    lines = c.read_text().splitlines()
    assert lines[0].startswith("time_s,") and "span1.mid.deflection [m]" in lines[0].split(",")  # plain CSV
    data = np.loadtxt(c, delimiter=",", skiprows=1)
    assert data.shape == (len(base_case.time), len(base_case.channels) + 1)
    fig = base_case.plot()
    assert len(fig.axes) == 6


def test_record_every_decimates_but_summaries_use_every_step(base_case):
    r = run(load_scenario(overrides={"scenario.output.record_every": 10}))
    assert len(r.time) == math.ceil(len(base_case.time) / 10)
    np.testing.assert_array_equal(r["span1.mid.deflection"], base_case["span1.mid.deflection"][::10])
    assert r.summary["girder_midspan_deflection_max_m"] == base_case.summary["girder_midspan_deflection_max_m"]


# --------------------------------------------------------------------------- bad input
def test_negative_speed():
    with pytest.raises(ParameterError, match=r"scenario.speed_kmh.*-10.*>= 0"):  # 0 is a parked run
        load_scenario(overrides={"scenario.speed_kmh": -10.0})


def test_zero_spans():
    with pytest.raises(ParameterError, match=r"scenario.layout.n_spans.*0.*at least 1"):
        load_scenario(overrides={"scenario.layout.n_spans": 0})


def test_dt_above_rk4_limit(short):
    with pytest.raises(SimulationError, match=r"scenario.dt_s.*0.002.*stability limit"):
        Simulation(short.scenario(dt_s=0.002))


def test_rk4_limit_is_the_stability_boundary():
    lam = np.array([-1.0 + 0j, -10 + 30j])
    h = rk4_step_limit(lam)
    gain = lambda z: abs(1 + z + z * z / 2 + z ** 3 / 6 + z ** 4 / 24)
    assert max(gain(l * h) for l in lam) <= 1 + 1e-9
    assert max(gain(l * h * 1.001) for l in lam) > 1
    assert rk4_step_limit(np.array([-1.0])) == pytest.approx(2.785293563, rel=1e-6)


def test_overlapping_vehicles(short):
    with pytest.raises(SimulationError, match=r"vehicle_spacing_m.*10.0.*overlap"):
        Simulation(short.scenario(n_vehicles=2, vehicle_spacing_m=10.0))


def test_unstable_controller(short):
    p = default_params().with_overrides({"controller.k1": -2.0e4})
    with pytest.raises(SimulationError, match=r"unstable.*spectral abscissa"):
        Simulation(short.scenario(), p)


def test_unknown_vehicle_channel(short):
    with pytest.raises(ParameterError, match=r"vehicle_channels.*'bogie9.gap'"):
        Simulation(short.scenario(**{"output.vehicle_channels": ["bogie9.gap"]}))


def test_gap_contact_is_flagged(short, base_case):
    """A run whose gap reaches zero is marked physically invalid with time and place:
    here a very soft girder (E / 50) at 300 km/h."""
    p = default_params().with_overrides({"guideway.elastic_modulus": default_params()["guideway.elastic_modulus"] / 50})
    r = run(short.scenario(**{"output.vehicle_channels": ["gaps"]}), p)
    if r.summary["gap_min_m"] > 0 and r.summary["gap_max_m"] < 0.016:
        pytest.fail(f"expected the soft girder to break the gap limits, got {r.summary['gap_min_m']}")
    assert r.summary["physically_valid"] is False
    assert any("physically invalid" in m and "t = " in m and "position" in m for m in r.messages)


# --------------------------------------------------------------------------- interrupts
_CHILD = r"""
import json, signal, sys
from maglev_ctrl.config.scenario import load_scenario
from maglev_ctrl.simulation.simulate import Simulation
sc = load_scenario(sys.argv[1], json.loads(sys.argv[3]))
sim = Simulation(sc)
started = []
def report(frac):
    if not started:
        started.append(1)
        print("RUNNING", flush=True)
res = sim.run(on_progress=report)
signal.signal(signal.SIGINT, signal.SIG_IGN)  # the run has returned: saving is not interrupted
res.to_npz(sys.argv[2])
print("SAVED", res.complete, flush=True)
"""


@pytest.mark.slow
def test_sigint_keeps_every_finished_step(tmp_path, short):
    """SIGINT at random moments of a 10-vehicle run in a child process: the run returns
    normally, the saved result holds samples, its time axis ends where the summary's
    simulated_time_s says, and every stored sample equals the uninterrupted run's."""
    import json
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    from maglev_ctrl.config.params import models_dir

    path = str(models_dir() / "train_sec53.toml")
    overrides = short.overrides()
    sc = load_scenario(path, overrides)
    root = str(Path(__file__).resolve().parents[1])  # this checkout first, then the caller's path
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)}
    ref = Simulation(sc).run()  # also puts the compiled code in the cache
    h, every = sc.dt_s, sc.record_every
    rng = np.random.default_rng(20261214)
    delays = rng.uniform(0.02, 0.6, 6) * ref.timing["run_s"]
    interrupted = 0
    for k, delay in enumerate(delays):
        out = tmp_path / f"run{k}.npz"
        child = subprocess.Popen([sys.executable, "-c", _CHILD, path, str(out), json.dumps(overrides)],
                                 stdout=subprocess.PIPE, text=True, env=env)
        assert child.stdout.readline().strip() == "RUNNING"
        time.sleep(delay)
        child.send_signal(signal.SIGINT)
        rest, _ = child.communicate(timeout=600)
        assert child.returncode == 0, f"child exited with {child.returncode} after a SIGINT at {delay:.2f} s"
        assert rest.startswith("SAVED"), rest
        r = SimulationResult.from_npz(out)
        n = len(r.time)
        assert n > 0
        if r.complete:
            assert n == len(ref.time)
        else:
            interrupted += 1
            assert r.summary["interrupted"] is True
        T = r.summary["simulated_time_s"]
        assert r.time[-1] <= T + 1e-12 and T <= r.time[-1] + every * h + 1e-12
        assert set(r.channels) == set(ref.channels)
        for name, v in r.channels.items():
            assert np.array_equal(v, ref.channels[name][:n]), name
    assert interrupted >= 4


# --------------------------------------------------------------------------- pre-run checks
@pytest.mark.parametrize("override", [{"dt_s": 1e-8}, {"speed_kmh": 0.001}, {"n_vehicles": 1000}])
def test_check_run_refuses_runs_that_cannot_fit_in_memory(override):
    """Configurations whose arrays need hundreds of GiB are refused before anything is
    built, with the estimate and what to change."""
    import time

    from maglev_ctrl.simulation.plan import check_run

    t0 = time.perf_counter()
    with pytest.raises(SimulationError, match=r"needs about [0-9.e+]+ GiB.*record_every"):
        check_run(load_scenario(overrides={f"scenario.{k}": v for k, v in override.items()}))
    assert time.perf_counter() - t0 < 30


def test_memory_estimate_covers_the_stored_histories(base_case):
    """The estimate is at least the bytes of the histories the run really returns."""
    from maglev_ctrl.simulation.plan import check_run

    plan = check_run()
    stored = base_case.time.nbytes + sum(v.nbytes for v in base_case.channels.values())
    assert stored <= plan.memory_bytes <= 20 * stored


# --------------------------------------------------------------------------- mode providers
class _DirectSineSpan:
    """A mode provider written independently of the analytic one: the same simply supported
    span, its shapes by one sine/cosine call per mode (no recurrence), as a separate class
    (so the kernel is built from the protocol, not from GirderProperties)."""

    def __init__(self, props):
        self.p = props
        self.length, self.H_g = props.length, props.H_g

    def mode_specs(self, families):
        return self.p.mode_specs(families)

    def shape_data(self):
        return np.array([math.sqrt(2 / (self.p.mass_per_length * self.length)),
                         math.sqrt(2 / (self.p.torsional_inertia_per_length * self.length))])

    def section_shapes(self, ops, xi, length, data, specs, orders):
        out = {o: ([], [], []) for o in orders}
        for sp in specs:
            k = sp.label * math.pi / length
            c = data[1] if sp.family == "torsion" else data[0]
            comp = {"vertical": 0, "lateral": 1, "torsion": 2}[sp.family]
            vals = {0: c * ops.sin(k * xi), 1: c * k * ops.cos(k * xi), 2: -c * k * k * ops.sin(k * xi)}
            for o in orders:
                for j in range(3):
                    out[o][j].append(vals[o] if j == comp else None)
        return out

    def stiffness(self):
        return self.p.stiffness()

    def structure_key(self):
        return self.p.structure_key()


def test_any_mode_provider_runs_in_the_simulation(short):
    """A guideway of another provider class, with its own shape code, gives the analytic
    provider's run to rounding (3D, compiled and uncompiled alike: the simulation reads
    only the provider protocol)."""
    from maglev_ctrl.guideway.layout import Ground, Layout, Span

    sc = short.scenario(**{"output.vehicle_channels": ["gaps"]})
    ref = Simulation(sc, compiled=False)
    lay = ref.layout
    other = Layout([Ground(lay.span_starts[0]), *(Span(_DirectSineSpan(u)) for u in lay.spans),
                    Ground(lay.total_length - lay.span_end(lay.n_spans - 1))])
    new = Simulation(sc, compiled=False, layout=other)
    assert new.coupled_model() is not ref.coupled_model()
    a, b = ref.run(), new.run()
    for name in ("vehicle1.bogie1.sensor1.gap", "span1.mid.deflection", "span1.mid.twist", "span1.mid.bending_moment"):
        scale = np.abs(a[name]).max()
        assert scale > 0
        np.testing.assert_allclose(b[name], a[name], rtol=0, atol=1e-10 * scale)


def test_invalid_gap_message_gives_the_position_of_that_vehicle(short):
    """A contact of vehicle 3's gap is reported at vehicle 3's position (its first sensor:
    X0_3 + x_sensor + V t), not at vehicle 1's."""
    from maglev_ctrl.simulation.assemble import summarize
    from maglev_ctrl.simulation.plan import check_run

    plan = check_run(short.scenario(n_vehicles=3, vehicle_spacing_m=30.0))
    z_o = plan.p["vehicle.magnet.nominal_gap"]
    stats = {"vehicle1.bogie1.sensor1.gap": [1e-4, -1e-4, 0.5, 0.5],
             "vehicle3.bogie1.sensor1.gap": [1e-4, -1.5 * z_o, 0.5, 1.0]}
    messages: list[str] = []
    S = summarize(plan, stats, messages, plan.n_steps, False)
    assert not S["physically_valid"]
    expected = plan.X0[2] + plan.x_first_sensor + plan.sc.speed * 1.0
    assert expected == pytest.approx(plan.sc.speed - 60.0)
    assert f"vehicle 3 position {expected:.2f} m" in messages[0]
