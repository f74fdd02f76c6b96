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
from .history_store import BATCH, MemoryStore
from .magnet_summary import MagnetTracker
from .output import StreamFolder
from .results import SimulationResult

if TYPE_CHECKING:  # pragma: no cover
    from .girder_output import GirderOutputs
    from .plan import RunPlan

__all__ = ["Recorder", "Extremes", "summarize", "assemble_result", "BATCH"]


class Extremes:
    """Running largest and smallest value of a block of channels (one row each) and the
    times of their first occurrence, updated with one reduction per block and chunk."""

    def __init__(self, names: list[str], h: float):
        self.names, self.h = list(names), h
        n = len(self.names)
        self.hi, self.lo = np.full(n, -np.inf), np.full(n, np.inf)
        self.t_hi, self.t_lo = np.zeros(n), np.zeros(n)
        self._rows = np.arange(n)

    def update(self, values: np.ndarray, n0: int, at: np.ndarray | None = None) -> None:
        """The values at steps n0, n0 + 1, ... of the rows ``at`` (default: all), one row of
        ``values`` each (a larger value replaces the maximum, an equal one keeps the earlier
        time; NaN never does)."""
        at = self._rows if at is None else at
        i_max, i_min = values.argmax(axis=1), values.argmin(axis=1)
        local = np.arange(len(at))
        v_max, v_min = values[local, i_max], values[local, i_min]
        up, down = v_max > self.hi[at], v_min < self.lo[at]
        self.hi[at[up]], self.t_hi[at[up]] = v_max[up], (n0 + i_max[up]) * self.h
        self.lo[at[down]], self.t_lo[at[down]] = v_min[down], (n0 + i_min[down]) * self.h

    def constant(self, value: float, n0: int) -> None:
        """Every row at ``value`` from step n0 on (a girder at rest)."""
        up, down = value > self.hi, value < self.lo
        self.hi[up], self.t_hi[up] = value, n0 * self.h
        self.lo[down], self.t_lo[down] = value, n0 * self.h

    def items(self):
        """``(name, [max, min, t_max, t_min])`` of every row, in the row order."""
        for r, name in enumerate(self.names):
            yield name, [self.hi[r], self.lo[r], self.t_hi[r], self.t_lo[r]]




class _Batch:
    """Consecutive chunks of one stream (arrays with the steps along their last axis), kept
    until :data:`BATCH` steps are together and then handed to ``process(n0, *arrays)`` at
    once (a chunk of BATCH steps or more goes on directly, after what is waiting)."""

    def __init__(self, process):
        self.process = process
        self.n0, self.n, self.parts = 0, 0, []

    def add(self, n0: int, *arrays: np.ndarray, owned: bool = False) -> None:
        """Chunk of steps n0, n0 + 1, ...; a chunk that waits is copied (the caller may reuse
        its arrays) unless ``owned`` (arrays the caller hands over and never writes again)."""
        n = arrays[0].shape[1]
        if self.parts and (n0 != self.n0 + self.n or n >= BATCH):
            self.flush()
        if n >= BATCH:
            self.process(n0, *arrays)
            return
        if not self.parts:
            self.n0 = n0
        self.parts.append(arrays if owned else tuple(np.array(a) for a in arrays))
        self.n += n
        if self.n >= BATCH:
            self.flush()

    def flush(self) -> None:
        if not self.parts:
            return
        parts, n0 = self.parts, self.n0
        self.parts, self.n = [], 0
        self.process(n0, *(parts[0] if len(parts) == 1 else [np.concatenate(c, axis=1) for c in zip(*parts)]))


class Recorder:
    """Stored histories and extremes of one run (vehicles x recorded outputs, girder channels).

    The extremes are kept per block of channels (a vehicle's recorded outputs, every girder
    channel, each channel tracked on its own) in arrays; :attr:`stats` lists them by name in
    the order the blocks were first fed.  The chunks of a vehicle and of the girder are
    processed in batches of :data:`BATCH` consecutive steps (every value is a function of
    its own step, so the batches do not change them); reading :attr:`vehicle`,
    :attr:`girder` or :attr:`stats` processes what is waiting.

    The histories are kept by a store (:mod:`.history_store`): in memory, or, when the
    plan streams (``plan.stream_to``), in files of that folder
    (:class:`~.output.StreamFolder`); :meth:`close` ends the writing."""

    def __init__(self, plan: "RunPlan", girder_maps: dict[str, tuple[str, np.ndarray]]):
        self.plan = plan
        self.h, self.every = plan.sc.dt_s, plan.sc.record_every
        n_keep = (plan.n_steps + self.every - 1) // self.every
        self.store = MemoryStore() if plan.stream_to is None else StreamFolder(plan.stream_to)
        self._vblocks = [self.store.block(f"vehicle{i + 1}", [f"vehicle{i + 1}.{n}" for n in plan.record], n_keep)
                         for i in range(plan.sc.n_vehicles)]
        self.maps = girder_maps
        self._groups = self._girder_groups(n_keep)
        self._girder: dict[str, np.ndarray] | None = None
        if not self.store.streamed:
            self._girder = self._girder_rows()
        self._vehicle_ext = [Extremes([f"vehicle{i + 1}.{name}" for name in plan.record], self.h)
                             for i in range(plan.sc.n_vehicles)]
        self._girder_ext = Extremes(list(girder_maps), self.h)
        position = {name: r for r, name in enumerate(girder_maps)}
        self._group_rows = [np.array([position[n] for n in names], dtype=int) for *_, names, _ in self._groups]
        self._order: list[Extremes] = []  # the blocks in the order they were first fed
        self._named: dict[str, Extremes] = {}
        self._batches = [_Batch(lambda n0, Y, i=i: self._vehicle_steps(i, n0, Y)) for i in range(plan.sc.n_vehicles)]
        self._girder_batch = _Batch(self._girder_steps)
        self.magnets = MagnetTracker(plan)  # validity figure, saturation, contact events
        self.store.start()  # a streamed run's files are made (every block is declared)

    def finish(self) -> None:
        """Process every chunk still waiting in a batch."""
        for b in self._batches:
            b.flush()
        self._girder_batch.flush()

    def close(self, n_kept: int, complete: bool) -> None:
        """Process what is waiting and end the store's writing (the first ``n_kept`` samples
        are the run's); the histories are then read from the store."""
        self.finish()
        self.store.close(n_kept, complete)

    def vehicle_block(self, i: int) -> np.ndarray:
        """Stored histories of vehicle i (``plan.record`` x kept steps)."""
        self.finish()
        return self.store.read(self._vblocks[i])

    @property
    def vehicle(self) -> np.ndarray:
        """Stored vehicle histories (vehicles x ``plan.record`` x kept steps)."""
        return np.stack([self.vehicle_block(i) for i in range(len(self._vblocks))])

    def _girder_rows(self) -> dict[str, np.ndarray]:
        """Each girder channel's history: a row of its group's block (channel order kept)."""
        rows = {name: block[r] for *_, names, handle in self._groups
                for block in [self.store.read(handle)] for r, name in enumerate(names)}
        return {name: rows[name] for name in self.maps}

    @property
    def girder(self) -> dict[str, np.ndarray]:
        """Stored history of every girder channel (kept steps)."""
        self.finish()
        if self._girder is None:
            self._girder = self._girder_rows()
        return self._girder

    def _fed(self, block: Extremes) -> Extremes:
        if not any(b is block for b in self._order):
            self._order.append(block)
        return block

    @property
    def stats(self) -> dict[str, list]:
        """``{channel: [max, min, t_max, t_min]}`` of every tracked channel."""
        self.finish()
        return {name: v for block in self._order for name, v in block.items()}

    def track(self, name: str, values: np.ndarray, n0: int) -> None:
        """Update the extremes of a channel with the values of steps n0, n0 + 1, ..."""
        if values.size == 0:
            return
        if name not in self._named:
            self._named[name] = Extremes([name], self.h)
        self._fed(self._named[name]).update(np.reshape(values, (1, -1)), n0)

    def _keep(self, n0: int, n1: int) -> tuple[slice, slice]:
        """(local, stored) slices of the steps n0..n1-1 that are kept."""
        first = ((n0 + self.every - 1) // self.every) * self.every
        n = max(0, (n1 - first + self.every - 1) // self.every)
        return slice(first - n0, first - n0 + n * self.every, self.every), slice(first // self.every,
                                                                                first // self.every + n)

    def store_vehicle(self, i: int, n0: int, Y: np.ndarray, owned: bool = False) -> None:
        """Outputs of vehicle i at steps n0, n0 + 1, ...: the rows of ``plan.read_outputs``,
        i.e. those of ``plan.record`` (stored and tracked), then those of ``plan.tracked``
        when present (for the magnet summaries only); every phase hands them in this order.
        ``owned``: the caller never writes ``Y`` again (it is kept without a copy)."""
        if Y.shape[1] == 0:
            return
        if self.plan.record:
            self._fed(self._vehicle_ext[i])
        self._batches[i].add(n0, Y, owned=owned)

    def vehicle_at_rest(self, i: int, n0: int, n: int) -> None:
        """Vehicle i is exactly at rest at steps n0 .. n0 + n - 1 (every output zero): what
        :meth:`store_vehicle` does with such a block, without the block (the stored
        histories already are zero; the magnet summary and the extremes see the rest state
        once, at its first step, as they would)."""
        if n <= 0:
            return
        self._batches[i].flush()  # the earlier steps first (an equal extreme keeps the earlier time)
        self.magnets.store(i, n0, np.zeros((len(self.plan.read_outputs), 1)))
        if self.plan.record:
            self._fed(self._vehicle_ext[i]).constant(0.0, n0)

    def _vehicle_steps(self, i: int, n0: int, Y: np.ndarray) -> None:
        n_rec = len(self.plan.record)
        self.magnets.store(i, n0, Y)
        Y = Y[:n_rec]
        if not n_rec:
            return
        if not Y.any():  # at rest (a smooth track before the first span): the block is zero
            self._vehicle_ext[i].constant(0.0, n0)
            return
        self._vehicle_ext[i].update(Y, n0)
        loc, idx = self._keep(n0, n0 + Y.shape[1])
        self.store.put(self._vblocks[i], idx, Y[:, loc])

    def _girder_groups(self, n_keep: int) -> list[tuple[str, np.ndarray, np.ndarray, list[str], np.ndarray]]:
        """The girder channels grouped by source and by the modes their rows read (the modes
        where the row is not zero: one family of one unit, typically):
        ``(source, mode indices, rows on those modes, names, stored histories)`` (the
        histories: a block of the store)."""
        groups: dict[tuple, list[str]] = {}
        for name, (src, row) in self.maps.items():
            groups.setdefault((src, tuple(np.flatnonzero(row))), []).append(name)
        out = []
        for k, ((src, modes), names) in enumerate(groups.items()):
            idx = np.array(modes, dtype=int)
            rows = np.array([self.maps[n][1][idx] for n in names]).reshape(len(names), len(idx))
            out.append((src, idx, rows, names, self.store.block(f"girder{k + 1}", names, n_keep)))
        return out

    def store_girder(self, n0: int, Q: np.ndarray, QDD: np.ndarray, owned: bool = False) -> None:
        """Girder channels from the modal histories q, q'' (modes x steps) from step n0
        (``owned``: as for :meth:`store_vehicle`)."""
        if Q.shape[1] == 0 or not self.maps:
            return
        self._fed(self._girder_ext)
        self._girder_batch.add(n0, Q, QDD, owned=owned)

    def _girder_steps(self, n0: int, Q: np.ndarray, QDD: np.ndarray) -> None:
        n = Q.shape[1]
        loc, idx = self._keep(n0, n0 + n)
        for (src, modes, rows, names, block), at in zip(self._groups, self._group_rows):
            X = Q if src == "q" else QDD
            # an explicit sum over the modes in index order (the modes left out have zero
            # rows): each sample independent of how many are computed at once
            vals = np.zeros((len(names), n))
            for j, m in enumerate(modes):
                vals += rows[:, j:j + 1] * X[m]
            self._girder_ext.update(vals, n0, at)
            self.store.put(block, idx, vals[:, loc])

    def girder_at_rest(self, n0: int, n: int) -> None:
        """The girder channels are zero at steps n0 .. n0 + n - 1 (modes at rest): the stored
        histories already are; only the extremes see them."""
        if n > 0 and self.maps:
            self._fed(self._girder_ext)
            self._girder_batch.flush()  # the earlier steps first (an equal extreme keeps the earlier time)
            self._girder_ext.constant(0.0, n0)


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
    rec.close(n_kept, complete)  # every stored chunk processed (histories, extremes, magnet summaries)
    time = np.arange(n_kept) * every * h
    channels = {f"vehicle{i + 1}.position": plan.X0[i] + plan.x_first_sensor + sc.speed * time
                for i in range(sc.n_vehicles)}
    girder_rows = rec.girder
    for i in range(sc.n_vehicles):
        vehicle = rec.vehicle_block(i)
        for r, name in enumerate(plan.record):
            channels[f"vehicle{i + 1}.{name}"] = vehicle[r, :n_kept]
    for name in rec.maps:
        channels[name] = girder_rows[name][:n_kept]
    for name, v in girder.static(np.arange(n_done) * h, plan.timeline, plan.model.interface).items():
        channels[name] = v[::every]
        rec.track(name, v, 0)
    summary = summarize(plan, rec.stats, messages, n_done, not complete)
    summary.update(rec.magnets.summary(messages))
    checks, check_messages = design_checks(plan, girder, time, channels, summary)
    summary.update(check_summary(checks))
    messages += check_messages
    return rec.store.finish(SimulationResult(time, channels, summary, sc.to_dict(), plan.p.to_dict(), __version__,
                                             complete, messages, timing))
