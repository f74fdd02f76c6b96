"""Summaries of the magnets along a run, from the outputs of every step.

* A **linear-magnet** run (``scenario.magnet_model = "linear"``) gets its validity figure:
  the largest relative error ``|F_lin - F_nl| / F_o`` of the linearised magnet force along
  the run, where ``F_lin`` is Eq. (23) and ``F_nl`` Eq. (18) at the magnet's absolute gap
  and current (each magnet's own gap, the current of its loop), with when, where and at
  which magnet it occurs.  Both laws are those of :mod:`maglev_ctrl.vehicle.magnet`; the
  gap is floored at ``vehicle.limits.field_gap_floor`` (Eq. 18 is singular at zero gap),
  so a run that reaches contact gets a large, finite figure.
* A **nonlinear** run gets the time spent at the chopper's voltage limit and at the
  current limit (time with at least one loop there, and the loop that is there longest),
  and its contact events: each time a magnet starts touching the rail or a skid lands
  (contact force non-zero after zero), with the start time, its position along the track,
  the magnet and the peak contact force of the event.

:class:`MagnetTracker` is fed by the :class:`~.assemble.Recorder` with every stored step;
it looks its rows up by name in ``plan.read_outputs`` (recorded plus ``plan.tracked``).  The keys
are declared in :data:`maglev_ctrl.simulation.channels.SUMMARIES`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..vehicle.magnet import magnet_law

if TYPE_CHECKING:  # pragma: no cover
    from .plan import RunPlan

__all__ = ["MagnetTracker", "MAGNET_SUMMARY_KEYS", "LIMIT_RTOL"]

LIMIT_RTOL = 1e-9  # a value within this relative distance of its limit is at the limit
MAX_EVENT_MESSAGES = 20  # contact events listed one by one in the messages
# steps of one block of the validity figure: its work arrays (32 magnets: 64 kB each) stay
# small; arrays of a whole 2048-step chunk (0.5 MB each) came as fresh pages (measured on
# the loaded 2-core machine: 3.3 ms per smooth base run in the run, 1.0 ms on the same
# data in warm arrays; 1.5 ms in blocks of 256, against 1.8 ms in blocks of 128 or 512)
VALIDITY_BLOCK = 256

NAN = float("nan")
MAGNET_SUMMARY_KEYS = (
    "magnet_linearisation_error_max", "magnet_linearisation_error_time_s", "magnet_linearisation_error_position_m",
    "magnet_linearisation_error_name",
    "voltage_saturation_time_s", "voltage_saturation_worst_loop_time_s", "voltage_saturation_worst_loop_name",
    "current_saturation_time_s", "current_saturation_worst_loop_time_s", "current_saturation_worst_loop_name",
    "contact_events", "contact_first_time_s", "contact_first_position_m", "contact_first_magnet_name",
    "contact_peak_force_N", "contact_peak_magnet_name")


def _row_index(rows: list[int]) -> slice | np.ndarray:
    """The rows as a slice when they are consecutive (a chunk's rows are then read as a
    view), else as an index array."""
    r = np.asarray(rows, dtype=np.intp)
    if r.size and np.array_equal(r, np.arange(r[0], r[0] + r.size)):
        return slice(int(r[0]), int(r[0]) + r.size)
    return r


class MagnetTracker:
    """Running magnet statistics of one run (see the module text)."""

    def __init__(self, plan: "RunPlan"):
        self.plan = plan
        m = plan.model
        self.mode = "none" if not m.n_loops else ("linear" if m.magnet == "linear" else "nonlinear")
        rows = {n: i for i, n in enumerate(plan.read_outputs)}
        self.loops, self.mags = (m.loop_names(), m.groups["magnets"]) if m.n_loops else ([], [])
        self.mag_x = np.array([pt.x for pt in m.interface.magnets]) if m.n_loops else np.zeros(0)
        self.h, Nv = plan.sc.dt_s, plan.sc.n_vehicles
        if self.mode == "linear":
            p, ems = plan.p, m.ems
            self.lin, self.nl = magnet_law(p, ems, "linear"), magnet_law(p, ems, "nonlinear", limits=False)
            self.floor = p["vehicle.limits.field_gap_floor"]
            self.r_gap = [rows[f"{g}.gap"] for g in self.mags]
            self.r_cur = [rows[f"{self.loops[k]}.current"] for k in m.groups["magnet_loop"]]
            self._take = (_row_index(self.r_gap), _row_index(self.r_cur))  # how the rows are read from a chunk
            self.err = [-math.inf, NAN, NAN, ""]  # value, time, position, magnet
        elif self.mode == "nonlinear":
            self.v_max, self.i_max = plan.p["vehicle.limits.voltage_max"], plan.p["vehicle.limits.current_max"]
            self.r_v = [rows[f"{lp}.voltage"] for lp in self.loops]
            self.r_i = [rows[f"{lp}.current"] for lp in self.loops]
            cf = [f"{g}.contact_force_z" for g in self.mags]
            self.r_c = [rows[n] for n in cf if n in rows]
            n = plan.n_steps
            self.sat_any = {"voltage": np.zeros(n, bool), "current": np.zeros(n, bool)}
            self.sat_loop = {"voltage": np.zeros((Nv, len(self.loops)), int),
                             "current": np.zeros((Nv, len(self.loops)), int)}
            self.open: dict = {}  # (vehicle, magnet) -> [start step, peak force]
            self.events: list = []  # (start time, position, vehicle, magnet, peak force)

    # ------------------------------------------------------------------ per chunk
    def store(self, i: int, n0: int, Y: np.ndarray) -> None:
        """Outputs ``Y`` (rows of ``plan.read_outputs``) of vehicle i at steps n0, n0 + 1, ..."""
        if self.mode == "none" or Y.shape[1] == 0 or Y.shape[0] < len(self.plan.read_outputs):
            return
        if self.mode == "linear":
            self._validity(i, n0, Y)
        else:
            self._saturation(i, n0, Y)
            self._contacts(i, n0, Y)

    def _position(self, i: int, k: int, t: float) -> float:
        plan = self.plan
        return float(plan.X0[i] + self.mag_x[k] + plan.sc.speed * t)

    def _validity(self, i: int, n0: int, Y: np.ndarray) -> None:
        """The largest error of the steps of ``Y`` and where it is (the first in magnet-major
        order among equal ones), replacing the run's if larger; a chunk with a NaN error
        changes nothing.  The steps go in blocks of :data:`VALIDITY_BLOCK`
        (small work arrays, see there); a block at rest (every gap and current deviation
        exactly zero) has the error of the rest state at every step, computed once."""
        best, rest = None, False  # (error, magnet, step) of the chunk; the rest state computed
        gap, cur = self._take
        for a in range(0, Y.shape[1], VALIDITY_BLOCK):
            dz, di = Y[gap, a:a + VALIDITY_BLOCK], Y[cur, a:a + VALIDITY_BLOCK]
            if not (dz.any() or di.any()):  # at rest: every step has the error of the first
                if rest:
                    continue
                dz, di, rest = dz[:, :1], di[:, :1], True
            rel = self._error(dz, di)
            k, j = divmod(int(np.argmax(rel)), rel.shape[1])  # the first largest, magnet-major
            e = rel[k, j]
            if e != e:  # NaN: the chunk's largest error is undefined
                return
            if best is None or e > best[0] or (e == best[0] and k < best[1]):
                best = (e, k, a + j)
        if best is not None and best[0] > self.err[0]:
            e, k, j = best
            t = float((n0 + j) * self.h)
            self.err = [float(e), t, self._position(i, k, t), f"vehicle{i + 1}.{self.mags[k]}"]

    def _error(self, dz: np.ndarray, di: np.ndarray) -> np.ndarray:
        """``|F_lin - F_nl| / F_o`` of every magnet (rows) and step (columns) from its gap
        and current deviations."""
        ems = self.plan.model.ems
        err = ems.F_o + self.lin.forces(di, dz, None)[0]  # F_lin, Eq. (23)
        z_abs = np.add(self.nl.z_o, dz)
        err -= self.nl.force(ems.i_o + di, np.maximum(z_abs, self.floor, out=z_abs))  # F_nl, Eq. (18)
        err = np.abs(err, out=err)
        err /= ems.F_o
        return err

    def _saturation(self, i: int, n0: int, Y: np.ndarray) -> None:
        ems = self.plan.model.ems
        n = Y.shape[1]
        for what, rows, absval, limit in (("voltage", self.r_v, lambda y: np.abs(ems.v_o + y), self.v_max),
                                          ("current", self.r_i, lambda y: ems.i_o + y, self.i_max)):
            if not math.isfinite(limit):
                continue
            at = absval(Y[rows]) >= limit * (1 - LIMIT_RTOL)  # loops x steps
            self.sat_loop[what][i] += at.sum(axis=1)
            self.sat_any[what][n0:n0 + n] |= at.any(axis=0)

    def _contacts(self, i: int, n0: int, Y: np.ndarray) -> None:
        for k, r in enumerate(self.r_c):
            f = np.abs(Y[r])
            on = f > 0
            if not on[0]:
                self._close(i, k)  # an event open at the end of the last chunk ended there
            if not on.any():
                continue
            edges = np.flatnonzero(np.diff(np.r_[False, on, False].astype(int)))
            for a, b in zip(edges[0::2], edges[1::2]):  # runs of contact [a, b)
                peak = float(f[a:b].max())
                if a == 0 and (i, k) in self.open:  # continues the open event
                    self.open[(i, k)][1] = max(self.open[(i, k)][1], peak)
                else:
                    self.open[(i, k)] = [n0 + a, peak]
                if b < len(on):
                    self._close(i, k)

    def _close(self, i: int, k: int) -> None:
        ev = self.open.pop((i, k), None)
        if ev is not None:
            t = float(ev[0] * self.h)
            self.events.append((t, self._position(i, k, t), i, k, ev[1]))

    # ------------------------------------------------------------------ result
    def summary(self, messages: list[str]) -> dict:
        """The magnet summary keys (:data:`MAGNET_SUMMARY_KEYS`; NaN or '' where they do
        not apply to this run); contact events are also listed in ``messages``."""
        S = {k: ("" if k.endswith("_name") else NAN) for k in MAGNET_SUMMARY_KEYS}
        if self.mode == "linear" and math.isfinite(self.err[0]):
            S.update(zip(MAGNET_SUMMARY_KEYS[:4], self.err))
        elif self.mode == "nonlinear":
            for what in ("voltage", "current"):
                cnt = self.sat_loop[what]
                S[f"{what}_saturation_time_s"] = float(self.sat_any[what].sum() * self.h)
                v, lp = np.unravel_index(int(np.argmax(cnt)), cnt.shape) if cnt.size else (0, 0)
                S[f"{what}_saturation_worst_loop_time_s"] = float(cnt[v, lp] * self.h) if cnt.size else 0.0
                S[f"{what}_saturation_worst_loop_name"] = f"vehicle{v + 1}.{self.loops[lp]}" if cnt.size and \
                    cnt[v, lp] else ""
            for key in list(self.open):
                self._close(*key)
            ev = sorted(self.events)
            S["contact_events"] = len(ev)
            if ev:
                t, x, i, k, _ = ev[0]
                S.update(contact_first_time_s=t, contact_first_position_m=x,
                         contact_first_magnet_name=f"vehicle{i + 1}.{self.mags[k]}")
                big = max(ev, key=lambda e: e[4])
                S["contact_peak_force_N"] = big[4]
                S["contact_peak_magnet_name"] = f"vehicle{big[2] + 1}.{self.mags[big[3]]}"
            messages += [f"contact: vehicle {i + 1} {self.mags[k]} from t = {t:.4f} s at x = {x:.2f} m, peak contact "
                         f"force {f:.4g} N" for t, x, i, k, f in ev[:MAX_EVENT_MESSAGES]]
            if len(ev) > MAX_EVENT_MESSAGES:
                messages.append(f"contact: {len(ev) - MAX_EVENT_MESSAGES} more contact events (summary "
                                f"'contact_events' = {len(ev)})")
        return S
