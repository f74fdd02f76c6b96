"""Frequency-domain random response against time simulation on a rigid track, and the
ISO 2631-1 weightings against the standard's tabulated values."""

from __future__ import annotations

import numpy as np
import pytest

from maglev_ctrl.analysis import comfort
from maglev_ctrl.guideway.irregularity import CHANNELS, CoherentProfile, IrregularityProfile
from maglev_ctrl.config.params import ParameterError, default_params
from maglev_ctrl.analysis.random_response import input_components, random_response, realization_response
from maglev_ctrl.config.scenario import load_scenario
from maglev_ctrl.simulation.simulate import Simulation
from maglev_ctrl.vehicle.model import build_vehicle

OUTS = ["bogie1.sensor1.gap", "bogie1.loop1.current", "bogie2.magnet1.force_z", "cabin.acc_z", "cabin.acc_y",
        "cabin.acc_roll", "cabin.acc_pitch"]
V = 300 / 3.6
DISCARD_M = 3000.0  # start-up transient: the cabin lateral mode (decay 0.137 1/s) falls to 0.7 % in 36 s


@pytest.fixture(scope="module")
def model():
    return build_vehicle(default_params(), "3d")


def rigid_run(seed: int, plates: str = "independent"):
    """Time simulation on a rigid track, 3D, 300 km/h: one full period of the synthesised
    profile (2 pi / dOmega = 3141.6 m) after DISCARD_M of start-up; the plate description
    is chosen by the scenario key."""
    p = default_params()
    prof = IrregularityProfile.synthesize(p, "normal", seed, plates)
    sc = load_scenario(overrides={"scenario.layout.rigid_track": True, "scenario.layout.run_in_m": prof.period + DISCARD_M,
                                  "scenario.layout.run_out_m": 0.0, "scenario.irregularity.seed": seed,
                                  "scenario.irregularity.plates": plates, "scenario.output.vehicle_channels": OUTS})
    sim = Simulation(sc, p)
    for ch in CHANNELS:
        np.testing.assert_array_equal(sim.profile.amplitudes[ch], prof.amplitudes[ch])
    r = sim.run()
    x = r["vehicle1.position"]
    w = (x >= DISCARD_M) & (x < DISCARD_M + prof.period)
    return prof, sim, r, w


@pytest.fixture(scope="module")
def all_runs():
    return {}


@pytest.fixture(params=["independent", "coherent"])
def runs(request, all_runs):
    plates = request.param
    if plates not in all_runs:
        all_runs[plates] = {seed: rigid_run(seed, plates) for seed in (1, 2)}
    return all_runs[plates]


@pytest.mark.slow
def test_time_simulation_matches_realization_harmonic_by_harmonic(model, runs):
    """Over exactly one profile period the DFT bins of the simulated histories are the
    profile's harmonics: their power must equal the frequency-domain response to the same
    realisation (amplitudes and phases), band by band, within 1 %; for independent and
    for coherent plates."""
    prof, sim, r, w = runs[1]
    C = realization_response(model, V, OUTS, prof, x0=float(sim.X0[0]))
    bands = [(0, 100), (100, 400), (400, 3200)]
    for k, o in enumerate(OUTS):
        y = r[f"vehicle1.{o}"][w]
        Y = np.fft.rfft(y) / len(y)
        td = 2 * np.abs(Y[prof.multipliers]) ** 2
        fd = np.abs(C[:, k]) ** 2 / 2
        assert td.sum() == pytest.approx(fd.sum(), rel=0.01), o
        for a, b in bands:
            s = (prof.multipliers >= a) & (prof.multipliers < b)
            if fd[s].sum() > 0.01 * fd.sum():
                assert td[s].sum() == pytest.approx(fd[s].sum(), rel=0.02), (o, a, b)


@pytest.mark.slow
def test_frequency_domain_rms_matches_monte_carlo(model, runs):
    """Ensemble RMS (frequency domain, from the plates' cross-spectral matrix) against the
    time simulation's RMS averaged over seeds 1 and 2 (one profile period each, 3141.6 m
    at 300 km/h): within 5 % for the gap, current, magnet force and cabin vertical
    acceleration, whose variance is spread over many harmonics.  (Lateral, roll and pitch
    cabin accelerations come from a few low harmonics where the left and right plates
    interfere in any one realisation: the previous test checks them exactly, realisation
    by realisation.)"""
    plates = runs[1][0].metadata.get("plates", "independent")
    rr = random_response(model, V, OUTS, "normal", plates=plates)
    assert rr.metadata["plates"] == plates
    for o in OUTS[:4]:
        ms = np.mean([np.mean(r[f"vehicle1.{o}"][w] ** 2) for _, _, r, w in runs.values()])
        assert np.sqrt(ms) == pytest.approx(rr.rms[o], rel=0.05), o
    # the PSD integrates to the variance
    df = np.diff(rr.freq_hz).mean()
    for o in OUTS:
        assert np.sum(rr.psd_of(o)) * df == pytest.approx(rr.rms[o] ** 2, rel=1e-9)


def test_random_response_scales_with_grade(model):
    """'poor' is twice grade 3's PSD, so every RMS is sqrt(2) times the normal one."""
    a = random_response(model, V, OUTS, "normal")
    b = random_response(model, V, OUTS, "poor")
    for o in OUTS:
        assert b.rms[o] == pytest.approx(np.sqrt(2) * a.rms[o], rel=1e-12)
    with pytest.raises(ParameterError, match="speed"):
        random_response(model, -1.0, OUTS)


def test_cross_spectral_sum_against_independent_components(model):
    """Two codes for the same ensemble variance: the 4 x 4 cross-spectral sum of
    random_response (modal transfer functions) and the sum over the eigen-components of
    the plate covariance (input_components) through C (j omega - A)^-1 B + D solved
    directly, to 1e-9.  Coherent plates remove most of the 3D gap and current at
    300 km/h (cross-level 0.128 mm RMS instead of 1.34 mm)."""
    iy = model.index(OUTS, "outputs")
    A, B, C, D = (np.asarray(M, float) for M in (model.A, model.B, model.C[iy], model.D[iy]))
    I = np.eye(A.shape[0])
    got = {}
    for plates in ("independent", "coherent"):
        full = IrregularityProfile.synthesize(default_params(), "normal", 0, plates)
        got[plates] = random_response(model, V, OUTS, profile=full)
        s = slice(0, None, 50)  # every 50th harmonic (63 of 3137) for the direct solves
        if plates == "coherent":
            prof = CoherentProfile(full.multipliers[s], full.delta_Omega,
                                   {k: a[s] for k, a in full.component_amplitudes.items()},
                                   {k: a[s] for k, a in full.component_phases.items()}, full.metadata)
        else:
            prof = IrregularityProfile(full.multipliers[s], full.delta_Omega,
                                       {k: a[s] for k, a in full.amplitudes.items()},
                                       {k: a[s] for k, a in full.phases.items()}, full.metadata)
        rr = random_response(model, V, OUTS, profile=prof)
        U, v = input_components(model, V, prof)  # (4, n, n_in), (4, n)
        var = np.zeros(len(OUTS))
        for i, om in enumerate(V * prof.wavenumbers):
            Ui = U[:, i, :].T  # (n_in, 4)
            Y = C @ np.linalg.solve(1j * om * I - A, B @ Ui) + D @ Ui
            var += (np.abs(Y) ** 2 * v[:, i][None, :]).sum(axis=1)
        for k, o in enumerate(OUTS):
            assert rr.rms[o] == pytest.approx(np.sqrt(var[k]), rel=1e-9), (plates, o)
    assert got["coherent"].rms["bogie1.sensor1.gap"] < 0.4 * got["independent"].rms["bogie1.sensor1.gap"]
    assert got["coherent"].rms["bogie1.loop1.current"] < 0.2 * got["independent"].rms["bogie1.loop1.current"]


# ISO 2631-1:1997 Table 3 (weighting factors x 1000)
ISO_F = [0.1, 0.125, 0.16, 0.2, 0.25, 0.315, 0.4, 0.5, 0.63, 0.8, 1, 1.25, 1.6, 2, 2.5, 3.15, 4, 5, 6.3, 8, 10,
         12.5, 16, 20, 25, 31.5, 40, 50, 63, 80]
ISO_WK = [31.2, 48.6, 79.0, 121, 182, 263, 352, 418, 459, 477, 482, 484, 494, 531, 631, 804, 967, 1039, 1054, 1036,
          988, 902, 768, 636, 513, 405, 314, 246, 186, 132]
ISO_WD = [62.4, 97.3, 158, 243, 365, 530, 713, 853, 944, 992, 1011, 1008, 968, 890, 776, 642, 512, 409, 323, 253,
          202, 161, 125, 100, 80.0, 63.2, 49.4, 38.8, 29.5, 21.1]


@pytest.mark.parametrize("name, table", [("Wk", ISO_WK), ("Wd", ISO_WD)])
def test_iso2631_weightings_match_table(name, table):
    """The filters of Annex A against the tabulated factors: within 0.5 % (the table's
    own rounding is 3 significant figures; the standard's filter tolerance is wider)."""
    g = comfort.weighting_gain(name, ISO_F)
    np.testing.assert_allclose(g, np.array(table) / 1000, rtol=5e-3)


def test_iso8041_reference_values():
    """ISO 8041 reference: W_d at 100 rad/s (15.915 Hz) = 0.1261."""
    assert comfort.weighting_gain("Wd", 100 / (2 * np.pi))[0] == pytest.approx(0.1261, abs=1e-4)


def test_weighted_rms_of_a_sine():
    """A 1 m/s^2 amplitude sine at 5 Hz: weighted RMS = |W_k(5 Hz)| / sqrt(2), both from
    the time history and from its PSD."""
    dt = 1e-3
    t = np.arange(0, 40, dt)
    a = np.sin(2 * np.pi * 5 * t)
    expect = 1.039 / np.sqrt(2)
    assert comfort.weighted_rms(a, dt, "Wk", t_min_s=10.0) == pytest.approx(expect, rel=5e-3)
    f = np.linspace(4, 6, 2001)
    psd = np.where(np.abs(f - 5) < 0.5e-3, 0.5 / 1e-3, 0.0)
    assert comfort.weighted_rms_from_psd(f, psd, "Wk") == pytest.approx(expect, rel=5e-3)
    with pytest.raises(ParameterError, match="weighting 'Wz'"):
        comfort.weighting_gain("Wz", [1.0])


@pytest.mark.parametrize("n", [2, 7199, 7200])
def test_one_segment_psd_is_welch(n):
    """The one-segment periodogram of the Sperling index equals scipy.signal.welch with the
    same segment (the whole record, Hann window, constant detrend) to 1e-13 of its peak,
    for even and odd lengths; the index of a record shorter than one segment is the
    index from that PSD."""
    from scipy.signal import welch

    rng = np.random.default_rng(n)
    a, dt = rng.standard_normal(n) + 0.3, 5e-4
    w = comfort._hann(n)
    f, P = comfort._periodogram(a, 1 / dt, w)
    fr, Pr = welch(a, fs=1 / dt, nperseg=n, window=w, detrend="constant")
    assert np.array_equal(f, fr) and np.abs(P - Pr).max() <= 1e-13 * Pr.max()
    if n > 100:
        assert comfort.sperling_index(a, dt) == pytest.approx(comfort.sperling_index_from_psd(fr, Pr), rel=1e-12)


def test_sperling_index():
    """Sperling's index of a 2 Hz sine of amplitude 10 cm/s^2 is (B^2 a^2 / 2)^0.15 from the
    PSD and from the time history; it scales as a^(2/6.67); lateral weighs 1.25 x vertical."""
    f0, amp = 2.0, 0.1  # m/s^2
    B = comfort.sperling_weighting(f0)
    expect = (B ** 2 * (100 * amp) ** 2 / 2) ** (1 / 6.67)
    dt = 0.005
    t = np.arange(0, 200, dt)
    a = amp * np.sin(2 * np.pi * f0 * t)
    assert comfort.sperling_index(a, dt) == pytest.approx(expect, rel=0.01)
    assert comfort.sperling_index(4 * a, dt) == pytest.approx(4 ** (2 / 6.67) * comfort.sperling_index(a, dt), rel=1e-9)
    assert comfort.sperling_weighting(f0, "lateral") == pytest.approx(1.25 * B)
    # the weighting peaks between 4 and 8 Hz and falls towards 0 and 30 Hz
    f = np.linspace(0.5, 30, 600)
    assert 4 < f[np.argmax(comfort.sperling_weighting(f))] < 8
    with pytest.raises(ParameterError, match="direction"):
        comfort.sperling_weighting(f0, "roll")
