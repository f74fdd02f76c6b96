"""The exact loop delay of the time simulation (the delay line of the compiled step):
interpolation order, the delay margin of the margin code against the delay at which the
exact-delay time run loses stability, O(tau) changes of the base case for small delays,
and no recompilation across a delay sweep."""

from __future__ import annotations

import numpy as np
import pytest

from maglev_ctrl.analysis import linear
from maglev_ctrl.config.params import default_params
from maglev_ctrl.config.scenario import load_scenario
from maglev_ctrl.simulation.kernel import INTERPOLATION_POINTS, CompiledGround, DelayLine, delay_capacity
from maglev_ctrl.simulation.simulate import Simulation, SimulationError
from maglev_ctrl.vehicle.model import build_vehicle

H = 0.5e-3


@pytest.mark.parametrize("tau", [0.03e-3, 0.25e-3, 0.5e-3, 1.7e-3, 4.3e-3])
def test_weights_are_exact_for_cubics(tau):
    """The weights of every stage reproduce any cubic at s - tau exactly (degree
    INTERPOLATION_POINTS - 1 = 3: interpolation error O(h^4)), for whole steps and for
    the two parts of a step split by a support crossing, on and off the grid."""
    assert INTERPOLATION_POINTS == 4
    dl = DelayLine(tau, H, delay_capacity(tau, H))
    M = dl.capacity
    t0 = 7 * H
    # a whole step, then the two parts of a step split at 0.3 h, and a padding step
    t = np.array([t0, t0 + H, t0 + 1.3 * H, t0 + 2 * H])
    h = np.array([H, 0.3 * H, 0.7 * H, 0.0])
    on = np.array([True, True, False, False])
    W = dl.weights(t, h, on)
    rng = np.random.default_rng(3)
    for _ in range(3):
        c = rng.normal(size=4)
        f = lambda x: c[0] + c[1] * x / H + c[2] * (x / H) ** 2 + c[3] * (x / H) ** 3  # noqa: E731
        for k in range(3):
            n_g = int(np.floor(t[k] / H + 1e-6))
            first = 1 if on[k] else 0
            grid = n_g * H - H * np.arange(first, first + M)
            for stage, cc in enumerate((0.0, 0.5, 1.0)):
                s = t[k] + cc * h[k]
                w = W[stage * (M + 2):(stage + 1) * (M + 2), k]
                nodes = np.concatenate([[s, t[k]], grid])
                assert w @ f(nodes) == pytest.approx(f(s - tau), rel=1e-9, abs=1e-9)
                assert np.count_nonzero(w) <= INTERPOLATION_POINTS  # (one when s - tau is a node)
            assert W[-1, k] == float(on[k])  # only a step that starts on the grid pushes
    assert W[-1, 3] == 0.0 and W[0, 3] == 1.0  # padding: no push, the undelayed value


def test_capacity_is_a_few_compile_time_sizes():
    """A delay sweep 0.1..5 ms at 0.5 ms needs only three buffer sizes (compiled once each)."""
    caps = {delay_capacity(tau, H) for tau in np.linspace(0.1e-3, 5e-3, 50)}
    assert caps == {4, 8, 16}
    assert delay_capacity(0.0, H) == 0


def _growth_rate(model, tau: float, T: float = 4.0) -> float:
    """Exponential growth rate (1/s) of the gap envelope of a free response of the
    exact-delay time integration (the compiled vehicle-only step, RK4 at 0.5 ms) from a
    0.1 mm gap offset, the history the static state; fitted over the second half."""
    g = CompiledGround(model, H, ("loop1.gap",), DelayLine(tau, H, delay_capacity(tau, H)))
    n = int(round(T / H))
    x0 = np.zeros(g.cm.nx_ext)
    x0[0] = 1e-4
    U = np.zeros((model.n_inputs, n))
    _, Y = g.run(x0, U, U, U, 0.0)
    win = int(round(0.25 / H))
    starts = np.arange(n // 2, n - win + 1, win)
    env = [np.abs(Y[0, j:j + win]).max() for j in starts]
    return float(np.polyfit(starts * H, np.log(env), 1)[0])


def test_delay_margin_is_where_the_exact_delay_run_loses_stability():
    """The single loop's delay margin from the margin code (phase margin / crossover,
    8.88 ms at 15.7 Hz) equals the delay at which the exact-delay time run starts to grow,
    within 2 %: bisection on the sign of the growth rate measured from the runs."""
    m = build_vehicle(default_params(), "single_loop")
    dm = linear.loop_margins(m)[0].delay_margin_s
    lo, hi = 0.9 * dm, 1.1 * dm
    assert _growth_rate(m, lo) < 0 < _growth_rate(m, hi)
    for _ in range(6):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _growth_rate(m, mid) < 0 else (lo, mid)
    assert 0.5 * (lo + hi) == pytest.approx(dm, rel=0.02)


def _short_run(tau: float, **kw):
    p = default_params().with_overrides({"controller.loop_delay_s": tau})
    sc = load_scenario(overrides={"scenario.model": "2d", "scenario.layout.run_in_m": 40.0,
                                  "scenario.layout.run_out_m": 10.0, **kw})
    return Simulation(sc, p).run()


def test_small_delay_moves_the_run_by_order_tau():
    """A delay of 0.05 and 0.1 ms on every loop changes the gap and current histories by
    O(tau): doubling tau doubles the largest change (measured 1.82 for both; 1.7..2.3)."""
    ref = _short_run(0.0)
    ch = ["vehicle1.bogie1.sensor1.gap", "vehicle1.bogie1.loop1.current"]
    change = {tau: np.array([np.abs(_r[c] - ref[c]).max() / np.abs(ref[c]).max() for c in ch])
              for tau, _r in ((tau, _short_run(tau)) for tau in (0.05e-3, 0.1e-3))}
    ratio = change[0.1e-3] / change[0.05e-3]
    assert np.all((ratio > 1.7) & (ratio < 2.3)), ratio
    assert change[0.1e-3].max() < 0.01


def test_delay_sweep_reuses_the_compiled_step():
    """Two delays with the same buffer size run on the same compiled code: the step's
    graph, and so its hash and cache entry, does not hold the delay (runtime data)."""
    a = Simulation(load_scenario(overrides={"scenario.model": "2d"}),
                   default_params().with_overrides({"controller.loop_delay_s": 1.0e-3}))
    b = Simulation(load_scenario(overrides={"scenario.model": "2d"}),
                   default_params().with_overrides({"controller.loop_delay_s": 1.4e-3}))
    assert a.plan.delay.capacity == b.plan.delay.capacity
    assert a.coupled_model().model_hash() == b.coupled_model().model_hash()


def test_delayed_voltage_is_the_controller_voltage_tau_earlier():
    """With tau a multiple of the step, the recorded applied voltage at step n is the
    controller voltage at step n - tau/h (the interpolant at a node: the stored sample),
    and before t = tau the static state's (zero)."""
    tau = 4 * H
    r = _short_run(tau, **{"scenario.output.vehicle_channels": ["bogie1.loop1.voltage",
                                                                  "bogie1.loop1.voltage_ctrl"]})
    v, vc = r["vehicle1.bogie1.loop1.voltage"], r["vehicle1.bogie1.loop1.voltage_ctrl"]
    assert np.abs(vc).max() > 0
    np.testing.assert_allclose(v[4:], vc[:-4], rtol=0, atol=1e-12 * np.abs(vc).max())
    assert np.all(v[:4] == 0)


def test_cvodes_refuses_a_delay():
    p = default_params().with_overrides({"controller.loop_delay_s": 1e-3})
    with pytest.raises(SimulationError, match="loop_delay_s"):
        Simulation(load_scenario(overrides={"scenario.integrator": "cvodes"}), p)


class Bump:
    """A smooth dip of the right plate (amplitude a, width w at x0), zero elsewhere."""

    n_harmonics = 1

    def __init__(self, x0: float = 40.0, w: float = 1.0, a: float = 2e-4):
        self.x0, self.w, self.a = x0, w, a

    def evaluate(self, channel, x, order=0):
        x = np.asarray(x, float)
        if channel != "vertical_right":
            return np.zeros_like(x)
        s = (x - self.x0) / self.w
        g = self.a * np.exp(-s * s)
        return (g, -2 * s * g / self.w, (4 * s * s - 2) * g / self.w ** 2)[order]


def _free_growth(tau: float) -> float:
    """Growth rate (1/s) of the 2D vehicle's gap envelope after a bump, from a moving run of
    the simulation on a rigid track with the delay on all loops (fitted over the last 1.2 s)."""
    p = default_params().with_overrides({"controller.loop_delay_s": tau})
    sc = load_scenario(overrides={"scenario.model": "2d", "scenario.layout.rigid_track": True,
                                  "scenario.layout.run_in_m": 150.0, "scenario.layout.run_out_m": 0.0,
                                  "scenario.speed_kmh": 300.0})
    r = Simulation(sc, p, profile=Bump()).run()
    g, t = r["vehicle1.bogie1.sensor1.gap"], r.time
    win = int(round(0.1 / H))
    starts = np.arange(len(t) - 12 * win, len(t) - win + 1, win)
    env = [np.abs(g[j:j + win]).max() for j in starts]
    return float(np.polyfit(t[starts], np.log(env), 1)[0])


@pytest.mark.slow
def test_all_loop_delay_limit_of_the_2d_vehicle_in_the_simulation():
    """The same delay on all 8 loops of the 2D vehicle: the linear analysis (Pade order 8,
    analysis.delay) puts the limit at 2.867 ms (a pole pair crossing at 80.8 Hz); the
    simulation's exact-delay run after a bump decays at 0.98 and grows at 1.02 times it
    (measured -3.3 and +5.0 1/s)."""
    from maglev_ctrl.analysis.delay import DelayedModel

    m = build_vehicle(default_params(), "2d")

    def abscissa(tau):
        return np.linalg.eigvals(DelayedModel(m, tau, 8).linearize(1.0)[0]).real.max()

    lo, hi = 1e-3, 5e-3
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if abscissa(mid) < 0 else (lo, mid)
    limit = 0.5 * (lo + hi)
    assert limit == pytest.approx(2.867e-3, rel=1e-3)
    assert _free_growth(0.98 * limit) < 0 < _free_growth(1.02 * limit)
