"""The irregularity inputs of the vehicles: the rail profile under every magnet and sensor.

The vehicle interface lists which model input reads which derivative of which plate's
profile at which point (:attr:`VehicleInterface.rail_inputs
<maglev_ctrl.vehicle.interface.VehicleInterface.rail_inputs>`); a point moving at speed V
sees the time derivatives ``V r'`` and ``V^2 r''`` of the profile ``r(x)``.  The profile
object is any profile wrapped in its fade-in (:class:`~maglev_ctrl.guideway.taper.TaperedProfile`).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ..vehicle.interface import VehicleInterface

__all__ = ["RailInputs"]

_ZERO = np.zeros(())  # the one value of a smooth track's inputs (np.broadcast_to views of it)


class RailInputs:
    """Inputs of the vehicles starting at ``X0`` (m) and moving at ``speed`` (m/s) over
    ``profile`` (a :class:`~maglev_ctrl.guideway.taper.TaperedProfile`).

    The points of the interface are grouped by the channels and orders they read (the
    magnets' points, the sensors' points): one profile evaluation per group serves every
    point of the group, every vehicle and every time of a call."""

    def __init__(self, profile: Any, iface: VehicleInterface, n_inputs: int, X0: np.ndarray, speed: float):
        self.profile = profile
        self.iface = iface
        self.n_inputs = int(n_inputs)
        self.X0 = np.asarray(X0, float)
        self.speed = float(speed)
        self._groups = iface.rail_input_groups()
        self._plan = _evaluation_plan(self._groups)
        self._layouts: dict = {}  # columns -> (rows, plan with rows): see _layout

    @property
    def is_zero(self) -> bool:
        """Every input is zero at every time (a smooth track)."""
        return bool(self.profile.is_zero)

    def prepare(self, wait: bool = False) -> None:
        """Start building, in the background, the compiled code the profile will use for
        this object's evaluations (a profile with a ``prepare_many(orders, wait)`` method,
        e.g. :meth:`IrregularityProfile.prepare_many
        <maglev_ctrl.guideway.irregularity.IrregularityProfile.prepare_many>`, reached
        through its wrappers) and return at once; with ``wait``, wait until it is built
        (without, the first evaluation waits for what it needs)."""
        prepare = getattr(self.profile, "prepare_many", None)
        if prepare is None or self.profile.is_zero:
            return
        for _, orders, _ in self._plan:
            prepare(orders, wait)

    @property
    def rail_columns(self) -> np.ndarray:
        """The input columns the rail profile drives (sorted); every other input is zero."""
        return np.array(sorted({r.column for r in self.iface.rail_inputs}), dtype=int)

    def __call__(self, t: np.ndarray, vehicles: Sequence[int] | None = None,
                 columns: np.ndarray | None = None) -> np.ndarray:
        """Inputs of the given vehicles (default all) at times ``t``: array
        (n_inputs * n_vehicles, len(t)), vehicle by vehicle; with ``columns`` (sorted input
        columns holding every rail input, e.g. :attr:`rail_columns`) only those rows of each
        vehicle, in that order (the others are zero).  On a smooth track (:attr:`is_zero`)
        a read-only array of zeros that takes no memory (a ground phase of 2048 steps would
        otherwise allocate and clear megabytes for nothing)."""
        V = self.speed
        vehicles = list(range(len(self.X0))) if vehicles is None else list(vehicles)
        Nv = len(vehicles)
        nu, plan = self._layout(columns)
        if self.profile.is_zero or Nv == 0:
            return np.broadcast_to(_ZERO, (Nv * nu, len(t)))
        U = np.zeros((Nv, nu, len(t)))
        Xc = self.X0[vehicles][:, None] + V * t[None, :]  # (Nv, T)
        scale = (1.0, V, V * V)  # d^n/dt^n = V^n d^n/dx^n
        for offsets, orders, items in plan:
            vals = self.profile.evaluate_many(offsets[:, None, None] + Xc[None], orders)  # each (points, Nv, T)
            for channel, order, rows in items:
                U[:, rows, :] = scale[order] * vals[(channel, order)].swapaxes(0, 1)
        return U.reshape(Nv * nu, len(t))

    def _layout(self, columns: np.ndarray | None) -> tuple[int, list]:
        """Rows per vehicle and the evaluation plan with each item's rows among ``columns``."""
        if columns is None:
            return self.n_inputs, self._plan
        key = tuple(int(c) for c in columns)
        got = self._layouts.get(key)
        if got is None:
            at = {c: r for r, c in enumerate(key)}
            missing = sorted(set(self.rail_columns.tolist()) - set(at))
            if missing or list(key) != sorted(key):
                raise ValueError(f"input columns {list(key)}: expected sorted columns holding every rail input "
                                 f"(missing {missing})")
            got = self._layouts[key] = (len(key), [(off, orders, [(ch, o, np.array([at[int(c)] for c in cols]))
                                                                  for ch, o, cols in items])
                                                   for off, orders, items in self._plan])
        return got


def _evaluation_plan(groups: dict) -> list[tuple[np.ndarray, dict[str, int], list[tuple[str, int, np.ndarray]]]]:
    """The points (offsets) grouped by the (channel, order) list they read:
    ``[(offsets, {channel: highest order}, [(channel, order, input column per offset)])]``."""
    by_reads: dict[tuple, list] = {}
    for offset, items in groups.items():
        rows = sorted(items, key=lambda r: (r.channel, r.order, r.column))
        by_reads.setdefault(tuple((r.channel, r.order) for r in rows), []).append((offset, rows))
    plan = []
    for reads, members in by_reads.items():
        orders: dict[str, int] = {}
        for ch, o in reads:
            orders[ch] = max(orders.get(ch, 0), o)
        items = [(ch, o, np.array([rows[k].column for _, rows in members]))
                 for k, (ch, o) in enumerate(reads)]
        plan.append((np.array([off for off, _ in members], float), orders, items))
    return plan
