"""The fast paths of a run give the numbers of the plain ones: the weighting filter's
response against ``scipy.signal.lsim``, the shared irregularity grids against a fresh
synthesis, the half-modal ground map (compiled recursion and per-mode filters) against
the kernel's full complex map, the grouped irregularity inputs against the analytic
harmonic sum and against one evaluation per point."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy import signal

from maglev_ctrl.analysis import comfort
from maglev_ctrl.config.params import default_params
from maglev_ctrl.config.scenario import load_scenario
from maglev_ctrl.guideway import irregularity as irr
from maglev_ctrl.guideway.taper import TaperedProfile
from maglev_ctrl.simulation.codegen import compiler_available
from maglev_ctrl.simulation.ground_map import HalfModalMap, half_modal_map
from maglev_ctrl.simulation.kernel import GroundSolver, ground_solver
from maglev_ctrl.simulation.simulate import Simulation
from maglev_ctrl.simulation.plan import record_names
from maglev_ctrl.vehicle.model import build_vehicle


@pytest.mark.parametrize("name", ["Wk", "Wd"])
@pytest.mark.parametrize("n, rest", [(2, 0), (3, 0), (1000, 0), (7201, 0), (3, 1), (1000, 999), (7201, 4791)])
def test_weighted_rms_is_lsims(name, n, rest):
    """Same discrete map as lsim (linear interpolation between samples), another summation
    order: the weighted RMS agrees to 1e-13 relative, also for a signal that starts with
    ``rest`` zeros (the response is not computed there) and has zeros after its start."""
    a = np.random.default_rng(n).standard_normal(n)
    a[:rest] = 0.0
    a[rest + (n - rest) // 2:rest + (n - rest) // 2 + 10] = 0.0
    dt = 5e-4
    y = signal.lsim(comfort.WEIGHTINGS[name].transfer(), a, np.arange(n) * dt)[1]
    assert comfort.weighted_rms(a, dt, name) == pytest.approx(float(np.sqrt(np.mean(y ** 2))), rel=1e-13)


def test_grid_cache_is_keyed_by_content():
    """A second synthesis of the same realisation reuses the grid (the very same array);
    another seed or a changed amplitude gets its own, equal to a fresh FFT synthesis."""
    p = default_params()
    a = irr.IrregularityProfile.synthesize(p, "normal", 3)
    b = irr.IrregularityProfile.synthesize(p, "normal", 3)
    c = irr.IrregularityProfile.synthesize(p, "normal", 4)
    ga = a._grid("vertical_left")
    assert b._grid("vertical_left") is ga
    assert c._grid("vertical_left") is not ga
    amps = {ch: a.amplitudes[ch] * (2.0 if ch == "vertical_left" else 1.0) for ch in irr.CHANNELS}
    d = irr.IrregularityProfile(a.multipliers, a.delta_Omega, amps, a.phases, a.metadata)
    gd = d._grid("vertical_left")
    np.testing.assert_allclose(gd, 2 * ga, rtol=0, atol=1e-14 * np.abs(ga).max())
    # the real transform of the half spectrum equals the complex inverse FFT of Eq. (34b)
    M, _ = a.fast_grid()
    C = np.zeros(M, complex)
    C[a.multipliers] = a.amplitudes["vertical_left"] * np.exp(-1j * a.phases["vertical_left"]) * \
        (1j * a.wavenumbers) ** 2
    ref = (np.fft.ifft(C) * M).real
    np.testing.assert_allclose(ga[2], ref, rtol=0, atol=1e-13 * np.abs(ref).max())


def test_fast_evaluation_matches_the_exact_sum():
    """The fast evaluator (shared gathers, blocks of points) against the analytic harmonic
    sum: 1e-8 of the channel's largest value for the value and both derivatives, also
    before x = 0 and across the period (where positions are reduced modulo the period)."""
    p = irr.IrregularityProfile.synthesize(default_params(), "normal", 1)
    x = np.r_[np.linspace(-60.0, 400.0, 20001), p.period + np.linspace(-30.0, 30.0, 3001)]
    got = p.evaluate_many(x, [("vertical_right", o) for o in range(3)])
    for o in range(3):
        ref = p.evaluate("vertical_right", x, o)
        assert np.abs(got[("vertical_right", o)] - ref).max() < 1e-8 * np.abs(ref).max()


def test_compiled_and_numpy_evaluators_agree(monkeypatch):
    """The compiled Hermite evaluator and the NumPy one (blocks of points) give the same
    values bit for bit (the same terms in the same order), for several channels and all
    orders, on points before 0, inside the period and across it, with a partial last
    compiled call."""
    if compiler_available() is None:
        pytest.skip("no C compiler")
    p = irr.IrregularityProfile.synthesize(default_params(), "normal", 5)
    x = np.r_[np.linspace(-40.0, 900.0, 10001), p.period + np.linspace(-5.0, 5.0, 777)]
    req = [(ch, o) for ch in ("vertical_left", "lateral_right") for o in range(3)]
    fast = p.evaluate_many(x, req)
    monkeypatch.setattr(irr, "compiled_hermite", lambda tops, M: None)
    slow = p.evaluate_many(x, req)
    for r in req:
        assert np.array_equal(fast[r], slow[r]), r


def _ground(compiled):
    sc = load_scenario()
    model = build_vehicle(default_params(), "3d")
    rec = tuple(record_names(model, sc.vehicle_channels))
    full = GroundSolver(model, sc.dt_s, model.index(list(rec), "outputs"))
    cols = sorted({r.column for r in model.interface.rail_inputs})
    if compiled and compiler_available() is None:
        pytest.skip("no C compiler")
    return model, full, cols, HalfModalMap(full, cols, compiled)


def test_stage_weights_are_the_modal_input_matrices():
    """Vinv G0, Vinv Gh, Vinv G1 (the RK4 input matrices in modal coordinates) are Vinv B
    scaled row by row by the stage weights, to 1e-12 of their size."""
    model, full, _, _ = _ground(False)
    nu = model.n_inputs
    for k, c in enumerate(full.stage_weights):
        VG = full.Vinv @ full.G[:, k * nu:(k + 1) * nu]
        assert np.abs(c[:, None] * full.VB - VG).max() < 1e-12 * np.abs(VG).max()


@pytest.mark.parametrize("compiled", [None, False])
def test_half_modal_map_is_the_full_map(compiled):
    """The ground map over one chunk with real inputs, from a non-zero state: state and
    recorded outputs equal the kernel's full complex map to 1e-11 of their size; a chunk
    at rest without input stays exactly at rest."""
    model, full, cols, fast = _ground(compiled)
    assert fast.recursion is None if compiled is False else fast.recursion is not None
    rng = np.random.default_rng(0)
    n = 600
    U = np.zeros((3, model.n_inputs, n))
    U[:, cols, :] = 1e-3 * rng.standard_normal((3, len(cols), n))
    x0 = 1e-3 * rng.standard_normal(model.n_states)
    xa, Ya = full.run(x0, *U)
    xb, Yb = fast.run(x0, *U)
    assert np.abs(xb - xa).max() < 1e-11 * np.abs(xa).max()
    assert np.abs(Yb - Ya).max() < 1e-11 * np.abs(Ya).max()
    x_rest, Y_rest = fast.run(np.zeros(model.n_states), *np.zeros((3, model.n_inputs, n)))
    assert not x_rest.any() and not Y_rest.any() and Y_rest.shape == Ya.shape


@pytest.mark.parametrize("compiled", [None, False])
@pytest.mark.parametrize("n", [1, 63, 64, 65, 700])
def test_half_step_map_is_the_full_map(compiled, n):
    """The run loop's call: n steps from the 2n + 1 half-step inputs (whole and partial
    compiled chunks) against the full complex map with the same inputs: 1e-12 of the size
    of the end state and of the recorded outputs."""
    model, full, cols, fast = _ground(compiled)
    rng = np.random.default_rng(n)
    U = np.zeros((model.n_inputs, 2 * n + 1))
    U[cols] = 1e-3 * rng.standard_normal((len(cols), 2 * n + 1))
    x0 = 1e-3 * rng.standard_normal(model.n_states)
    xa, Ya = full.run(x0, U[:, 0:-1:2], U[:, 1::2], U[:, 2::2])
    xb, Yb = fast.run_half_steps(x0, U[fast.input_rows])
    assert Yb.shape == Ya.shape
    assert np.abs(xb - xa).max() < 1e-12 * np.abs(xa).max()
    assert np.abs(Yb - Ya).max() < 1e-12 * np.abs(Ya).max()


@pytest.mark.parametrize("compiled", [None, False])
def test_smooth_track_inputs_take_no_memory_and_the_free_map_is_the_recursion(compiled):
    """On a smooth track the inputs are a read-only view of one zero (no array to allocate
    per ground chunk).  An undriven call from a state not at rest (a run-out) takes the
    cumulative products ``z_k = mu z_k-1``: its end state and outputs equal the block
    recursion's with explicit zero inputs (compiled or filtered) to 1e-13 of their size
    (bit for bit on the development machine), over 300 steps and then 900 (its work
    array grown) after a driven call, and those of the full complex map to 1e-12."""
    sim = Simulation(load_scenario().replace(grade="none"))
    t = 0.5 * sim.sc.dt_s * np.arange(601)
    U = sim.inputs(t, [0], sim.inputs.rail_columns)
    assert U.shape == (len(sim.inputs.rail_columns), 601) and U.strides == (0, 0)
    assert not U.flags.writeable and not U.any()
    model, full, cols, used = _ground(compiled)
    rng = np.random.default_rng(5)
    driven = np.zeros((model.n_inputs, 1401))
    driven[cols] = 1e-3 * rng.standard_normal((len(cols), 1401))
    x0 = 1e-3 * rng.standard_normal(model.n_states)
    used.run_half_steps(x0, driven[used.input_rows])
    for n in (300, 900):
        xa, Ya = used.run_half_steps(x0, np.broadcast_to(np.zeros(()), (len(used.input_rows), 2 * n + 1)))
        zeros = np.zeros((model.n_inputs, n))
        xb, Yb = used.run(x0, zeros, zeros, zeros)  # the block recursion, inputs 0
        xc, Yc = full.run(x0, zeros, zeros, zeros)
        assert Ya.shape == Yb.shape == (used.n_out, n) and Ya.any()
        assert np.abs(xa - xb).max() <= 1e-13 * np.abs(xb).max() and np.abs(Ya - Yb).max() <= 1e-13 * np.abs(Yb).max()
        assert np.abs(xa - xc).max() < 1e-12 * np.abs(xc).max() and np.abs(Ya - Yc).max() < 1e-12 * np.abs(Yc).max()


def _base_inputs():
    return Simulation(load_scenario().replace(grade="normal"))


def test_grouped_inputs_are_the_exact_profile():
    """Every rail input of a run (the fade-in ramp included) against the analytic harmonic
    sum of its channel, order and point, faded in by the same weight: within the fast
    path's error, 1e-8 of the largest input of that order."""
    sim = _base_inputs()
    V, prof = sim.sc.speed, sim.profile
    t = np.linspace(0.0, 0.6, 241)
    U = sim.inputs(t, [0])
    exact = TaperedProfile(_Exact(prof.profile), prof.x0, prof.length)
    worst = {o: 0.0 for o in range(3)}
    size = {o: 0.0 for o in range(3)}
    for r in sim.iface.rail_inputs:
        ref = V ** r.order * exact.evaluate(r.channel, sim.X0[0] + V * t + r.offset, r.order)
        worst[r.order] = max(worst[r.order], np.abs(U[r.column] - ref).max())
        size[r.order] = max(size[r.order], np.abs(ref).max())
    for o in range(3):
        assert size[o] > 0 and worst[o] < 1e-8 * size[o], o


class _Exact:
    """A profile evaluated only by the analytic sum (no fast path)."""

    def __init__(self, profile):
        self.profile = profile

    def evaluate(self, channel, x, order=0):
        return self.profile.evaluate(channel, x, order, method="exact")


def test_grouped_inputs_are_one_evaluation_per_point():
    """The grouped evaluation (all points of a group, blocks of points) gives bit for bit
    the inputs of one profile evaluation per interface point."""
    sim = _base_inputs()
    V = sim.sc.speed
    t = 0.5 * sim.sc.dt_s * np.arange(9001)
    U = sim.inputs(t, [0])
    Xc = sim.X0[0] + V * t
    for offset, items in sim.iface.rail_input_groups().items():
        orders = {}
        for r in items:
            orders[r.channel] = max(orders.get(r.channel, 0), r.order)
        vals = sim.profile.evaluate_many(Xc + offset, orders)
        for r in items:
            assert np.array_equal(U[r.column], V ** r.order * vals[(r.channel, r.order)])


def test_rail_inputs_by_columns_are_the_rows_of_all():
    """Inputs asked for the rail columns only (the ground phase's call) are those rows of
    the full inputs, bit for bit, vehicle by vehicle; the other rows are zero; columns
    without every rail input are refused."""
    sim = _base_inputs()
    t = 0.4 + 0.5 * sim.sc.dt_s * np.arange(801)
    cols = sim.inputs.rail_columns
    full = sim.inputs(t).reshape(len(sim.X0), sim.model.n_inputs, -1)
    some = sim.inputs(t, columns=cols).reshape(len(sim.X0), len(cols), -1)
    assert np.array_equal(some, full[:, cols]) and some.any()
    assert not np.delete(full, cols, axis=1).any()
    assert np.array_equal(sim.inputs(t, [0], cols), full[0, cols])
    with pytest.raises(ValueError, match="every rail input"):
        sim.inputs(t, [0], cols[1:])


def test_taper_weights_only_the_ramp():
    """The fade-in applied to the points on the ramp only equals the Leibniz rule with the
    weight evaluated at every point (weight 1, derivatives 0 past the ramp): bit for bit."""
    p = irr.IrregularityProfile.synthesize(default_params(), "normal", 2)
    tp = TaperedProfile(p, 10.0, 30.0)
    x = np.linspace(0.0, 80.0, 5001).reshape(3, -1)
    got = tp.evaluate_many(x, {"vertical_left": 2})
    r = p.evaluate_many(x, [("vertical_left", o) for o in range(3)])
    w, dw, ddw = tp.weight(x)
    r0, r1, r2 = (r[("vertical_left", o)] for o in range(3))
    assert np.array_equal(got[("vertical_left", 0)], w * r0)
    assert np.array_equal(got[("vertical_left", 1)], dw * r0 + w * r1)
    assert np.array_equal(got[("vertical_left", 2)], ddw * r0 + 2 * dw * r1 + w * r2)


class _Counting:
    """A profile that records the points it is asked for."""

    def __init__(self, profile):
        self.profile, self.asked = profile, []

    def evaluate_many(self, x, requests):
        self.asked.append(np.asarray(x, float).copy())
        return self.profile.evaluate_many(x, requests)


def test_taper_does_not_evaluate_before_the_ramp():
    """Up to the ramp's start the fade-in's weight and its derivatives are exactly 0: the
    wrapped profile is asked only for the points past ``x0``, the values there equal the
    Leibniz rule with the weight at every point bit for bit, and every value up to ``x0``
    is 0 (a call with only such points asks the profile nothing)."""
    p = irr.IrregularityProfile.synthesize(default_params(), "normal", 2)
    counting = _Counting(p)
    tp = TaperedProfile(counting, 10.0, 30.0)
    x = np.linspace(0.0, 80.0, 5001).reshape(3, -1)  # 0..10 m: before the ramp
    got = tp.evaluate_many(x, {"vertical_left": 2})
    assert len(counting.asked) == 1 and counting.asked[0].min() > 10.0
    assert counting.asked[0].size == int((x > 10.0).sum())
    r = p.evaluate_many(x, [("vertical_left", o) for o in range(3)])
    w, dw, ddw = tp.weight(x)
    r0, r1, r2 = (r[("vertical_left", o)] for o in range(3))
    for o, ref in enumerate((w * r0, dw * r0 + w * r1, ddw * r0 + 2 * dw * r1 + w * r2)):
        assert np.array_equal(got[("vertical_left", o)], ref)
        assert not got[("vertical_left", o)][x <= 10.0].any()
    counting.asked.clear()
    before = tp.evaluate_many(np.linspace(-5.0, 10.0, 7), {"lateral_left": 0})
    assert counting.asked == [] and before[("lateral_left", 0)].shape == (7,)
    assert not before[("lateral_left", 0)].any()


def test_single_blas_thread_limits_and_restores():
    """Inside the block every BLAS library runs one thread; afterwards the previous
    setting is back."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from maglev_ctrl.simulation.blas import single_blas_thread

    before = [i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"]
    with single_blas_thread():
        inside = [i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"]
    after = [i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"]
    assert inside and set(inside) == {1}
    assert after == before


def test_single_blas_thread_limits_scipys_blas_loaded_after_the_first_block():
    """In a fresh process whose first block runs before SciPy's linear algebra (and its
    own BLAS library) is imported, a later block still limits that library to one thread
    (the NumPy and SciPy wheels each bring an OpenBLAS)."""
    pytest.importorskip("threadpoolctl")
    code = ("import json, numpy\n"
            "from maglev_ctrl.simulation.blas import single_blas_thread\n"
            "with single_blas_thread():\n    pass\n"
            "import scipy.linalg, threadpoolctl\n"
            "scipy.linalg.solve(numpy.eye(3), numpy.ones(3))\n"
            "with single_blas_thread():\n"
            "    inside = [(i['filepath'], i['num_threads']) for i in threadpoolctl.threadpool_info()"
            " if i['user_api'] == 'blas']\n"
            "print(json.dumps(inside))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    inside = json.loads(out.stdout)
    assert len({path for path, _ in inside}) >= 2  # NumPy's and SciPy's
    assert {n for _, n in inside} == {1}, inside


@pytest.mark.parametrize("m", [0, 1, 5])
def test_block_recursion_is_the_written_recursion(m):
    """The ground phase's block recursion (CasADi's evaluation of the function that is
    compiled) against the recursion written out in NumPy, block by block: the same values
    bit for bit over a whole call of K steps, the step inputs passed through unchanged (a
    vehicle without states, m = 0, has an empty one)."""
    from maglev_ctrl.simulation.ground_map import BlockRecursion
    K = BlockRecursion.K
    rng = np.random.default_rng(3)
    s0, Q, C = rng.standard_normal(4 * m), rng.standard_normal((4 * m, K)), 0.5 * rng.standard_normal(16 * m)
    S = np.asarray(BlockRecursion.function(m, K)(s0, Q, C)).reshape(4 * m, K)
    Mu, C0, Ch, C1 = (C[4 * m * k:4 * m * (k + 1)].reshape(m, 4) for k in range(4))

    def times(c, v):  # block-diagonal product: v holds (a, b) of block b at 2b, 2b + 1
        a, b = v[0::2], v[1::2]
        return np.ravel(np.column_stack([c[:, 0] * a + c[:, 1] * b, c[:, 2] * a + c[:, 3] * b]))

    z, p = s0[:2 * m], s0[2 * m:]
    for k in range(K):
        ph, p1 = Q[:2 * m, k], Q[2 * m:, k]
        z = times(Mu, z) + (times(C0, p) + times(Ch, ph) + times(C1, p1))
        p = p1
        assert np.array_equal(S[:2 * m, k], z) and np.array_equal(S[2 * m:, k], p1), k


def test_vehicles_at_rest_on_a_smooth_track_are_recorded_at_once(monkeypatch):
    """On a smooth track the vehicles wait exactly at rest before their first span: the
    ground phase records those steps as rest at once (Recorder.vehicle_at_rest) instead of
    running the map on zero inputs. Every channel and summary equals the run through the
    map bit for bit (one vehicle, and three whose rests end at different steps)."""
    from maglev_ctrl.simulation import assemble
    from maglev_ctrl.simulation.kernel import HalfStepInputs

    rests = []
    at_rest = assemble.Recorder.vehicle_at_rest
    monkeypatch.setattr(assemble.Recorder, "vehicle_at_rest",
                        lambda self, i, n0, n: (rests.append((i, n0, n)), at_rest(self, i, n0, n))[1])
    for sc in (load_scenario().replace(grade="none"),
               load_scenario(overrides={"scenario.irregularity.grade": "none", "scenario.n_vehicles": 3,
                                        "scenario.vehicle_spacing_m": 30.0})):
        rests.clear()
        fast = Simulation(sc).run()
        assert {i for i, _, _ in rests} == set(range(sc.n_vehicles)) and all(n > 0 for _, _, n in rests)
        with monkeypatch.context() as m:
            m.setattr(HalfModalMap, "rest_is_exact", False)
            m.setattr(GroundSolver, "rest_is_exact", False)
            plain = Simulation(sc).run()
        assert set(fast.channels) == set(plain.channels)
        for name in plain.channels:
            assert np.array_equal(fast.channels[name], plain.channels[name]), name
        same = lambda a, b: a == b or (isinstance(a, float) and a != a and b != b)  # noqa: E731
        assert all(same(fast.summary[k], plain.summary[k]) for k in plain.summary if k not in ("build_s", "run_s"))


def test_recorder_rest_is_a_zero_block():
    """Recorder.vehicle_at_rest gives the recorder what a block of zero outputs gives it:
    the same extremes (values and times) and magnet validity figure, alone and followed by
    moving steps whose every value lies above the rest (so the rest sets every minimum)."""
    from maglev_ctrl.simulation.assemble import Recorder

    sim = Simulation(load_scenario().replace(grade="none"))
    plan, n_read, n = sim.plan, len(sim.plan.read_outputs), 3000
    Y = 1e-3 + np.abs(np.random.default_rng(5).standard_normal((n_read, 500))) * 1e-3
    recs = [Recorder(plan, sim.girder.maps()) for _ in range(2)]
    recs[0].store_vehicle(0, 0, np.zeros((n_read, n)))
    recs[1].vehicle_at_rest(0, 0, n)
    for tail in (False, True):
        if tail:
            for rec in recs:
                rec.store_vehicle(0, n, Y)
        stats = [rec.stats for rec in recs]
        assert stats[0] == stats[1] and stats[0], tail
        assert recs[0].magnets.err == recs[1].magnets.err, tail
