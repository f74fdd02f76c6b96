"""Tests of maglev_ctrl.guideway.irregularity: Eqs. (34a)-(34b), Table 5, fast evaluation, files."""

from __future__ import annotations

import math

import numpy as np
import pytest

from maglev_ctrl.guideway.irregularity import (
    CHANNELS,
    COMPONENTS,
    MIXING,
    CoherentProfile,
    IrregularityProfile,
    MeasuredProfile,
    harmonic_wavenumbers,
    load_profile,
    psd_eq34a,
    psd_fra_class,
    psd_seven_parameter,
    bogie_base,
    fit_psd,
)
from maglev_ctrl.config.params import ParameterError, default_params
from maglev_ctrl.config.scenario import load_scenario


@pytest.fixture(scope="module")
def p():
    return default_params()


@pytest.fixture(scope="module")
def prof(p):
    return IrregularityProfile.synthesize(p, "normal", seed=0)


# ----------------------------------------------------------------------------- spectrum
def test_psd_eq34a_values():
    A, W1, W2 = 2.16e-8, 23.3e-3, 13.1e-2
    assert psd_eq34a(0.0, A, W1, W2) == pytest.approx(A / W1 ** 2, rel=1e-15)
    # high-wavenumber asymptote A W2^2 / W^4
    assert psd_eq34a(1e3, A, W1, W2) == pytest.approx(A * W2 ** 2 / 1e12, rel=1e-7)
    W = 0.1
    assert psd_eq34a(W, A, W1, W2) == pytest.approx(A * W2 ** 2 / ((W ** 2 + W1 ** 2) * (W ** 2 + W2 ** 2)),
                                                    rel=1e-15)


def test_fra_class_spectra_are_separate_and_ordered():
    W = np.array([0.05, 0.8245, 3.0])
    S = np.array([psd_fra_class(W, c) for c in range(1, 7)])
    assert np.all(np.diff(S, axis=0) < 0)  # class 6 is the best track
    # at Omega = Omega_c: k A / (2 Omega_c^2), class 3 vertical A = 0.6816 cm^2 rad/m
    assert S[2, 1] == pytest.approx(0.25 * 0.6816e-4 / (2 * 0.8245 ** 2), rel=1e-12)
    with pytest.raises(ParameterError, match="track class 7"):
        psd_fra_class(W, 7)


def test_default_band(prof):
    m = harmonic_wavenumbers(0.002, 0.01, 6.2832)
    assert m[0] == 5 and m[-1] == 3141 and np.all(np.diff(m) == 1)
    assert prof.n_harmonics == 3137
    np.testing.assert_allclose(prof.wavenumbers[[0, -1]], [0.01, 6.282], rtol=1e-15)
    assert prof.period == pytest.approx(2 * math.pi / 0.002, rel=1e-15)


def test_amplitudes_follow_eq34b(prof, p):
    W = prof.wavenumbers
    for ch in CHANNELS:
        fam = ch.split("_")[0]
        S = psd_eq34a(W, p[f"irregularity.{fam}.A"], p[f"irregularity.{fam}.Omega1"], p[f"irregularity.{fam}.Omega2"])
        np.testing.assert_allclose(prof.amplitudes[ch], np.sqrt(2 * S * 0.002), rtol=1e-15)
        assert np.all((prof.phases[ch] >= 0) & (prof.phases[ch] < 2 * math.pi))
    # the four channels carry different phases
    ph = np.array([prof.phases[ch] for ch in CHANNELS])
    assert np.min(np.abs(ph[:, None, :] - ph[None, :, :]).max(axis=2) + np.eye(4) * 10) > 1.0


def test_seed_reproducibility(p, prof):
    x = np.linspace(0, 1000, 501)
    same = IrregularityProfile.synthesize(p, "normal", seed=0)
    other = IrregularityProfile.synthesize(p, "normal", seed=1)
    for ch in CHANNELS:
        a = prof.evaluate(ch, x)
        np.testing.assert_array_equal(a, same.evaluate(ch, x))
        assert np.sqrt(np.mean((a - other.evaluate(ch, x)) ** 2)) > 0.5 * np.sqrt(prof.variance(ch))


def test_mean_square_over_one_period_equals_sum_of_half_squares(prof):
    """Exact harmonic identity: (1/P) int_0^P w^2 dx = sum a_i^2 / 2 for P = 2 pi / dOmega.
    The trapezoid rule on M = 8192 > 2 max(m_i) equal steps is exact for this trigonometric
    polynomial, so the identity holds to rounding."""
    x = prof.period * np.arange(8192) / 8192
    for ch in ("vertical_left", "lateral_right"):
        w = prof.evaluate(ch, x)
        assert np.mean(w ** 2) == pytest.approx(prof.variance(ch), rel=1e-12)
        # the variance equals the midpoint sum of S dOmega over the band (Eq. 34b by construction)
    # left and right are independent: their correlation over a period is small
    wl = prof.evaluate("vertical_left", x)
    wr = prof.evaluate("vertical_right", x)
    assert abs(np.mean(wl * wr)) / prof.variance("vertical_left") < 0.1


def test_grades(p, prof):
    x = np.linspace(-50, 600, 301)
    poor = IrregularityProfile.synthesize(p, "poor", seed=0)
    good = IrregularityProfile.synthesize(p, "good", seed=0)
    none = IrregularityProfile.synthesize(p, "none", seed=0)
    amp = IrregularityProfile.synthesize(p.with_overrides({"irregularity.grade_scales": "amplitude"}), "poor", seed=0)
    for ch in CHANNELS:
        w = prof.evaluate(ch, x)
        tol = 1e-13 * np.abs(w).max()
        np.testing.assert_allclose(poor.evaluate(ch, x), math.sqrt(2) * w, rtol=0, atol=tol)
        np.testing.assert_allclose(good.evaluate(ch, x), math.sqrt(0.5) * w, rtol=0, atol=tol)
        np.testing.assert_allclose(amp.evaluate(ch, x), 2 * w, rtol=0, atol=tol)
        assert poor.variance(ch) == pytest.approx(2 * prof.variance(ch), rel=1e-14)  # RMS x sqrt(2)
        for order in (0, 1, 2):
            assert np.all(none.evaluate(ch, x, order) == 0)
            assert np.all(none.evaluate(ch, x, order, method="fast") == 0)
    assert poor.target_psd("vertical_left", 0.5) == pytest.approx(2 * prof.target_psd("vertical_left", 0.5))
    assert amp.target_psd("vertical_left", 0.5) == pytest.approx(4 * prof.target_psd("vertical_left", 0.5))


def test_derivatives_match_finite_differences(prof):
    """8th-order central differences (step 0.01 m, truncation ~(Omega_max h)^8 / 630 ~ 4e-13)
    of the exact sum agree with the analytic derivatives to 1e-6 of their maximum."""
    x = np.linspace(3.0, 997.0, 300)
    h = 0.01
    c = np.array([1 / 280, -4 / 105, 1 / 5, -4 / 5, 0, 4 / 5, -1 / 5, 4 / 105, -1 / 280])
    offs = np.arange(-4, 5) * h
    for ch in ("vertical_right", "lateral_left"):
        for order in (1, 2):
            f = np.array([prof.evaluate(ch, x + o, order - 1) for o in offs])
            fd = c @ f / h
            exact = prof.evaluate(ch, x, order)
            assert np.max(np.abs(fd - exact)) < 1e-6 * np.max(np.abs(exact))


def test_fast_path_matches_exact_sum(prof):
    """Quintic Hermite on the FFT grid (M = 2^17, h = 0.024 m): measured max error / max |f|
    = 3e-13 (value), 1e-11 (slope), 7e-11 (curvature) for the default band."""
    M, h = prof.fast_grid()
    assert M == 2 ** 17 and h == pytest.approx(prof.period / M)
    rng = np.random.default_rng(11)
    x = np.concatenate([rng.uniform(-200.0, 7000.0, 2500), np.arange(5) * h, [prof.period, -prof.period]])
    for ch in CHANNELS:
        for order, tol in ((0, 1e-11), (1, 1e-10), (2, 1e-9)):
            e = prof.evaluate(ch, x, order)
            f = prof.evaluate(ch, x, order, method="fast")
            assert np.max(np.abs(f - e)) < tol * np.max(np.abs(e))
    # a coarser grid is O(h^6): halving h divides the error by ~64
    errs = []
    for Mc in (2 ** 14, 2 ** 15):
        q = IrregularityProfile(prof.multipliers, prof.delta_Omega, prof.amplitudes, prof.phases, fast_points=Mc)
        xs = x[:800]
        errs.append(np.max(np.abs(q.evaluate("vertical_left", xs, method="fast") - q.evaluate("vertical_left", xs))))
    assert 30 < errs[0] / errs[1] < 130


def test_welch_psd_matches_eq34a(prof):
    """1000 m of each channel, Welch (25 m Hann segments, 75 % overlap).  Over the bins from
    the 6th (1.5 rad/m; below, the 0.25 rad/m resolution biases the Omega^-4 slope) to
    0.9 Omega_max: mean |ln(S_est/S)| = 0.092, 0.082, 0.107, 0.097 (mean 0.095) and mean
    ln(S_est/S) = -0.047, 0.025, 0.056, 0.023.  The scatter is the estimator's (it falls to
    0.03 for 4000 m); over 40 seeds the four-channel mean stays in 0.06-0.098."""
    errs, bias = [], []
    for ch in CHANNELS:
        W, S = prof.estimate_psd(ch, 1000.0, 0.25)
        T = prof.target_psd(ch, W)
        sel = (np.arange(W.size) >= 5) & (W <= 0.9 * 6.2832)
        assert sel.sum() == 17
        ln = np.log(S[sel] / T[sel])
        errs.append(np.mean(np.abs(ln)))
        bias.append(np.mean(ln))
    assert np.mean(errs) < 0.10
    assert max(errs) < 0.15
    assert abs(np.mean(bias)) < 0.05


def test_psd_units_per_rad_per_m(prof):
    """Parseval: the estimate integrates over Omega to the variance of a pure harmonic."""
    a, W0 = 2e-3, 0.6 * math.pi
    single = IrregularityProfile([300], W0 / 300, {ch: [a] for ch in CHANNELS}, {ch: [0.3] for ch in CHANNELS})
    W, S = single.estimate_psd("vertical_left", 2000.0, 0.1, segment_length=100.0)
    assert np.sum(S) * (W[1] - W[0]) == pytest.approx(a ** 2 / 2, rel=0.01)
    assert W[np.argmax(S)] == pytest.approx(W0, abs=W[1] - W[0])


# ----------------------------------------------------------------------------- files
def test_npz_round_trip(prof, tmp_path):
    path = prof.to_npz(tmp_path / "prof.npz")
    back = load_profile(path)
    assert isinstance(back, IrregularityProfile)
    assert back.metadata == prof.metadata
    x = np.linspace(-10, 2000, 777)
    for ch in CHANNELS:
        np.testing.assert_array_equal(back.evaluate(ch, x, 1), prof.evaluate(ch, x, 1))
        np.testing.assert_array_equal(back.evaluate(ch, x, 2, method="fast"), prof.evaluate(ch, x, 2, method="fast"))


def test_csv_round_trip_and_measured_profile(prof, tmp_path):
    path = prof.to_csv(tmp_path / "prof.csv", length=200.0, dx=0.05)
    meas = MeasuredProfile.from_csv(path)
    assert meas.metadata["grade"] == "normal" and meas.metadata["seed"] == 0
    assert meas.metadata["Omega_max"] == 6.2832
    x, vals = prof.sample(200.0, 0.05)
    np.testing.assert_array_equal(meas.x, x)
    for ch in CHANNELS:
        np.testing.assert_array_equal(meas.values[ch], vals[ch])
        # the spline interpolates the samples (to rounding)
        np.testing.assert_allclose(meas.evaluate(ch, x), vals[ch], rtol=0, atol=1e-14 * np.abs(vals[ch]).max())
    # between samples (dx = 0.05 m, Omega_max dx = 0.31) the quintic spline is accurate to
    # 4e-11 (value), 2e-8 (slope), 4e-6 (curvature) of the maximum
    xt = np.random.default_rng(5).uniform(1.0, 199.0, 2000)
    for order, tol in ((0, 1e-9), (1, 1e-7), (2, 2e-5)):
        e = prof.evaluate("vertical_left", xt, order)
        assert np.max(np.abs(meas.evaluate("vertical_left", xt, order) - e)) < tol * np.max(np.abs(e))
    # measured -> csv -> measured, and measured -> npz -> measured
    again = MeasuredProfile.from_csv(meas.to_csv(tmp_path / "again.csv"))
    npz = load_profile(meas.to_npz(tmp_path / "meas.npz"))
    for ch in CHANNELS:
        np.testing.assert_array_equal(again.evaluate(ch, xt, 2), meas.evaluate(ch, xt, 2))
        np.testing.assert_array_equal(npz.evaluate(ch, xt, 1), meas.evaluate(ch, xt, 1))


def _write(path, header, rows):
    path.write_text(header + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return path


def test_measured_profile_errors(tmp_path):
    cols = "x," + ",".join(CHANNELS)
    good = [[i * 0.5, 0.0, 0.0, 0.0, 0.0] for i in range(10)]
    bad_x = [r[:] for r in good]
    bad_x[4][0] = 1.0
    with pytest.raises(ParameterError, match=r"nonmono\.csv: column 'x' is not strictly increasing between "
                                             r"samples 4 and 5 \(x = 1\.5 then 1\.0\)"):
        MeasuredProfile.from_csv(_write(tmp_path / "nonmono.csv", cols, bad_x))
    nan = [r[:] for r in good]
    nan[3][2] = "nan"
    with pytest.raises(ParameterError, match=r"nan\.csv: column 'vertical_right'.*not finite"):
        MeasuredProfile.from_csv(_write(tmp_path / "nan.csv", cols, nan))
    with pytest.raises(ParameterError, match=r"cols\.csv: wrong columns: missing \['lateral_right'\], "
                                             r"unexpected \['lat_r'\]"):
        MeasuredProfile.from_csv(_write(tmp_path / "cols.csv", cols.replace("lateral_right", "lat_r"), good))
    txt = [r[:] for r in good]
    txt[2][3] = "abc"
    with pytest.raises(ParameterError, match=r"txt\.csv: column 'lateral_left', line 4: value 'abc'"):
        MeasuredProfile.from_csv(_write(tmp_path / "txt.csv", cols, txt))
    with pytest.raises(ParameterError, match="short.csv: column 'x' has 3 samples"):
        MeasuredProfile.from_csv(_write(tmp_path / "short.csv", cols, good[:3]))
    with pytest.raises(ParameterError, match="missing.csv: file not found"):
        MeasuredProfile.from_csv(tmp_path / "missing.csv")
    meas = MeasuredProfile.from_csv(_write(tmp_path / "ok.csv", cols, good))
    with pytest.raises(ParameterError, match=r"ok\.csv: position x = 7\.0 .*outside the measured range"):
        meas.evaluate("vertical_left", [1.0, 7.0])
    zero = MeasuredProfile(meas.x, meas.values, outside="zero")
    assert zero.evaluate("lateral_left", [-1.0, 100.0], 2).tolist() == [0.0, 0.0]


def test_bad_inputs(p, prof):
    with pytest.raises(ParameterError, match="grade 'bad'"):
        IrregularityProfile.synthesize(p, "bad")
    with pytest.raises(ParameterError, match="seed -1"):
        IrregularityProfile.synthesize(p, "normal", seed=-1)
    with pytest.raises(ParameterError, match="channel 'vertical'"):
        prof.evaluate("vertical", [0.0])
    with pytest.raises(ParameterError, match="order 3"):
        prof.evaluate("vertical_left", [0.0], 3)
    with pytest.raises(ParameterError, match="method 'slow'"):
        prof.evaluate("vertical_left", [0.0], method="slow")
    with pytest.raises(ParameterError, match="Omega_min"):
        harmonic_wavenumbers(0.002, 1.0, 0.5)
    with pytest.raises(ParameterError, match="power of two"):
        IrregularityProfile(prof.multipliers, prof.delta_Omega, prof.amplitudes, prof.phases,
                            fast_points=5000).fast_grid()


def test_plot_returns_figure(prof):
    fig = prof.plot(length=100.0, dx=0.5, psd_length=400.0)
    axes = fig.get_axes()
    assert len(axes) == 4
    assert len(axes[0].get_lines()) == 2 and len(axes[3].get_lines()) == 3  # two channels + target
    y = axes[0].get_lines()[0].get_ydata()
    np.testing.assert_allclose(y, 1e3 * prof.evaluate("vertical_left", np.arange(201) * 0.5), rtol=1e-12)


# ----------------------------------------------------------------------------- two plates
@pytest.fixture(scope="module")
def coh(p):
    return IrregularityProfile.synthesize(p, "normal", seed=0, plates="coherent")


def test_independent_plates_keep_the_synthesis_bit_for_bit(p):
    """'independent' is the paper's Sec. 3.2 synthesis, unchanged: the documented recipe
    (one default_rng(seed) stream, uniform phases per channel in CHANNELS order, amplitudes
    sqrt(2 S dOmega)) re-done here gives the same bits, and so does the SHA-256 of the
    seed-1 arrays as the toolbox wrote them before the coherent description existed."""
    import hashlib

    prof = IrregularityProfile.synthesize(p, "normal", seed=1)
    assert prof.metadata.get("plates", "independent") == "independent" and type(prof) is IrregularityProfile
    W = prof.wavenumbers
    rng = np.random.default_rng(1)
    h = hashlib.sha256()
    for ch in CHANNELS:
        fam = ch.split("_")[0]
        S = psd_eq34a(W, p[f"irregularity.{fam}.A"], p[f"irregularity.{fam}.Omega1"], p[f"irregularity.{fam}.Omega2"])
        np.testing.assert_array_equal(prof.amplitudes[ch], 1.0 * np.sqrt(2.0 * S * 0.002))
        np.testing.assert_array_equal(prof.phases[ch], rng.uniform(0.0, 2 * np.pi, W.size))
        h.update(prof.amplitudes[ch].tobytes())
        h.update(prof.phases[ch].tobytes())
    assert h.hexdigest() == "be560f4fe04c445140a0d3efad94fd229bbf894f95ff53d434915a5e10167bbb"


def test_paper_scenarios_state_independent_plates():
    """The paper's scenario files say 'independent' explicitly, so they reproduce the paper
    whatever the description of a new scenario."""
    import tomllib
    from maglev_ctrl.config.params import models_dir

    for name in ("base_case.toml", "train_sec53.toml"):
        with open(models_dir() / name, "rb") as fh:
            assert tomllib.load(fh)["scenario"]["irregularity"]["plates"] == "independent", name
    assert load_scenario().plates == "independent"
    assert load_scenario(overrides={"scenario.irregularity.plates": "coherent"}).plates == "coherent"
    with pytest.raises(ParameterError, match="scenario.irregularity.plates.*'both'.*'independent', 'coherent'"):
        load_scenario(overrides={"scenario.irregularity.plates": "both"})
    with pytest.raises(ParameterError, match="plates 'both'"):
        IrregularityProfile.synthesize(default_params(), "normal", 0, plates="both")


def test_coherent_plates_are_mean_plus_minus_half_the_difference(coh):
    """Convention: cross-level c = z_right - z_left, gauge g = y_right - y_left (z down, +y
    right); left = mean - c/2, right = mean + c/2.  The plate channels (one harmonic sum
    each) equal the combination of the component sums, evaluated separately, to rounding."""
    assert isinstance(coh, CoherentProfile) and coh.metadata["plates"] == "coherent"
    x = np.linspace(-40.0, 2500.0, 1201)
    comp = IrregularityProfile(coh.multipliers, coh.delta_Omega,
                               dict(zip(CHANNELS, (coh.component_amplitudes[k] for k in COMPONENTS))),
                               dict(zip(CHANNELS, (coh.component_phases[k] for k in COMPONENTS))))
    vals = {k: comp.evaluate(ch, x) for k, ch in zip(COMPONENTS, CHANNELS)}
    scale = max(np.abs(v).max() for v in vals.values())
    for order in (0, 2):
        cv = {k: comp.evaluate(ch, x, order) for k, ch in zip(COMPONENTS, CHANNELS)}
        sc = max(np.abs(v).max() for v in cv.values())
        for i, ch in enumerate(CHANNELS):
            want = sum(MIXING[i, j] * cv[k] for j, k in enumerate(COMPONENTS))
            assert np.max(np.abs(coh.evaluate(ch, x, order) - want)) < 1e-12 * sc, (ch, order)
    np.testing.assert_allclose(coh.evaluate("vertical_right", x) - coh.evaluate("vertical_left", x),
                               vals["cross_level"], rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(coh.evaluate_component("gauge", x), vals["gauge"], rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(coh.evaluate_component("mean_vertical", x), vals["mean_vertical"], rtol=0,
                               atol=1e-12 * scale)


def test_coherent_split_keeps_table5_per_plate_and_follows_the_fra_class(p, coh):
    """'table5' spectra: each plate keeps Eq. (34a) exactly (S_mean + S_diff / 4 = S); the
    difference carries phi = Omega^2 / (2 Omega^2 + Omega_s^2) of it (closed form of the FRA
    ratio, class 3: Omega_s = 0.852 rad/m), so the plates are coherent at long wavelengths
    (phi -> 0) and independent at short ones (phi -> 1/2: S_mean = S / 2, S_diff = 2 S)."""
    W = np.geomspace(0.01, 6.28, 200)
    Os = p["irregularity.fra.Omega_s"][2]
    assert Os == 0.852 and p["irregularity.fra.track_class"] == 3
    phi = W ** 2 / (2 * W ** 2 + Os ** 2)
    for fam, mean, diff in (("vertical", "mean_vertical", "cross_level"), ("lateral", "mean_lateral", "gauge")):
        S = psd_eq34a(W, p[f"irregularity.{fam}.A"], p[f"irregularity.{fam}.Omega1"], p[f"irregularity.{fam}.Omega2"])
        np.testing.assert_allclose(coh.component_target_psd(mean, W), (1 - phi) * S, rtol=1e-12)
        np.testing.assert_allclose(coh.component_target_psd(diff, W), 4 * phi * S, rtol=1e-12)
        for side in ("left", "right"):
            np.testing.assert_allclose(coh.target_psd(f"{fam}_{side}", W), S, rtol=1e-12)
    assert phi[0] < 2e-4 and abs(phi[-1] - 0.5) < 0.01
    # the variance of the cross-level over one period: 1.64e-8 m^2 (0.128 mm RMS) against
    # 2 x 8.95e-7 (1.34 mm) for independent plates; each plate keeps 0.946 mm RMS
    assert coh.component_variance("cross_level") == pytest.approx(
        np.sum(coh.component_amplitudes["cross_level"] ** 2) / 2, rel=1e-14)
    assert coh.component_variance("cross_level") < 0.02 * 2 * coh.variance("vertical_left")


def test_fra_class_difference_spectra(p):
    """FRA cross-level and gauge: 4 k A Omega_c^2 / ((Omega^2 + Omega_c^2)(Omega^2 +
    Omega_s^2)), bounded at Omega -> 0 (4 k A / Omega_s^2) and 4 times the profile (the
    difference of two independent plates) for Omega >> Omega_s, Omega_c."""
    k, Oc = 0.25, 0.8245
    for cls_, Av, Aa, Os in ((3, 0.6816e-4, 0.4128e-4, 0.8520), (6, 0.0339e-4, 0.0339e-4, 0.4380)):
        assert psd_fra_class(1e-6, cls_, "cross_level") == pytest.approx(4 * k * Av / Os ** 2, rel=1e-9)
        assert psd_fra_class(1e-6, cls_, "gauge") == pytest.approx(4 * k * Aa / Os ** 2, rel=1e-9)
        big = 1e3
        assert psd_fra_class(big, cls_, "cross_level") == pytest.approx(
            4 * psd_fra_class(big, cls_, "vertical"), rel=1e-5)
        assert psd_fra_class(big, cls_, "gauge") == pytest.approx(4 * psd_fra_class(big, cls_, "lateral"), rel=1e-5)
    with pytest.raises(ParameterError, match="kind 'twist'"):
        psd_fra_class(1.0, 3, "twist")
    # 'fra' levels: the four FRA spectra themselves
    q = IrregularityProfile.synthesize(p.with_overrides({"irregularity.coherent.spectra": "fra"}), "normal", 0,
                                       plates="coherent")
    W = np.array([0.05, 0.5, 5.0])
    for comp, kind in zip(COMPONENTS, ("vertical", "cross_level", "lateral", "gauge")):
        np.testing.assert_allclose(q.component_target_psd(comp, W), psd_fra_class(W, 3, kind), rtol=1e-12)


def test_welch_psd_of_coherent_components_matches_targets(coh):
    """1000 m, Welch as in test_welch_psd_matches_eq34a, for the four processes (from the
    plate channels: mean = (left + right)/2, difference = right - left) and the four plates:
    measured mean |ln(S_est/S)| = 0.092, 0.080, 0.108, 0.095 (components), 0.088, 0.134,
    0.101, 0.090 (plates); the same scatter as the independent channels."""
    errs, bias = [], []
    for ch in COMPONENTS + CHANNELS:
        W, S = coh.estimate_psd(ch, 1000.0, 0.25)
        T = coh.target_psd(ch, W)
        sel = (np.arange(W.size) >= 5) & (W <= 0.9 * 6.2832)
        ln = np.log(S[sel] / T[sel])
        errs.append(np.mean(np.abs(ln)))
        bias.append(np.mean(ln))
    assert np.mean(errs[:4]) < 0.10 and np.mean(errs[4:]) < 0.11
    assert max(errs) < 0.15
    assert abs(np.mean(bias)) < 0.05


def test_coherent_covariance_is_the_ensemble_of_realisations(p, coh):
    """harmonic_covariance (MIXING diag(a_k^2/2) MIXING^T) against 60 realisations: the
    sample covariance of the plate harmonics, summed over a band, within its scatter
    (each band holds >= 150 harmonics x 60 seeds; tolerance 6 % of the diagonal)."""
    P = coh.harmonic_covariance()
    assert np.allclose(P, np.swapaxes(P, 1, 2).conj())
    acc = np.zeros_like(P, dtype=complex)
    seeds = range(100, 160)
    for s in seeds:
        r = IrregularityProfile.synthesize(p, "normal", s, plates="coherent")
        u = np.array([r.amplitudes[ch] * np.exp(-1j * r.phases[ch]) for ch in CHANNELS]).T  # (n, 4)
        acc += np.einsum("nc,nd->ncd", u, u.conj()) / 2
    acc /= len(seeds)
    for lo, hi in ((0, 150), (150, 600), (600, 3137)):
        A, B = acc[lo:hi].sum(axis=0), P[lo:hi].sum(axis=0)
        tol = 0.06 * np.max(np.diag(B))
        assert np.max(np.abs(A - B)) < tol, (lo, hi)
    # left/right coherence: strong at the long end, near zero at the short end
    gam = P[:, 0, 1] / np.sqrt(P[:, 0, 0] * P[:, 1, 1])
    assert gam[0] > 0.999 and abs(gam[-1]) < 0.02


def test_coherent_npz_round_trip(coh, tmp_path):
    path = coh.to_npz(tmp_path / "coh.npz")
    back = load_profile(path)
    assert isinstance(back, CoherentProfile)
    x = np.linspace(0.0, 500.0, 77)
    for ch in CHANNELS:
        np.testing.assert_array_equal(back.evaluate(ch, x), coh.evaluate(ch, x))
    np.testing.assert_array_equal(back.harmonic_covariance(), coh.harmonic_covariance())


def test_identical_plates_3d_equals_2d(p):
    """The symmetric subspace: 3D on identical vertical profiles on both plates and no
    lateral irregularity runs exactly the 2D model (girder included): every 2D channel
    (sensor, loop and magnet of the +y member of each mirror pair; a 2D magnet's force is
    its pair's sum) and every common summary agree to 1e-10 of the channel's maximum
    (measured: 4.6e-12 and 5e-15)."""
    import re

    from maglev_ctrl import Simulation, build_vehicle

    base = IrregularityProfile.synthesize(p, "normal", seed=3)
    v, th, z = base.amplitudes["vertical_right"], base.phases["vertical_right"], np.zeros(base.n_harmonics)
    sym = IrregularityProfile(base.multipliers, base.delta_Omega,
                              {"vertical_left": v, "vertical_right": v, "lateral_left": z, "lateral_right": z},
                              {"vertical_left": th, "vertical_right": th, "lateral_left": z, "lateral_right": z})
    res = {}
    for model in ("3d", "2d"):
        sc = load_scenario(overrides={"scenario.model": model, "scenario.layout.run_in_m": 40.0,
                                      "scenario.layout.run_out_m": 20.0})
        res[model] = Simulation(sc, p, profile=sym).run()
    a, b = res["3d"], res["2d"]
    m2 = build_vehicle(p, "2d")
    sp, mp = m2.groups["sensor_pairs"], m2.groups["magnet_pairs"]
    checked = 0
    for c in b.units:
        mm = re.match(r"vehicle1\.bogie(\d)\.(sensor|loop|magnet)(\d)\.(\w+)$", c)
        if mm:
            j, kind, i, q = mm.groups()
            i = int(i) - 1
            if kind in ("sensor", "loop"):
                x = a[f"vehicle1.bogie{j}.{kind}{sp[i][0] + 1}.{q}"]
            elif q == "force_z":
                x = sum(a[f"vehicle1.bogie{j}.magnet{k + 1}.{q}"] for k in mp[i])
            else:
                x = a[f"vehicle1.bogie{j}.magnet{mp[i][0] + 1}.{q}"]
        else:
            x = a[c]
        y = b[c]
        assert np.max(np.abs(x - y)) <= 1e-10 * max(np.max(np.abs(y)), 1e-30), c
        checked += 1
    assert checked == len(b.units) > 40
    assert np.max(np.abs(a["vehicle1.cabin.acc_y"])) < 1e-12 * np.max(np.abs(a["vehicle1.cabin.acc_z"]))
    for k in set(a.summary) & set(b.summary):
        x, y = a.summary[k], b.summary[k]
        if isinstance(x, float):
            assert x == pytest.approx(y, rel=1e-10, abs=1e-30, nan_ok=True), k  # NaN: not for this magnet model


# ----------------------------------------------------------------------------- measured profiles
SEVEN_TRUTH = {"B": 0.0, "C": 0.04, "D": 0.0, "F": 0.0}  # numerator zero at f = 0.2 /m (5 m): flattens to f^-2


def _seven_truth():
    """Table 5's vertical spectrum written in the seven-parameter form, with a numerator
    that flattens it to f^-2 below 5 m wavelength (as measured maglev spectra do)."""
    f1, f2 = 0.0233 / (2 * math.pi), 0.131 / (2 * math.pi)
    C = SEVEN_TRUTH["C"]
    return dict(A=2.16e-8 * 0.131 ** 2 / (8 * math.pi ** 3 * C), B=0.0, C=C, D=0.0, E=f1 ** 2 + f2 ** 2, F=0.0,
                G=(f1 * f2) ** 2)


def test_seven_parameter_form_units():
    """S(f) = A (f^2 + B f + C)/(f^4 + D f^3 + E f^2 + F f + G) per cycle/m, returned per
    rad/m (/ 2 pi).  With B = D = F = 0 and f << sqrt(C) it is Eq. (34a) written in f:
    A_34 Omega2^2 / ((Omega^2 + Omega1^2)(Omega^2 + Omega2^2)) (ratio 1 + f^2/C)."""
    tr = _seven_truth()
    W = 0.05
    f = W / (2 * math.pi)
    direct = tr["A"] * (f ** 2 + tr["C"]) / (f ** 4 + tr["E"] * f ** 2 + tr["G"]) / (2 * math.pi)
    assert psd_seven_parameter(W, *tr.values()) == pytest.approx(direct, rel=1e-14)
    assert psd_seven_parameter(W, *tr.values()) == pytest.approx(psd_eq34a(W, 2.16e-8, 0.0233, 0.131) *
                                                                 (1 + f ** 2 / tr["C"]), rel=1e-12)


def test_fit_psd_of_a_measured_table5_profile(p):
    """3000 m of the synthesised Table 5 profile as a measured file (samples every 0.1 m),
    Welch with 200 m segments, fitted over 0.15-6 rad/m: both forms follow Eq. (34a)
    within 12 % over the band (measured 9 % and 8 %); the Eq. (34a) fit gives the
    high-wavenumber level A Omega2^2 within 5 % (2 %) and Omega2 within 10 % (5 %).
    Omega1 = 0.023 rad/m lies below the band and is not determined by these data."""
    prof = IrregularityProfile.synthesize(p, "normal", seed=0)
    x, vals = prof.sample(3000.0, 0.1)
    meas = MeasuredProfile(x, vals)
    W = np.geomspace(0.15, 6.0, 60)
    true = psd_eq34a(W, 2.16e-8, 0.0233, 0.131)
    for form in ("eq34a", "seven"):
        fit = meas.fit_psd("vertical_left", form, length=2990.0, dx=0.1, segment_length=200.0,
                           Omega_range=(0.15, 6.0))
        assert fit.form == form and set(fit.params) == set("ABCDEFG" if form == "seven" else ("A", "Omega1", "Omega2"))
        assert np.max(np.abs(np.log(fit(W) / true))) < 0.12, form
        assert fit.rms_log_error < 0.08
    fit = meas.fit_psd("vertical_left", "eq34a", length=2990.0, dx=0.1, segment_length=200.0, Omega_range=(0.15, 6.0))
    assert fit.params["A"] * fit.params["Omega2"] ** 2 == pytest.approx(2.16e-8 * 0.131 ** 2, rel=0.05)
    assert fit.params["Omega2"] == pytest.approx(0.131, rel=0.10)
    with pytest.raises(ParameterError, match="form 'eq99'"):
        fit_psd(W, true, "eq99")


def test_seven_parameter_fit_where_eq34a_cannot(p):
    """A profile synthesised from a seven-parameter spectrum that flattens below 5 m: the
    seven-parameter fit follows it within 12 % (measured 8.4 %, RMS 2.9 %), the Eq. (34a)
    form cannot (RMS log error > 0.3; measured 0.64)."""
    tr = _seven_truth()
    base = IrregularityProfile.synthesize(p, "normal", seed=0)
    S = psd_seven_parameter(base.wavenumbers, *tr.values())
    rng = np.random.default_rng(5)
    q = IrregularityProfile(base.multipliers, base.delta_Omega,
                            {ch: np.sqrt(2 * S * base.delta_Omega) for ch in CHANNELS},
                            {ch: rng.uniform(0, 2 * np.pi, S.size) for ch in CHANNELS})
    seven = q.fit_psd("vertical_left", "seven", length=3000.0, dx=0.1, segment_length=200.0, Omega_range=(0.15, 6.0))
    eq = q.fit_psd("vertical_left", "eq34a", length=3000.0, dx=0.1, segment_length=200.0, Omega_range=(0.15, 6.0))
    W = np.geomspace(0.15, 6.0, 60)
    assert np.max(np.abs(np.log(seven(W) / psd_seven_parameter(W, *tr.values())))) < 0.12
    assert seven.rms_log_error < 0.05
    assert eq.rms_log_error > 0.3


def test_geometry_report_cross_level_and_twist(p):
    """One harmonic of cross-level c = a cos(Omega x) on the right plate: RMS a / sqrt(2),
    twist over the bogie base b: 2 a |sin(Omega b / 2)| peak, sqrt(2) a |sin(Omega b/2)| RMS
    (over whole periods).  b is the sensor base of the vehicle parameters (1.42 m for
    Table 1), not a literal, and follows them.  Coherent plates: 0.128 mm RMS cross-level
    and 0.048 mm twist against 1.31 mm and 0.120 mm for independent plates (seed 0)."""
    assert bogie_base(p) == pytest.approx(1.42, rel=1e-12)
    q = p.with_overrides({"vehicle.sensor.x": [0.9, 0.9, -0.9, -0.9],
                          "vehicle.magnet.x": [1.195, 0.605, 1.195, 0.605, -0.605, -1.195, -0.605, -1.195]})
    assert bogie_base(q) == pytest.approx(1.8, rel=1e-12)
    a, W = 1e-3, 2 * np.pi / 10.0
    one = IrregularityProfile([1], W, {"vertical_left": [0.0], "vertical_right": [a], "lateral_left": [0.0],
                                       "lateral_right": [2 * a]},
                              {ch: [0.0] for ch in CHANNELS})
    for pp, b in ((p, 1.42), (q, 1.8)):
        r = one.geometry_report(pp, length=1000.0, dx=0.01)
        assert r.base_m == pytest.approx(b)
        assert r.cross_level_rms_m == pytest.approx(a / np.sqrt(2), rel=1e-4)
        assert r.cross_level_max_m == pytest.approx(a, rel=1e-9)
        assert r.twist_max_m == pytest.approx(2 * a * abs(np.sin(W * b / 2)), rel=1e-4)
        assert r.twist_rms_m == pytest.approx(np.sqrt(2) * a * abs(np.sin(W * b / 2)), rel=1e-4)
        assert r.twist_max_per_m == pytest.approx(r.twist_max_m / b)
        assert r.gauge_rms_m == pytest.approx(2 * a / np.sqrt(2), rel=1e-4)
    ind = IrregularityProfile.synthesize(p, "normal", 0).geometry_report(p)
    coh = IrregularityProfile.synthesize(p, "normal", 0, plates="coherent").geometry_report(p)
    assert coh.cross_level_rms_m < 0.15 * ind.cross_level_rms_m
    assert coh.twist_rms_m < 0.5 * ind.twist_rms_m
    # a measured file: its own range less one base
    x, vals = IrregularityProfile.synthesize(p, "normal", 0).sample(200.0, 0.1)
    m = MeasuredProfile(x, vals).geometry_report(p, dx=0.05)
    assert m.length_m == pytest.approx(200.0 - 1.42) and m.cross_level_max_m > 0
