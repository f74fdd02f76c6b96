"""The fast paths of a run give the numbers of the plain ones: the weighting filter's
response against ``scipy.signal.lsim``, the shared irregularity grids against a fresh
synthesis, the half-modal ground map against the kernel's full complex map."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from maglev_ctrl.analysis import comfort
from maglev_ctrl.config.params import default_params
from maglev_ctrl.config.scenario import load_scenario
from maglev_ctrl.guideway import irregularity as irr
from maglev_ctrl.simulation.ground_map import HalfModalMap, half_modal_map
from maglev_ctrl.simulation.kernel import ground_solver
from maglev_ctrl.simulation.plan import record_names
from maglev_ctrl.vehicle.model import build_vehicle


@pytest.mark.parametrize("name", ["Wk", "Wd"])
@pytest.mark.parametrize("n", [2, 3, 1000, 7201])
def test_weighted_rms_is_lsims(name, n):
    """Same discrete map as lsim (linear interpolation between samples), another summation
    order: the weighted RMS agrees to 1e-13 relative."""
    a = np.random.default_rng(n).standard_normal(n)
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
    """The fast evaluator (shared gathers) against the analytic harmonic sum: 1e-8 of the
    channel's largest value for the value and both derivatives."""
    p = irr.IrregularityProfile.synthesize(default_params(), "normal", 1)
    x = np.linspace(0.0, 400.0, 20001)
    got = p.evaluate_many(x, [("vertical_right", o) for o in range(3)])
    for o in range(3):
        ref = p.evaluate("vertical_right", x, o)
        assert np.abs(got[("vertical_right", o)] - ref).max() < 1e-8 * np.abs(ref).max()


def test_half_modal_map_is_the_full_map():
    """The ground map over one chunk with real inputs, from a non-zero state: state and
    recorded outputs equal the kernel's full complex map to 1e-11 of their size; a chunk
    at rest without input stays exactly at rest."""
    sc = load_scenario()
    model = build_vehicle(default_params(), "3d")
    rec = tuple(record_names(model, sc.vehicle_channels))
    full = ground_solver(model, sc.dt_s, rec)
    cols = sorted({r.column for r in model.interface.rail_inputs})
    fast = half_modal_map(full, cols)
    assert isinstance(fast, HalfModalMap)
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
