"""The recording and result assembly of a run (:mod:`maglev_ctrl.simulation.assemble`,
:mod:`maglev_ctrl.simulation.girder_output`): the stored histories and extremes do not
depend on how the run is cut into chunks, the girder channels are the sums of their
recovery rows times the modal histories, and what a process shares between runs (recovery
rows, quasi-static reference, RK4 step limit) gives each run the values it would compute
itself."""

from __future__ import annotations

import numpy as np
import pytest

from maglev_ctrl.guideway.modal import NUMPY
from maglev_ctrl.simulation.assemble import BATCH, Recorder
from maglev_ctrl.simulation.girder_output import GirderOutputs
from maglev_ctrl.simulation.plan import check_run, rk4_step_limit
from maglev_ctrl.simulation.simulate import Simulation


@pytest.fixture(scope="module")
def plan(short):
    """A run of more than three batches of steps (80 m of run-in, 30 m of run-out)."""
    return check_run(short.scenario(**{"irregularity.grade": "none", "layout.run_in_m": 80.0,
                                       "layout.run_out_m": 30.0}))


def _girder(plan) -> GirderOutputs:
    return GirderOutputs(plan.layout, plan.modes, plan.sc.girder_points, plan.p["design_codes.twist_base_length"])


def _outputs(plan, seed: int = 3):
    """Random vehicle outputs (every output the run reads of every vehicle, zero over the first 500
    steps: a vehicle at rest) and modal histories over the plan's steps, with exact repeats
    of values (ties of the extremes)."""
    rng = np.random.default_rng(seed)
    N, nm = plan.n_steps, plan.n_modes
    Y = rng.standard_normal((plan.sc.n_vehicles, len(plan.read_outputs), N)) * 1e-3
    Y[:, :, :500] = 0.0
    Y[:, :, N // 3] = Y[:, :, N // 5]  # the same value at two steps: the earlier one is the extreme's time
    Q, QDD = rng.standard_normal((nm, N)), rng.standard_normal((nm, N))
    return Y, Q, QDD


def _record(plan, Y, Q, QDD, cuts, rest: int = 0) -> Recorder:
    """A recorder fed with the outputs cut at the steps ``cuts``; the girder is at rest (and
    its histories zero) over the first ``rest`` steps."""
    rec = Recorder(plan, _girder(plan).maps())
    edges = [0, *cuts, plan.n_steps]
    for a, b in zip(edges[:-1], edges[1:]):
        for i in range(plan.sc.n_vehicles):
            rec.store_vehicle(i, a, Y[i, :, a:b])
        if b <= rest:
            rec.girder_at_rest(a, b - a)
        else:
            rec.store_girder(a, Q[:, a:b], QDD[:, a:b])
    return rec


def test_histories_and_extremes_do_not_depend_on_the_chunks(plan):
    """One chunk, the coupled kernel's 128-step chunks, uneven chunks from 1 step to more
    than a batch: the same stored histories and extremes (to the bit)."""
    Y, Q, QDD = _outputs(plan)
    N = plan.n_steps
    assert N > 3 * BATCH
    rng = np.random.default_rng(5)
    uneven = np.unique(np.cumsum(rng.integers(1, BATCH + 300, size=N)))
    recs = [_record(plan, Y, Q, QDD, cuts) for cuts in ([], list(range(128, N, 128)), [c for c in uneven if c < N])]
    ref = recs[0]
    for rec in recs[1:]:
        np.testing.assert_array_equal(rec.vehicle, ref.vehicle)
        assert list(rec.girder) == list(ref.girder)
        for name in ref.girder:
            np.testing.assert_array_equal(rec.girder[name], ref.girder[name])
        assert rec.stats == ref.stats
        assert rec.magnets.summary([]) == ref.magnets.summary([])


def test_extremes_and_girder_channels_against_numpy(plan):
    """The extremes are the largest and smallest value of every channel with the time of
    their first occurrence; a girder channel is its recovery row times q (or q''): against
    ``argmax``/``argmin`` and a matrix product (1e-14 of the channel's scale)."""
    Y, Q, QDD = _outputs(plan)
    h = plan.sc.dt_s
    rec = _record(plan, Y, Q, QDD, list(range(128, plan.n_steps, 128)))
    stats = rec.stats
    for r, name in enumerate(plan.record):
        y = Y[0, r]
        assert stats[f"vehicle1.{name}"] == [y.max(), y.min(), np.argmax(y) * h, np.argmin(y) * h]
    for name, (src, row) in _girder(plan).maps().items():
        g = row @ (Q if src == "q" else QDD)
        scale = np.abs(g).max()
        np.testing.assert_allclose(rec.girder[name], g, rtol=0, atol=1e-14 * scale)
        hi, lo, t_hi, t_lo = stats[name]
        assert hi == rec.girder[name].max() and lo == rec.girder[name].min()
        assert (t_hi, t_lo) == (np.argmax(rec.girder[name]) * h, np.argmin(rec.girder[name]) * h)


def test_girder_at_rest_is_recorded_as_zero(plan):
    """A girder at rest over the first steps (no free vibration computed) gives the
    histories and extremes of zero modal histories there."""
    Y, Q, QDD = _outputs(plan)
    rest = 700
    Q[:, :rest], QDD[:, :rest] = 0.0, 0.0
    cuts = [300, rest, 900]
    a, b = _record(plan, Y, Q, QDD, cuts, rest=rest), _record(plan, Y, Q, QDD, cuts)
    for name in b.girder:
        np.testing.assert_array_equal(a.girder[name], b.girder[name])
    assert a.stats == b.stats


def test_recovery_rows_are_shared_by_equal_layouts_and_match_the_modal_model(short):
    """Two runs on equal layouts use one set of recovery rows; a layout with another span
    length gets its own, and every row is the modal model's recovery row (to the bit)."""
    plans = [check_run(short.scenario(**kw)) for kw in ({}, {}, {"layout.span_overrides": [{"span_length": 30.0}]})]
    maps = [_girder(p).maps() for p in plans]
    name = "span1.mid.deflection"
    assert maps[0][name][1] is maps[1][name][1]
    assert not np.array_equal(maps[0][name][1], maps[2][name][1])
    for p, m in zip(plans, maps):
        g = _girder(p)
        for s, f, xi in g.points():
            for q in ("deflection", "bending_moment", "acceleration", "twist"):
                dt, rows = p.modes.recovery_rows(s, [xi], q)
                label = {0.5: "mid", 0.25: "quarter"}[f]
                src, row = m[f"span{s + 1}.{label}.{q}"]
                assert src == ("qdd" if dt == 2 else "q")
                np.testing.assert_array_equal(row, rows[0])


def test_quasi_static_reference_is_shared_but_each_result_owns_its_arrays(short):
    """A second run of the same scenario takes the quasi-static reference the first one
    computed; changing the first result's array does not reach later results; and the
    reference is the modal static deflection ``sum_k F_k w(x_k) / omega^2`` of the loads on
    the span at each time (recomputed here directly)."""
    sc = short.scenario(**{"irregularity.grade": "none"})
    a = Simulation(sc).run()
    b = Simulation(sc).run()
    name = "span1.mid.static_deflection"
    np.testing.assert_array_equal(a[name], b[name])
    peak = float(a[name].max())
    assert peak > 0
    a[name][:] = 0.0
    c = Simulation(sc).run()
    np.testing.assert_array_equal(c[name], b[name])
    plan = check_run(sc)
    iface, modes = plan.model.interface, plan.modes
    start, length = plan.layout.span_starts[0], plan.layout.spans[0].length
    k = int(np.argmax(b[name]))
    x = plan.X0[0] + iface.magnet_x + plan.sc.speed * b.time[k]
    on = (x >= start) & (x < start + length)
    q = modes.static_coordinates(x[on], iface.magnet_weight[on])
    w_mid = modes.shapes(NUMPY, [start + 0.5 * length])[0][0][0]
    assert b[name][k] == pytest.approx(float(w_mid @ q), rel=1e-12)


def test_rebuilt_tabulated_units_share_their_recovery_rows_and_static_reference(short):
    """A continuous unit's FE modes are rebuilt for every run; runs on equal units take
    the recovery rows and the quasi-static reference of the first (by the table's content
    key), the reference equal to the one the first run computed to the bit; other spans get
    their own rows."""
    unit = {"type": "continuous", "spans": [20.0, 20.0], "elements_per_span": 16,
            "n_modes": {"vertical": 4, "lateral": 3, "torsion": 3}}
    sc = short.scenario(**{"irregularity.grade": "none", "layout.units": [unit]})
    plans = [check_run(sc) for _ in range(2)]
    plans.append(check_run(short.scenario(**{"irregularity.grade": "none",
                                             "layout.units": [{**unit, "spans": [20.0, 22.0]}]})))
    assert plans[0].modes.units[0] is not plans[1].modes.units[0]
    maps = [_girder(p).maps() for p in plans]
    name = "span1.mid.deflection"
    assert maps[0][name][1] is maps[1][name][1]
    assert maps[0][name][1] is not maps[2][name][1]
    fresh = Simulation(sc).run()  # the first run on this unit computes its reference
    again = Simulation(sc).run()
    assert fresh.names("static_deflection")
    for n in fresh.names("static_"):
        np.testing.assert_array_equal(again[n], fresh[n])
        assert again[n] is not fresh[n]


def test_rk4_step_limit_of_each_set_of_eigenvalues():
    """The step limit found once per set of eigenvalues is that set's own: for lambda = -1
    the real stability interval of RK4 (2.7853), it scales as 1/|lambda|, and a set's limit
    is the smallest of its members' (1e-12)."""
    one = rk4_step_limit(np.array([-1.0]))
    assert one == pytest.approx(2.785293563, rel=1e-6)
    assert rk4_step_limit(np.array([-4.0])) == pytest.approx(one / 4, rel=1e-12)
    assert rk4_step_limit(np.array([-1.0])) == one
    lam = np.array([-1.0 + 30j, -1.0 - 30j, -0.5, -80.0])
    members = [rk4_step_limit(lam[i:i + 1]) for i in range(len(lam))]
    assert rk4_step_limit(lam) == pytest.approx(min(members), rel=1e-12)
    assert rk4_step_limit(lam[:3]) == pytest.approx(min(members[:3]), rel=1e-12)
    assert rk4_step_limit(lam[:3]) > rk4_step_limit(lam)  # -80 sets the limit of the whole set


def test_numpy_call_gives_the_plain_calls_numbers():
    """A CasADi function called through its buffer (NumPy in, NumPy out) returns exactly
    the plain call's ``.full()`` results, for strided and transposed inputs and a mapped
    (matrix) output; a function with a structurally sparse output keeps the plain call."""
    import casadi as ca

    from maglev_ctrl.simulation.numpy_call import NumpyCall

    x, u, U, p = ca.MX.sym("x", 3), ca.MX.sym("u", 2), ca.MX.sym("U", 2, 5), ca.MX.sym("p", 1, 1)
    step = ca.Function("step", [x, u, p], [ca.sin(x) * p + ca.vertcat(u[0], u[1], u[0] * u[1])])
    acc = step.mapaccum("acc", 5)
    f = ca.Function("f", [x, U, p], [acc(x, U, p), ca.sumsqr(U)], ["x", "U", "p"], ["X", "S"])
    rng = np.random.default_rng(1)
    args = (rng.standard_normal(3), rng.standard_normal((10, 2))[::2].T, np.array([[0.7]]))  # a strided transpose
    plain = [r.full() for r in f(*args)]
    fast = NumpyCall(f)(*args)
    assert len(fast) == 2
    for a, b in zip(plain, fast):
        assert a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="argument U has 6 values; expected 10"):
        NumpyCall(f)(args[0], np.zeros((2, 3)), args[2])
    sparse = ca.Function("g", [x], [ca.vertcat(x[0], ca.MX(1, 1))])
    assert not NumpyCall(sparse).dense
    np.testing.assert_array_equal(NumpyCall(sparse)(np.array([1.0, 2.0, 3.0]))[0], sparse(np.array([1.0, 2, 3])).full())
