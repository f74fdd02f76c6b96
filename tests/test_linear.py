"""python-control export, mode labels, frequency responses and margins (verified by
closed-loop eigenvalues at the margin)."""

import math
import re

import control
import numpy as np
import pytest

from maglev_ctrl.analysis import linear


def closed_loop_eigs_with_gain(model, loop_idx, kappa):
    g = np.ones(model.n_loops)
    g[loop_idx] = kappa
    return np.linalg.eigvals(model.linearize(g)[0])


def test_named_signals(m3):
    sys = linear.closed_loop(m3)
    assert isinstance(sys, control.StateSpace)
    assert "bogie2_sensor3_gap" in sys.output_labels
    assert "cabin.z" in sys.state_labels and "bogie4.loop4.obs5" in sys.state_labels
    assert "bogie1_magnet1_rail_z" in sys.input_labels
    sub = linear.statespace(m3, outputs=["bogie1.sensor1.gap", "cabin.acc_z"])
    assert sub.output_labels == ["bogie1_sensor1_gap", "cabin_acc_z"]
    with pytest.raises(KeyError, match="no output named 'bogie9.sensor1.gap'"):
        linear.statespace(m3, outputs=["bogie9.sensor1.gap"])


def test_plant_and_controller_subsystems(m3):
    P = linear.plant(m3)
    K = linear.controller(m3)
    assert P.nstates == 66 and K.nstates == 80
    # the bare plant (no voltage control) is unstable: negative EMS stiffness
    assert np.linalg.eigvals(P.A).real.max() > 10
    # closing the plant with the controller reproduces the closed-loop poles
    meas = [f"{s}.{q}" for s in m3.groups["sensors"] for q in ("gap_ddot", "gap")]
    Pm = linear.statespace(m3, 0.0, inputs=[f"{l}.voltage" for l in m3.loop_names()], outputs=meas)
    # Pm includes the (uncontrolled) observer states; compose with K in series feedback
    cl = control.feedback(Pm, K, sign=+1)
    ev = np.linalg.eigvals(cl.A)
    e_ref = np.linalg.eigvals(m3.A)
    for lam in e_ref:
        assert np.min(np.abs(ev - lam)) <= 1e-6 * max(1, abs(lam))


def test_mode_labels(m3):
    pl = linear.poles(m3)
    labels = {p.label for p in pl}
    for lab in ("cabin heave", "cabin pitch", "cabin roll", "cabin yaw", "cabin lateral"):
        assert lab in labels
    assert any(lab.startswith("levitation loop") for lab in labels)
    # the four bogies are alike, so their lateral/yaw modes come in nearly repeated groups whose
    # eigenvectors LAPACK may rotate within the group (it does with one BLAS thread): the label
    # names one bogie or the bogies moving together, whichever the basis shows
    assert any(re.fullmatch(r"bogies? [1-4+]+ (lateral|yaw)( \([+\- ]+\))?", lab) for lab in labels), labels
    assert len(pl) == 146


def test_single_loop_margins_roundtrip(m1):
    """Lower gain margin: a closed-loop pole on the imaginary axis at the reported gain and
    frequency; delay margin: a Pade-delayed loop has a pole at j*w_c."""
    (mg,) = linear.loop_margins(m1)
    assert mg.open_loop_unstable_poles == 1
    assert 0 < mg.gain_margin_low < 1
    ev = closed_loop_eigs_with_gain(m1, 0, mg.gain_margin_low)
    k = np.argmin(np.abs(ev.real))
    assert abs(ev[k].real) < 1e-6 * abs(ev[k])
    assert abs(abs(ev[k].imag) - 2 * math.pi * mg.gain_margin_low_hz) < 1e-6 * abs(ev[k])
    # slightly inside: stable; slightly outside: unstable
    assert closed_loop_eigs_with_gain(m1, 0, mg.gain_margin_low * 1.01).real.max() < 0
    assert closed_loop_eigs_with_gain(m1, 0, mg.gain_margin_low * 0.99).real.max() > 0
    # delay margin with a high-order Pade approximant
    L = linear.open_loop(m1, "loop1")
    num, den = control.pade(mg.delay_margin_s, 10)
    cl = control.feedback(L * control.tf(num, den), 1)
    ev = np.linalg.eigvals(control.ss(cl).A)
    wc = 2 * math.pi * mg.crossover_hz
    k = np.argmin(np.abs(ev - 1j * wc))
    assert abs(ev[k] - 1j * wc) < 1e-4 * wc
    # phase margin consistent with delay margin at the crossover
    assert math.radians(mg.phase_margin_deg) == pytest.approx(mg.delay_margin_s * wc, rel=1e-9)


def test_single_loop_margins_match_python_control(m1):
    (mg,) = linear.loop_margins(m1)
    gm, pm, sm, wpc, wgc, wms = control.stability_margins(linear.open_loop(m1, "loop1"))
    assert mg.phase_margin_deg == pytest.approx(pm, rel=1e-4)
    assert 2 * math.pi * mg.crossover_hz == pytest.approx(wgc, rel=1e-4)
    assert mg.gain_margin_low == pytest.approx(gm, rel=1e-4)


def test_vehicle_loop_margins_symmetric_and_delay_roundtrip(m3):
    ms = {m.name: m for m in linear.loop_margins(m3, ["bogie1.loop1", "bogie1.loop2", "bogie4.loop3",
                                                       "bogie4.loop4"])}
    a, b = ms["bogie1.loop1"], ms["bogie1.loop2"]  # left/right mirror images
    for f in ("phase_margin_deg", "delay_margin_s", "crossover_hz", "sensitivity_peak"):
        assert getattr(a, f) == pytest.approx(getattr(b, f), rel=1e-6)
    c = ms["bogie4.loop4"]  # front/rear mirror image of bogie1.loop1 (point symmetry)
    assert a.phase_margin_deg == pytest.approx(c.phase_margin_deg, rel=1e-3)
    # redundancy: one loop broken, the other 15 keep the vehicle stable at any gain >= 0
    assert a.open_loop_unstable_poles == 0 and a.gain_margin_low == 0.0
    assert closed_loop_eigs_with_gain(m3, 0, 0.0).real.max() < 0
    # delay margin round trip on the 146-state vehicle
    L = linear.open_loop(m3, "bogie1.loop1")
    num, den = control.pade(a.delay_margin_s, 8)
    cl = control.feedback(L * control.tf(num, den), 1)
    ev = np.linalg.eigvals(control.ss(cl).A)
    wc = 2 * math.pi * a.crossover_hz
    assert np.min(np.abs(ev - 1j * wc)) < 1e-3 * wc


def test_common_gain_margin_roundtrip(m3):
    cg = linear.common_gain_margin(m3)
    assert 0 < cg.gain_margin_low < 1
    ev = np.linalg.eigvals(m3.linearize(cg.gain_margin_low)[0])
    assert abs(ev.real.max()) < 1e-3
    assert np.linalg.eigvals(m3.linearize(cg.gain_margin_low * 1.01)[0]).real.max() < 0
    assert np.linalg.eigvals(m3.linearize(cg.gain_margin_low * 0.99)[0]).real.max() > 0


def test_disk_margin_siso_and_guarantee(m1, m2):
    """SISO balanced disk margin = 1 / max |S - 1/2|; the MIMO disk guarantees stability
    for simultaneous gains inside its range (checked by eigenvalues)."""
    d1 = linear.disk_margin(m1)
    L = linear.open_loop(m1, "loop1")
    f = np.logspace(-1.5, 3.7, 4000)
    H = linear.ModalResponse(*(np.asarray(M) for M in (L.A, L.B, L.C, L.D)))
    Lj = H.many(2 * np.pi * f)[:, 0, 0]
    alpha = 1 / np.max(np.abs(1 / (1 + Lj) - 0.5))
    assert d1.disk_margin == pytest.approx(alpha, rel=2e-3)
    d2 = linear.disk_margin(m2)
    assert 0 < d2.disk_margin < 2
    for kappa in (d2.gain_margin_low * 1.001, d2.gain_margin_high * 0.999):
        assert np.linalg.eigvals(m2.linearize(kappa)[0]).real.max() < 0


def test_rail_frequency_response_asymptotes(m3):
    """Gap per unit rail heave: the vehicle follows slow rail motion (gap -> 0) and cannot
    follow fast motion (gap -> -1: the rail closes the gap)."""
    fr = linear.rail_frequency_response(m3, ["bogie1.sensor1.gap", "cabin.acc_z"], [0.005, 3000.0])
    g = fr.response[:, 0]
    assert abs(g[0]) < 1e-2
    assert g[1].real == pytest.approx(-1.0, abs=0.05)
    # cabin: isolated at high frequency
    assert abs(fr.response[1, 1]) < 1e-2 * (2 * np.pi * 3000) ** 2


def test_stability_report_json_keys(m2):
    rep = linear.stability_report(m2)
    d = rep.to_dict()
    for k in ("model", "n_states", "stable", "spectral_abscissa", "poles", "loops", "multiloop_disk_margin"):
        assert k in d
    assert d["n_states"] == 68 and d["stable"]
    for k in ("re", "im", "freq_hz", "damping", "label"):
        assert k in d["poles"][0]
    for k in ("name", "gain_margin_low_db", "gain_margin_high_db", "phase_margin_deg", "delay_margin_s",
              "crossover_hz", "sensitivity_peak"):
        assert k in d["loops"][0]


def test_sensitivity_peak_is_at_least_its_high_frequency_limit():
    """For L(s) = 0.5 / (s + 1) |S| = |(s + 1) / (s + 1.5)| < 1 at every finite frequency;
    its supremum is the limit 1 as omega -> infinity, which is what is reported."""
    import control

    from maglev_ctrl.analysis.linear import _siso_margins

    m = _siso_margins(control.ss(control.tf([0.5], [1.0, 1.0])), "test")
    assert m.sensitivity_peak == 1.0 and m.sensitivity_peak_hz == float("inf")
    assert m.to_dict()["sensitivity_peak_hz"] is None
    # and a loop with a real peak keeps it: L = 2 / (s^2 + 0.4 s + 1) peaks near its resonance
    m2 = _siso_margins(control.ss(control.tf([2.0], [1.0, 0.4, 1.0])), "test2")
    assert m2.sensitivity_peak > 1.0 and np.isfinite(m2.sensitivity_peak_hz)


def test_rail_response_sides_follow_the_simulation_convention(m3):
    """'right' is the +y plate as in the time simulation: the two sides add up to 'both',
    the right plate's inputs are exactly those of the points at y > 0, and the response is
    mirror-symmetric (sensor 1 at +y to the right plate = sensor 2 at -y to the left)."""
    f = [0.5, 5.0, 20.0]
    outs = ["bogie1.sensor1.gap"]  # sensor 1 sits at y = +0.925 m
    both = linear.rail_frequency_response(m3, outs, f, speed=80.0).response
    right = linear.rail_frequency_response(m3, outs, f, speed=80.0, side="right").response
    left = linear.rail_frequency_response(m3, outs, f, speed=80.0, side="left").response
    np.testing.assert_allclose(right + left, both, rtol=1e-10, atol=1e-14)
    from maglev_ctrl.vehicle.interface import rail_phasors

    U = rail_phasors(m3, [3.0], 80.0)
    p = m3.params
    for k, y in enumerate(p["vehicle.sensor.y"]):
        col = m3.input_names.index(f"bogie1.sensor{k + 1}.rail_z")
        assert (U["vertical_right"][0, col] != 0) == (y > 0) and (U["vertical_left"][0, col] != 0) == (y < 0)
    r2 = linear.rail_frequency_response(m3, ["bogie1.sensor1.gap", "bogie1.sensor2.gap"], f, speed=80.0,
                                        side="right").response
    l2 = linear.rail_frequency_response(m3, ["bogie1.sensor1.gap", "bogie1.sensor2.gap"], f, speed=80.0,
                                        side="left").response
    np.testing.assert_allclose(r2[:, 0], l2[:, 1], rtol=1e-8)
