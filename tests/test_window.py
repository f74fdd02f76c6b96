"""Girder windows: a coupled segment integrates only the units its vehicles touch, the
other modes take the same RK4 steps unloaded, so a windowed run equals the run of every
mode in the kernel; and one compiled kernel serves every layout of one span type."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from maglev_ctrl.guideway.modal import on_unit
from maglev_ctrl.simulation.codegen import compiler_available
from maglev_ctrl.simulation import kernel
from maglev_ctrl.simulation.kernel import coupled_model
from maglev_ctrl.simulation.plan import check_run
from maglev_ctrl.simulation.run_loop import FAR
from maglev_ctrl.simulation.simulate import Simulation
from maglev_ctrl.simulation.timeline import Timeline
from maglev_ctrl.simulation.window import FreeRK4, GirderWindow, uniform_units

ROOT = Path(__file__).resolve().parents[1]


def test_free_rk4_is_the_stepwise_rk4_of_each_mode():
    """The eigen-coordinate form of the unloaded RK4 steps against classical RK4 written
    out stage by stage on ``(q, q')`` (steps of unequal length, as at support crossings;
    omega h up to 2.5, near the scheme's limit): agreement to 1e-12 of the initial size."""
    rng = np.random.default_rng(3)
    omega = np.array([30.0, 500.0, 2400.0, 4900.0])
    zeta = np.array([0.0, 0.02, 0.05, 0.3])
    q0, v0 = rng.normal(size=4), 100 * rng.normal(size=4)
    hs = np.full(300, 5e-4)
    hs[[7, 8, 120, 121]] = [1e-4, 4e-4, 3.3e-4, 1.7e-4]
    q, v = q0.copy(), v0.copy()
    Q, QDD = [], []

    def f(q, v):
        return v, -2 * zeta * omega * v - omega ** 2 * q

    for h in hs:
        Q.append(q.copy())
        QDD.append(f(q, v)[1])
        k1 = f(q, v)
        k2 = f(q + h / 2 * k1[0], v + h / 2 * k1[1])
        k3 = f(q + h / 2 * k2[0], v + h / 2 * k2[1])
        k4 = f(q + h * k3[0], v + h * k3[1])
        q = q + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        v = v + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    qe, ve, Qf, QDDf = FreeRK4(omega, zeta).run(q0, v0, hs)
    scale = np.abs(q0).max(), np.abs(v0).max()
    np.testing.assert_allclose(Qf, np.array(Q).T, rtol=0, atol=1e-12 * scale[0])
    np.testing.assert_allclose(qe, q, rtol=0, atol=1e-12 * scale[0])
    np.testing.assert_allclose(ve, v, rtol=0, atol=1e-12 * scale[1])
    np.testing.assert_allclose(QDDf, np.array(QDD).T, rtol=0, atol=1e-12 * np.abs(QDD).max())


def test_window_modes_are_the_layouts_modes_on_its_units(short):
    """A window's sub-model holds exactly the modes of its units, with their frequencies,
    and its index and free lists partition the layout's modes."""
    plan = check_run(short.scenario(**{"layout.n_spans": 4}))
    win = GirderWindow(plan.modes, 1, 2)
    assert win.sub.n_modes == 60 and len(win.index) == 60
    assert sorted(np.concatenate([win.index, win.free])) == list(range(plan.modes.n_modes))
    assert {plan.modes.modes[i].span for i in win.index} == {1, 2}
    np.testing.assert_array_equal(win.sub.omegas, plan.modes.omegas[win.index])
    with pytest.raises(ValueError, match="the layout has 4 units"):
        GirderWindow(plan.modes, 3, 2)


@pytest.mark.parametrize("n_vehicles", [1, 10])
def test_every_touched_unit_is_in_the_segments_window(short, n_vehicles):
    """Geometry of the windows on 10 spans (3D vehicle, 40 km/h; a 10-vehicle train): at
    both ends and the middle of every step of every coupled segment, each magnet and
    sensor of each vehicle of the segment is on no span or on one inside the segment's
    window; the window has 2 units for one vehicle and every segment of a uniform layout
    has the same window structure."""
    plan = check_run(short.scenario(speed_kmh=40.0, n_vehicles=n_vehicles, vehicle_spacing_m=12.1,
                                    **{"layout.n_spans": 10}))
    tl, lay, iface = plan.timeline, plan.layout, plan.iface
    offs = np.concatenate([iface.magnet_x, iface.sensor_x])
    assert tl.window_units == 2 if n_vehicles == 1 else tl.window_units < lay.n_spans
    assert len({GirderWindow(plan.modes, s.first_unit, tl.window_units).structure_key()
                for s in tl.segments}) == 1
    covered = 0
    for seg in tl.segments:
        t = np.arange(seg.n0, seg.n1 + 0.5, 0.5) * tl.h
        for i in seg.active:
            x = tl.X0[i] + offs[:, None] + tl.speed * t[None, :]
            for u in range(lay.n_spans):
                on = on_unit(x, lay.span_starts[u], lay.spans[u].length).astype(bool)
                inside = seg.first_unit <= u < seg.first_unit + tl.window_units
                assert inside or not on.any(), (seg, i, u)
                covered += int(on.sum())
    assert covered > 0
    # the segments tile the steps from the first vehicle window's start to the last one's end
    assert all(a.n1 == b.n0 for a, b in zip(tl.segments[:-1], tl.segments[1:]))
    assert tl.segments[0].n0 == min(a for a, _ in tl.windows) and tl.segments[-1].n1 == max(b for _, b in tl.windows)


def _all_modes(sim: Simulation) -> Simulation:
    """The same simulation with one window of every unit (every mode in the kernel)."""
    p = sim.plan
    p.timeline = Timeline.of(p.layout, p.iface, p.X0, p.sc.speed, p.sc.dt_s, p.n_steps, min_window=p.layout.n_spans)
    return sim


@pytest.mark.parametrize("model, n_vehicles, n_spans", [("2d", 2, 4), pytest.param("3d", 1, 3, marks=pytest.mark.slow)])
def test_windowed_run_equals_the_all_modes_run(short, model, n_vehicles, n_spans):
    """Normal irregularity at 300 km/h, the 3D vehicle over three spans (2-unit windows)
    and two 2D vehicles 30 m apart over four (3-unit windows): the windowed run and the
    run with every mode in the kernel agree in every girder and vehicle channel to 1e-10
    of the channel's largest value."""
    sc = short.scenario(model=model, n_vehicles=n_vehicles, vehicle_spacing_m=30.0,
                        **{"layout.n_spans": n_spans, "output.vehicle_channels": ["gaps", "currents", "cabin"]})
    win, ref = Simulation(sc), _all_modes(Simulation(sc))
    assert win.plan.timeline.window_units == n_spans - 1
    assert len({s.first_unit for s in win.plan.timeline.segments}) == 2
    assert ref.plan.timeline.window_units == ref.plan.timeline.vehicle_units == n_spans
    assert win.plan.timeline.vehicle_units == 2
    # two vehicles in a 3-unit window: each slot evaluates its own 2 units only
    assert {cm.vehicle_units for _, cm, _ in win.window_kernels().values()} == {None if n_vehicles == 1 else 2}
    a, b = win.run(), ref.run()
    assert a.names() == b.names()
    worst = 0.0
    for name in a.names():
        scale = np.abs(b[name]).max()
        if scale == 0:
            assert np.all(a[name] == 0), name
            continue
        worst = max(worst, np.abs(a[name] - b[name]).max() / scale)
    assert worst <= 1e-10
    for key in ("girder_midspan_deflection_max_m", "gap_deviation_max_m", "cabin_acceleration_max_ms2"):
        assert a.summary[key] == pytest.approx(b.summary[key], rel=1e-10)


@pytest.mark.parametrize("model", ["2d", "3d"])
def test_a_single_span_runs_the_kernel_of_two_with_a_phantom(short, model, monkeypatch):
    """One simple span has a window of two units, the second a phantom behind the vehicle,
    so it runs the kernel of a 10-span layout (the same model hash).  Its compiled step
    runs the first unit alone (the runtime ``present`` flag 0); with the flag forced to 1
    the step of both units runs instead, the phantom in it: its modes stay exactly at rest
    (no point is ever on it, so it carries no load), and every channel of the run agrees
    with the single-unit case to 1e-12 of its largest value (normal irregularity, CasADi's
    virtual machine)."""
    sc = short.scenario(model=model, **{"output.vehicle_channels": ["gaps", "currents", "cabin"]})
    one, ten = Simulation(sc, compiled=False), Simulation(short.scenario(model=model, **{"layout.n_spans": 10}))
    (win, cm, _), = one.window_kernels().values()
    assert win.padded and (win.count, win.width) == (1, 2) and cm.single is not None
    assert win.sub.starts[1] + win.sub.lengths[1] < one.plan.X0.min() + one.plan.iface.extent[0]
    assert {k.model_hash() for _, k, _ in ten.window_kernels().values()} == {cm.model_hash()}
    single = one.run()
    at_rest = []
    from_window = GirderWindow.from_window

    def checked(self, w):
        phantom = np.setdiff1d(np.arange(self.sub.n_modes), self.local)
        at_rest.append(bool(np.all(w[phantom] == 0.0)))
        return from_window(self, w)

    monkeypatch.setattr(GirderWindow, "from_window", checked)
    monkeypatch.setattr(GirderWindow, "runtime_parameters",
                        lambda self: dict(self.sub.runtime_parameters(), present=np.ones(self.width)))
    pair = Simulation(sc, compiled=False).run()
    assert at_rest and all(at_rest)
    assert single.names() == pair.names()
    for name in pair.names():
        scale = np.abs(pair[name]).max()
        assert np.abs(single[name] - pair[name]).max() <= 1e-12 * scale, name


_COUNT = textwrap.dedent("""
    import json, re, sys
    from pathlib import Path
    from maglev_ctrl.config.scenario import load_scenario
    from maglev_ctrl.simulation.codegen import cache_dir
    from maglev_ctrl.simulation.simulate import Simulation
    counts = []
    for ov in json.loads(sys.argv[1]):
        Simulation(load_scenario(overrides=ov), compiled=True).run()
        # coupled-step kernels only (the ground recursion and the irregularity evaluator
        # are compiled once per process structure, whatever the layout)
        counts.append(sum(bool(re.fullmatch(r"maglev_[0-9a-f]{20}_[0-9]+(_n[0-9a-f]{10})?", p.stem)) for p in cache_dir().glob("*.so")))
    print(json.dumps(counts))
""")


@pytest.mark.slow
def test_compiles_once_per_window_structure(tmp_path):
    """Compiled coupled-step kernels in a fresh cache over a run sequence (2D, 300 km/h,
    short run-in/out; every kernel has at least 4 vehicle slots): one span (1 entry), two
    spans, ten spans and two spans at 150 km/h (+0: one span runs the 2-unit window's
    kernel, a phantom beside it), three vehicles on ten spans (3 vehicles on a 4-unit
    window at once: +1, a new window structure) and ten spans again at 250 km/h with three
    vehicles (+0)."""
    if compiler_available() is None:
        pytest.skip("no C compiler: nothing is compiled")
    base = {"scenario.model": "2d", "scenario.layout.run_in_m": 5.0, "scenario.layout.run_out_m": 5.0,
            "scenario.output.vehicle_channels": ["gaps"]}
    runs = [{"scenario.layout.n_spans": 1}, {"scenario.layout.n_spans": 2}, {"scenario.layout.n_spans": 10},
            {"scenario.layout.n_spans": 2, "scenario.speed_kmh": 150.0},
            {"scenario.layout.n_spans": 10, "scenario.n_vehicles": 3, "scenario.vehicle_spacing_m": 30.0},
            {"scenario.layout.n_spans": 10, "scenario.n_vehicles": 3, "scenario.vehicle_spacing_m": 30.0,
             "scenario.speed_kmh": 250.0}]
    env = {**os.environ, "MAGLEV_CTRL_CACHE": str(tmp_path), "PYTHONPATH": str(ROOT)}
    env.pop("MAGLEV_CTRL_NO_COMPILE", None)
    out = subprocess.run([sys.executable, "-c", _COUNT, json.dumps([{**base, **r} for r in runs])], env=env,
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout.strip().splitlines()[-1]) == [1, 1, 1, 1, 2, 2]


_SHARED = textwrap.dedent("""
    import json, re, sys
    import numpy as np
    from maglev_ctrl.config.scenario import load_scenario
    from maglev_ctrl.simulation import simulate
    from maglev_ctrl.simulation.codegen import cache_dir
    runs, out = json.loads(sys.argv[1]), {}
    padded = [simulate.Simulation(load_scenario(overrides=ov), compiled=True).run() for ov in runs]
    out["count"] = sum(bool(re.fullmatch(r"maglev_[0-9a-f]{20}_[0-9]+(_n[0-9a-f]{10})?", p.stem)) for p in cache_dir().glob("*.so"))
    simulate.kernel_slots = lambda slots: slots  # one slot per vehicle on the window, none empty
    exact = [simulate.Simulation(load_scenario(overrides=ov), compiled=True).run() for ov in runs]
    out["error"] = [max(float(np.max(np.abs(a[k] - b[k])) / max(np.max(np.abs(b[k])), 1e-300))
                        for k in b.channels if np.max(np.abs(b[k])) > 0) for a, b in zip(padded, exact)]
    out["same_names"] = [sorted(a.channels) == sorted(b.channels) for a, b in zip(padded, exact)]
    print(json.dumps(out))
""")


@pytest.mark.slow
def test_one_vehicle_and_a_train_share_a_padded_kernel(tmp_path):
    """With the default floor of vehicle slots per kernel (4), the 1-vehicle base case
    (2D) and a 3-vehicle train on the same layout (3 vehicles on the span at once) compile
    one coupled-step library between them, and each run equals the run of a kernel with
    exactly as many slots as vehicles on the window to 1e-12 of each channel's peak: an
    empty slot (``occupied`` 0) puts no load on the girder and does not touch the others."""
    if compiler_available() is None:
        pytest.skip("no C compiler: nothing is compiled")
    base = {"scenario.model": "2d", "scenario.layout.run_in_m": 5.0, "scenario.layout.run_out_m": 5.0}
    runs = [base, {**base, "scenario.n_vehicles": 3, "scenario.vehicle_spacing_m": 12.1}]
    env = {**os.environ, "MAGLEV_CTRL_CACHE": str(tmp_path), "PYTHONPATH": str(ROOT)}
    env.pop("MAGLEV_CTRL_NO_COMPILE", None)
    out = subprocess.run([sys.executable, "-c", _SHARED, json.dumps(runs)], env=env, capture_output=True, text=True,
                         timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["count"] == 1
    assert res["same_names"] == [True, True]
    assert max(res["error"]) <= 1e-12, res["error"]


_HASH = textwrap.dedent("""
    import sys
    from maglev_ctrl.config.scenario import load_scenario
    from maglev_ctrl.simulation.simulate import Simulation
    if sys.argv[1] == "after":  # a model of another window structure built first in the process
        Simulation(load_scenario(overrides={"scenario.model": "2d", "scenario.layout.units": [
            {"type": "continuous", "spans": [25.0, 25.0], "elements_per_span": 10, "n_modes": {"vertical": 7}}]}
        )).coupled_model()
    print(Simulation(load_scenario(overrides={"scenario.model": "2d"})).coupled_model().model_hash())
""")


def test_kernel_name_does_not_depend_on_the_models_built_before():
    """The cache name of a coupled kernel (the hash of its graph) is the same in a fresh
    process and after a model of another window structure was built in the same process:
    the functions the models share (the block products) are named by their content, so a
    kernel is found in the cache whatever ran before it."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MAGLEV_CTRL_NO_COMPILE": "1"}
    names = [subprocess.run([sys.executable, "-c", _HASH, order], env=env, capture_output=True, text=True,
                            timeout=600).stdout.strip().splitlines()[-1] for order in ("fresh", "after")]
    assert len(names[0]) == 20 and names[0] == names[1]


@pytest.mark.parametrize("tau", [0.0, 0.2e-3])
def test_empty_slots_take_no_part_in_a_step(short, monkeypatch, tau):
    """One RK4 step (2D vehicle, one span, 300 km/h, random state and inputs, without and
    with a delay line of 0.2 ms) of a kernel of 4 slots with 2 vehicles (its case for
    any number of occupied slots, every slot behind its flag) against a 2-slot kernel with
    a case of its own for exactly 2 vehicles: the vehicles' and the girder's next state and
    the recorded outputs agree to 1e-13 of their largest value, the empty slots' states
    (buffers included) come out exactly as they went in and their outputs are exactly zero;
    the occupied slots must come first."""
    plan = check_run(short.scenario(model="2d"))
    rng = np.random.default_rng(5)
    out, delay = {}, kernel.delay_capacity(tau, plan.sc.dt_s) if tau else 0
    for K in (2, 4):
        monkeypatch.setattr(kernel, "DEDICATED_COUNTS", 2 if K == 2 else 1)
        cm = kernel.CoupledModel(plan.model, K, plan.modes, "consistent", plan.kernel_outputs, delay)
        assert cm.counts()[-1] == (2 if K == 2 else kernel.ANY_COUNT)
        x0 = plan.modes.starts[0] + np.array([12.5, 4.0] + [FAR] * (K - 2))
        P = cm.parameter_vector(plan.sc.speed, x0, plan.modal_parameters(), None, np.arange(K) < 2)
        X = np.concatenate([rng.normal(size=cm.nx_ext * K) * 1e-3, rng.normal(size=2 * cm.nm) * 1e-4])
        if K == 4:
            X[:2 * cm.nx_ext], X[4 * cm.nx_ext:] = out[2][0][:2 * cm.nx_ext], out[2][0][2 * cm.nx_ext:]
        U = [np.concatenate([u, np.zeros(cm.nu * (K - 2))]) for u in
             (out[2][1] if K == 4 else [rng.normal(size=cm.nu * 2) * 1e-3 for _ in range(3)])]
        W = [kernel.DelayLine(tau, plan.sc.dt_s, delay).weights(
            np.array([0.01]), np.array([plan.sc.dt_s]), np.array([True]))] if delay else []
        Xn, Y, _ = (np.asarray(v).ravel() for v in cm.step(X, 0.01, plan.sc.dt_s, *U, P, *W))
        out[K] = (X, U, Xn, Y)
        if K == 4:
            with pytest.raises(ValueError, match="the occupied slots first"):
                cm.parameter_vector(plan.sc.speed, x0, plan.modal_parameters(), None, [1, 0, 1, 0])
    (_, _, Xn2, Y2), (X4, _, Xn4, Y4) = out[2], out[4]
    nxe, nr = cm.nx_ext, cm.n_rec
    both = np.r_[Xn4[:2 * nxe], Xn4[4 * nxe:]]
    np.testing.assert_allclose(both, Xn2, rtol=0, atol=1e-13 * np.abs(Xn2).max())
    np.testing.assert_array_equal(Xn4[2 * nxe:4 * nxe], X4[2 * nxe:4 * nxe])
    if delay:  # the occupied slots' buffers were pushed
        assert not np.array_equal(Xn4[nxe - cm.n_buf:nxe], X4[nxe - cm.n_buf:nxe])
    np.testing.assert_allclose(Y4[:2 * nr], Y2, rtol=0, atol=1e-13 * np.abs(Y2).max())
    assert np.all(Y4[2 * nr:] == 0.0)


def test_mixed_layout_windows_of_two_structures(short):
    """Three spans, the middle one with 5 vertical modes and 30 m long (2D vehicle, VM):
    the two 2-unit windows have different structures (two kernels), the slots see every
    unit of their window (units not identical), and the run equals the all-modes run to
    1e-10 of every channel's largest value."""
    sc = short.scenario(model="2d", **{"layout.n_spans": 3, "output.vehicle_channels": ["gaps", "cabin"],
                                       "layout.span_overrides": [{}, {"n_modes_vertical": 5, "span_length": 30.0}, {}]})
    win, ref = Simulation(sc, compiled=False), _all_modes(Simulation(sc, compiled=False))
    kernels = win.window_kernels()
    assert len(kernels) == 2 and len({id(cm) for _, cm, _ in kernels.values()}) == 2
    assert {cm.vehicle_units for _, cm, _ in kernels.values()} == {None}
    assert not uniform_units(ref.plan.modes)
    a, b = win.run(), ref.run()
    for name in b.names():
        scale = np.abs(b[name]).max()
        assert np.abs(a[name] - b[name]).max() <= 1e-10 * scale, name
