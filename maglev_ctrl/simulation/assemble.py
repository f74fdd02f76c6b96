"""Recording a run and assembling its :class:`~maglev_ctrl.simulation.results.SimulationResult`
(shared by the fixed-step path and the CVODES reference path).

:class:`Recorder` keeps every ``record_every``-th sample of every channel and the running
extremes of every step (the summaries see every step); :func:`assemble_result` turns it,
with the quasi-static reference, into the result and its summary (with the design-code
checks of :mod:`.design_checks`).
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

import numpy as np

from .. import __version__
from ..analysis.code_checks import check_summary
from .design_checks import design_checks
from .magnet_summary import MagnetTracker
from .results import SimulationResult

if TYPE_CHECKING:  # pragma: no cover
    from .girder_output import GirderOutputs
    from .plan import RunPlan

__all__ = ["Recorder", "summarize", "assemble_result"]


class Recorder:
    """Stored histories and extremes of one run (vehicles x recorded outputs, girder channels)."""

    def __init__(self, plan: "RunPlan", girder_maps: dict[str, tuple[str, np.ndarray]]):
        self.plan = plan
        self.h, self.every = plan.sc.dt_s, plan.sc.record_every
        n_keep = (plan.n_steps + self.every - 1) // self.every
        self.vehicle = np.zeros((plan.sc.n_vehicles, len(plan.record), n_keep))
        self.maps = girder_maps
        self._groups = self._girder_groups(n_keep)
        # each girder channel's history is a row of its group's block (channel order kept)
        rows = {name: block[r] for *_, names, block in self._groups for r, name in enumerate(names)}
        self.girder = {name: rows[name] for name in girder_maps}
        self._girder_tracked = False
        self.stats: dict[str, list] = {}  # name -> [max, min, t_max, t_min]
        self.magnets = MagnetTracker(plan)  # validity figure, saturation, contact events

    def track(self, name: str, values: np.ndarray, n0: int) -> None:
        """Update the extremes of a channel with the values of steps n0, n0 + 1, ..."""
        if values.size == 0:
            return
        i_max, i_min = int(np.argmax(values)), int(np.argmin(values))
        cur = self.stats.get(name)
        if cur is None:
            self.stats[name] = cur = [-np.inf, np.inf, 0.0, 0.0]
        if values[i_max] > cur[0]:
            cur[0], cur[2] = values[i_max], (n0 + i_max) * self.h
        if values[i_min] < cur[1]:
            cur[1], cur[3] = values[i_min], (n0 + i_min) * self.h

    def _keep(self, n0: int, n1: int) -> tuple[np.ndarray, np.ndarray]:
        """(local indices, stored indices) of the steps n0..n1-1 that are kept."""
        first = ((n0 + self.every - 1) // self.every) * self.every
        loc = np.arange(first - n0, n1 - n0, self.every)
        return loc, (n0 + loc) // self.every

    def store_vehicle(self, i: int, n0: int, Y: np.ndarray) -> None:
        """Outputs of vehicle i at steps n0, n0 + 1, ...: the rows of ``plan.record`` (stored
        and tracked), then those of ``plan.tracked`` when present (for the magnet
        summaries only)."""
        n_rec = len(self.plan.record)
        self.magnets.store(i, n0, Y)
        Y = Y[:n_rec]
        for r, name in enumerate(self.plan.record):
            self.track(f"vehicle{i + 1}.{name}", Y[r], n0)
        loc, idx = self._keep(n0, n0 + Y.shape[1])
        self.vehicle[i][:, idx] = Y[:, loc]

    def track_rows(self, names: list[str], values: np.ndarray, n0: int) -> None:
        """:meth:`track` for several channels at once (one row of ``values`` each)."""
        if values.shape[1] == 0:
            return
        i_max, i_min = values.argmax(axis=1), values.argmin(axis=1)
        rows = np.arange(len(names))
        v_max, v_min = values[rows, i_max], values[rows, i_min]
        for r, name in enumerate(names):
            cur = self.stats[name]
            if v_max[r] > cur[0]:
                cur[0], cur[2] = v_max[r], (n0 + int(i_max[r])) * self.h
            if v_min[r] < cur[1]:
                cur[1], cur[3] = v_min[r], (n0 + int(i_min[r])) * self.h

    def _girder_groups(self, n_keep: int) -> list[tuple[str, np.ndarray, np.ndarray, list[str], np.ndarray]]:
        """The girder channels grouped by source and by the units whose modes they read:
        ``(source, mode indices, rows on those modes, names, stored histories)``."""
        span = np.array([m.span for m in self.plan.modes.modes]) if self.plan.modes is not None else np.zeros(0)
        groups: dict[tuple, list[str]] = {}
        for name, (src, row) in self.maps.items():
            groups.setdefault((src, tuple(np.unique(span[np.flatnonzero(row)]))), []).append(name)
        out = []
        for (src, units), names in groups.items():
            idx = np.flatnonzero(np.isin(span, units))
            out.append((src, idx, np.array([self.maps[n][1][idx] for n in names]), names,
                        np.zeros((len(names), n_keep))))
        return out

    def store_girder(self, n0: int, Q: np.ndarray, QDD: np.ndarray) -> None:
        """Girder channels from the modal histories q, q'' (modes x steps) from step n0."""
        if Q.shape[1] == 0:
            return
        if not self._girder_tracked:  # the channels' extremes, in the channel order
            for name in self.maps:
                self.stats.setdefault(name, [-np.inf, np.inf, 0.0, 0.0])
            self._girder_tracked = True
        loc, idx = self._keep(n0, n0 + Q.shape[1])
        for src, modes, rows, names, block in self._groups:
            # an explicit sum over the modes in index order (the other modes' rows are zero):
            # each sample independent of how many are computed at once
            vals = (rows[:, :, None] * (Q if src == "q" else QDD)[modes][None, :, :]).sum(axis=1)
            self.track_rows(names, vals, n0)
            block[:, idx] = vals[:, loc]


def _extreme_message(name: str, what: str, gap: float, t: float, plan: "RunPlan") -> str:
    m = re.match(r"vehicle(\d+)\.", name)
    i = int(m.group(1)) - 1 if m else 0
    position = plan.X0[i] + plan.x_first_sensor + plan.sc.speed * t
    return (f"physically invalid: gap {name} reaches {gap * 1e3:.2f} mm {what} at t = {t:.4f} s, vehicle "
            f"{i + 1} position {position:.2f} m")


def _girder_summary(stats: dict, S: dict) -> None:
    def absmax(names):
        vals = [max(abs(stats[n][0]), abs(stats[n][1])) for n in names]
        return max(vals) if vals else float("nan")

    mids = [n for n in stats if n.startswith("span") and n.endswith(".mid.deflection")]
    if not mids:
        return
    best = max(mids, key=lambda n: stats[n][0])
    base = best[: -len("deflection")]
    S["girder_midspan_deflection_max_m"] = float(stats[best][0])
    st = stats.get(base + "static_deflection")
    S["girder_midspan_deflection_static_max_m"] = float(st[0]) if st else float("nan")
    S["impact_factor_deflection"] = float(stats[best][0] / st[0] - 1) if st and st[0] > 0 else float("nan")
    mo, mos = stats.get(base + "bending_moment"), stats.get(base + "static_bending_moment")
    S["girder_midspan_moment_max_Nm"] = float(mo[0]) if mo else float("nan")
    S["girder_midspan_moment_static_max_Nm"] = float(mos[0]) if mos else float("nan")
    S["impact_factor_moment"] = float(mo[0] / mos[0] - 1) if mo and mos and mos[0] > 0 else float("nan")
    S["girder_midspan_acceleration_max_ms2"] = float(absmax(
        [n for n in stats if n.startswith("span") and n.endswith(".mid.acceleration")]))
    lat = [n for n in stats if n.startswith("span") and n.endswith(".mid.lateral")]
    if lat:
        S["girder_midspan_lateral_max_m"] = float(absmax(lat))


def summarize(plan: "RunPlan", stats: dict, messages: list[str], n_done: int, interrupted: bool) -> dict:
    """The summary values of a run from the channel extremes (appends the validity
    messages); ``simulated_time_s`` is the time actually integrated (``n_done`` steps)."""
    sc, z_o = plan.sc, plan.p["vehicle.magnet.nominal_gap"]
    S: dict = {"model": sc.model, "magnet_model": sc.magnet_model, "speed_kmh": sc.speed_kmh,
               "n_vehicles": sc.n_vehicles,
               "simulated_time_s": n_done * sc.dt_s, "dt_s": sc.dt_s}
    if interrupted:
        S["interrupted"] = True

    def absmax(names):
        vals = [max(abs(stats[n][0]), abs(stats[n][1])) for n in names if n in stats]
        return max(vals) if vals else float("nan")

    if plan.layout:
        _girder_summary(stats, S)
    S["cabin_acceleration_max_ms2"] = float(absmax([n for n in stats if n.endswith("cabin.acc_z")]))
    cab_y = [n for n in stats if n.endswith("cabin.acc_y")]
    if cab_y:
        S["cabin_lateral_acceleration_max_ms2"] = float(absmax(cab_y))
    gaps = [n for n in stats if n.endswith(".gap") and ".sensor" in n]
    S["gap_deviation_max_m"] = float(absmax(gaps))
    S["current_deviation_max_A"] = float(absmax([n for n in stats if n.endswith(".current")]))
    if not plan.model.interface.sensors:  # a kind without gap sensors: no gap check (NaN: not available)
        S["gap_min_m"] = S["gap_max_m"] = S["physically_valid"] = float("nan")
        return S
    if not gaps:  # nothing was integrated
        S["gap_min_m"] = S["gap_max_m"] = float("nan")
        S["physically_valid"] = False
        return S
    gmin = min(gaps, key=lambda n: stats[n][1])
    gmax = max(gaps, key=lambda n: stats[n][0])
    S["gap_min_m"] = float(z_o + stats[gmin][1])
    S["gap_max_m"] = float(z_o + stats[gmax][0])
    valid = True
    if S["gap_min_m"] <= 0:
        valid = False
        messages.append(_extreme_message(gmin, "(contact)", S["gap_min_m"], stats[gmin][3], plan))
    if S["gap_max_m"] >= 2 * z_o:
        valid = False
        why = "the linear EMS model no longer holds" if plan.model.magnet == "linear" else \
            "see the contact events and the skid gap vehicle.limits.skid_gap"
        messages.append(_extreme_message(gmax, f"(twice the nominal gap: {why})",
                                         S["gap_max_m"], stats[gmax][2], plan))
    S["physically_valid"] = valid
    return S


def assemble_result(plan: "RunPlan", rec: Recorder, girder: "GirderOutputs", n_done: int, complete: bool,
                    messages: list[str], timing: dict[str, float]) -> SimulationResult:
    """The result of the first ``n_done`` steps: stored histories, the quasi-static
    reference, summaries (``complete=False`` marks an interrupted run)."""
    sc, h, every = plan.sc, plan.sc.dt_s, plan.sc.record_every
    n_kept = (n_done + every - 1) // every
    time = np.arange(n_kept) * every * h
    channels = {f"vehicle{i + 1}.position": plan.X0[i] + plan.x_first_sensor + sc.speed * time
                for i in range(sc.n_vehicles)}
    for i in range(sc.n_vehicles):
        for r, name in enumerate(plan.record):
            channels[f"vehicle{i + 1}.{name}"] = rec.vehicle[i, r, :n_kept]
    for name in rec.maps:
        channels[name] = rec.girder[name][:n_kept]
    for name, v in girder.static(np.arange(n_done) * h, plan.timeline, plan.model.interface).items():
        channels[name] = v[::every]
        rec.track(name, v, 0)
    summary = summarize(plan, rec.stats, messages, n_done, not complete)
    summary.update(rec.magnets.summary(messages))
    checks, check_messages = design_checks(plan, girder, time, channels, summary)
    summary.update(check_summary(checks))
    messages += check_messages
    return SimulationResult(time, channels, summary, sc.to_dict(), plan.p.to_dict(), __version__, complete,
                            messages, timing)
