"""The baseline a user would write: the coupled vehicle / simple-span system as one
vectorised NumPy right-hand side, integrated by ``scipy.integrate.solve_ivp`` (RK45,
rtol 1e-6, the default atol).

    python benchmarks/baseline_numpy.py [--grade none|normal] [--speed-kmh 300]

Only three things come from the toolbox: the vehicle's state-space matrices A, B, C, D
(``build_vehicle``), the list of its magnets, sensors and input/output columns
(``model.interface``) and the irregularity profile object (its ``evaluate_many``).  The
girder is written out here on its own: the mass-normalised sine modes of a simply
supported span (vertical, lateral, torsion; Eq. 30), the rail motion ``w + e_y theta``
and ``v - H_g theta`` under a point, the modal loads ``Z^T F_z + Y^T F_y`` with the
static weight on the girder, and the sensors' chain rule ``phi q' + V phi' q``,
``phi q'' + 2 V phi' q' + V^2 phi'' q``.  The irregularity fades in over ``taper_m`` by
the raised cosine, as in the toolbox.

It prints its wall and CPU time, the number of right-hand side calls, and the peak midspan
deflection and gap deviation against the toolbox's own run of the same scenario (the
check: within 1 %).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

from maglev_ctrl.config.params import default_params
from maglev_ctrl.config.scenario import load_scenario
from maglev_ctrl.guideway.irregularity import IrregularityProfile
from maglev_ctrl.vehicle.model import build_vehicle

RTOL = 1e-6


class SimpleSpanSystem:
    """One vehicle (LTI) on run-in ground, one simply supported span and run-out ground."""

    def __init__(self, sc, p):
        self.model = m = build_vehicle(p, sc.model)
        iface = m.interface
        g = p.section("guideway")
        self.V = sc.speed
        self.L, self.start = float(g["span_length"]), float(sc.run_in_m)
        rhoA = g["density"] * g["area"]
        rhoIp = g["density"] * g["I_p"]
        n = {f: np.arange(1, int(g[f"n_modes_{f}"]) + 1) for f in ("vertical", "lateral", "torsion")}
        self.n = n
        L = self.L
        om_v = (np.pi * n["vertical"]) ** 2 * math.sqrt(g["elastic_modulus"] * g["I_y"] / (rhoA * L ** 4))
        om_l = (np.pi * n["lateral"]) ** 2 * math.sqrt(g["elastic_modulus"] * g["I_z"] / (rhoA * L ** 4))
        om_t = np.pi * n["torsion"] * math.sqrt(g["shear_modulus"] * g["J"] / (rhoIp * L ** 2))
        self.omega = np.concatenate([om_v, om_l, om_t])
        self.zeta = np.concatenate([np.full(len(n[f]), g[f"damping_{f}"]) for f in ("vertical", "lateral", "torsion")])
        self.c_b, self.c_t = math.sqrt(2 / (rhoA * L)), math.sqrt(2 / (rhoIp * L))
        self.H_g = float(g["H_g"])
        self.nv, self.nl, self.nt = (len(n[f]) for f in ("vertical", "lateral", "torsion"))
        self.nm = self.nv + self.nl + self.nt
        self.A, self.B, self.C, self.D = m.A, m.B, m.C, m.D
        self.nx, self.nu = m.n_states, m.n_inputs
        self.mx, self.my = iface.magnet_x, iface.magnet_y
        self.sx, self.sy = iface.sensor_x, iface.sensor_y
        self.weight = iface.magnet_weight
        self.i_mz, self.i_my = iface.in_mag_z, iface.in_mag_y
        self.i_sz, self.i_szd, self.i_szdd = iface.in_sen_z, iface.in_sen_zd, iface.in_sen_zdd
        self.Cfz, self.Dfz = m.C[iface.out_force_z], m.D[iface.out_force_z]
        self.Cfy, self.Dfy = m.C[iface.out_force_y], m.D[iface.out_force_y]
        if np.any(self.Dfz[:, self.i_szdd]) or np.any(self.Dfy[:, self.i_szdd]):
            raise RuntimeError("the magnet forces read the sensor accelerations: not an explicit system")
        gaps = [f"{s.name}.gap" for s in iface.sensors]
        rows = [m.output_names.index(g_) for g_ in gaps]
        self.Cg, self.Dg = m.C[rows], m.D[rows]
        self.X0 = -float(iface.sensor_x[0])  # the first sensor starts at x = 0
        # the irregularity inputs: one profile call per right-hand side for all points
        ri = iface.rail_inputs
        self.offsets = np.unique([r.offset for r in ri])
        self.req = {}
        for r in ri:
            self.req[r.channel] = max(self.req.get(r.channel, 0), r.order)
        self.in_col = np.array([r.column for r in ri])
        self.in_pt = np.searchsorted(self.offsets, [r.offset for r in ri])
        self.in_key = [(r.channel, r.order) for r in ri]
        self.in_scale = np.array([self.V ** r.order for r in ri])
        self.profile = None
        self.x_taper, self.taper = self.X0 + float(iface.extent[1]), float(sc.taper_m)
        if sc.grade != "none":
            self.profile = IrregularityProfile.synthesize(p, sc.grade, sc.seed, sc.plates)
        self._setup_shapes()
        self.t_end = (sc.run_in_m + sc.run_out_m + L) / self.V
        self.n_calls = 0

    # ------------------------------------------------------------ girder shapes at points
    def _setup_shapes(self):
        """All 30 modes side by side: wavenumber, amplitude, and per point set the
        vertical / lateral weights of each mode's section component."""
        fams = ("vertical", "lateral", "torsion")
        self.k = np.concatenate([self.n[f] * np.pi / self.L for f in fams])
        self.amp = np.concatenate([np.full(len(self.n[f]), self.c_t if f == "torsion" else self.c_b) for f in fams])
        is_v, is_l, is_t = (np.concatenate([np.full(len(self.n[g]), g == f, float) for g in fams]) for f in fams)
        # rail z = w + e_y theta, rail y = v - H_g theta (rows: points, columns: modes)
        self.zw_m = is_v[None, :] + self.my[:, None] * is_t[None, :]
        self.yw_m = np.broadcast_to(is_l - self.H_g * is_t, self.zw_m.shape)
        self.zw_s = is_v[None, :] + self.sy[:, None] * is_t[None, :]

    def shapes(self, x, derivatives: bool):
        """Masked sin shapes (and their first and second x-derivatives) at x (points x modes)."""
        xi = x - self.start
        on = ((xi >= 0) & (xi < self.L)).astype(float)[:, None]
        a = np.outer(xi, self.k)
        s = np.sin(a) * (self.amp * on)
        if not derivatives:
            return s
        return s, np.cos(a) * (self.amp * self.k * on), -s * self.k ** 2

    # ------------------------------------------------------------ irregularity
    def irregularity(self, t):
        u = np.zeros(self.nu)
        if self.profile is None:
            return u
        xc = self.X0 + self.V * t
        x = xc + self.offsets
        r = self.profile.evaluate_many(x, [(ch, o) for ch, n in self.req.items() for o in range(n + 1)])
        # raised-cosine fade-in w(x) r(x), derivatives by the Leibniz rule
        s = np.clip((x - self.x_taper) / self.taper, 0.0, 1.0)
        inside = (s > 0) & (s < 1)
        k = np.pi / self.taper
        w = 0.5 * (1 - np.cos(np.pi * s))
        dw = np.where(inside, 0.5 * k * np.sin(np.pi * s), 0.0)
        ddw = np.where(inside, 0.5 * k * k * np.cos(np.pi * s), 0.0)
        vals = {}
        for ch, n in self.req.items():
            r0 = r[(ch, 0)]
            vals[(ch, 0)] = w * r0
            if n >= 1:
                vals[(ch, 1)] = dw * r0 + w * r[(ch, 1)]
            if n >= 2:
                vals[(ch, 2)] = ddw * r0 + 2 * dw * r[(ch, 1)] + w * r[(ch, 2)]
        for j, key in enumerate(self.in_key):
            u[self.in_col[j]] += self.in_scale[j] * vals[key][self.in_pt[j]]
        return u

    # ------------------------------------------------------------ the right-hand side
    def rhs(self, t, y):
        self.n_calls += 1
        nx, nm, V = self.nx, self.nm, self.V
        x, q, qd = y[:nx], y[nx:nx + nm], y[nx + nm:]
        xc = self.X0 + V * t
        u = self.irregularity(t)
        Sm = self.shapes(xc + self.mx, False)
        Zm, Yrm = Sm * self.zw_m, Sm * self.yw_m
        Z0, Z1, Z2 = (S * self.zw_s for S in self.shapes(xc + self.sx, True))
        u[self.i_mz] += Zm @ q
        u[self.i_my] += Yrm @ q
        u[self.i_sz] += Z0 @ q
        u[self.i_szd] += Z0 @ qd + V * (Z1 @ q)
        Fz = self.weight + self.Cfz @ x + self.Dfz @ u
        Fy = self.Cfy @ x + self.Dfy @ u
        qdd = Zm.T @ Fz + Yrm.T @ Fy - 2 * self.zeta * self.omega * qd - self.omega ** 2 * q
        u[self.i_szdd] += Z0 @ qdd + 2 * V * (Z1 @ qd) + V * V * (Z2 @ q)
        xdot = self.A @ x + self.B @ u
        self._u = u
        return np.concatenate([xdot, qd, qdd])

    def run(self, n_out: int):
        """Integrate over the track; returns (wall s, CPU s, peak midspan deflection m, peak
        |gap deviation| m, number of right-hand side calls)."""
        y0 = np.zeros(self.nx + 2 * self.nm)
        t_eval = np.linspace(0.0, self.t_end, n_out)
        self.n_calls = 0
        t0, c0 = time.perf_counter(), time.process_time()
        # two pieces, split where the first point reaches the span: on a smooth track the
        # vehicle rests until then and the adaptive steps would otherwise jump the span
        t_on = (self.start - self.X0 - max(self.mx.max(), self.sx.max())) / self.V
        ts, ys, nfev = [], [], 0
        for a, b in ((0.0, t_on), (t_on, self.t_end)):
            keep = t_eval[(t_eval >= a) & (t_eval < b)]
            sol = solve_ivp(self.rhs, (a, b), y0, method="RK45", rtol=RTOL, t_eval=np.append(keep, b))
            if not sol.success:
                raise RuntimeError(sol.message)
            ts.append(sol.t[:-1])
            ys.append(sol.y[:, :-1])
            nfev += sol.nfev
            y0 = sol.y[:, -1]
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        sol.t, sol.y, sol.nfev = np.concatenate(ts), np.hstack(ys), nfev
        phi_mid = self.c_b * np.sin(self.n["vertical"] * np.pi / 2)
        defl = phi_mid @ sol.y[self.nx:self.nx + self.nv]
        gap = 0.0
        for k, t in enumerate(sol.t):  # the gap outputs need the inputs at each output time
            self.rhs(t, sol.y[:, k])
            gap = max(gap, float(np.abs(self.Cg @ sol.y[:self.nx, k] + self.Dg @ self._u).max()))
        return wall, cpu, float(defl.max()), gap, sol.nfev


def compare(sc, p=None) -> dict:
    """Run the baseline and the toolbox on scenario ``sc`` (one vehicle, one simple span);
    returns wall times, peaks and relative differences."""
    from maglev_ctrl.simulation.simulate import Simulation

    p = p or default_params()
    res = Simulation(sc, p).run()
    system = SimpleSpanSystem(sc, p)
    n = len(res.time)
    wall, cpu, defl, gap, nfev = system.run(n)
    d_ref, g_ref = res.summary["girder_midspan_deflection_max_m"], res.summary["gap_deviation_max_m"]
    return {"wall_s": wall, "cpu_s": cpu, "nfev": nfev, "deflection_m": defl, "deflection_ref_m": d_ref,
            "gap_m": gap, "gap_ref_m": g_ref, "rel_deflection": abs(defl / d_ref - 1),
            "rel_gap": abs(gap / g_ref - 1)}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grade", default="normal", help="irregularity grade (none: smooth track)")
    ap.add_argument("--speed-kmh", type=float, default=300.0)
    a = ap.parse_args()
    sc = load_scenario(overrides={"scenario.irregularity.grade": a.grade, "scenario.speed_kmh": a.speed_kmh})
    c = compare(sc)
    ok = c["rel_deflection"] < 0.01 and c["rel_gap"] < 0.01
    print(f"solve_ivp RK45 rtol {RTOL:g} on the NumPy model ({a.grade}, {a.speed_kmh:g} km/h): "
          f"{c['wall_s']:.2f} s ({c['cpu_s']:.2f} s CPU), {c['nfev']} right-hand side calls")
    verdict = "agree within 1 %" if ok else "DIFFER by more than 1 %"
    print(f"  peak midspan deflection {c['deflection_m'] * 1e3:.4f} mm (toolbox {c['deflection_ref_m'] * 1e3:.4f} mm, "
          f"{c['rel_deflection']:.2%}); peak gap deviation {c['gap_m'] * 1e3:.4f} mm (toolbox "
          f"{c['gap_ref_m'] * 1e3:.4f} mm, {c['rel_gap']:.2%}): {verdict}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
